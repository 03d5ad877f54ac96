"""rclpy-shaped Time, Duration and Clock for the Cyclone DDS backend.

Only system time (ROS time without /clock) is provided: ``use_sim_time`` is
declared like rclpy does, but a simulated clock is not implemented.
"""
import functools
import time as _time
from typing import Tuple

__all__ = ['Time', 'Duration', 'Clock']

_NS = 1_000_000_000


@functools.total_ordering
class Duration:
    """A signed time span.

    Args:
        seconds: whole or fractional seconds [s].
        nanoseconds: added nanoseconds [ns].
    """

    __slots__ = ('_ns',)

    def __init__(self, *, seconds: float = 0, nanoseconds: int = 0):
        self._ns = int(seconds * _NS) + int(nanoseconds)

    @property
    def nanoseconds(self) -> int:
        """Length [ns]."""
        return self._ns

    def to_msg(self):
        """builtin_interfaces/msg/Duration."""
        from ros_runtime._idl_msgs import Duration as DurationMsg
        sec, nanosec = divmod(self._ns, _NS)
        return DurationMsg(sec=sec, nanosec=nanosec)

    @classmethod
    def from_msg(cls, msg) -> 'Duration':
        """From a builtin_interfaces/msg/Duration."""
        return cls(seconds=msg.sec, nanoseconds=msg.nanosec)

    def __eq__(self, other):
        return isinstance(other, Duration) and other._ns == self._ns

    def __lt__(self, other):
        if not isinstance(other, Duration):
            return NotImplemented
        return self._ns < other._ns

    def __hash__(self):
        return hash(('Duration', self._ns))

    def __add__(self, other):
        if isinstance(other, Duration):
            return Duration(nanoseconds=self._ns + other._ns)
        return NotImplemented

    def __sub__(self, other):
        if isinstance(other, Duration):
            return Duration(nanoseconds=self._ns - other._ns)
        return NotImplemented

    def __repr__(self):
        return f'Duration(nanoseconds={self._ns})'


@functools.total_ordering
class Time:
    """A point in time (ROS time = system time here).

    Args:
        seconds: seconds since the epoch [s].
        nanoseconds: added nanoseconds [ns].
    """

    __slots__ = ('_ns',)

    def __init__(self, *, seconds: float = 0, nanoseconds: int = 0, clock_type=None):
        self._ns = int(seconds * _NS) + int(nanoseconds)
        if self._ns < 0:
            raise ValueError(f'Time: must not be negative, got {self._ns} ns')

    @property
    def nanoseconds(self) -> int:
        """Nanoseconds since the epoch [ns]."""
        return self._ns

    def seconds_nanoseconds(self) -> Tuple[int, int]:
        """(whole seconds, remaining nanoseconds)."""
        return divmod(self._ns, _NS)

    def to_msg(self):
        """builtin_interfaces/msg/Time."""
        from ros_runtime._idl_msgs import Time as TimeMsg
        sec, nanosec = divmod(self._ns, _NS)
        return TimeMsg(sec=sec, nanosec=nanosec)

    @classmethod
    def from_msg(cls, msg, clock_type=None) -> 'Time':
        """From a builtin_interfaces/msg/Time."""
        return cls(seconds=msg.sec, nanoseconds=msg.nanosec)

    def __eq__(self, other):
        return isinstance(other, Time) and other._ns == self._ns

    def __lt__(self, other):
        if not isinstance(other, Time):
            return NotImplemented
        return self._ns < other._ns

    def __hash__(self):
        return hash(('Time', self._ns))

    def __add__(self, other):
        if isinstance(other, Duration):
            return Time(nanoseconds=self._ns + other.nanoseconds)
        return NotImplemented

    __radd__ = __add__

    def __sub__(self, other):
        if isinstance(other, Time):
            return Duration(nanoseconds=self._ns - other._ns)
        if isinstance(other, Duration):
            return Time(nanoseconds=self._ns - other.nanoseconds)
        return NotImplemented

    def __repr__(self):
        return f'Time(nanoseconds={self._ns})'


class Clock:
    """ROS clock backed by the system clock."""

    def now(self) -> Time:
        """The current time."""
        return Time(nanoseconds=_time.time_ns())
