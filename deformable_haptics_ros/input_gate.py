"""The gate every input message of both nodes passes before it reaches the core.

One :class:`InputGate` per input topic checks a message's header (frame, stamp age,
stamp in the future) and a sustained rate (token bucket), and counts what it
accepts and what it drops per reason, so a node's diagnostics and summary can say
what the wire sent it. It is pure (no ROS import): the nodes call it from their
callbacks with the message header and the node clock's time.
"""
from __future__ import annotations

from deformable_haptics_ros import conversions as conv

__all__ = ['InputGate']


class InputGate:
    """Validation and rate accounting of one input topic (pure, testable)."""

    def __init__(self, topic: str, *, frame_id: str, max_age_s: float, max_rate_hz: float):
        self.topic = topic
        self.frame_id = frame_id
        self.max_age_ns = int(max_age_s * 1e9)
        # Token bucket: bursts (DDS delivers in batches) pass, a sustained flood does not.
        self.rate_hz = float(max_rate_hz)
        self._tokens = self.rate_hz
        self._last_ns = None
        self.accepted = 0
        self.dropped: dict[str, int] = {}

    def check(self, header, now_ns: int) -> str | None:
        """Reason to drop a message with this header at ``now_ns``, or None to accept."""
        if header.frame_id != self.frame_id:
            return f'wrong frame_id ({header.frame_id!r}, expected {self.frame_id!r})'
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

    def configure(self, *, max_age_s: float, max_rate_hz: float) -> None:
        """New limits at run time: age [s] and sustained rate [Hz] (a full bucket stays full)."""
        self.max_age_ns = int(max_age_s * 1e9)
        self.rate_hz = float(max_rate_hz)
        self._tokens = min(self._tokens, self.rate_hz)

    def accept(self, now_ns: int) -> None:
        self.accepted += 1
        self._tokens -= 1.0

    def drop(self, reason: str) -> str:
        """Count a drop; returns the reason's counter key."""
        # One counter per reason: values (ages, frame names) stay out of the key, so a
        # flood of distinct bad values cannot grow the summary and diagnostics.
        key = reason.split(' (')[0].split(' by ')[0]
        self.dropped[key] = self.dropped.get(key, 0) + 1
        return key
