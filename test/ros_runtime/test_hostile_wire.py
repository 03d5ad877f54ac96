"""Hostile samples against a Cyclone-backend subscription: dropped, counted, never fatal.

A raw cyclonedds DataWriter of the victim's DDS type (``hostile_peer``) sends
bytes no honest peer sends; the runtime node in this process must keep
spinning, keep delivering the valid samples that follow, and report each
drop under its reason. Samples that PyPI Cyclone's own writer refuses to
send (big endian, short buffers, lengths past the end) are fed to the
subscription's decoder directly; Cyclone's reader drops those itself before
a take (see ``test_hostile_wire_rclpy.py`` for them on the wire).
"""
import os
import struct
import uuid

import pytest

from ros_runtime import _cyclone_backend as cyc
from ros_runtime import _idl_msgs as msgs
from ros_runtime import qos
from ros_runtime._cdr_decode import DecodeError, DropReason, deserialize
from ros_runtime.input_health import InputHealth, shorten
from ros_runtime.security import (ENCLAVE_FILES, SecurityError, SecurityRequest, check_request,
                                  cyclone_has_security)
import ros_runtime as rt
from hostile_peer import EXPECTED_REASON, RawWriter, hostile_sample, pose
from runtime_peers import spin_until

DOMAIN = 100 + (os.getpid() + 53) % 100


class _Lines:
    """A logger that keeps its warnings."""

    def __init__(self):
        self.lines = []

    def warning(self, text, **_kw):
        self.lines.append(text)


@pytest.fixture
def victim():
    """(node, subscription, received messages, raw writer) on a fresh topic."""
    cyc.init(['test'], environ={'ROS_DOMAIN_ID': str(DOMAIN)}, install_signal_handlers=False)
    node = cyc.Node('victim')
    topic = '/hostile_' + uuid.uuid4().hex[:8]
    got = []
    sub = node.create_subscription(msgs.PoseStamped, topic, got.append, qos.QOS_DEFAULT)
    writer = RawWriter(DOMAIN, topic, participant=node.context.participant)
    assert writer.wait_matched()
    yield node, sub, got, writer
    cyc.try_shutdown()


def _send_then_valid(node, got, writer, data: bytes, count: int = 3) -> None:
    for _ in range(count):
        writer.write(data)
    writer.write(pose(x=1.0).serialize())
    assert spin_until(cyc.spin_once, node, lambda: any(m.pose.position.x == 1.0 for m in got))


@pytest.mark.parametrize('attack', ['bad_utf8', 'huge_string', 'xcdr2_delimited',
                                    'xcdr2_mutable'])
def test_malformed_sample_is_dropped_counted_and_spin_goes_on(victim, attack):
    node, sub, got, writer = victim
    _send_then_valid(node, got, writer, hostile_sample(attack))
    assert [m.pose.position.x for m in got] == [1.0]
    assert sub.drop_counts == {EXPECTED_REASON[attack]: 3}
    assert rt.drop_counts(node) == {sub.topic_name: {EXPECTED_REASON[attack]: 3}}


def test_xcdr2_sample_is_decoded(victim):
    node, sub, got, writer = victim
    _send_then_valid(node, got, writer, hostile_sample('xcdr2'), count=1)
    assert [(m.header.frame_id, m.pose.position.x) for m in got] == [
        ('haptic_base', 2.0), ('haptic_base', 1.0)]
    assert sub.drop_counts == {}


def test_string_limit_is_per_subscription(victim):
    node, sub, got, writer = victim
    sub.max_string_bytes = None
    _send_then_valid(node, got, writer, hostile_sample('huge_string'), count=1)
    assert len(got[0].header.frame_id) == 1 << 20 and sub.drop_counts == {}


def test_wrong_type_name_on_the_topic_is_not_delivered(victim):
    node, sub, got, writer = victim
    other = RawWriter(DOMAIN, sub.topic_name, msgs.Float64, participant=node.context.participant)
    other.write(msgs.Float64(data=3.0).serialize())
    _send_then_valid(node, got, writer, pose(x=0.5).serialize(), count=1)
    assert [m.pose.position.x for m in got] == [0.5, 1.0] and sub.drop_counts == {}


def test_malformed_flood_warns_once_per_interval_with_short_text(victim):
    node, sub, got, writer = victim
    lines = sub.health.logger = _Lines()
    bad = pose('x' * 60000).serialize().replace(b'x' * 4, b'\xff\xfe\xfd\xfc', 1)
    _send_then_valid(node, got, writer, bad, count=500)  # into a keep-last 10 queue
    counts = sub.drop_counts
    assert 1 <= counts['utf8'] <= 500 and 'queue_overflow' not in counts  # no arrival count
    assert len(lines.lines) == 1  # the first drop; the rest within the 5 s interval
    assert len(lines.lines[0]) < 400 and 'utf8' in lines.lines[0]


def _flood(node, got, writer, sent: int) -> None:
    for i in range(sent):  # into a keep-last 10 queue, without spinning
        writer.write(pose(x=float(i)).serialize())
    writer.write(pose(x=1.0e9).serialize())
    assert spin_until(cyc.spin_once, node, lambda: any(m.pose.position.x == 1.0e9 for m in got))


def test_valid_flood_over_the_queue_counts_a_full_queue(victim):
    node, sub, got, writer = victim
    _flood(node, got, writer, 2000)
    counts = sub.drop_counts
    assert counts['queue_full'] >= 1 and set(counts) == {'queue_full'}
    assert len(got) <= 10 * counts['queue_full'] + 10  # what was taken: full takes and a rest


def test_a_reader_that_keeps_up_counts_no_full_queue(victim):
    node, sub, got, writer = victim
    for i in range(30):
        writer.write(pose(x=float(i)).serialize())
        assert spin_until(cyc.spin_once, node, lambda: len(got) == i + 1)
    assert sub.drop_counts == {}


def test_count_arrivals_counts_overwritten_samples_exactly():
    cyc.init(['test'], environ={'ROS_DOMAIN_ID': str(DOMAIN)}, install_signal_handlers=False)
    try:
        node = cyc.Node('victim')
        topic = '/hostile_' + uuid.uuid4().hex[:8]
        got = []
        # Safe here: no other process writes the topic (see Subscription's count_arrivals).
        sub = node.create_subscription(msgs.PoseStamped, topic, got.append, qos.QOS_DEFAULT,
                                       count_arrivals=True)
        writer = RawWriter(DOMAIN, topic, participant=node.context.participant)
        assert writer.wait_matched()
        sent = 2000
        _flood(node, got, writer, sent)
        counts = sub.drop_counts
        assert counts['queue_overflow'] > 0
        assert counts['queue_overflow'] + len(got) == sent + 1  # local delivery loses no other
    finally:
        cyc.try_shutdown()


# --- the decoder on what PyPI Cyclone's writer refuses to send ----------------------

@pytest.mark.parametrize('attack', ['big_endian', 'xcdr2_big_endian', 'truncated',
                                    'header_only', 'length_past_end', 'wrong_type_bytes'])
def test_decoder_refuses_with_its_reason(attack):
    with pytest.raises(DecodeError) as info:
        deserialize(msgs.PoseStamped, hostile_sample(attack), max_string_bytes=65536)
    assert info.value.reason.value == EXPECTED_REASON[attack]


def test_decoder_refuses_counts_that_cannot_fit():
    cloud = msgs.PointCloud2(data=bytes(8)).serialize()
    at = cloud.index(b'\x08\x00\x00\x00' + bytes(8))  # the data length field
    huge = cloud[:at] + b'\xff\xff\xff\x7f' + cloud[at + 4:]
    with pytest.raises(DecodeError) as info:
        deserialize(msgs.PointCloud2, huge)
    assert info.value.reason is DropReason.LENGTH


def test_decoder_checks_string_terminator_and_bounds():
    good = pose('abcd').serialize()
    with pytest.raises(DecodeError) as info:
        deserialize(msgs.PoseStamped, good.replace(b'abcd\x00', b'abcdZ'))
    assert info.value.reason is DropReason.MALFORMED
    raw = (b'\x00\x01\x00\x00' + _cdr_string('/') + _cdr_string('n' * 300)
           + struct.pack('<II', 0, 0))  # node_name is string<=256
    with pytest.raises(DecodeError) as info:
        deserialize(msgs.NodeEntitiesInfo, raw)
    assert info.value.reason is DropReason.BOUND


def _cdr_string(text: str) -> bytes:
    data = text.encode('utf-8') + b'\0'
    return struct.pack('<I', len(data)) + data + b'\0' * (-len(data) % 4)


def test_every_drop_reason_of_the_subscription_take_is_counted_not_raised():
    health = InputHealth('/t', _Lines())
    for attack in ('big_endian', 'truncated', 'length_past_end', 'bad_utf8'):
        try:
            deserialize(msgs.PoseStamped, hostile_sample(attack))
        except DecodeError as exc:
            health.drop(exc.reason, str(exc))
    assert health.counts == {'encapsulation': 1, 'truncated': 1, 'length': 1, 'utf8': 1}
    assert len(health.logger.lines) == 1


def test_shorten_escapes_and_cuts():
    text = shorten('a\x1b[2J' + 'b' * 1000)
    assert '\x1b' not in text and text.endswith('(1008 characters)') and len(text) < 200


# --- security -------------------------------------------------------------------------

def test_pypi_cyclone_has_no_dds_security():
    assert not cyclone_has_security()


@pytest.mark.parametrize('keystore', ['', '/nonexistent/keystore'])
def test_enforce_refuses_on_the_cyclone_backend(keystore):
    request = SecurityRequest.from_environ({'ROS_SECURITY_ENABLE': 'true',
                                            'ROS_SECURITY_STRATEGY': 'Enforce',
                                            'ROS_SECURITY_KEYSTORE': keystore})
    with pytest.raises(SecurityError, match='ROS_SECURITY_STRATEGY=Enforce.*refusing') as info:
        check_request(request, backend='cyclonedds', warn=pytest.fail)
    assert '\n' not in str(info.value)


def test_permissive_warns_on_the_cyclone_backend(tmp_path):
    warnings = []
    request = SecurityRequest.from_environ({'ROS_SECURITY_ENABLE': 'true',
                                            'ROS_SECURITY_STRATEGY': 'Permissive',
                                            'ROS_SECURITY_KEYSTORE': str(tmp_path)})
    check_request(request, backend='cyclonedds', warn=warnings.append)
    assert len(warnings) == 1 and 'UNAUTHENTICATED' in warnings[0]


def test_rcl_semantics_of_the_variables(tmp_path):
    assert not SecurityRequest.from_environ({'ROS_SECURITY_ENABLE': 'True'}).enabled
    lax = SecurityRequest.from_environ({'ROS_SECURITY_ENABLE': 'true',
                                        'ROS_SECURITY_STRATEGY': 'enforce'})
    assert lax.strategy.value == 'Permissive'
    enclave = tmp_path / 'enclaves' / 'haptics'
    enclave.mkdir(parents=True)
    for name in ENCLAVE_FILES:
        (enclave / name).write_text('')
    ok = SecurityRequest.from_environ({'ROS_SECURITY_ENABLE': 'true',
                                       'ROS_SECURITY_KEYSTORE': str(tmp_path)}, '/haptics')
    assert ok.missing_keys() is None
    check_request(ok, backend='rclpy', warn=pytest.fail)  # keys there: rcl takes over
    with pytest.raises(SecurityError, match='enclave directory'):
        check_request(SecurityRequest(True, ok.strategy.ENFORCE, str(tmp_path), '/other'),
                      backend='rclpy', warn=pytest.fail)


def test_init_refuses_under_enforce_and_leaves_no_context():
    env = {'ROS_DOMAIN_ID': str(DOMAIN), 'ROS_SECURITY_ENABLE': 'true',
           'ROS_SECURITY_STRATEGY': 'Enforce', 'ROS_SECURITY_KEYSTORE': '/nonexistent'}
    with pytest.raises(SecurityError):
        cyc.init(['test'], environ=env, install_signal_handlers=False)
    assert not cyc.ok()
    cyc.init(['test'], environ={'ROS_DOMAIN_ID': str(DOMAIN)}, install_signal_handlers=False)
    cyc.try_shutdown()


def test_a_writer_leaving_is_not_counted_as_a_loss(victim):
    node, sub, got, writer = victim
    _send_then_valid(node, got, writer, pose(x=0.5).serialize(), count=3)
    writer.writer.__del__()
    assert spin_until(cyc.spin_once, node, lambda: sub.get_publisher_count() == 0)
    for _ in range(5):
        cyc.spin_once(node, timeout_sec=0.05)
    assert len(got) == 4 and sub.drop_counts == {}
