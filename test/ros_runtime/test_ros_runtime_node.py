"""The Cyclone DDS node runtime in one process (no rclpy needed)."""
import threading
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
from ros_runtime.clock import Duration, Time
from ros_runtime.parameters import (InvalidParameterTypeException, InvalidParameterValueException,
                                    Parameter, ParameterAlreadyDeclaredException,
                                    ParameterDescriptor, ParameterNotDeclaredException,
                                    ParameterUninitializedException, SetParametersResult)
from node_processes import domain_for

DOMAIN = domain_for(__name__)  # keep clear of other test modules and runs on this host
WAIT_S = 10.0  # generous upper bound for discovery on a loaded 2-core machine


@pytest.fixture
def runtime():
    """Initialise the Cyclone backend with some ROS args; shut it down afterwards."""
    def start(*ros_args):
        argv = ['test'] + (['--ros-args', *ros_args] if ros_args else [])
        cyc.init(argv, environ={'ROS_DOMAIN_ID': str(DOMAIN)}, install_signal_handlers=False)
    yield start
    cyc.try_shutdown()


def _topic():
    return 'test_' + uuid.uuid4().hex[:8]


def _spin_until(node, predicate, timeout_s=WAIT_S):
    deadline = time.monotonic() + timeout_s
    while not predicate() and time.monotonic() < deadline:
        cyc.spin_once(node, timeout_sec=0.05)
    return predicate()


# --- lifecycle ---------------------------------------------------------------

def test_node_needs_init_and_ok_follows_shutdown(runtime):
    with pytest.raises(RuntimeError, match='init'):
        cyc.Node('early')
    runtime()
    assert cyc.ok()
    node = cyc.Node('n')
    cyc.try_shutdown()
    assert not cyc.ok()
    cyc.try_shutdown()  # second call is harmless
    assert node.get_name() == 'n'


def test_init_twice_raises_but_init_after_signal_shutdown_works(runtime):
    runtime()
    with pytest.raises(RuntimeError, match='already'):
        cyc.init(['again'], environ={'ROS_DOMAIN_ID': str(DOMAIN)},
                 install_signal_handlers=False)
    node = cyc.Node('first')
    node.context.request_shutdown()  # what SIGINT does
    assert not cyc.ok()
    runtime()
    assert cyc.ok() and cyc.Node('second').get_name() == 'second'


def test_names_namespace_and_remaps_from_args(runtime):
    runtime('-r', '__ns:=/lab', '-r', 'sim:__node:=sim2', '-r', 'haptic/pose:=/device/pose')
    node = cyc.Node('sim', namespace='ignored')
    assert node.get_name() == 'sim2'
    assert node.get_namespace() == '/lab'
    assert node.get_fully_qualified_name() == '/lab/sim2'
    pub = node.create_publisher(msgs.PoseStamped, 'haptic/pose', qos.QOS_SENSOR_DATA)
    assert pub.topic_name == '/device/pose'
    sub = node.create_subscription(msgs.WrenchStamped, '~/wrench', lambda m: None, 10)
    assert sub.topic_name == '/lab/sim2/wrench'
    other = cyc.Node('bridge', namespace='rig')
    assert other.get_fully_qualified_name() == '/lab/bridge'  # __ns applies to every node


def test_subclass_attribute_names_do_not_clash(runtime):
    runtime()

    class Simulator(cyc.Node):
        def __init__(self):
            super().__init__('simulator')
            # Names a node author may well pick; the runtime must not depend on them.
            self._lock = self._name = self._logger = self._clock = self._parameters = None
            self._store = self._changed = self._wake = self._executor = None
            self.declare_parameter('k', 1.0)
            self.hits = []
            self.create_subscription(msgs.Float64, 'sim_in', self.hits.append, 10)
            self.out = self.create_publisher(msgs.Float64, 'sim_in', 10)

    node = Simulator()
    node.out.publish(msgs.Float64(data=1.0))
    assert _spin_until(node, lambda: node.hits)
    assert node.get_name() == 'simulator' and node.get_parameter('k').value == 1.0
    assert len(node.publishers) == 1
    with pytest.raises(AttributeError):
        node.publishers = []  # read-only, as in rclpy
    assert node.get_parameter('k').get_parameter_value().double_value == 1.0


def test_bad_node_name_raises(runtime):
    runtime()
    with pytest.raises(ValueError, match='node name'):
        cyc.Node('bad-name')


# --- pub/sub, timers, spin ---------------------------------------------------

def test_local_pubsub_callbacks_run_on_spin_thread(runtime):
    runtime()
    node = cyc.Node('local')
    topic = _topic()
    received = []
    node.create_subscription(msgs.WrenchStamped, topic,
                             lambda m: received.append((m, threading.get_ident())),
                             qos.QOS_DEFAULT)
    pub = node.create_publisher(msgs.WrenchStamped, topic, qos.QOS_DEFAULT)
    assert pub.get_subscription_count() == 1
    for i in range(3):
        msg = msgs.WrenchStamped()
        msg.header.frame_id = 'haptic_base'
        msg.wrench.force.z = -float(i)
        pub.publish(msg)
    assert _spin_until(node, lambda: len(received) == 3)
    assert [m.wrench.force.z for m, _ in received] == [0.0, -1.0, -2.0]
    assert received[0][0].header.frame_id == 'haptic_base'
    assert {tid for _, tid in received} == {threading.get_ident()}


def test_publish_checks_message_type(runtime):
    runtime()
    node = cyc.Node('typed')
    pub = node.create_publisher(msgs.WrenchStamped, _topic(), 10)
    with pytest.raises(TypeError, match='WrenchStamped'):
        pub.publish(msgs.PoseStamped())
    with pytest.raises(TypeError, match='msg_type'):
        node.create_publisher(dict, _topic(), 10)


def test_subscription_count_drops_when_reader_destroyed(runtime):
    runtime()
    node = cyc.Node('counts')
    topic = _topic()
    pub = node.create_publisher(msgs.Float64, topic, qos.QOS_SENSOR_DATA)
    assert pub.get_subscription_count() == 0
    sub = node.create_subscription(msgs.Float64, topic, lambda m: None, qos.QOS_SENSOR_DATA)
    assert pub.get_subscription_count() == 1
    assert sub.get_publisher_count() == 1
    assert node.count_subscribers(topic) == 1
    node.destroy_subscription(sub)
    deadline = time.monotonic() + WAIT_S
    while pub.get_subscription_count() and time.monotonic() < deadline:
        time.sleep(0.01)
    assert pub.get_subscription_count() == 0


def test_best_effort_writer_does_not_match_reliable_reader(runtime):
    runtime()
    node = cyc.Node('qos')
    topic = _topic()
    reliable = node.create_subscription(msgs.Float64, topic, lambda m: None, qos.QOS_DEFAULT)
    sensor = node.create_subscription(msgs.Float64, topic, lambda m: None, qos.QOS_SENSOR_DATA)
    pub = node.create_publisher(msgs.Float64, topic, qos.QOS_SENSOR_DATA)
    # Matching inside one participant is synchronous, so these are settled.
    assert pub.get_subscription_count() == 1
    assert sensor.get_publisher_count() == 1
    assert reliable.get_publisher_count() == 0


def test_timers_fire_cancel_and_reset(runtime):
    runtime()
    node = cyc.Node('timers')
    ticks = []
    timer = node.create_timer(0.01, lambda: ticks.append(time.monotonic()))
    assert timer.timer_period_ns == 10_000_000
    assert _spin_until(node, lambda: len(ticks) >= 5)
    assert all(b > a for a, b in zip(ticks, ticks[1:]))
    timer.cancel()
    count = len(ticks)
    cyc.spin_once(node, timeout_sec=0.05)
    assert len(ticks) == count and timer.is_canceled()
    timer.reset()
    assert _spin_until(node, lambda: len(ticks) > count)
    node.destroy_timer(timer)
    count = len(ticks)
    cyc.spin_once(node, timeout_sec=0.05)
    assert len(ticks) == count
    with pytest.raises(ValueError, match='timer_period_sec'):
        node.create_timer(0.0, lambda: None)


def test_spin_returns_when_shutdown_requested_from_another_thread(runtime):
    runtime()
    node = cyc.Node('spinner')
    node.create_timer(0.5, lambda: None)
    threading.Timer(0.1, node.context.request_shutdown).start()
    cyc.spin(node)  # must return, woken by the guard condition
    assert not cyc.ok()


def test_spin_once_with_nothing_to_do_returns_after_timeout(runtime):
    runtime()
    node = cyc.Node('idle')
    start = time.monotonic()
    cyc.spin_once(node, timeout_sec=0.02)
    assert time.monotonic() - start >= 0.02


# --- parameters --------------------------------------------------------------

def test_declare_with_overrides_from_args_and_file(runtime, tmp_path):
    params = tmp_path / 'p.yaml'
    params.write_text('/**:\n  ros__parameters:\n    k: 250.0\n    frame: world\n'
                      'sim:\n  ros__parameters:\n    device_to_scene:\n      scale: 2.0\n')
    runtime('--params-file', str(params), '-p', 'k:=300.0')
    node = cyc.Node('sim')
    d = ParameterDescriptor(description='stiffness [N/m]', floating_point_range=(0.0, 1000.0))
    assert node.declare_parameter('k', 100.0, d).value == 300.0
    assert node.declare_parameter('frame', 'haptic_base').value == 'world'
    assert node.declare_parameter('device_to_scene.scale', 1.0).value == 2.0
    assert node.declare_parameter('untouched', 5).value == 5
    assert node.get_parameter('k').value == 300.0
    assert node.has_parameter('k') and not node.has_parameter('nope')
    assert node.get_parameter('use_sim_time').value is False
    assert node.get_parameters_by_prefix('device_to_scene')['scale'].value == 2.0


@pytest.mark.parametrize('override, error, match', [
    ('dt:=5.0', InvalidParameterValueException, "'dt'.*range"),
    ('dt:=1', InvalidParameterTypeException, "'dt'.*INTEGER.*DOUBLE"),
    ('dt:=fast', InvalidParameterTypeException, "'dt'.*STRING"),
])
def test_bad_override_raises_naming_the_parameter(runtime, override, error, match):
    runtime('-p', override)
    node = cyc.Node('sim')
    with pytest.raises(error, match=match):
        node.declare_parameter('dt', 0.001, ParameterDescriptor(floating_point_range=(1e-5, 0.1)))


def test_bad_default_and_double_declaration(runtime):
    runtime()
    node = cyc.Node('sim')
    with pytest.raises(InvalidParameterValueException, match="'n'"):
        node.declare_parameter('n', 11, ParameterDescriptor(integer_range=(0, 10)))
    node.declare_parameter('m', 1)
    with pytest.raises(ParameterAlreadyDeclaredException, match="'m'"):
        node.declare_parameter('m', 1)
    with pytest.raises(ParameterNotDeclaredException, match="'zzz'"):
        node.get_parameter('zzz')
    node.declare_parameter('needed', Parameter.Type.DOUBLE)
    with pytest.raises(ParameterUninitializedException, match="'needed'"):
        node.get_parameter('needed')


def test_set_parameters_checks_type_range_read_only_and_callbacks(runtime):
    runtime()
    node = cyc.Node('sim')
    node.declare_parameter('k', 100.0, ParameterDescriptor(floating_point_range=(0.0, 1000.0)))
    node.declare_parameter('mesh', 'cow.obj', ParameterDescriptor(read_only=True))
    ok, out_of_range, wrong_type, read_only = node.set_parameters([
        Parameter('k', value=200.0), Parameter('k', value=2000.0), Parameter('k', value='x'),
        Parameter('mesh', value='other.obj')])
    assert ok.successful and node.get_parameter('k').value == 200.0
    assert not out_of_range.successful and 'range' in out_of_range.reason
    assert not wrong_type.successful and 'STRING' in wrong_type.reason
    assert not read_only.successful and 'read-only' in read_only.reason
    seen = []

    def veto(parameters):
        seen.extend(p.name for p in parameters)
        return SetParametersResult(successful=parameters[0].value < 500.0, reason='too stiff')
    node.add_on_set_parameters_callback(veto)
    assert node.set_parameters([Parameter('k', value=300.0)])[0].successful
    refused = node.set_parameters([Parameter('k', value=600.0)])[0]
    assert not refused.successful and refused.reason == 'too stiff'
    assert node.get_parameter('k').value == 300.0 and seen == ['k', 'k']
    with pytest.raises(ParameterNotDeclaredException):
        node.set_parameters([Parameter('undeclared', value=1)])


def test_parameter_overrides_argument_and_auto_declare(runtime):
    runtime('-p', 'from_cli:=3')
    node = cyc.Node('auto', parameter_overrides=[Parameter('x', value=2.5)],
                    automatically_declare_parameters_from_overrides=True)
    assert node.get_parameter('x').value == 2.5
    assert node.get_parameter('from_cli').value == 3


# --- logger and clock ---------------------------------------------------------

def test_logger_format_levels_and_throttle(runtime, capsys):
    runtime('--log-level', 'warn')
    node = cyc.Node('loud')
    log = node.get_logger()
    assert not log.info('hidden')
    assert log.warning('shown')
    written = [log.error('burst', throttle_duration_sec=60.0) for _ in range(3)]
    assert written == [True, False, False]
    assert [log.fatal('once', once=True) for _ in range(2)] == [True, False]
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 3
    assert err[0].startswith('[WARN] [') and err[0].endswith('] [loud]: shown')
    assert err[1].startswith('[ERROR]') and err[2].startswith('[FATAL]')


def test_clock_and_time_arithmetic(runtime):
    runtime()
    node = cyc.Node('clock')
    before = time.time_ns()
    now = node.get_clock().now()
    stamp = now.to_msg()
    assert isinstance(stamp, msgs.Time)
    assert before <= now.nanoseconds <= time.time_ns()
    assert stamp.sec * 10 ** 9 + stamp.nanosec == now.nanoseconds
    assert Time.from_msg(stamp) == now
    later = now + Duration(seconds=1.5)
    assert (later - now).nanoseconds == 1_500_000_000 and later > now
    assert Duration(seconds=1.5).to_msg().nanosec == 500_000_000


# --- ros_discovery_info -------------------------------------------------------

def test_discovery_info_lists_node_with_endpoint_gids(runtime):
    runtime()
    node = cyc.Node('visible', namespace='lab')
    pub = node.create_publisher(msgs.PoseStamped, _topic(), qos.QOS_SENSOR_DATA)
    sub = node.create_subscription(msgs.WrenchStamped, _topic(), lambda m: None,
                                   qos.QOS_SENSOR_DATA)
    participant = DomainParticipant(DOMAIN)
    topic = Topic(participant, 'ros_discovery_info', msgs.ParticipantEntitiesInfo)
    reader = DataReader(participant, topic, qos=Qos(
        Policy.Reliability.Reliable(max_blocking_time=0), Policy.Durability.TransientLocal,
        Policy.History.KeepLast(1)))
    deadline = time.monotonic() + WAIT_S
    info = None
    while time.monotonic() < deadline:
        for sample in reader.take(N=10):
            if bytes(sample.gid.data) == node.context.participant.guid.bytes:
                info = sample
        if info is not None and any(
                n.node_name == 'visible'
                and pub._writer.guid.bytes in [bytes(g.data) for g in n.writer_gid_seq]
                and sub._reader.guid.bytes in [bytes(g.data) for g in n.reader_gid_seq]
                for n in info.node_entities_info_seq):
            break
        time.sleep(0.02)
    assert info is not None
    entry = [n for n in info.node_entities_info_seq if n.node_name == 'visible'][0]
    assert entry.node_namespace == '/lab'
    # The node's own endpoints, and besides them only the runtime's: /rosout,
    # /parameter_events and the parameter services' request readers / reply writers.
    readers, writers = node._rt_graph_gids()
    assert [bytes(g.data) for g in entry.writer_gid_seq] == [bytes(g.data) for g in writers]
    assert [bytes(g.data) for g in entry.reader_gid_seq] == [bytes(g.data) for g in readers]
    assert bytes(writers[0].data) == pub._writer.guid.bytes
    assert bytes(readers[0].data) == sub._reader.guid.bytes
    assert len(writers) == 1 + 2 + 6 and len(readers) == 1 + 6
    participant.__del__()
