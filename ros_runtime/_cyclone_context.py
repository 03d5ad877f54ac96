"""The process-wide context of the Cyclone DDS backend: participant, topics, wake-ups.

The process holds one DDS participant (as rmw_cyclonedds_cpp does) shared by
all its nodes. It carries USER_DATA ``enclave=/;`` and publishes its nodes
and their endpoint GIDs on ``ros_discovery_info`` so ``ros2 node list`` shows
them. Every spinning node has a guard condition here; ``wake_all`` fires
them (new entities, shutdown, SIGINT / SIGTERM) so a wait returns at once.

This module is the base of the backend: endpoints, services, the node and
the executor import it, it imports none of them.
"""
import os
import signal
import socket
import threading
import time
from typing import Dict, List, Optional, Sequence, Tuple

from cyclonedds.core import GuardCondition, Policy, Qos
from cyclonedds.domain import DomainParticipant
from cyclonedds.pub import DataWriter, Publisher as DdsPublisher
from cyclonedds.sub import Subscriber as DdsSubscriber
from cyclonedds.topic import Topic
from cyclonedds.util import duration

from ros_runtime import _stop_signals, dds_config, rosargs, security
from ros_runtime._cyclone_graph import EndpointGraph
from ros_runtime._idl_msgs import Gid, NodeEntitiesInfo, ParticipantEntitiesInfo
from ros_runtime._logging import get_logger, set_logger_levels
from ros_runtime.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from ros_runtime.typehash import type_hash

__all__ = ['DISCOVERY_TOPIC', 'RELIABLE_BLOCKING', 'TAKE_BATCH', 'gid_of', 'dds_qos',
           'Context', 'SignalWaker', 'init', 'get_context', 'ok', 'shutdown', 'try_shutdown',
           'remove_ros_args']

DISCOVERY_TOPIC = 'ros_discovery_info'
RELIABLE_BLOCKING = duration(milliseconds=100)
"""How long a reliable write may block on a lagging reader (as rmw_cyclonedds)."""
TAKE_BATCH = 64
"""Samples a reader takes at most per call, so one busy topic cannot starve the others."""


def gid_of(entity) -> Gid:
    """rmw_dds_common/Gid of a DDS entity: its 16-byte GUID (Jazzy)."""
    return Gid(data=list(entity.guid.bytes))


def dds_qos(profile: QoSProfile, *, type_hash_text: Optional[str],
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
        policies.append(Policy.Reliability.Reliable(max_blocking_time=RELIABLE_BLOCKING))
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


class Context:
    """Process-wide state: parsed arguments, the DDS participant, the nodes.

    Args:
        args: argument vector (``--ros-args`` sections are parsed).
        environ: environment to read ROS_* variables from (default os.environ).
    """

    def __init__(self, args: Optional[Sequence[str]], environ=None):
        self.environ = os.environ if environ is None else environ
        self.ros_args, self.remaining_args = rosargs.parse_ros_args(args)
        set_logger_levels(self.ros_args.log_levels)
        self.domain_id = dds_config.domain_id_from_env(self.environ)
        self.lock = threading.RLock()
        self.nodes: list = []
        self._participant: Optional[DomainParticipant] = None
        self._dds_publisher = None
        self._dds_subscriber = None
        self._topics: Dict[Tuple[str, type], Topic] = {}
        self._discovery_writer: Optional[DataWriter] = None
        self._shutdown = False
        self._guards: List[GuardCondition] = []
        self._signals: Optional['SignalWaker'] = None
        self._client_service_count = 0
        self._graph: Optional[EndpointGraph] = None

    def next_client_service_number(self) -> int:
        """A new counter for an rmw_cyclonedds client/service id (1, 2, ...)."""
        with self.lock:
            self._client_service_count += 1
            return self._client_service_count

    def install_signal_handlers(self) -> None:
        """Make SIGINT / SIGTERM request shutdown (main thread only; once)."""
        if self._signals is None and threading.current_thread() is threading.main_thread():
            self._signals = SignalWaker(self)

    # -- participant --------------------------------------------------------
    @property
    def participant(self) -> DomainParticipant:
        """The DDS participant, created on first use.

        Raises:
            RuntimeError: the context is shut down.
        """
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
            qos=dds_qos(profile, type_hash_text=type_hash(ParticipantEntitiesInfo)))

    @property
    def graph(self) -> EndpointGraph:
        """The domain's endpoints (builtin-topic readers), made on first use."""
        with self.lock:
            if self._graph is None:
                self._graph = EndpointGraph(self.participant)
            return self._graph

    def topic(self, name: str, msg_type: type) -> Topic:
        """The DDS topic ``name`` of ``msg_type`` (one per name and type)."""
        with self.lock:
            key = (name, msg_type)
            topic = self._topics.get(key)
            if topic is None:
                topic = self._topics[key] = Topic(self.participant, name, msg_type)
            return topic

    @property
    def dds_publisher(self):
        """The participant's DDS Publisher (every writer's parent)."""
        self.participant  # noqa: B018 - creates it on first use
        return self._dds_publisher

    @property
    def dds_subscriber(self):
        """The participant's DDS Subscriber (every reader's parent)."""
        self.participant  # noqa: B018
        return self._dds_subscriber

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
        """A guard condition that ``wake_all`` fires (one per node)."""
        with self.lock:
            guard = GuardCondition(self.participant)
            self._guards.append(guard)
            return guard

    def drop_guard(self, guard: GuardCondition) -> None:
        """Forget a guard of ``new_guard``."""
        with self.lock:
            if guard in self._guards:
                self._guards.remove(guard)

    def wake_all(self) -> None:
        """Fire every guard: each waiting spin returns."""
        with self.lock:
            for guard in self._guards:
                guard.set(True)

    def request_shutdown(self) -> None:
        """Make ok() false and wake every spin; entities stay usable until shutdown()."""
        self._shutdown = True
        self.wake_all()

    @property
    def is_shutdown(self) -> bool:
        """Whether shutdown was requested (or done)."""
        return self._shutdown

    def close(self) -> None:
        """Destroy every node and the participant; restore the signal handlers."""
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
            self._graph = None
            self._guards.clear()
            participant, self._participant = self._participant, None
            if participant is not None:
                participant.__del__()  # dds_delete: deletes every child entity


class SignalWaker:
    """Turns SIGINT / SIGTERM into a normal return of spin.

    Python runs signal handlers only between bytecodes, and the spinning
    thread sits in a C wait; so the C-level handler's wake-up byte (via
    signal.set_wakeup_fd) is read by a helper thread that fires the guard
    conditions, the wait returns and the Python handler runs.

    Args:
        context: the context whose shutdown a signal requests.
    """

    def __init__(self, context: Context):
        self.context = context
        self._reader, self._writer = socket.socketpair()
        self._reader.setblocking(True)
        self._writer.setblocking(False)
        self._old_handlers = {}
        self._first_signal_s = None              # time.monotonic() of the stopping signal
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._old_handlers[sig] = signal.signal(sig, self._handle)
        self._old_fd = signal.set_wakeup_fd(self._writer.fileno(), warn_on_full_buffer=False)
        self._thread = threading.Thread(target=self._pump, name='ros_runtime-signals',
                                        daemon=True)
        self._thread.start()

    def _handle(self, signum, frame) -> None:
        if self._first_signal_s is not None and _stop_signals.is_duplicate(self._first_signal_s):
            return                   # the stopping signal's copy (ros2 launch forwards Ctrl-C)
        if signum == signal.SIGINT and self.context.is_shutdown:
            raise KeyboardInterrupt  # a later Ctrl-C interrupts a hanging clean-up
        if self._first_signal_s is None:
            self._first_signal_s = time.monotonic()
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
        """Restore the previous handlers and wake-up fd; stop the helper thread."""
        signal.set_wakeup_fd(self._old_fd)
        if self._first_signal_s is not None:      # stopped on a signal: drop its copies
            _stop_signals.keep_duplicates_out(self._first_signal_s, self._old_handlers)
        else:
            for sig, handler in self._old_handlers.items():
                signal.signal(sig, handler)
        try:
            self._writer.send(b'\xff')
        except OSError:
            pass
        self._thread.join(timeout=1.0)
        self._reader.close()
        self._writer.close()


_context: Optional[Context] = None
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
        SecurityError: ``ROS_SECURITY_ENABLE=true`` under
            ``ROS_SECURITY_STRATEGY=Enforce``: this backend has no DDS Security
            (:mod:`ros_runtime.security`); Permissive only warns.
    """
    global _context
    with _context_lock:
        if _context is not None:
            if not _context.is_shutdown:
                raise RuntimeError(
                    'ros_runtime.init() was already called; call try_shutdown() first')
            _context.close()  # shut down by a signal but never cleaned up
        context = Context(args, environ)
        security.check_request(
            security.SecurityRequest.from_environ(context.environ, context.ros_args.enclave),
            backend='cyclonedds', warn=get_logger('ros_runtime').warning)
        _context = context
        if install_signal_handlers:
            _context.install_signal_handlers()


def get_context() -> Context:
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
