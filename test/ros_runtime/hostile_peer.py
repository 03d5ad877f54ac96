"""Hostile samples for a runtime subscription, and a raw Cyclone DDS writer that sends them.

The writer is a plain cyclonedds-python DataWriter of the victim's DDS type
on ``rt/<topic>``; it sends arbitrary bytes with ``ddspy_write``, so a
sample can hold anything a peer on the domain could send. As a script
(``python hostile_peer.py DOMAIN TOPIC ATTACK COUNT``, the Cyclone backend's
venv, no ROS) it waits for one reader, sends ``COUNT`` samples of ``ATTACK``
then one valid pose with ``pose.position.x == 1.0``, prints ``DONE`` and
waits for its stdin to close.
"""
import os
import struct
import sys
import time

from cyclonedds._clayer import ddspy_write
from cyclonedds.core import Policy, Qos
from cyclonedds.domain import DomainParticipant
from cyclonedds.pub import DataWriter
from cyclonedds.topic import Topic

from ros_runtime import _idl_msgs as msgs
from ros_runtime import dds_config
from ros_runtime.typehash import type_hash

__all__ = ['ATTACKS', 'EXPECTED_REASON', 'pose', 'hostile_sample', 'RawWriter']

FRAME = 'haptic_base'

EXPECTED_REASON = {
    'bad_utf8': 'utf8',
    'xcdr2_delimited': 'encapsulation',
    'xcdr2_mutable': 'encapsulation',
    'big_endian': 'encapsulation',
    'xcdr2_big_endian': 'encapsulation',
    'truncated': 'truncated',
    'header_only': 'truncated',
    'length_past_end': 'length',
    'huge_string': 'string_size',
    'wrong_type_bytes': 'truncated',
}
"""The drop reason the Cyclone backend gives each malformed attack."""
ATTACKS = tuple(EXPECTED_REASON) + ('xcdr2',)
"""Every attack; ``xcdr2`` is a valid sample in XCDR2 (decoded, not dropped)."""


def pose(frame_id: str = FRAME, x: float = 0.0) -> 'msgs.PoseStamped':
    """A PoseStamped in ``frame_id`` at ``x`` [m] (identity orientation)."""
    msg = msgs.PoseStamped()
    msg.header.frame_id = frame_id
    msg.header.stamp.sec = 1
    msg.pose.position.x = x
    msg.pose.orientation.w = 1.0
    return msg


FRAME_LENGTH_AT = 4 + 8
"""Byte offset of frame_id's uint32 length: the encapsulation header, then the stamp."""


_HEADS = {'xcdr2_delimited': b'\x00\x09', 'xcdr2_mutable': b'\x00\x0b',
          'big_endian': b'\x00\x00', 'xcdr2_big_endian': b'\x00\x06'}


def corrupted(good: bytes, attack: str):
    """``good`` (a stamped sample whose frame_id is ``'abcd'``) made into ``attack``, for
    the attacks that only change bytes; None for the others.
    """
    if attack == 'bad_utf8':
        return good.replace(b'abcd', b'\xff\xfe\xc3\x28')
    if attack in _HEADS:
        return _HEADS[attack] + good[2:]
    if attack == 'truncated':
        return good[:len(good) - 20]
    if attack == 'header_only':
        return good[:4]
    if attack == 'length_past_end':
        at = FRAME_LENGTH_AT
        return good[:at] + struct.pack('<I', 0xFFFFFFF0) + good[at + 4:]
    return None


def hostile_sample(attack: str) -> bytes:
    """The bytes of one PoseStamped sample of ``attack`` (one of :data:`ATTACKS`)."""
    bad = corrupted(pose('abcd').serialize(), attack)
    if bad is not None:
        return bad
    if attack == 'xcdr2':
        return msgs.PoseStamped.__idl__.serialize(pose(x=2.0), use_version_2=True)
    if attack == 'huge_string':
        return pose('f' * (1 << 20)).serialize()
    if attack == 'wrong_type_bytes':
        return msgs.Float64(data=3.0).serialize()
    raise ValueError(f'attack: unknown {attack!r}; one of {ATTACKS}')


class RawWriter:
    """A DataWriter of ``msg_type``'s DDS type on ``rt/<topic>`` that writes raw bytes.

    Args:
        domain: DDS domain id.
        topic: ROS topic name (``/name``).
        msg_type: the victim's message class (its DDS type name and hash are used).
        reliable: reliable (keep-last 1000) instead of best effort (keep-last 1).
        participant: share this participant instead of making one.
    """

    def __init__(self, domain: int, topic: str, msg_type: type = msgs.PoseStamped, *,
                 reliable: bool = True, participant=None):
        if participant is None:
            uri = dds_config.cyclonedds_uri(os.environ)  # the ROS discovery range, as ours
            if uri is not None:
                os.environ['CYCLONEDDS_URI'] = uri
            participant = DomainParticipant(domain)
        self.participant = participant
        policies = [Policy.DataRepresentation(use_cdrv0_representation=True),
                    Policy.Userdata(f'typehash={type_hash(msg_type)};'.encode('ascii'))]
        if reliable:
            policies += [Policy.Reliability.Reliable(max_blocking_time=10**9),
                         Policy.History.KeepLast(1000)]
        else:
            policies += [Policy.Reliability.BestEffort, Policy.History.KeepLast(1)]
        self.topic = Topic(self.participant, 'rt' + topic, msg_type)
        self.writer = DataWriter(self.participant, self.topic, qos=Qos(*policies))

    def wait_matched(self, count: int = 1, timeout_s: float = 20.0) -> bool:
        """Wait until ``count`` readers matched; True on success."""
        deadline = time.monotonic() + timeout_s
        while self.writer.get_publication_matched_status().current_count < count:
            if time.monotonic() > deadline:
                return False
            time.sleep(0.02)
        return True

    def write(self, data: bytes) -> None:
        """Send ``data`` as one sample (padded to 4 bytes as cyclonedds-python does)."""
        ret = ddspy_write(self.writer._ref, data.ljust((len(data) + 3) & ~3, b'\0'))
        if ret < 0:
            raise RuntimeError(f'ddspy_write returned {ret}')


def main(argv) -> int:
    """Script entry: DOMAIN TOPIC ATTACK COUNT."""
    domain, topic, attack, count = int(argv[1]), argv[2], argv[3], int(argv[4])
    writer = RawWriter(domain, topic)
    if not writer.wait_matched():
        print('NO READER', flush=True)
        return 1
    data = hostile_sample(attack)
    for _ in range(count):
        writer.write(data)
    writer.write(pose(x=1.0).serialize())
    print('DONE', flush=True)
    sys.stdin.read()
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv))
