"""Hostile samples of any stamped message, and the attackers that put them on the wire.

Shared by the tests that attack node processes. The samples are
``test/ros_runtime/hostile_peer.py``'s attacks (loaded from its path: that
folder is not on ``sys.path`` outside its own tests), made for any message
whose first field is a ``std_msgs/Header`` (PoseStamped, WrenchStamped).

Two senders, because neither can send everything:
- :class:`hostile_peer.RawWriter` (PyPI Cyclone DDS): any type, as fast as it
  can write; it refuses (``ddspy_write`` -3) a sample its own type cannot
  parse: big endian, short buffers, lengths past the end;
- an rclpy publisher (``publish(bytes)`` writes the bytes as they are), when
  the test process runs the rclpy backend: it sends those too.
"""
from __future__ import annotations

import importlib.util
import sys

from ros_runtime import _idl_msgs as msgs

from repo_paths import TEST_DIR

__all__ = ['hostile_peer', 'ATTACKS', 'DECODE_ATTACKS', 'GATE_ATTACKS', 'stamped',
           'hostile_bytes']


def _load_hostile_peer():
    name = 'hostile_peer'
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, TEST_DIR / 'ros_runtime' / f'{name}.py')
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


hostile_peer = _load_hostile_peer()
"""test/ros_runtime/hostile_peer.py (``RawWriter``, ``EXPECTED_REASON``)."""

DECODE_ATTACKS = tuple(hostile_peer.EXPECTED_REASON)
"""Samples no decoder accepts; the reason each gets: ``hostile_peer.EXPECTED_REASON``."""
GATE_ATTACKS = {'xcdr2': 'stale', 'long_frame': 'wrong frame_id'}
"""Samples that decode, and the input gate's reason to refuse them: a valid XCDR2
sample stamped at 1 s, and a 60 000-byte frame_id (under the readers' 64 KiB string
limit) stamped now.
"""
ATTACKS = DECODE_ATTACKS + tuple(GATE_ATTACKS)

LONG_FRAME_BYTES = 60_000
HUGE_FRAME_BYTES = 1 << 20


def stamped(msg_type: type, frame_id: str = hostile_peer.FRAME, *, stamp_ns: int = 10**9,
            x: float = 0.0):
    """A ``msg_type`` (PoseStamped or WrenchStamped, ``_idl_msgs``) in ``frame_id``, stamped
    ``stamp_ns`` [ns]; a pose at ``x`` [m] with identity orientation, a zero wrench.
    """
    msg = msg_type()
    msg.header.frame_id = frame_id
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(stamp_ns), 10**9)
    if msg_type is msgs.PoseStamped:
        msg.pose.position.x = x
        msg.pose.orientation.w = 1.0
    return msg


def hostile_bytes(msg_type: type, attack: str, *, now_ns: int) -> bytes:
    """One serialised ``msg_type`` sample of ``attack`` (one of :data:`ATTACKS`).

    The transformations of ``hostile_peer.hostile_sample``, for any stamped type;
    ``now_ns`` [ns] stamps the ``long_frame`` sample (the others are stamped at 1 s).
    """
    bad = hostile_peer.corrupted(stamped(msg_type, 'abcd').serialize(), attack)
    if bad is not None:
        return bad
    if attack == 'xcdr2':
        return msg_type.__idl__.serialize(stamped(msg_type, x=2.0), use_version_2=True)
    if attack == 'long_frame':
        return stamped(msg_type, 'f' * LONG_FRAME_BYTES, stamp_ns=now_ns).serialize()
    if attack == 'huge_string':
        return stamped(msg_type, 'f' * HUGE_FRAME_BYTES).serialize()
    if attack == 'wrong_type_bytes':
        return msgs.Float64(data=3.0).serialize()
    raise ValueError(f'attack: unknown {attack!r}; one of {ATTACKS}')
