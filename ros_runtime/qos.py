"""QoS profiles of the Cyclone DDS backend (rclpy's names and defaults).

Under rclpy, ``ros_runtime.QOS_*`` are rclpy QoSProfile objects instead.
"""
import enum
from dataclasses import dataclass
from typing import Optional

__all__ = ['HistoryPolicy', 'ReliabilityPolicy', 'DurabilityPolicy', 'QoSProfile',
           'QOS_DEFAULT', 'QOS_SENSOR_DATA', 'QOS_LATCHED', 'QOS_PARAMETERS',
           'QOS_PARAMETER_EVENTS', 'QOS_ROSOUT', 'as_profile']


class HistoryPolicy(enum.Enum):
    """How many samples a reader or writer keeps."""

    KEEP_LAST = 'keep_last'
    KEEP_ALL = 'keep_all'


class ReliabilityPolicy(enum.Enum):
    """Whether lost samples are re-sent. A best-effort writer never matches a reliable reader."""

    RELIABLE = 'reliable'
    BEST_EFFORT = 'best_effort'


class DurabilityPolicy(enum.Enum):
    """Whether late-joining readers get the last samples (TRANSIENT_LOCAL) or not."""

    VOLATILE = 'volatile'
    TRANSIENT_LOCAL = 'transient_local'


@dataclass(frozen=True)
class QoSProfile:
    """The QoS policies ROS 2 nodes here use.

    Args:
        depth: samples kept with KEEP_LAST, >= 1.
        history: KEEP_LAST or KEEP_ALL.
        reliability: RELIABLE or BEST_EFFORT.
        durability: VOLATILE or TRANSIENT_LOCAL.
        lifespan_sec: how long a written sample stays valid [s]; None: forever.
    """

    depth: int = 10
    history: HistoryPolicy = HistoryPolicy.KEEP_LAST
    reliability: ReliabilityPolicy = ReliabilityPolicy.RELIABLE
    durability: DurabilityPolicy = DurabilityPolicy.VOLATILE
    lifespan_sec: Optional[float] = None

    def __post_init__(self):
        if not isinstance(self.depth, int) or isinstance(self.depth, bool) or self.depth < 1:
            raise ValueError(f'depth: expected an int >= 1, got {self.depth!r}')
        for name, kind in (('history', HistoryPolicy), ('reliability', ReliabilityPolicy),
                           ('durability', DurabilityPolicy)):
            if not isinstance(getattr(self, name), kind):
                raise TypeError(f'{name}: expected a {kind.__name__}, got {getattr(self, name)!r}')
        if self.lifespan_sec is not None and not self.lifespan_sec > 0:
            raise ValueError(f'lifespan_sec: expected a positive duration or None, '
                             f'got {self.lifespan_sec!r}')


QOS_DEFAULT = QoSProfile(depth=10)
"""Keep-last 10, reliable, volatile (rclpy's default for publishers)."""

QOS_SENSOR_DATA = QoSProfile(depth=5, reliability=ReliabilityPolicy.BEST_EFFORT)
# A reader of a 1 kHz sensor stream whose node also runs millisecond-long work (a
# simulation step): best effort like QOS_SENSOR_DATA (so it matches the same writers),
# with room for what arrives during one step.
QOS_SENSOR_STREAM = QoSProfile(depth=50, reliability=ReliabilityPolicy.BEST_EFFORT)
"""Keep-last 5, best effort, volatile (rclpy's qos_profile_sensor_data)."""

QOS_LATCHED = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
"""Keep-last 1, reliable, transient-local: late joiners get the last sample."""


QOS_PARAMETERS = QoSProfile(depth=1000)
"""Keep-last 1000, reliable, volatile (rmw_qos_profile_parameters: the parameter services)."""

QOS_PARAMETER_EVENTS = QoSProfile(depth=1000)
"""Keep-last 1000, reliable, volatile (rclpy's qos_profile_parameter_events)."""

QOS_ROSOUT = QoSProfile(depth=1000, durability=DurabilityPolicy.TRANSIENT_LOCAL, lifespan_sec=10.0)
"""Keep-last 1000, reliable, transient-local, lifespan 10 s (rcl_qos_profile_rosout_default)."""


def as_profile(qos) -> QoSProfile:
    """A QoSProfile from a profile or a history depth (rclpy accepts both)."""
    if isinstance(qos, QoSProfile):
        return qos
    if isinstance(qos, int) and not isinstance(qos, bool):
        return QoSProfile(depth=qos)
    raise TypeError(f'qos_profile: expected a QoSProfile or a history depth, got {qos!r}')
