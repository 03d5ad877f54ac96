"""A ROS 2 node runtime over Eclipse Cyclone DDS, without rclpy.

The process holds one DDS participant (as rmw_cyclonedds_cpp does) shared by
all its nodes. Endpoints follow the ROS 2 wire conventions: topic
``rt/<fully qualified name>``, type ``pkg::msg::dds_::Name_``, plain CDR,
USER_DATA ``typehash=RIHS01_...;`` on endpoints and ``enclave=/;`` on the
participant, and the participant publishes its nodes and their endpoint GIDs
on ``ros_discovery_info`` so ``ros2 node list`` shows them.

Callbacks (subscriptions and timers) run on the thread that spins. Spinning
blocks in a DDS WaitSet until data arrives, a timer is due, or a guard
condition fires (new entities, shutdown, SIGINT / SIGTERM); it never polls.

Use it through ``ros_runtime`` (``rt.init``, ``rt.Node``, ``rt.spin``);
this module is the backend when rclpy is not importable.
"""
import os
import signal
import socket
import threading
import time
from typing import Any, Callable, Dict, Iterable, List, Optional, Sequence, Tuple

from cyclonedds.core import (DDSException, GuardCondition, InstanceState, Policy, Qos,
                             ReadCondition, SampleState, ViewState, WaitSet)
from cyclonedds.domain import DomainParticipant
from cyclonedds.pub import DataWriter, Publisher as DdsPublisher
from cyclonedds.sub import DataReader, Subscriber as DdsSubscriber
from cyclonedds.topic import Topic
from cyclonedds.util import duration

from ros_runtime import dds_config, rosargs
from ros_runtime import _idl_rcl_interfaces as rcl
from ros_runtime._cyclone_services import (QOS_SERVICES_DEFAULT, Client, Future, Service,
                                           client_service_id)
from ros_runtime._idl_msgs import Gid, NodeEntitiesInfo, ParticipantEntitiesInfo
from ros_runtime._logging import RcutilsLogger, set_logger_levels
from ros_runtime._parameter_services import ParameterService
from ros_runtime._parameter_store import ParameterStore, _ParameterEntry
from ros_runtime._rosout import RosoutSink
from ros_runtime.clock import Clock
from ros_runtime.parameters import Parameter, ParameterDescriptor, SetParametersResult
from ros_runtime.qos import (QOS_PARAMETER_EVENTS, QOS_ROSOUT, DurabilityPolicy, HistoryPolicy,
                             QoSProfile, ReliabilityPolicy, as_profile)
from ros_runtime.typehash import type_hash

__all__ = ['init', 'shutdown', 'try_shutdown', 'ok', 'Node', 'spin', 'spin_once',
           'spin_until_future_complete', 'Publisher', 'Subscription', 'Timer', 'Service',
           'Client', 'Future', 'get_context']

DISCOVERY_TOPIC = 'ros_discovery_info'
_RELIABLE_BLOCKING = duration(milliseconds=100)
_MAX_WAIT_NS = 1_000_000_000  # upper bound of one wait, in case a wake-up is lost
_TAKE_BATCH = 64


def gid_of(entity) -> Gid:
    """rmw_dds_common/Gid of a DDS entity: its 16-byte GUID (Jazzy)."""
    return Gid(data=list(entity.guid.bytes))


def _dds_qos(profile: QoSProfile, *, type_hash_text: Optional[str],
             extra_user_data: str = '') -> Qos:
    """DDS QoS of a reader or writer, as rmw_cyclonedds' create_readwrite_qos.

    Args:
        profile: the ROS QoS profile.
        type_hash_text: ``RIHS01_...`` for USER_DATA, or None for none.
        extra_user_data: ``key=value;`` items put before the type hash
            (``clientid=...;`` / ``serviceid=...;`` for services).
    """
    policies = []
    if profile.history is HistoryPolicy.KEEP_LAST:
        policies.append(Policy.History.KeepLast(profile.depth))
    else:
        policies.append(Policy.History.KeepAll)
    if profile.reliability is ReliabilityPolicy.RELIABLE:
        policies.append(Policy.Reliability.Reliable(max_blocking_time=_RELIABLE_BLOCKING))
    else:
        policies.append(Policy.Reliability.BestEffort)
    if profile.durability is DurabilityPolicy.TRANSIENT_LOCAL:
        policies.append(Policy.Durability.TransientLocal)
        if profile.depth > 1 or profile.history is HistoryPolicy.KEEP_ALL:
            # Cyclone keeps the history for late joiners per DurabilityService
            # (default keep-last 1); rmw_cyclonedds sets it to the history.
            policies.append(Policy.DurabilityService(
                cleanup_delay=0, history=policies[0], max_samples=-1, max_instances=-1,
                max_samples_per_instance=-1))
    else:
        policies.append(Policy.Durability.Volatile)
    # ROS 2 peers speak plain CDR (XCDR1) only.
    policies.append(Policy.DataRepresentation(use_cdrv0_representation=True))
    if profile.lifespan_sec is not None:
        policies.append(Policy.Lifespan(int(profile.lifespan_sec * 1e9)))
    user_data = extra_user_data + (f'typehash={type_hash_text};' if type_hash_text else '')
    if user_data:
        policies.append(Policy.Userdata(user_data.encode('ascii')))
    return Qos(*policies)


class _Context:
    """Process-wide state: parsed arguments, the DDS participant, the nodes."""

    def __init__(self, args: Optional[Sequence[str]], environ=None):
        self.environ = os.environ if environ is None else environ
        self.ros_args, self.remaining_args = rosargs.parse_ros_args(args)
        set_logger_levels(self.ros_args.log_levels)
        self.domain_id = dds_config.domain_id_from_env(self.environ)
        self.lock = threading.RLock()
        self.nodes: List['Node'] = []
        self._participant: Optional[DomainParticipant] = None
        self._dds_publisher = None
        self._dds_subscriber = None
        self._topics: Dict[Tuple[str, type], Topic] = {}
        self._discovery_writer: Optional[DataWriter] = None
        self._shutdown = False
        self._guards: List[GuardCondition] = []
        self._signals: Optional['_SignalWaker'] = None
        self._client_service_count = 0

    def next_client_service_id(self) -> bytes:
        """A new rmw_cyclonedds client/service id (participant GUID prefix + counter)."""
        with self.lock:
            self._client_service_count += 1
            return client_service_id(self.participant.guid.bytes, self._client_service_count)

    def install_signal_handlers(self) -> None:
        if self._signals is None and threading.current_thread() is threading.main_thread():
            self._signals = _SignalWaker(self)

    # -- participant --------------------------------------------------------
    @property
    def participant(self) -> DomainParticipant:
        with self.lock:
            if self._shutdown and self._participant is None:
                raise RuntimeError('ros_runtime: the context is shut down')
            if self._participant is None:
                self._create_participant()
            return self._participant

    def _create_participant(self) -> None:
        uri = dds_config.cyclonedds_uri(self.environ)
        enclave = self.ros_args.enclave or '/'
        qos = Qos(Policy.Userdata(f'enclave={enclave};'.encode('utf-8')))
        previous = os.environ.get('CYCLONEDDS_URI')
        try:
            # Cyclone reads CYCLONEDDS_URI when it creates the domain, i.e. here;
            # restore it afterwards so child processes see the user's value.
            if uri is not None:
                os.environ['CYCLONEDDS_URI'] = uri
            else:  # self.environ is authoritative, even when it is not os.environ
                os.environ.pop('CYCLONEDDS_URI', None)
            self._participant = DomainParticipant(self.domain_id, qos=qos)
        finally:
            if previous is None:
                os.environ.pop('CYCLONEDDS_URI', None)
            else:
                os.environ['CYCLONEDDS_URI'] = previous
        self._dds_publisher = DdsPublisher(self._participant)
        self._dds_subscriber = DdsSubscriber(self._participant)
        topic = Topic(self._participant, DISCOVERY_TOPIC, ParticipantEntitiesInfo)
        self._topics[(DISCOVERY_TOPIC, ParticipantEntitiesInfo)] = topic
        profile = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self._discovery_writer = DataWriter(
            self._dds_publisher, topic,
            qos=_dds_qos(profile, type_hash_text=type_hash(ParticipantEntitiesInfo)))

    def topic(self, name: str, msg_type: type) -> Topic:
        with self.lock:
            key = (name, msg_type)
            topic = self._topics.get(key)
            if topic is None:
                topic = self._topics[key] = Topic(self.participant, name, msg_type)
            return topic

    @property
    def dds_publisher(self):
        self.participant  # noqa: B018 - creates it on first use
        return self._dds_publisher

    @property
    def dds_subscriber(self):
        self.participant  # noqa: B018
        return self._dds_subscriber

    def participant_gid(self) -> Gid:
        return gid_of(self.participant)

    def publish_graph(self) -> None:
        """Write this participant's nodes and endpoints to ros_discovery_info."""
        with self.lock:
            if self._participant is None or self._discovery_writer is None:
                return
            info = ParticipantEntitiesInfo(gid=gid_of(self._participant))
            for node in self.nodes:
                readers, writers = node._rt_graph_gids()
                info.node_entities_info_seq.append(NodeEntitiesInfo(
                    node_namespace=node.get_namespace(), node_name=node.get_name(),
                    reader_gid_seq=readers, writer_gid_seq=writers))
            self._discovery_writer.write(info)

    # -- wake-ups and shutdown ---------------------------------------------
    def new_guard(self) -> GuardCondition:
        with self.lock:
            guard = GuardCondition(self.participant)
            self._guards.append(guard)
            return guard

    def drop_guard(self, guard: GuardCondition) -> None:
        with self.lock:
            if guard in self._guards:
                self._guards.remove(guard)

    def wake_all(self) -> None:
        with self.lock:
            for guard in self._guards:
                guard.set(True)

    def request_shutdown(self) -> None:
        """Make ok() false and wake every spin; entities stay usable until shutdown()."""
        self._shutdown = True
        self.wake_all()

    @property
    def is_shutdown(self) -> bool:
        return self._shutdown

    def close(self) -> None:
        if self._signals is not None:
            self._signals.close()
            self._signals = None
        with self.lock:
            self._shutdown = True
            self.wake_all()
            for node in list(self.nodes):
                node.destroy_node()
            self._topics.clear()
            self._discovery_writer = None
            self._guards.clear()
            participant, self._participant = self._participant, None
            if participant is not None:
                participant.__del__()  # dds_delete: deletes every child entity


_context: Optional[_Context] = None
_context_lock = threading.Lock()


def init(args: Optional[Sequence[str]] = None, *, environ=None,
         install_signal_handlers: bool = True) -> None:
    """Initialise the runtime: parse ``--ros-args`` from ``args`` (e.g. sys.argv).

    Args:
        args: argument vector, e.g. sys.argv; None for none.
        environ: environment to read ROS_* variables from (default os.environ).
        install_signal_handlers: make SIGINT / SIGTERM end spin normally (main
            thread only); a second SIGINT raises KeyboardInterrupt as usual.

    Raises:
        RuntimeError: already initialised and not shut down.
        ValueError: malformed ROS arguments or ROS_DOMAIN_ID.
    """
    global _context
    with _context_lock:
        if _context is not None:
            if not _context.is_shutdown:
                raise RuntimeError(
                    'ros_runtime.init() was already called; call try_shutdown() first')
            _context.close()  # shut down by a signal but never cleaned up
        _context = _Context(args, environ)
        if install_signal_handlers:
            _context.install_signal_handlers()


def get_context() -> _Context:
    """The initialised context.

    Raises:
        RuntimeError: init() has not been called.
    """
    if _context is None or (_context.is_shutdown and _context._participant is None):
        raise RuntimeError('ros_runtime.init() has not been called')
    return _context


def ok() -> bool:
    """True between init() and shutdown (or a SIGINT / SIGTERM during spin)."""
    return _context is not None and not _context.is_shutdown


def shutdown() -> None:
    """Destroy all nodes and the DDS participant.

    Raises:
        RuntimeError: not initialised.
    """
    global _context
    with _context_lock:
        if _context is None:
            raise RuntimeError('ros_runtime.shutdown(): init() has not been called')
        context, _context = _context, None
    context.close()


def try_shutdown() -> None:
    """shutdown() if initialised; otherwise nothing."""
    if _context is not None:
        shutdown()


def remove_ros_args(args: Optional[Sequence[str]] = None) -> List[str]:
    """``args`` without its ``--ros-args`` sections (rclpy.utilities.remove_ros_args)."""
    return rosargs.parse_ros_args(args)[1]


class Publisher:
    """A ROS 2 publisher (DDS DataWriter on ``rt/<topic>``)."""

    def __init__(self, node: 'Node', msg_type: type, topic_name: str, qos: QoSProfile):
        self.node = node
        self.msg_type = msg_type
        self.topic_name = topic_name
        self.qos_profile = qos
        topic = node.context.topic(rosargs.dds_topic_name(topic_name), msg_type)
        self._writer = DataWriter(node.context.dds_publisher, topic,
                                  qos=_dds_qos(qos, type_hash_text=type_hash(msg_type)))
        self.gid = gid_of(self._writer)

    def publish(self, msg) -> None:
        """Send ``msg`` (an instance of the publisher's message type).

        Raises:
            TypeError: wrong message type.
            RuntimeError: the publisher was destroyed.
        """
        if self._writer is None:
            raise RuntimeError(f'publisher on {self.topic_name} was destroyed')
        if type(msg) is not self.msg_type:
            raise TypeError(f'publish on {self.topic_name}: expected {self.msg_type.__name__}, '
                            f'got {type(msg).__name__}')
        try:
            self._writer.write(msg)
        except DDSException as exc:
            # A reliable write blocks at most _RELIABLE_BLOCKING when a reader lags.
            if exc.code == DDSException.DDS_RETCODE_TIMEOUT:
                self.node.get_logger().warning(
                    f'publish on {self.topic_name}: a reliable reader is not keeping up; '
                    'sample dropped', throttle_duration_sec=1.0)
                return
            raise

    def get_subscription_count(self) -> int:
        """Number of matched subscriptions (DDS readers) right now."""
        if self._writer is None:
            return 0
        return int(self._writer.get_publication_matched_status().current_count)

    def wait_for_subscriptions(self, count: int = 1, timeout_sec: float = 5.0) -> bool:
        """Block (without polling DDS hard) until ``count`` readers matched; True on success."""
        deadline = time.monotonic() + timeout_sec
        while self.get_subscription_count() < count:
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.01)
        return True

    def destroy(self) -> None:
        """Delete the DataWriter (also done by node.destroy_publisher)."""
        self.node.destroy_publisher(self)

    def _delete(self) -> None:
        writer, self._writer = self._writer, None
        if writer is not None:
            writer.__del__()


class Subscription:
    """A ROS 2 subscription (DDS DataReader on ``rt/<topic>``)."""

    def __init__(self, node: 'Node', msg_type: type, topic_name: str,
                 callback: Callable[[Any], None], qos: QoSProfile):
        self.node = node
        self.msg_type = msg_type
        self.topic_name = topic_name
        self.callback = callback
        self.qos_profile = qos
        topic = node.context.topic(rosargs.dds_topic_name(topic_name), msg_type)
        self._reader = DataReader(node.context.dds_subscriber, topic,
                                  qos=_dds_qos(qos, type_hash_text=type_hash(msg_type)))
        self.condition = ReadCondition(
            self._reader, SampleState.NotRead | ViewState.Any | InstanceState.Any)
        self.gid = gid_of(self._reader)

    def get_publisher_count(self) -> int:
        """Number of matched publications (DDS writers) right now."""
        if self._reader is None:
            return 0
        return int(self._reader.get_subscription_matched_status().current_count)

    def take(self) -> List[Any]:
        """Take up to a batch of new samples (valid data only)."""
        if self._reader is None:
            return []
        samples = self._reader.take(N=_TAKE_BATCH, condition=self.condition)
        return [s for s in samples if getattr(s, 'sample_info', None) is None
                or s.sample_info.valid_data]

    def destroy(self) -> None:
        """Delete the DataReader (also done by node.destroy_subscription)."""
        self.node.destroy_subscription(self)

    def _delete(self) -> None:
        reader, self._reader = self._reader, None
        if reader is not None:
            self.condition.__del__()
            reader.__del__()


class Timer:
    """A periodic callback run by spin; the first call is one period after creation."""

    def __init__(self, node: 'Node', period_sec: float, callback: Callable[[], None],
                 autostart: bool = True):
        if not isinstance(period_sec, (int, float)) or not period_sec > 0:
            raise ValueError(f'timer_period_sec: expected a positive number of seconds, '
                             f'got {period_sec!r}')
        self.node = node
        self.callback = callback
        self.timer_period_ns = max(1, int(round(period_sec * 1e9)))
        self._canceled = not autostart
        self._next_ns = time.monotonic_ns() + self.timer_period_ns

    def is_canceled(self) -> bool:
        """Whether cancel() was called (and not reset())."""
        return self._canceled

    def cancel(self) -> None:
        """Stop calling the callback."""
        self._canceled = True

    def reset(self) -> None:
        """Restart: next call one period from now."""
        self._canceled = False
        self._next_ns = time.monotonic_ns() + self.timer_period_ns
        self.node._rt_wake()

    def is_ready(self, now_ns: Optional[int] = None) -> bool:
        """Whether a call is due."""
        now_ns = time.monotonic_ns() if now_ns is None else now_ns
        return not self._canceled and now_ns >= self._next_ns

    def time_until_next_call(self) -> Optional[int]:
        """Nanoseconds until the next call (None when canceled)."""
        if self._canceled:
            return None
        return max(0, self._next_ns - time.monotonic_ns())

    def _advance(self, now_ns: int) -> None:
        # Like rclpy: missed periods are skipped, the phase is kept.
        self._next_ns += self.timer_period_ns
        if self._next_ns <= now_ns:
            missed = (now_ns - self._next_ns) // self.timer_period_ns + 1
            self._next_ns += missed * self.timer_period_ns

    def destroy(self) -> None:
        """Remove the timer from its node."""
        self.node.destroy_timer(self)


class Node(ParameterStore):
    """A ROS 2 node with rclpy's API (the subset this project uses).

    Args:
        node_name: node name (``__node`` remapping may replace it).
        namespace: node namespace (``__ns`` remapping may replace it).
        context: unused, for rclpy compatibility.
        cli_args: extra ROS arguments for this node only, e.g. ``['--ros-args', '-p', 'k:=1']``.
        parameter_overrides: list of Parameter that override declared defaults.
        allow_undeclared_parameters: allow set_parameters on undeclared names.
        automatically_declare_parameters_from_overrides: declare every override.
        start_parameter_services: offer the six ``~/..._parameters`` services
            (``ros2 param`` uses them), as rclpy does by default.
        enable_rosout: publish the node logger's lines on ``/rosout``.

    Every node also publishes ``/parameter_events`` on each declare and set.
    """

    def __init__(self, node_name: str, *, namespace: Optional[str] = None, context=None,
                 cli_args: Optional[Sequence[str]] = None,
                 parameter_overrides: Optional[Iterable[Parameter]] = None,
                 allow_undeclared_parameters: bool = False,
                 automatically_declare_parameters_from_overrides: bool = False,
                 start_parameter_services: bool = True, enable_rosout: bool = True,
                 **_ignored_rclpy_options):
        self._rt_context = get_context()
        args = self._rt_context.ros_args
        local_args = None
        if cli_args:
            local_args, _ = rosargs.parse_ros_args(['node'] + list(cli_args))
        rosargs.validate_node_name(node_name)
        name = ((local_args and local_args.node_name_override(node_name))
                or args.node_name_override(node_name) or node_name)
        self._rt_name = rosargs.validate_node_name(name)
        ns = ((local_args and local_args.namespace_override(node_name))
              or args.namespace_override(node_name) or namespace)
        self._rt_namespace = rosargs.normalize_namespace(ns)
        self._rt_remaps = list(local_args.remaps if local_args else []) + list(args.remaps)
        self._rt_logger = RcutilsLogger(self._rt_name)
        self._rt_clock = Clock()
        self._rt_publishers: List[Publisher] = []
        self._rt_subscriptions: List[Subscription] = []
        self._rt_timers: List[Timer] = []
        self._rt_lock = threading.RLock()
        self._rt_version = 0
        self._rt_guard: Optional[GuardCondition] = None
        self._rt_destroyed = False
        self._rt_services: List[Service] = []
        self._rt_clients: List[Client] = []
        self._rt_ready: set = set()  # services / clients with data, filled by DDS listeners
        self._rt_ready_lock = threading.Lock()
        self._rt_builtin_publishers: List[Publisher] = []
        self._rt_parameter_events: Optional[Publisher] = None

        overrides = args.parameter_overrides(self.get_fully_qualified_name())
        if local_args is not None:
            overrides.update(local_args.parameter_overrides(self.get_fully_qualified_name()))
        for parameter in parameter_overrides or ():
            overrides[parameter.name] = parameter.value
        self._rt_overrides = overrides
        self._rt_parameters: Dict[str, _ParameterEntry] = {}
        self._rt_allow_undeclared = allow_undeclared_parameters
        self._rt_set_callbacks: List[Callable[[List[Parameter]], SetParametersResult]] = []
        with self._rt_context.lock:
            self._rt_context.participant  # noqa: B018 - start DDS now, not on first publish
            self._rt_guard = self._rt_context.new_guard()
        try:
            self._rt_parameter_events = self._rt_builtin_publisher(
                rcl.ParameterEvent, '/parameter_events', QOS_PARAMETER_EVENTS)
            if enable_rosout:
                self._rt_logger.set_sink(RosoutSink(
                    self._rt_builtin_publisher(rcl.Log, '/rosout', QOS_ROSOUT)))
            self.declare_parameter('use_sim_time', False, ParameterDescriptor(
                description='Use /clock for ROS time (not supported by this backend)'))
            if self._rt_parameters['use_sim_time'].value:
                self._rt_logger.warning('use_sim_time is true, but this runtime has no /clock '
                                        'support; using system time')
            if automatically_declare_parameters_from_overrides:
                for pname, value in overrides.items():
                    if pname not in self._rt_parameters:
                        self.declare_parameter(pname, value)
            if start_parameter_services:
                ParameterService(self)
        except BaseException:
            self.destroy_node()  # a bad override: release what DDS already holds
            raise
        with self._rt_context.lock:
            self._rt_context.nodes.append(self)
        self._rt_context.publish_graph()

    @property
    def context(self):
        """The runtime context the node belongs to."""
        return self._rt_context

    @property
    def publishers(self) -> List['Publisher']:
        """The node's publishers."""
        return list(self._rt_publishers)

    @property
    def subscriptions(self) -> List['Subscription']:
        """The node's subscriptions."""
        return list(self._rt_subscriptions)

    @property
    def timers(self) -> List['Timer']:
        """The node's timers."""
        return list(self._rt_timers)

    # -- names, logger, clock ---------------------------------------------
    def get_name(self) -> str:
        """Node name."""
        return self._rt_name

    def get_namespace(self) -> str:
        """Node namespace, ``'/'`` at the root."""
        return self._rt_namespace

    def get_fully_qualified_name(self) -> str:
        """``/namespace/name``."""
        return self._rt_namespace.rstrip('/') + '/' + self._rt_name

    def get_logger(self) -> RcutilsLogger:
        """The node's logger."""
        return self._rt_logger

    def get_clock(self) -> Clock:
        """The node's clock (system time)."""
        return self._rt_clock

    def resolve_topic_name(self, topic: str, *, only_expand: bool = False) -> str:
        """Fully qualified topic name after expansion and remapping."""
        if only_expand:
            return rosargs.expand_topic_name(topic, self._rt_name, self._rt_namespace)
        return rosargs.resolve_topic_name(topic, self._rt_name, self._rt_namespace, self._rt_remaps)

    # -- entities ----------------------------------------------------------
    def _rt_check_type(self, msg_type: type) -> None:
        if not hasattr(msg_type, '__idl_typename__'):
            raise TypeError(f'msg_type: {msg_type!r} is not a ros_runtime.msgs message class')

    def _rt_changed(self, graph: bool) -> None:
        with self._rt_lock:
            self._rt_version += 1
        self._rt_wake()
        if graph:
            self._rt_context.publish_graph()

    def _rt_wake(self) -> None:
        if self._rt_guard is not None:
            self._rt_guard.set(True)

    def _rt_builtin_publisher(self, msg_type: type, topic: str, qos: QoSProfile) -> Publisher:
        """A publisher of the runtime itself (/rosout, /parameter_events): in the graph,
        not in ``publishers``."""
        publisher = Publisher(self, msg_type, topic, qos)
        with self._rt_lock:
            self._rt_builtin_publishers.append(publisher)
        return publisher

    def _rt_graph_gids(self) -> Tuple[List[Gid], List[Gid]]:
        """(reader GIDs, writer GIDs) of every endpoint of the node, for ros_discovery_info."""
        with self._rt_lock:
            readers = [s.gid for s in self._rt_subscriptions]
            writers = [p.gid for p in self._rt_publishers + self._rt_builtin_publishers]
            for service in self._rt_services:
                readers.append(service.reader_gid)
                writers.append(service.writer_gid)
            for client in self._rt_clients:
                readers.append(client.reader_gid)
                writers.append(client.writer_gid)
        return readers, writers

    def _rt_mark_ready(self, endpoint) -> None:
        """Called from DDS listener threads: ``endpoint`` has data; wake the executor."""
        with self._rt_ready_lock:
            self._rt_ready.add(endpoint)
        self._rt_wake()

    def _rt_process_ready(self) -> bool:
        """Serve the services and clients marked ready (spin thread); True if any ran."""
        with self._rt_ready_lock:
            ready = list(self._rt_ready)
            self._rt_ready.clear()
        ran = False
        for endpoint in ready:
            if endpoint._reader is not None:
                ran |= endpoint._process()
        return ran

    def create_publisher(self, msg_type: type, topic: str, qos_profile, **_ignored) -> Publisher:
        """Publisher of ``msg_type`` on ``topic`` (relative names resolve under the namespace).

        Args:
            msg_type: a ros_runtime.msgs class.
            topic: topic name, e.g. ``'haptic/feedback'``.
            qos_profile: a QoS profile (rt.QOS_*) or a keep-last depth.
        """
        self._rt_check_type(msg_type)
        publisher = Publisher(self, msg_type, self.resolve_topic_name(topic),
                              as_profile(qos_profile))
        with self._rt_lock:
            self._rt_publishers.append(publisher)
        self._rt_changed(graph=True)
        return publisher

    def create_subscription(self, msg_type: type, topic: str, callback: Callable[[Any], None],
                            qos_profile, **_ignored) -> Subscription:
        """Subscription calling ``callback(msg)`` on the spin thread for each message."""
        self._rt_check_type(msg_type)
        if not callable(callback):
            raise TypeError(f'callback: expected a callable, got {callback!r}')
        subscription = Subscription(self, msg_type, self.resolve_topic_name(topic), callback,
                                    as_profile(qos_profile))
        with self._rt_lock:
            self._rt_subscriptions.append(subscription)
        self._rt_changed(graph=True)
        return subscription

    def create_timer(self, timer_period_sec: float, callback: Callable[[], None],
                     callback_group=None, clock=None, autostart: bool = True) -> Timer:
        """Timer calling ``callback()`` every ``timer_period_sec`` [s] on the spin thread."""
        if not callable(callback):
            raise TypeError(f'callback: expected a callable, got {callback!r}')
        timer = Timer(self, timer_period_sec, callback, autostart)
        with self._rt_lock:
            self._rt_timers.append(timer)
        self._rt_changed(graph=False)
        return timer

    def create_service(self, srv_type: type, srv_name: str,
                       callback: Callable[[Any, Any], Any], *,
                       qos_profile=QOS_SERVICES_DEFAULT, callback_group=None) -> Service:
        """Service calling ``callback(request, response)`` on the spin thread; it returns
        the response to send.

        Args:
            srv_type: a service class with ``Request`` / ``Response`` (e.g.
                ``ros_runtime._idl_rcl_interfaces.GetParameters``).
            srv_name: service name, relative names resolve under the namespace.
            callback: fills and returns ``response``.
            qos_profile: QoS of both DDS endpoints (default: services default).
            callback_group: unused, for rclpy compatibility.
        """
        if not callable(callback):
            raise TypeError(f'callback: expected a callable, got {callback!r}')
        service = Service(self, srv_type, self.resolve_topic_name(srv_name), callback,
                          as_profile(qos_profile))
        with self._rt_lock:
            self._rt_services.append(service)
        self._rt_changed(graph=True)
        return service

    def create_client(self, srv_type: type, srv_name: str, *,
                      qos_profile=QOS_SERVICES_DEFAULT, callback_group=None) -> Client:
        """Client of ``srv_name`` (``wait_for_service``, ``call_async``, ``call``)."""
        client = Client(self, srv_type, self.resolve_topic_name(srv_name),
                        as_profile(qos_profile))
        with self._rt_lock:
            self._rt_clients.append(client)
        self._rt_changed(graph=True)
        return client

    @property
    def services(self) -> List[Service]:
        """The node's services (the parameter services included)."""
        return list(self._rt_services)

    @property
    def clients(self) -> List[Client]:
        """The node's clients."""
        return list(self._rt_clients)

    def destroy_service(self, service: Service) -> bool:
        """Delete a service; False if it is not this node's."""
        return self._rt_destroy_endpoint(self._rt_services, service)

    def destroy_client(self, client: Client) -> bool:
        """Delete a client; False if it is not this node's."""
        return self._rt_destroy_endpoint(self._rt_clients, client)

    def _rt_destroy_endpoint(self, endpoints: list, endpoint) -> bool:
        with self._rt_lock:
            if endpoint not in endpoints:
                return False
            endpoints.remove(endpoint)
        with self._rt_ready_lock:
            self._rt_ready.discard(endpoint)
        endpoint._delete()
        self._rt_changed(graph=True)
        return True

    def destroy_publisher(self, publisher: Publisher) -> bool:
        """Delete a publisher; False if it is not this node's."""
        with self._rt_lock:
            if publisher not in self._rt_publishers:
                return False
            self._rt_publishers.remove(publisher)
        publisher._delete()
        self._rt_changed(graph=True)
        return True

    def destroy_subscription(self, subscription: Subscription) -> bool:
        """Delete a subscription; False if it is not this node's."""
        with self._rt_lock:
            if subscription not in self._rt_subscriptions:
                return False
            self._rt_subscriptions.remove(subscription)
        executor = getattr(self, '_rt_executor', None)
        if executor is not None:
            executor.forget(subscription)
        subscription._delete()
        self._rt_changed(graph=True)
        return True

    def destroy_timer(self, timer: Timer) -> bool:
        """Remove a timer; False if it is not this node's."""
        with self._rt_lock:
            if timer not in self._rt_timers:
                return False
            self._rt_timers.remove(timer)
        timer.cancel()
        self._rt_changed(graph=False)
        return True

    def destroy_node(self) -> None:
        """Delete every entity of the node and drop it from ros_discovery_info."""
        if self._rt_destroyed:
            return
        self._rt_destroyed = True
        for publisher in list(self._rt_publishers):
            self.destroy_publisher(publisher)
        for subscription in list(self._rt_subscriptions):
            self.destroy_subscription(subscription)
        for timer in list(self._rt_timers):
            self.destroy_timer(timer)
        for service in list(self._rt_services):
            self.destroy_service(service)
        for client in list(self._rt_clients):
            self.destroy_client(client)
        self._rt_logger.set_sink(None)
        with self._rt_lock:
            builtin, self._rt_builtin_publishers = self._rt_builtin_publishers, []
            self._rt_parameter_events = None
        for publisher in builtin:
            publisher._delete()
        executor = getattr(self, '_rt_executor', None)
        if executor is not None:
            self._rt_executor = None
            executor.close()
        with self._rt_context.lock:
            if self in self._rt_context.nodes:
                self._rt_context.nodes.remove(self)
            if self._rt_guard is not None:
                self._rt_guard.set(True)
                self._rt_context.drop_guard(self._rt_guard)
        self._rt_context.publish_graph()

    def count_subscribers(self, topic_name: str) -> int:
        """Matched subscriptions of this node's publishers on ``topic_name``."""
        name = self.resolve_topic_name(topic_name)
        return sum(p.get_subscription_count() for p in self._rt_publishers if p.topic_name == name)

    def count_publishers(self, topic_name: str) -> int:
        """Matched publishers of this node's subscriptions on ``topic_name``."""
        name = self.resolve_topic_name(topic_name)
        return sum(s.get_publisher_count() for s in self._rt_subscriptions if s.topic_name == name)


# -- spinning ---------------------------------------------------------------

class _SignalWaker:
    """Turns SIGINT / SIGTERM into a normal return of spin.

    Python runs signal handlers only between bytecodes, and the spinning
    thread sits in a C wait; so the C-level handler's wake-up byte (via
    signal.set_wakeup_fd) is read by a helper thread that fires the guard
    conditions, the wait returns and the Python handler runs.
    """

    def __init__(self, context: _Context):
        self.context = context
        self._reader, self._writer = socket.socketpair()
        self._reader.setblocking(True)
        self._writer.setblocking(False)
        self._old_handlers = {}
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._old_handlers[sig] = signal.signal(sig, self._handle)
        self._old_fd = signal.set_wakeup_fd(self._writer.fileno(), warn_on_full_buffer=False)
        self._thread = threading.Thread(target=self._pump, name='ros_runtime-signals',
                                        daemon=True)
        self._thread.start()

    def _handle(self, signum, frame) -> None:
        if signum == signal.SIGINT and self.context.is_shutdown:
            raise KeyboardInterrupt  # a second Ctrl-C interrupts a hanging clean-up
        self.context.request_shutdown()

    def _pump(self) -> None:
        while True:
            try:
                data = self._reader.recv(64)
            except OSError:
                return
            if not data or b'\xff' in data:
                return
            self.context.wake_all()

    def close(self) -> None:
        signal.set_wakeup_fd(self._old_fd)
        for sig, handler in self._old_handlers.items():
            signal.signal(sig, handler)
        try:
            self._writer.send(b'\xff')
        except OSError:
            pass
        self._thread.join(timeout=1.0)
        self._reader.close()
        self._writer.close()


class _Executor:
    """Single-threaded executor for one node."""

    def __init__(self, node: Node):
        self.node = node
        self.waitset = WaitSet(node.context.participant)
        self._attached_version = -1
        self._attached: List[Subscription] = []
        self.waitset.attach(node._rt_guard)

    def _sync(self) -> None:
        node = self.node
        if node._rt_version == self._attached_version:
            return
        with node._rt_lock:
            current = list(node._rt_subscriptions)
            version = node._rt_version
        for sub in self._attached:
            if sub not in current:
                try:
                    self.waitset.detach(sub.condition)
                except DDSException:
                    pass
        for sub in current:
            if sub not in self._attached:
                self.waitset.attach(sub.condition)
        self._attached = current
        self._attached_version = version

    def forget(self, sub: Subscription) -> None:
        if sub in self._attached:
            try:
                self.waitset.detach(sub.condition)
            except DDSException:
                pass
            self._attached = [s for s in self._attached if s is not sub]

    def close(self) -> None:
        for sub in self._attached:
            try:
                self.waitset.detach(sub.condition)
            except DDSException:
                pass
        self._attached = []
        try:
            self.waitset.detach(self.node._rt_guard)
        except DDSException:
            pass
        self.waitset.__del__()

    def spin_once(self, timeout_ns: Optional[int]) -> bool:
        """Wait up to ``timeout_ns`` (None: until something happens); run ready callbacks.

        Returns:
            True if any callback ran.
        """
        node = self.node
        self._sync()
        timers = list(node._rt_timers)
        wait_ns = _MAX_WAIT_NS if timeout_ns is None else max(0, min(timeout_ns, _MAX_WAIT_NS))
        for timer in timers:
            due = timer.time_until_next_call()
            if due is not None:
                wait_ns = min(wait_ns, due)
        if not self._anything_ready(timers):
            if wait_ns > 0:
                self.waitset.wait(wait_ns)
        node._rt_guard.take()
        ran = False
        for sub in list(node._rt_subscriptions):
            for msg in sub.take():
                sub.callback(msg)
                ran = True
        if node._rt_ready:
            ran |= node._rt_process_ready()
        now = time.monotonic_ns()
        for timer in list(node._rt_timers):
            if timer.is_ready(now):
                timer._advance(now)
                timer.callback()
                ran = True
        return ran

    def _anything_ready(self, timers: List[Timer]) -> bool:
        now = time.monotonic_ns()
        if any(t.is_ready(now) for t in timers):
            return True
        return bool(self.node._rt_ready) or any(
            s.condition.is_triggered() for s in self._attached) or bool(self.node._rt_guard.read())


def _executor(node: Node) -> _Executor:
    executor = getattr(node, '_rt_executor', None)
    if executor is None:
        executor = node._rt_executor = _Executor(node)
    return executor


def spin_once(node: Node, timeout_sec: Optional[float] = None) -> None:
    """Process what is ready, waiting up to ``timeout_sec`` [s] (None: until an event)."""
    timeout_ns = None if timeout_sec is None else int(timeout_sec * 1e9)
    deadline = None if timeout_ns is None else time.monotonic_ns() + timeout_ns
    executor = _executor(node)
    while True:
        remaining = None if deadline is None else max(0, deadline - time.monotonic_ns())
        if executor.spin_once(remaining) or node.context.is_shutdown or node._rt_destroyed:
            return
        if remaining == 0:
            return


def spin_until_future_complete(node: Node, future: Future,
                               timeout_sec: Optional[float] = None) -> None:
    """Spin ``node`` until ``future`` is done or ``timeout_sec`` [s] passed (None: no limit)."""
    deadline = None if timeout_sec is None else time.monotonic() + timeout_sec
    while not future.done() and not node.context.is_shutdown and not node._rt_destroyed:
        remaining = None if deadline is None else deadline - time.monotonic()
        if remaining is not None and remaining <= 0:
            return
        spin_once(node, timeout_sec=remaining if remaining is not None else 0.1)


def spin(node: Node) -> None:
    """Run the node's callbacks until shutdown, SIGINT or SIGTERM; then return normally."""
    executor = _executor(node)
    while not node.context.is_shutdown and not node._rt_destroyed:
        executor.spin_once(None)
