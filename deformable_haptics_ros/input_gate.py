"""The gate every input message of both nodes passes before it reaches the core.

One :class:`InputGate` per input topic checks a message's header (frame, stamp age,
stamp in the future) and a sustained rate (token bucket), counts what it accepts
and what it drops per reason, and throttles the warning about each kind of drop,
so a node's diagnostics and summary can say what the wire sent it and its log
cannot be flooded by it. It is pure (no ROS import): the nodes call it from their
callbacks with the message header and the node clock's time.

A node's callback reads::

    reason = gate.check(msg.header, now_ns) or <its own checks of the payload>
    if reason:
        warning = gate.reject(reason, time.monotonic())
        if warning:
            logger.warning(warning)
        return
    gate.accept(now_ns)
"""
from __future__ import annotations

import functools
import math
import time

from deformable_haptics_ros import conversions as conv

__all__ = ['InputGate', 'clip']

TEXT_LIMIT = 64
"""Characters of an offending string (a frame_id, an exception text) quoted in a reason."""


def clip(text, limit: int = TEXT_LIMIT) -> str:
    """``repr``-free text of at most ``limit`` characters, '...' marking a cut."""
    text = str(text)
    return text if len(text) <= limit else text[:limit - 3] + '...'


class InputGate:
    """Validation, rate accounting and drop warnings of one input topic (pure, testable).

    Args:
        topic: the topic name, for the warnings.
        frame_id: the frame every message must be in.
        max_age_s: messages stamped further than this from now, either way, are dropped [s].
        max_rate_hz: sustained rate above which messages are dropped [Hz].
        warn_interval_s: at most one warning per reason in this interval [s].
    """

    def __init__(self, topic: str, *, frame_id: str, max_age_s: float, max_rate_hz: float,
                 warn_interval_s: float = 2.0):
        self.topic = topic
        self.frame_id = frame_id
        self.max_age_ns = int(max_age_s * 1e9)
        # Token bucket: bursts (DDS delivers in batches) pass, a sustained flood does not.
        self.rate_hz = float(max_rate_hz)
        self._tokens = self.rate_hz
        self._last_ns = None
        self.accepted = 0
        self.dropped: dict[str, int] = {}
        self.warn_interval_s = float(warn_interval_s)
        self._warned: dict[str, float] = {}

    def check(self, header, now_ns: int) -> str | None:
        """Reason to drop a message with this header at ``now_ns``, or None to accept."""
        if header.frame_id != self.frame_id:
            # Cut before repr: a 1 MiB frame_id must not cost a 1 MiB string per message.
            return (f'wrong frame_id ({clip(repr(header.frame_id[:TEXT_LIMIT]))}, '
                    f'expected {clip(repr(self.frame_id))})')
        stamp = conv.stamp_to_ns(header.stamp)
        if stamp == 0:
            return 'unstamped (header.stamp is zero)'
        if now_ns - stamp > self.max_age_ns:
            return f'stale by {(now_ns - stamp) / 1e6:.0f} ms'
        if stamp - now_ns > self.max_age_ns:
            return f'stamped in the future (by {(stamp - now_ns) / 1e6:.0f} ms)'
        if self._last_ns is not None:
            self._tokens = min(self.rate_hz,
                               self._tokens + (now_ns - self._last_ns) * 1e-9 * self.rate_hz)
        self._last_ns = now_ns
        if self._tokens < 1.0:
            return 'flood (above input.max_rate_hz)'
        return None

    def check_pose(self, msg, now_ns: int, *, workspace_radius_m: float = math.inf) -> str | None:
        """:meth:`check` of a PoseStamped's header, then its pose: finite, and its position
        within ``workspace_radius_m`` [m] of the frame's origin.
        """
        reason = self.check(msg.header, now_ns)
        if reason is not None:
            return reason
        # Plain floats, not numpy: this runs for every pose (1 kHz).
        p, q = msg.pose.position, msg.pose.orientation
        x, y, z = float(p.x), float(p.y), float(p.z)
        if not all(map(math.isfinite, (x, y, z, float(q.x), float(q.y), float(q.z),
                                       float(q.w)))):
            return 'NaN or inf in the pose'
        distance = math.sqrt(x * x + y * y + z * z)
        if distance > workspace_radius_m:
            return f'outside the workspace ({distance:.3f} m > input.workspace_radius_m)'
        return None

    def check_wrench(self, msg, now_ns: int, *, max_force_n: float = math.inf) -> str | None:
        """:meth:`check` of a WrenchStamped's header, then its wrench: finite, and the force
        no larger than ``max_force_n`` [N].
        """
        reason = self.check(msg.header, now_ns)
        if reason is not None:
            return reason
        f, t = msg.wrench.force, msg.wrench.torque
        values = [float(v) for v in (f.x, f.y, f.z, t.x, t.y, t.z)]
        if not all(map(math.isfinite, values)):
            return 'NaN or inf in the wrench'
        magnitude = math.sqrt(sum(v * v for v in values[:3]))
        if magnitude > max_force_n:
            return f'force above input.max_force_n ({magnitude:.1f} N)'
        return None

    def admit(self, reason, now_ns: int, logger) -> bool:
        """Accept the message (``reason`` None) or count, drop and warn about it on ``logger``
        (throttled per reason, :meth:`reject`). True when accepted.
        """
        if reason is None:
            self.accept(now_ns)
            return True
        warning = self.reject(reason, time.monotonic())
        if warning:
            logger.warning(warning)
        return False

    def configure(self, *, max_age_s: float, max_rate_hz: float) -> None:
        """New limits at run time: age [s] and sustained rate [Hz] (a full bucket stays full)."""
        self.max_age_ns = int(max_age_s * 1e9)
        self.rate_hz = float(max_rate_hz)
        self._tokens = min(self._tokens, self.rate_hz)

    def accept(self, now_ns: int) -> None:
        """Count an accepted message (it spends one rate token)."""
        self.accepted += 1
        self._tokens -= 1.0

    def drop(self, reason: str) -> str:
        """Count a drop; returns the reason's counter key."""
        # One counter per reason: values (ages, frame names) stay out of the key, so a
        # flood of distinct bad values cannot grow the summary and diagnostics.
        key = reason.split(' (')[0].split(' by ')[0]
        self.dropped[key] = self.dropped.get(key, 0) + 1
        return key

    def reject(self, reason: str, now_monotonic_s: float) -> str | None:
        """Count a drop; the warning to log, or None while this reason's warning is throttled.

        Throttled per reason (a logger's own throttle is per call site, which would
        show only the first kind of bad input); the reason is cut to a bounded length.
        """
        key = self.drop(reason)
        if now_monotonic_s - self._warned.get(key, -1e18) < self.warn_interval_s:
            return None
        self._warned[key] = now_monotonic_s
        return (f'{self.topic}: dropped message: {clip(reason, 2 * TEXT_LIMIT)} '
                f'({self.dropped[key]} so far)')


def never_raises(what: str):
    """Decorate a node's callback so an exception is a throttled warning naming ``what``.

    A callback must never raise into the executor: one bad message would end the node.
    """
    def wrap(method):
        @functools.wraps(method)
        def guarded(self, *args):
            try:
                method(self, *args)
            except Exception as exc:  # noqa: BLE001 - a callback must never raise
                self.get_logger().warning(f'{what} failed: {clip(repr(exc))}',
                                          throttle_duration_sec=1.0)
        return guarded
    return wrap
