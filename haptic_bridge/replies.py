"""Which simulator replies a bridge renders, and who else is answering.

The contact contract: a reply (``haptic/proxy``, ``haptic/feedback``) answers one
pose, and carries that pose's stamp. A bridge remembers the poses it sent by stamp
(:class:`ReplyMatcher`) and renders only replies to them: a reply to a stamp it never
sent answers another bridge's device (two bridges on one simulator) or comes from a
spoofer, and is dropped as :data:`NOT_OUR_POSE`. A reply whose proxy is the pose it
answers means free space (no contact: no spring). Replies can overtake each other on
the wire (two DDS paths, a loaded simulator answering from a queue): on each reply
topic, a reply to an older pose than one already rendered is dropped as
:data:`OVERTAKEN`, so the device never steps back to an older proxy or force. Older
means sent earlier by this bridge (its send order, not the stamp's value, so a clock
that jumps back, e.g. simulated time restarting, does not silence the replies).

:class:`ReplySources` watches how many writers publish replies: more than one means a
second simulator (or a spoofer) on the same topics, which the bridge reports.
Pure: no clocks of its own, no ROS.
"""

from __future__ import annotations

import collections
import enum
from typing import Optional

import numpy as np

from deformable_haptics_common.validation import check_real
from haptic_bridge.servo_health import HealthLevel

__all__ = ['NOT_OUR_POSE', 'OVERTAKEN', 'ReplyKind', 'ReplyMatcher', 'ReplySources',
           'input_counters']

NOT_OUR_POSE = 'not our pose (answers a stamp this bridge never sent)'
"""Drop reason of a reply to someone else's pose (its counter key: 'not our pose')."""

OVERTAKEN = 'overtaken (answers an older pose than a reply already rendered)'
"""Drop reason of a reply that arrives after a reply to a newer pose (key: 'overtaken')."""


class ReplyKind(enum.Enum):
    """What a reply means to the bridge that receives it."""

    CONTACT = 'contact'  #: answers our pose, proxy off the tool: render the spring
    FREE_SPACE = 'free space'  #: answers our pose, proxy on the tool: no spring
    NOT_OURS = 'not our pose'  #: answers a pose we never sent: drop it


class ReplyMatcher:
    """The poses a bridge sent, by stamp, and what each reply to them means.

    Args:
        tolerance_m: Largest proxy-to-sent distance that means free space [m]; 0 never does.
        capacity: Poses remembered (the oldest are forgotten; 4096 = 4 s at 1 kHz).
    """

    def __init__(self, *, tolerance_m: float, capacity: int = 4096):
        self.tolerance_m = check_real('tolerance_m', tolerance_m, lo=0.0)
        self.capacity = int(capacity)
        self._sent: collections.OrderedDict = collections.OrderedDict()  # key: (order, position)
        self._order = 0
        self._rendered: dict[str, int] = {}   # reply topic: send order of the newest rendered

    def sent(self, key: int, position: np.ndarray) -> None:
        """Remember the position [m], shape (3,), sent under ``key`` (the stamp [ns])."""
        self._order += 1
        self._sent[key] = (self._order, position)
        self._sent.move_to_end(key)
        if len(self._sent) > self.capacity:
            self._sent.popitem(last=False)

    def ours(self, key: int) -> bool:
        """Whether ``key`` is the stamp of a pose this bridge sent (and still remembers)."""
        return key in self._sent

    def latest(self) -> Optional[tuple[int, np.ndarray]]:
        """``(key, position [m])`` of the newest pose sent, or None."""
        if not self._sent:
            return None
        key, (_, position) = next(reversed(self._sent.items()))
        return key, position

    def classify(self, key: int, proxy: np.ndarray) -> ReplyKind:
        """What the proxy [m], shape (3,), answering the pose of stamp ``key`` means."""
        sent = self._sent.get(key)
        if sent is None:
            return ReplyKind.NOT_OURS
        if self.tolerance_m > 0.0 and float(np.linalg.norm(proxy - sent[1])) <= self.tolerance_m:
            return ReplyKind.FREE_SPACE
        return ReplyKind.CONTACT

    def overtaken(self, topic: str, key: int) -> bool:
        """Whether a reply on ``topic`` to our pose ``key`` answers an older pose than the
        newest reply rendered on that topic (an unknown key: False; :meth:`ours` says that).
        """
        sent = self._sent.get(key)
        return sent is not None and sent[0] < self._rendered.get(topic, 0)

    def rendered(self, topic: str, key: int) -> None:
        """Note that the reply on ``topic`` to our pose ``key`` was handed to the device."""
        sent = self._sent.get(key)
        if sent is not None and sent[0] > self._rendered.get(topic, 0):
            self._rendered[topic] = sent[0]

    def free(self, key: int, proxy: np.ndarray) -> bool:
        """Whether the proxy answering ``key`` means no contact (an unknown key: False)."""
        return self.classify(key, proxy) is ReplyKind.FREE_SPACE


class ReplySources:
    """Follows the number of writers on the reply topic; says when it is not one.

    Args:
        topic: The reply topic, for the messages.
    """

    def __init__(self, topic: str):
        self.topic = topic
        self.count = 0
        self.most = 0

    def poll(self, count: int) -> list[tuple[HealthLevel, str]]:
        """Take the current writer count; the ``(level, text)`` lines to log (on a change)."""
        count = int(count)
        if count == self.count:
            return []
        before, self.count = self.count, count
        self.most = max(self.most, count)
        if count > 1:
            return [(HealthLevel.WARN, f'{self.topic}: {count} publishers: a second simulator '
                     '(or a spoofer) answers on the same topic; only replies to this '
                     "bridge's own poses are rendered")]
        if before > 1:
            return [(HealthLevel.OK, f'{self.topic}: one publisher again')]
        return []

    @property
    def problem(self) -> str:
        """The diagnostics problem while more than one writer publishes, else ''."""
        return f'{self.count} publishers on {self.topic}' if self.count > 1 else ''


def input_counters(name: str, gate, reader_drops: dict) -> dict:
    """Counters of one reply input, keys prefixed with ``name``.

    ``<name>_dropped`` counts the messages the gate refused (bad frame, age, rate,
    values, overtaken: ``<name>_overtaken`` counts those separately too);
    ``<name>_not_our_pose`` the valid replies to another bridge's poses.

    Args:
        name: Key prefix ('proxy', 'feedback').
        gate: Its input gate (``accepted``; ``dropped``: {reason: count}).
        reader_drops: {reason: count} of samples the runtime's reader dropped before
            the gate saw them (undecodable, queue overflow), {} where it does not count.
    """
    not_ours = gate.dropped.get(NOT_OUR_POSE.split(' (')[0], 0)
    return {f'{name}_received': gate.accepted,
            f'{name}_dropped': sum(gate.dropped.values()) - not_ours,
            f'{name}_not_our_pose': not_ours,
            f'{name}_overtaken': gate.dropped.get(OVERTAKEN.split(' (')[0], 0),
            f'{name}_reader_dropped': sum(reader_drops.values())}
