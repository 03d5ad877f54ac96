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
class _Nanoseconds:
    """What Time and Duration share: a whole number of nanoseconds, ordered within its kind."""

    __slots__ = ('_ns',)

    def __init__(self, *, seconds: float = 0, nanoseconds: int = 0):
        self._ns = int(seconds * _NS) + int(nanoseconds)

    @property
    def nanoseconds(self) -> int:
        """The value [ns] (since the epoch for a Time)."""
        return self._ns

    def to_msg(self):
        """builtin_interfaces/msg/Time or Duration, as the class's name says."""
        from ros_runtime import _idl_msgs
        sec, nanosec = divmod(self._ns, _NS)
        return getattr(_idl_msgs, type(self).__name__)(sec=sec, nanosec=nanosec)

    def __eq__(self, other):
        return isinstance(other, type(self)) and other._ns == self._ns

    def __lt__(self, other):
        if not isinstance(other, type(self)):
            return NotImplemented
        return self._ns < other._ns

    def __hash__(self):
        return hash((type(self).__name__, self._ns))

    def __repr__(self):
        return f'{type(self).__name__}(nanoseconds={self._ns})'


class Duration(_Nanoseconds):
    """A signed time span.

    Args:
        seconds: whole or fractional seconds [s].
        nanoseconds: added nanoseconds [ns].
    """

    __slots__ = ()

    @classmethod
    def from_msg(cls, msg) -> 'Duration':
        """From a builtin_interfaces/msg/Duration."""
        return cls(seconds=msg.sec, nanoseconds=msg.nanosec)

    def __add__(self, other):
        if isinstance(other, Duration):
            return Duration(nanoseconds=self._ns + other._ns)
        return NotImplemented

    def __sub__(self, other):
        if isinstance(other, Duration):
            return Duration(nanoseconds=self._ns - other._ns)
        return NotImplemented


class Time(_Nanoseconds):
    """A point in time (ROS time = system time here).

    Args:
        seconds: seconds since the epoch [s].
        nanoseconds: added nanoseconds [ns].
        clock_type: unused, for rclpy compatibility.

    Raises:
        ValueError: a time before the epoch.
    """

    __slots__ = ()

    def __init__(self, *, seconds: float = 0, nanoseconds: int = 0, clock_type=None):
        super().__init__(seconds=seconds, nanoseconds=nanoseconds)
        if self._ns < 0:
            raise ValueError(f'Time: must not be negative, got {self._ns} ns')

    def seconds_nanoseconds(self) -> Tuple[int, int]:
        """(whole seconds, remaining nanoseconds)."""
        return divmod(self._ns, _NS)

    @classmethod
    def from_msg(cls, msg, clock_type=None) -> 'Time':
        """From a builtin_interfaces/msg/Time."""
        return cls(seconds=msg.sec, nanoseconds=msg.nanosec)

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


class Clock:
    """ROS clock backed by the system clock."""

    def now(self) -> Time:
        """The current time."""
        return Time(nanoseconds=_time.time_ns())
