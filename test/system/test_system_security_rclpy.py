"""DDS Security on the rclpy path: an unauthenticated participant's proxies are not rendered.

Needs a sourced ROS 2 Jazzy (rmw_cyclonedds_cpp with the DDS Security
plugins) and the ``openssl`` CLI. A keystore is made in tmp_path
(sros_keystore: what ``ros2 security create_keystore`` and ``create_enclave``
write); the bridge runs as a process on rclpy under
``ROS_SECURITY_STRATEGY=Enforce`` with the enclave ``/deformable_haptics``,
its mock stylus held in free space.

- Attack: a secured rclpy observer (enclave ``/test_peer``) sees the bridge's
  haptic/pose, so the bridge runs and talks DDS Security; a plain PyPI Cyclone
  participant without security (hostile_peer.RawWriter) then writes fresh
  haptic/proxy samples 5 mm inside the stylus for a few seconds. The bridge's
  exit summary counts no proxy at all (received, not ours, dropped, reader
  drops) and a peak force of 0 N; the writer never matched a reader.
- Control (secured): a secured peer answering each pose with a proxy of its
  stamp 5 mm inside the stylus is received (proxy_received > 0) and rendered
  (peak force > 0 N), so the zeros above are not an artefact of the bridge or
  of the test.
- Control (unsecured): the same raw writer against an unsecured bridge
  matches it and its proxies reach the gate (counted, as replies to no pose
  of the bridge's), so the zero counts above are the security's.
"""
import importlib.util
import json
import os
import subprocess
import sys
import textwrap

import pytest

from ros_required import require_ros

require_ros(__name__)

import node_processes  # noqa: E402
import ros_runtime as rt  # noqa: E402
from repo_paths import CONFIG, ROOT, TEST_DIR  # noqa: E402


def _load(name: str):
    """test/ros_runtime/<name>.py (that folder is not on sys.path outside its own tests)."""
    if name not in sys.modules:
        path = TEST_DIR / 'ros_runtime' / f'{name}.py'
        spec = importlib.util.spec_from_file_location(name, path)
        sys.modules[name] = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(sys.modules[name])
    return sys.modules[name]


sros_keystore = _load('sros_keystore')

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(rt.backend() != 'rclpy',
                       reason='DEFORMABLE_HAPTICS_BACKEND forces the Cyclone backend'),
    pytest.mark.skipif(not sros_keystore.have_openssl(), reason='no openssl CLI on PATH'),
]

BRIDGE_ENCLAVE = '/deformable_haptics'
PEER_ENCLAVE = '/test_peer'
HOLD = (0.0, 0.0, 0.06)     # config/haptic_bridge.yaml mock.point: the stylus, free space [m]
INSIDE_M = 0.005            # spoofed proxies this far below the stylus [m] (1 N at 200 N/m)
WAIT_S = 120.0              # bound of each wait for a process on a loaded 2-core machine
PEER_S = 3.0                # how long a peer observes / answers / attacks [s]

SECURED_PEER = textwrap.dedent("""
    import json, sys, time
    import rclpy
    from geometry_msgs.msg import PoseStamped
    from rclpy.qos import qos_profile_sensor_data
    mode, duration, wait, dz = sys.argv[1], *map(float, sys.argv[2:5])
    rclpy.init(args=sys.argv[5:])
    node = rclpy.create_node('security_peer')
    poses, answered = [], [0]
    pub = node.create_publisher(PoseStamped, 'haptic/proxy', qos_profile_sensor_data)
    def on_pose(msg):
        poses.append(msg)
        if mode == 'answer':
            msg.pose.position.z += dz
            pub.publish(msg)
            answered[0] += 1
    node.create_subscription(PoseStamped, 'haptic/pose', on_pose, qos_profile_sensor_data)
    deadline, end = time.monotonic() + wait, None
    while time.monotonic() < (end or deadline):
        rclpy.spin_once(node, timeout_sec=0.05)
        if poses and end is None:
            end = time.monotonic() + duration
    print(json.dumps({'poses': len(poses), 'answered': answered[0]}), flush=True)
    rclpy.try_shutdown()
""")
"""``python -c SECURED_PEER MODE DURATION WAIT DZ --ros-args --enclave E``: an rclpy node that
observes haptic/pose (MODE ``observe``) or also answers each pose with a proxy of its stamp DZ
[m] along z from it (``answer``) for DURATION s after the first pose (WAIT s at most), then
prints its counts."""

RAW_SPAMMER = textwrap.dedent("""
    import json, sys, time
    sys.path.insert(0, sys.argv[1])
    from hostile_peer import RawWriter
    from ros_runtime import _idl_msgs as msgs
    domain, duration, x, y, z = int(sys.argv[2]), float(sys.argv[3]), *map(float, sys.argv[4:])
    writer = RawWriter(domain, '/haptic/proxy', reliable=False)
    sent, end = 0, time.monotonic() + duration
    while time.monotonic() < end:
        msg = msgs.PoseStamped()
        msg.header.frame_id = 'haptic_base'
        now = time.time_ns()
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(now, 10**9)
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = x, y, z
        msg.pose.orientation.w = 1.0
        writer.write(msg.serialize())
        sent += 1
        time.sleep(0.001)
    matched = writer.writer.get_publication_matched_status().total_count
    print(json.dumps({'sent': sent, 'matched': matched}), flush=True)
""")
"""``python -c RAW_SPAMMER DIR DOMAIN DURATION X Y Z``: a PyPI Cyclone participant without
security writing fresh proxies at (X, Y, Z) [m] for DURATION s; prints how many it sent and
how many readers it ever matched."""


@pytest.fixture(scope='module')
def keystore(tmp_path_factory):
    """A keystore with the bridge's and the peer's enclaves; its path."""
    root = sros_keystore.create_keystore(tmp_path_factory.mktemp('keystore'))
    for enclave in (BRIDGE_ENCLAVE, PEER_ENCLAVE):
        sros_keystore.create_enclave(root, enclave)
    return root


@pytest.fixture(scope='module')
def secure_domain() -> int:
    """A domain of this module's own that the keystore's documents cover (<= 230)."""
    return node_processes.domain_for(__name__, span=sros_keystore.DOMAIN_MAX + 1 - 100)


def _secured(domain_id: int, keystore: str) -> dict:
    return node_processes.child_env(
        domain_id, inherit_pythonpath=True, DEFORMABLE_HAPTICS_BACKEND='rclpy',
        ROS_SECURITY_ENABLE='true', ROS_SECURITY_STRATEGY='Enforce',
        ROS_SECURITY_KEYSTORE=keystore)


def _unsecured(domain_id: int) -> dict:
    env = node_processes.child_env(domain_id, inherit_pythonpath=True,
                                   DEFORMABLE_HAPTICS_BACKEND='rclpy')
    for key in ('ROS_SECURITY_ENABLE', 'ROS_SECURITY_STRATEGY', 'ROS_SECURITY_KEYSTORE',
                'ROS_SECURITY_ENCLAVE_OVERRIDE'):
        env.pop(key, None)
    return env


def _run_json(argv, env, log_path) -> dict:
    """Run ``argv`` to its end (WAIT_S at most); its last stdout line as JSON."""
    done = subprocess.run(argv, cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=WAIT_S)
    with open(log_path, 'w') as fh:
        fh.write(done.stdout + done.stderr)
    assert done.returncode == 0, f'{log_path} exit {done.returncode}:\n{done.stderr[-3000:]}'
    return json.loads(done.stdout.strip().splitlines()[-1])


def _peer(mode, env, log_path) -> dict:
    """The secured peer for PEER_S s after its first pose; ``answer``: proxies of each pose's
    stamp INSIDE_M below it (contact: the bridge renders a force).
    """
    return _run_json([sys.executable, '-c', SECURED_PEER, mode, str(PEER_S), str(WAIT_S / 2),
                      str(-INSIDE_M), '--ros-args', '--enclave', PEER_ENCLAVE], env, log_path)


def _spam(domain_id, log_path) -> dict:
    """The unauthenticated raw writer of proxies INSIDE_M below the stylus, PEER_S s."""
    here = os.fspath(TEST_DIR / 'ros_runtime')
    point = (HOLD[0], HOLD[1], HOLD[2] - INSIDE_M)
    env = node_processes.child_env(domain_id)           # no ROS on PYTHONPATH: PyPI Cyclone
    for key in ('ROS_SECURITY_ENABLE', 'ROS_SECURITY_STRATEGY', 'ROS_SECURITY_KEYSTORE'):
        env.pop(key, None)
    return _run_json([sys.executable, '-c', RAW_SPAMMER, here, str(domain_id), str(PEER_S),
                      *map(str, point)], env, log_path)


def _bridge(spawn_node, tmp_path, env, *, enclave: bool):
    """Start the bridge process (servo in a thread); (process, summary path, log path)."""
    summary, log = str(tmp_path / 'bridge_summary.json'), str(tmp_path / 'bridge.log')
    args = ['--params-file', os.fspath(CONFIG / 'haptic_bridge.yaml'),
            '-p', 'servo.mode:=thread', '-p', f'summary_path:={summary}']
    if enclave:
        args += ['--enclave', BRIDGE_ENCLAVE]
    return spawn_node('deformable_haptics_ros.bridge_node', log, *args, env=env), summary, log


def _summary(proc, summary_path, log_path) -> dict:
    """SIGINT the bridge, check it exits 0, return its exit summary."""
    rc = node_processes.stop(proc)
    with open(log_path) as fh:
        log = fh.read()
    assert rc == 0, f'bridge exit {rc}:\n{log[-3000:]}'
    with open(summary_path) as fh:
        return json.load(fh)


def test_unauthenticated_proxies_are_not_rendered(keystore, secure_domain, spawn_node,
                                                  tmp_path):
    env = _secured(secure_domain, keystore)
    proc, summary_path, log = _bridge(spawn_node, tmp_path, env, enclave=True)
    seen = _peer('observe', env, tmp_path / 'observer.log')
    assert seen['poses'] > 0, 'the secured observer saw no haptic/pose from the bridge'
    spam = _spam(secure_domain, tmp_path / 'spammer.log')
    assert spam['sent'] > 0
    after = _peer('observe', env, tmp_path / 'observer_after.log')
    assert after['poses'] > 0, 'the bridge stopped publishing during the attack'
    summary = _summary(proc, summary_path, log)
    with open(log) as fh:
        assert 'Found security directory' in fh.read()
    assert spam['matched'] == 0, 'the unauthenticated writer matched a secured reader'
    counts = {key: summary[key] for key in ('proxy_received', 'proxy_not_our_pose',
                                            'proxy_dropped', 'proxy_reader_dropped')}
    assert counts == dict.fromkeys(counts, 0), counts
    assert summary['peak_force_n'] == 0.0


def test_secured_peer_proxies_are_received(keystore, secure_domain, spawn_node, tmp_path):
    env = _secured(secure_domain, keystore)
    proc, summary_path, log = _bridge(spawn_node, tmp_path, env, enclave=True)
    peer = _peer('answer', env, tmp_path / 'peer.log')
    assert peer['answered'] > 0
    summary = _summary(proc, summary_path, log)
    assert summary['proxy_received'] > 0, summary
    assert summary['peak_force_n'] > 0.0, summary


def test_unsecured_bridge_receives_the_same_spam(secure_domain, spawn_node, tmp_path):
    env = _unsecured(secure_domain)
    proc, summary_path, log = _bridge(spawn_node, tmp_path, env, enclave=False)
    seen = _peer('observe', env, tmp_path / 'observer.log')
    assert seen['poses'] > 0
    spam = _spam(secure_domain, tmp_path / 'spammer.log')
    summary = _summary(proc, summary_path, log)
    assert spam['matched'] > 0
    reached = summary['proxy_received'] + summary['proxy_not_our_pose'] + summary[
        'proxy_dropped']
    assert reached > 0, summary
