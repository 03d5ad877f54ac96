"""The Cyclone backend runs no Python on DDS threads, and counts the graph, not its matches.

A node that reads a topic it also writes, while another process floods that
topic, once hung for ever: the writing thread held the GIL inside ``dds_write``
waiting for the reader's data-available listener, which waited on a DDS thread
for the GIL. Here it must publish, take and exit. ``count_publishers`` /
``count_subscribers`` count every endpoint of the domain on the topic (as
rclpy does), also those no reader or writer of the node matches.
"""
import subprocess
import sys
import textwrap
import time

import pytest

from node_processes import child_env
from runtime_peers import WAIT_S, start_peer, stop_peer

HANG_S = 120.0
"""Hang detector only: how long the echoing node may take [s] (it needs a few)."""

FLOODER = textwrap.dedent("""
    import sys
    from ros_runtime import _cyclone_backend as cyc
    from ros_runtime import _idl_msgs as msgs
    cyc.init(sys.argv, install_signal_handlers=True)
    node = cyc.Node('flooder')
    pub = node.create_publisher(msgs.PoseStamped, sys.argv[1], 10)
    print('READY', flush=True)
    msg = msgs.PoseStamped()
    while cyc.ok():
        for _ in range(200):
            pub.publish(msg)
        cyc.spin_once(node, timeout_sec=0.0)
    cyc.try_shutdown()
""")

ECHO = textwrap.dedent("""
    import sys, time
    from ros_runtime import _cyclone_backend as cyc
    from ros_runtime import _idl_msgs as msgs
    cyc.init(sys.argv, install_signal_handlers=False)
    node = cyc.Node('echo')
    got = []
    sub = node.create_subscription(msgs.PoseStamped, sys.argv[1], got.append, 10)
    pub = node.create_publisher(msgs.PoseStamped, sys.argv[1], 10)
    deadline = time.monotonic() + 20.0
    while sub.get_publisher_count() < 2 and time.monotonic() < deadline:
        time.sleep(0.01)
    msg, sent = msgs.PoseStamped(), 0
    end = time.monotonic() + float(sys.argv[2])
    while time.monotonic() < end:
        for _ in range(50):
            pub.publish(msg)
            sent += 1
        cyc.spin_once(node, timeout_sec=0.0)
    print('DONE', sent, len(got), sub.drop_counts, flush=True)
    cyc.try_shutdown()
    print('CLOSED', flush=True)
""")

COUNTED = textwrap.dedent("""
    import sys
    from ros_runtime import _cyclone_backend as cyc
    from ros_runtime import _idl_msgs as msgs
    cyc.init(sys.argv)
    node = cyc.Node('proxy_talker')
    node.create_publisher(msgs.PoseStamped, 'haptic/proxy', 10)
    node.create_subscription(msgs.PoseStamped, 'haptic/pose', lambda m: None, 10)
    print('READY', flush=True)
    cyc.spin(node)
    cyc.try_shutdown()
""")


@pytest.fixture
def cyclone_env(domain_id):
    """Environment of a Cyclone-backend peer process in the module's domain."""
    return child_env(domain_id, DEFORMABLE_HAPTICS_BACKEND='cyclonedds',
                     ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')


@pytest.mark.slow          # two peer processes
def test_a_node_reading_its_own_topic_under_a_flood_publishes_and_exits(tmp_path, cyclone_env):
    flooder_script, echo_script = tmp_path / 'flooder.py', tmp_path / 'echo.py'
    flooder_script.write_text(FLOODER)
    echo_script.write_text(ECHO)
    topic = f'/echo_flood_{int(time.time() * 1e3) % 100000}'
    flooder = start_peer(flooder_script, topic, env=cyclone_env, what='flooder')
    try:
        echo = subprocess.Popen([sys.executable, str(echo_script), topic, '3.0'],
                                env=cyclone_env, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        try:
            out, err = echo.communicate(timeout=HANG_S)
        except subprocess.TimeoutExpired:
            echo.kill()
            out, err = echo.communicate()
            pytest.fail(f'the echoing node hung (publish against its own reader): {out}{err}')
    finally:
        stop_peer(flooder)
    assert echo.returncode == 0, err
    assert 'DONE' in out and 'CLOSED' in out, (out, err)
    sent, got = out.split('DONE', 1)[1].split()[:2]
    assert int(sent) > 0 and int(got) > 0, out


@pytest.mark.slow          # a peer process
def test_count_publishers_counts_the_graph_not_the_matches(tmp_path, cyclone_env,
                                                          monkeypatch, domain_id):
    from ros_runtime import _cyclone_backend as cyc
    script = tmp_path / 'counted.py'
    script.write_text(COUNTED)
    monkeypatch.setenv('ROS_DOMAIN_ID', str(domain_id))
    monkeypatch.delenv('CYCLONEDDS_URI', raising=False)
    cyc.init(['counter'], install_signal_handlers=False)
    try:
        node = cyc.Node('counter')  # neither reads nor writes haptic/proxy or haptic/pose
        assert node.count_publishers('haptic/proxy') == 0
        peer = start_peer(script, env=cyclone_env, what='proxy talker')
        try:
            deadline = time.monotonic() + WAIT_S
            while time.monotonic() < deadline and not (
                    node.count_publishers('haptic/proxy') == 1
                    and node.count_subscribers('/haptic/pose') == 1):
                time.sleep(0.05)
            assert node.count_publishers('haptic/proxy') == 1
            assert node.count_subscribers('haptic/pose') == 1
            assert node.count_subscribers('haptic/proxy') == 0
            assert node.count_publishers('haptic/pose') == 0
        finally:
            code, _, err = stop_peer(peer)
        assert code == 0, err
        deadline = time.monotonic() + WAIT_S
        while node.count_publishers('haptic/proxy') and time.monotonic() < deadline:
            time.sleep(0.05)
        assert node.count_publishers('haptic/proxy') == 0
        assert node.count_subscribers('haptic/pose') == 0
    finally:
        cyc.try_shutdown()


def test_count_publishers_counts_the_nodes_own_endpoints_once(monkeypatch, domain_id):
    from ros_runtime import _cyclone_backend as cyc
    from ros_runtime import _idl_msgs as msgs
    monkeypatch.setenv('ROS_DOMAIN_ID', str(domain_id))
    cyc.init(['own'], install_signal_handlers=False)
    try:
        node, other = cyc.Node('own'), cyc.Node('other')
        topic = f'/own_{int(time.time() * 1e3) % 100000}'
        pub = node.create_publisher(msgs.Float64, topic, 10)
        other.create_publisher(msgs.Float64, topic, 10)
        node.create_subscription(msgs.Float64, topic, lambda m: None, 10)
        assert node.count_publishers(topic) == 2
        assert other.count_subscribers(topic) == 1
        node.destroy_publisher(pub)
        assert node.count_publishers(topic) == 1
    finally:
        cyc.try_shutdown()
