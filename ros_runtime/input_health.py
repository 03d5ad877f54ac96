"""What a subscription refused or lost, per reason, and one throttled warning about it.

Both backends keep one :class:`InputHealth` per subscription the runtime
takes samples for (``subscription._rt_health``): the Cyclone backend for
every Subscription it creates, the rclpy backend (its LeanExecutor) for each
subscription it spins. A sample that cannot be decoded or taken is dropped
and counted under its reason (the values of
:class:`ros_runtime._cdr_decode.DropReason`), and so are samples the
middleware lost:

- ``queue_full`` (Cyclone backend): takes that found a keep-last reader
  queue full, so that samples may have been overwritten before they were
  taken; events, not samples (no Python runs on DDS threads to count
  arrivals);
- ``queue_overflow``: overwritten in the keep-last reader queue before they
  were taken (Cyclone backend only with ``count_arrivals=True``: arrivals
  counted by a DDS listener minus the samples taken; a lower bound between
  takes);
- ``sample_lost``: DDS SAMPLE_LOST (Cyclone) or rmw's message-lost event
  (rclpy): gaps the middleware detected;
- ``sample_rejected``: DDS SAMPLE_REJECTED (resource limits, Cyclone).

The first drop is logged at once, then at most one warning per
:data:`WARN_INTERVAL_S` per subscription sums up what was dropped since the
last one, with the last reason and its text cut to :data:`WARN_TEXT_CHARS`.
"""
import time
from typing import Dict, Optional

__all__ = ['InputHealth', 'WARN_INTERVAL_S', 'WARN_TEXT_CHARS', 'QUEUE_FULL', 'QUEUE_OVERFLOW',
           'SAMPLE_LOST', 'SAMPLE_REJECTED', 'health_of', 'shorten']

WARN_INTERVAL_S = 5.0
"""Least time between two drop warnings of one subscription [s]."""
WARN_TEXT_CHARS = 160
"""Longest text of a drop reason in a warning [characters]."""
QUEUE_FULL = 'queue_full'
QUEUE_OVERFLOW = 'queue_overflow'
SAMPLE_LOST = 'sample_lost'
SAMPLE_REJECTED = 'sample_rejected'


def shorten(text: str, limit: int = WARN_TEXT_CHARS) -> str:
    """``text`` cut to ``limit`` characters (non-printable ones escaped), for a log line."""
    text = text.encode('unicode_escape', 'backslashreplace').decode('ascii')
    if len(text) <= limit:
        return text
    return f'{text[:limit]}... ({len(text)} characters)'


class InputHealth:
    """Drop counters of one subscription and its throttled warning.

    Args:
        topic_name: the subscription's topic, for the warning.
        logger: a logger with ``warning(text)`` (the node's).
        warn_interval_sec: least time between two warnings [s].
    """

    def __init__(self, topic_name: str, logger, warn_interval_sec: float = WARN_INTERVAL_S):
        self.topic_name = topic_name
        self.logger = logger
        self.warn_interval_sec = float(warn_interval_sec)
        self._counts: Dict[str, int] = {}
        self._pending: Dict[str, int] = {}
        self._last_warn: Optional[float] = None
        self._last_text = ''

    @property
    def counts(self) -> Dict[str, int]:
        """{reason: samples} since the subscription was created (reasons with drops only)."""
        return dict(self._counts)

    @property
    def total(self) -> int:
        """All samples dropped or lost so far."""
        return sum(self._counts.values())

    def drop(self, reason: str, text: str, count: int = 1) -> None:
        """Count ``count`` samples dropped for ``reason``; warn if the interval has passed.

        Args:
            reason: a DropReason value or one of the loss reasons of this module.
            text: what was wrong (shortened in the warning).
            count: how many samples.
        """
        if count <= 0:
            return
        reason = getattr(reason, 'value', reason)
        self._counts[reason] = self._counts.get(reason, 0) + count
        self._pending[reason] = self._pending.get(reason, 0) + count
        self._last_text = text
        now = time.monotonic()
        if self._last_warn is not None and now - self._last_warn < self.warn_interval_sec:
            return
        since = ('' if self._last_warn is None
                 else f' in the last {now - self._last_warn:.0f} s')
        self._last_warn = now
        summary = ', '.join(f'{k}: {n}' for k, n in sorted(self._pending.items()))
        total = sum(self._pending.values())
        self._pending.clear()
        try:
            self.logger.warning(f'{self.topic_name}: dropped {total} sample(s){since} '
                                f'({summary}); last: {shorten(text)}')
        except Exception:  # noqa: BLE001 - a log sink failing must not end the executor
            pass

    def set_total(self, reason: str, total: int, text: str) -> None:
        """Raise the count of ``reason`` to ``total`` (a middleware's running counter)."""
        self.drop(reason, text, int(total) - self._counts.get(reason, 0))


def health_of(subscription) -> Optional[InputHealth]:
    """The InputHealth of a subscription (either backend), or None if it has none yet."""
    return getattr(subscription, '_rt_health', None)
