"""Hostile samples under rclpy (needs ROS 2 Jazzy): the LeanExecutor drops and counts them.

An rclpy publisher sends raw bytes (``publish(bytes)`` writes them as they
are); the victim is an rclpy node spun by the runtime (rt.spin_once), or a
Cyclone-backend node in a subprocess. Also: security variables under rcl.
"""
import os
import struct
import subprocess
import sys
import textwrap
import uuid

import pytest

from ros_required import require_ros

require_ros(__name__)

import node_processes  # noqa: E402
import ros_runtime as rt  # noqa: E402
from repo_paths import REPO  # noqa: E402
from runtime_peers import spin_until  # noqa: E402

pytestmark = pytest.mark.skipif(
    rt.backend() != 'rclpy', reason='DEFORMABLE_HAPTICS_BACKEND forces the Cyclone backend')


def _samples():
    """{attack: (bytes, reason under rclpy)} from one valid serialised PoseStamped."""
    from geometry_msgs.msg import PoseStamped
    from rclpy.serialization import serialize_message
    msg = PoseStamped()
    msg.header.frame_id = 'abcd'
    good = serialize_message(msg)
    huge = PoseStamped()
    huge.header.frame_id = 'f' * (1 << 20)
    return {
        'bad_utf8': (good.replace(b'abcd', b'\xff\xfe\xc3\x28'), 'utf8'),
        'xcdr2': (b'\x00\x07' + good[2:], 'encapsulation'),
        'xcdr2_mutable': (b'\x00\x0b' + good[2:], 'encapsulation'),
        'big_endian': (b'\x00\x00' + good[2:], 'encapsulation'),
        'truncated': (good[:len(good) - 20], 'truncated'),
        'header_only': (good[:4], 'truncated'),
        'length_past_end': (good[:12] + struct.pack('<I', 0xFFFFFFF0) + good[16:], 'truncated'),
        'huge_string': (serialize_message(huge), 'string_size'),
    }


def _valid(x: float):
    from geometry_msgs.msg import PoseStamped
    msg = PoseStamped()
    msg.header.frame_id = 'haptic_base'
    msg.pose.position.x = x
    return msg


@pytest.fixture
def rclpy_pair(ros_domain):
    """(attacker node, victim node, publisher, subscription, received) in this process."""
    from geometry_msgs.msg import PoseStamped
    rt.init(args=['hostile'])
    attacker, victim = rt.Node('attacker'), rt.Node('victim')
    topic = '/hostile_' + uuid.uuid4().hex[:8]
    got = []
    sub = victim.create_subscription(PoseStamped, topic, got.append, rt.QOS_DEFAULT)
    pub = attacker.create_publisher(PoseStamped, topic, rt.QOS_DEFAULT)
    assert spin_until(rt.spin_once, victim, lambda: pub.get_subscription_count() == 1)
    yield attacker, victim, pub, sub, got
    rt.try_shutdown()


@pytest.mark.parametrize('attack', list(_samples()))
def test_rclpy_subscription_drops_and_counts(rclpy_pair, attack):
    _attacker, victim, pub, sub, got = rclpy_pair
    data, reason = _samples()[attack]
    for _ in range(3):
        pub.publish(data)
    pub.publish(_valid(1.0))
    assert spin_until(rt.spin_once, victim, lambda: any(m.pose.position.x == 1.0 for m in got))
    assert [m.pose.position.x for m in got] == [1.0]
    assert rt.subscription_drop_counts(sub) == {reason: 3}
    assert rt.drop_counts(victim) == {sub.topic_name: {reason: 3}}


VICTIM = textwrap.dedent("""
    import sys
    import ros_runtime as rt
    from ros_runtime.msgs import PoseStamped
    rt.init(sys.argv)
    node = rt.Node('cyclone_victim')
    got = []
    sub = node.create_subscription(PoseStamped, sys.argv[1], got.append, rt.QOS_DEFAULT)
    print('READY', flush=True)
    while rt.ok() and not any(m.pose.position.x == 1.0 for m in got):
        rt.spin_once(node, timeout_sec=0.1)
    print('GOT', [m.pose.position.x for m in got], rt.drop_counts(node), flush=True)
    rt.try_shutdown()
""")


def test_cyclone_backend_node_survives_what_rclpy_can_send(tmp_path, ros_domain):
    from geometry_msgs.msg import PoseStamped
    script = tmp_path / 'victim.py'
    script.write_text(VICTIM)
    topic = '/hostile_' + uuid.uuid4().hex[:8]
    env = node_processes.child_env(ros_domain, DEFORMABLE_HAPTICS_BACKEND='cyclonedds',
                                   ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    proc = subprocess.Popen([sys.executable, str(script), topic], env=env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        assert proc.stdout.readline().strip() == 'READY'
        rt.init(args=['attacker'])
        node = rt.Node('attacker')
        pub = node.create_publisher(PoseStamped, topic, rt.QOS_DEFAULT)
        assert spin_until(rt.spin_once, node, lambda: pub.get_subscription_count() == 1)
        for data, _reason in _samples().values():
            pub.publish(data)
        pub.publish(_valid(1.0))
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        rt.try_shutdown()
    assert proc.returncode == 0, err
    # bad UTF-8 and the 1 MiB string reach the take and are counted there; the XCDR2
    # header with XCDR1 bytes decodes as garbage or is refused; Cyclone itself drops
    # what does not fit the type before a take ("deserialization ... failed").
    assert '1.0]' in out and "'utf8': 1" in out and "'string_size': 1" in out, out


def test_enforce_without_keys_is_one_line_security_error(monkeypatch, ros_domain):
    monkeypatch.setenv('ROS_SECURITY_ENABLE', 'true')
    monkeypatch.setenv('ROS_SECURITY_STRATEGY', 'Enforce')
    monkeypatch.setenv('ROS_SECURITY_KEYSTORE', '/nonexistent/keystore')
    with pytest.raises(rt.SecurityError, match='ROS_SECURITY_KEYSTORE') as info:
        rt.init(args=['secure'])
    assert '\n' not in str(info.value)
    assert not rt.ok()


def test_enclave_without_key_files_is_refused_in_one_line(monkeypatch, ros_domain, tmp_path):
    """rcl finds the directory, rmw_cyclonedds misses the files and rcl says "error not set"."""
    (tmp_path / 'enclaves').mkdir()
    monkeypatch.setenv('ROS_SECURITY_ENABLE', 'true')
    monkeypatch.setenv('ROS_SECURITY_STRATEGY', 'Enforce')
    monkeypatch.setenv('ROS_SECURITY_KEYSTORE', str(tmp_path))
    with pytest.raises(rt.SecurityError, match='lacks identity_ca.cert.pem') as info:
        rt.init(args=['secure'])
    assert '\n' not in str(info.value)


def test_permissive_without_keys_warns(monkeypatch, ros_domain, capfd):
    monkeypatch.setenv('ROS_SECURITY_ENABLE', 'true')
    monkeypatch.setenv('ROS_SECURITY_STRATEGY', 'Permissive')
    monkeypatch.delenv('ROS_SECURITY_KEYSTORE', raising=False)
    rt.init(args=['lax'])
    try:
        node = rt.Node('lax')
        node.destroy_node()
    finally:
        rt.try_shutdown()
    assert 'SECURITY WARNING' in capfd.readouterr().err


def test_cli_node_reports_security_refusal_in_one_line(domain_id):
    env = node_processes.child_env(domain_id, inherit_pythonpath=True, ROS_SECURITY_ENABLE='true',
                                   ROS_SECURITY_STRATEGY='Enforce',
                                   ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
                                   ROS_SECURITY_KEYSTORE='/nonexistent/keystore')
    code = ('import ros_runtime as rt, sys\n'
            'try:\n    rt.init(sys.argv)\n'
            'except rt.SecurityError as exc:\n    print(exc, file=sys.stderr); sys.exit(3)\n')
    run = subprocess.run([sys.executable, '-c', code], env=env, capture_output=True,
                         text=True, timeout=60, cwd=str(REPO))
    assert run.returncode == 3 and len(run.stderr.strip().splitlines()) == 1, run.stderr
    assert os.path.sep + 'nonexistent' in run.stderr
