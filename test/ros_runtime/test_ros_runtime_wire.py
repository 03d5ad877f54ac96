"""Two processes talking ROS 2 over Cyclone DDS on this host.

A peer script runs in a subprocess (our Cyclone backend); the test process
is the other peer, using our runtime or raw cyclonedds-python.
"""
import signal
import subprocess
import sys
import textwrap
import time
import uuid

import pytest

from cyclonedds.core import Policy, Qos
from cyclonedds.domain import DomainParticipant
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic

from ros_runtime import _cyclone_backend as cyc
from ros_runtime import _idl_msgs as msgs
from ros_runtime import qos
from ros_runtime.typehash import type_hash
from node_processes import child_env, domain_for
from runtime_peers import spin_until, start_peer, stop_peer

pytestmark = pytest.mark.slow  # every test here runs a peer process

DOMAIN = domain_for(__name__)
WAIT_S = 15.0  # upper bound for discovery and start-up on a loaded 2-core machine

PEER = textwrap.dedent("""
    import sys
    import ros_runtime as rt
    from ros_runtime.msgs import Float64, Mesh, MeshTriangle, Point, WrenchStamped

    mode, topic = sys.argv[1], sys.argv[2]
    rt.init(sys.argv)
    node = rt.Node('peer_' + mode)
    profile = {'sensor': rt.QOS_SENSOR_DATA, 'default': rt.QOS_DEFAULT,
               'latched': rt.QOS_LATCHED}
    sent = [0]
    if mode == 'talker':
        pub = node.create_publisher(WrenchStamped, topic, rt.QOS_SENSOR_DATA)

        def tick():
            if pub.get_subscription_count() == 0:
                return  # nobody listens: skip the work
            msg = WrenchStamped()
            msg.header.frame_id = 'haptic_base'
            msg.header.stamp = node.get_clock().now().to_msg()
            msg.wrench.force.x = float(sent[0])
            pub.publish(msg)
            sent[0] += 1
        node.create_timer(0.005, tick)
    elif mode == 'latched':
        pub = node.create_publisher(Mesh, topic, rt.QOS_LATCHED)
        # Big enough (about 1 MB) to need DDS fragmentation.
        mesh = Mesh(vertices=[Point(x=float(i)) for i in range(40000)],
                    triangles=[MeshTriangle(vertex_indices=[0, 1, i]) for i in range(2, 5000)])
        pub.publish(mesh)
    elif mode == 'echo':
        out = node.create_publisher(Float64, topic + '_out', rt.QOS_DEFAULT)

        def echo(msg):
            out.publish(Float64(data=msg.data * 2.0))
        node.create_subscription(Float64, topic + '_in', echo, rt.QOS_DEFAULT)
    elif mode == 'listen':
        got = []

        def heard(msg):
            got.append(msg)
            if len(got) == 5:
                print('GOT 5', flush=True)
                node.context.request_shutdown() if rt.backend() == 'cyclonedds' else None
        node.create_subscription(WrenchStamped, topic, heard, rt.QOS_SENSOR_DATA)
    elif mode == 'param':
        node.declare_parameter('dt', 0.001, rt.ParameterDescriptor(
            description='time step [s]', floating_point_range=(1e-5, 0.1)))
        print('dt', node.get_parameter('dt').value, flush=True)
        node.destroy_node()
        rt.try_shutdown()
        sys.exit(0)
    print('READY', flush=True)
    try:
        rt.spin(node)
    finally:
        node.get_logger().info(f'sent {sent[0]}')
        node.destroy_node()
        rt.try_shutdown()
    print('CLEAN EXIT', flush=True)
""")


@pytest.fixture(scope='module')
def peer_script(tmp_path_factory):
    path = tmp_path_factory.mktemp('peer') / 'peer.py'
    path.write_text(PEER)
    return path


def _env(extra=None):
    # Without inherited DDS settings: the test process itself uses the defaults.
    return child_env(DOMAIN, DEFORMABLE_HAPTICS_BACKEND='cyclonedds', **(extra or {}))


def _start(peer_script, mode, topic, *ros_args, extra_env=None):
    args = [mode, topic] + (['--ros-args', *ros_args] if ros_args else [])
    return start_peer(peer_script, *args, env=_env(extra_env), what=f'peer {mode}')


def _stop(proc, sig=signal.SIGTERM):
    return stop_peer(proc, sig, timeout_s=WAIT_S)


@pytest.fixture
def runtime():
    cyc.init(['test'], environ={'ROS_DOMAIN_ID': str(DOMAIN)}, install_signal_handlers=False)
    yield
    cyc.try_shutdown()


def _spin_until(node, predicate, timeout_s=WAIT_S):
    return spin_until(cyc.spin_once, node, predicate, timeout_s)


def _topic():
    return 'wire_' + uuid.uuid4().hex[:8]


def _gid_bytes(gids):
    return [bytes(g.data) for g in gids]


def test_best_effort_talker_reaches_sensor_data_subscriber(peer_script, runtime):
    topic = _topic()
    proc = _start(peer_script, 'talker', topic)
    try:
        node = cyc.Node('listener')
        got = []
        sub = node.create_subscription(msgs.WrenchStamped, topic, got.append,
                                       qos.QOS_SENSOR_DATA)
        assert _spin_until(node, lambda: len(got) >= 20)
        assert sub.get_publisher_count() == 1
        assert all(m.header.frame_id == 'haptic_base' for m in got)
        values = [m.wrench.force.x for m in got]
        assert values == sorted(values)  # one writer, in order
    finally:
        rc, out, err = _stop(proc)
    assert rc == 0, err
    assert 'CLEAN EXIT' in out


def test_latched_topic_reaches_late_joiner(peer_script, runtime):
    topic = _topic()
    proc = _start(peer_script, 'latched', topic)  # published before we exist
    try:
        node = cyc.Node('late')
        got = []
        node.create_subscription(msgs.Mesh, topic, got.append, qos.QOS_LATCHED)
        assert _spin_until(node, lambda: len(got) == 1)
        assert [v.x for v in got[0].vertices] == [float(i) for i in range(40000)]
        assert [t.vertex_indices for t in got[0].triangles] == [[0, 1, i] for i in range(2, 5000)]
    finally:
        _stop(proc)


def test_reliable_round_trip_with_remapped_names(peer_script, runtime):
    topic = _topic()
    # The peer's relative names are remapped and namespaced from its command line.
    proc = _start(peer_script, 'echo', 'x', '-r', '__ns:=/rig',
                  '-r', f'x_in:=/{topic}/in', '-r', f'x_out:=/{topic}/out')
    try:
        node = cyc.Node('pinger')
        replies = []
        node.create_subscription(msgs.Float64, f'/{topic}/out', lambda m: replies.append(m.data),
                                 qos.QOS_DEFAULT)
        pub = node.create_publisher(msgs.Float64, f'/{topic}/in', qos.QOS_DEFAULT)
        assert _spin_until(node, lambda: pub.get_subscription_count() == 1)
        for value in (1.0, 2.5):
            pub.publish(msgs.Float64(data=value))
        assert _spin_until(node, lambda: len(replies) == 2)
        assert replies == [2.0, 5.0]
    finally:
        _stop(proc, signal.SIGINT)


def test_sigint_and_sigterm_end_spin_normally(peer_script):
    for sig in (signal.SIGINT, signal.SIGTERM):
        proc = _start(peer_script, 'talker', _topic())
        rc, out, err = _stop(proc, sig)
        assert rc == 0, err
        assert 'CLEAN EXIT' in out and '[peer_talker]: sent 0' in err


def test_discovery_info_of_other_process_has_its_endpoint_gids(peer_script, monkeypatch):
    monkeypatch.delenv('CYCLONEDDS_URI', raising=False)  # raw participant: default config
    topic = _topic()
    proc = _start(peer_script, 'echo', topic)
    participant = DomainParticipant(DOMAIN)
    try:
        info_topic = Topic(participant, 'ros_discovery_info', msgs.ParticipantEntitiesInfo)
        info_reader = DataReader(participant, info_topic, qos=Qos(
            Policy.Reliability.Reliable(max_blocking_time=0), Policy.Durability.TransientLocal,
            Policy.History.KeepLast(1)))
        # Our own endpoints on the peer's topics, to learn the peer's GUIDs from DDS itself.
        out_reader = DataReader(participant, Topic(participant, f'rt/{topic}_out', msgs.Float64),
                                qos=Qos(Policy.Reliability.Reliable(max_blocking_time=0)))
        from cyclonedds.pub import DataWriter
        in_writer = DataWriter(participant, Topic(participant, f'rt/{topic}_in', msgs.Float64),
                               qos=Qos(Policy.Reliability.Reliable(max_blocking_time=0)))
        deadline = time.monotonic() + WAIT_S
        entry = peer_gid = remote_writer = remote_reader = None

        def listed(node_info):
            return (remote_writer is not None and remote_reader is not None
                    and remote_writer.key.bytes in _gid_bytes(node_info.writer_gid_seq)
                    and remote_reader.key.bytes in _gid_bytes(node_info.reader_gid_seq))
        while time.monotonic() < deadline:
            if out_reader.get_matched_publications() and in_writer.get_matched_subscriptions():
                remote_writer = out_reader.get_matched_publication_data(
                    out_reader.get_matched_publications()[0])
                remote_reader = in_writer.get_matched_subscription_data(
                    in_writer.get_matched_subscriptions()[0])
            for sample in info_reader.take(N=16):
                for node_info in sample.node_entities_info_seq:
                    if node_info.node_name == 'peer_echo':
                        entry, peer_gid = node_info, bytes(sample.gid.data)
            if entry is not None and listed(entry):
                break
            time.sleep(0.05)
        assert entry is not None, 'peer node not seen on ros_discovery_info'
        assert entry.node_namespace == '/'
        assert listed(entry)
        # Besides the echo's two endpoints, the runtime's own: /rosout and
        # /parameter_events writers, and the six parameter services (a request
        # reader and a reply writer each), all of the peer's participant.
        assert len(entry.writer_gid_seq) == 1 + 2 + 6 and len(entry.reader_gid_seq) == 1 + 6
        assert all(bytes(g.data)[:12] == peer_gid[:12]
                   for g in list(entry.writer_gid_seq) + list(entry.reader_gid_seq))
        assert peer_gid == remote_writer.participant_key.bytes
        # Each endpoint carries its REP-2011 type hash in USER_DATA.
        expected = f'typehash={type_hash(msgs.Float64)};'.encode()
        assert remote_writer.qos[Policy.Userdata].data == expected
        assert remote_reader.qos[Policy.Userdata].data == expected
    finally:
        participant.__del__()
        _stop(proc)


def test_bad_parameter_value_makes_the_node_exit_nonzero(peer_script):
    env = _env()
    ok = subprocess.run([sys.executable, str(peer_script), 'param', 'x', '--ros-args', '-p',
                         'dt:=0.002'], env=env, capture_output=True, text=True, timeout=60)
    assert ok.returncode == 0 and 'dt 0.002' in ok.stdout
    for value, words in (('5.0', 'range'), ('1', 'DOUBLE')):
        bad = subprocess.run([sys.executable, str(peer_script), 'param', 'x', '--ros-args',
                              '-p', f'dt:={value}'], env=env, capture_output=True, text=True,
                             timeout=60)
        assert bad.returncode != 0
        assert "'dt'" in bad.stderr and words in bad.stderr


@pytest.mark.parametrize('discovery_env', [
    {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'},
    {'ROS_LOCALHOST_ONLY': '1'},
    {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET', 'ROS_STATIC_PEERS': '127.0.0.1'},
])
def test_two_peers_with_restricted_discovery(peer_script, discovery_env):
    topic = _topic()
    talker = _start(peer_script, 'talker', topic, extra_env=discovery_env)
    listener = _start(peer_script, 'listen', topic, extra_env=discovery_env)
    try:
        out, err = listener.communicate(timeout=WAIT_S * 2)
    finally:
        if listener.poll() is None:
            listener.kill()
        _stop(talker)
    assert 'GOT 5' in out, err
    assert listener.returncode == 0, err
