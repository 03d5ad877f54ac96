"""The Node of the Cyclone DDS backend: names, entities, parameters, graph.

``Node`` has rclpy's API (the subset this project uses): names with
``--ros-args`` remapping, a logger that also writes ``/rosout``, a clock,
publishers, subscriptions, timers, services and clients, and the parameter
store (:mod:`ros_runtime._parameter_store`) with its six services and
``/parameter_events``. Each change of the node's entities bumps a version and
fires the node's guard condition, so the executor spinning it
(:mod:`ros_runtime._cyclone_executor`) re-reads them, and republishes the
participant's ``ros_discovery_info``.
"""
import threading
from typing import Any, Callable, Iterable, List, Optional, Sequence, Tuple

from cyclonedds.core import GuardCondition

from ros_runtime import rosargs
from ros_runtime import _idl_rcl_interfaces as rcl
from ros_runtime._cyclone_context import get_context
from ros_runtime._cyclone_endpoints import Publisher, Subscription, Timer
from ros_runtime._cyclone_services import QOS_SERVICES_DEFAULT, Client, Service
from ros_runtime._idl_msgs import Gid
from ros_runtime._logging import RcutilsLogger
from ros_runtime._parameter_services import ParameterService
from ros_runtime._parameter_store import ParameterStore
from ros_runtime._rosout import RosoutSink
from ros_runtime.clock import Clock
from ros_runtime.parameters import Parameter, ParameterDescriptor
from ros_runtime.qos import QOS_PARAMETER_EVENTS, QOS_ROSOUT, QoSProfile, as_profile

__all__ = ['Node']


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
        self._rt_executor = None  # the executor spinning the node, set by it
        self._rt_destroyed = False
        self._rt_services: List[Service] = []
        self._rt_clients: List[Client] = []
        self._rt_builtin_publishers: List[Publisher] = []
        self._rt_parameter_events: Optional[Publisher] = None

        overrides = args.parameter_overrides(self.get_fully_qualified_name())
        if local_args is not None:
            overrides.update(local_args.parameter_overrides(self.get_fully_qualified_name()))
        for parameter in parameter_overrides or ():
            overrides[parameter.name] = parameter.value
        self._rt_init_parameters(overrides, allow_undeclared_parameters)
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
        return rosargs.resolve_topic_name(topic, self._rt_name, self._rt_namespace,
                                          self._rt_remaps)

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
        """A publisher of the runtime itself (/rosout, /parameter_events).

        It is in the graph (ros_discovery_info) but not in ``publishers``.
        """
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

    def _rt_endpoints(self) -> list:
        """The node's services and clients (a copy)."""
        with self._rt_lock:
            return self._rt_services + self._rt_clients

    def _rt_process_ready(self) -> bool:
        """Serve the services and clients with work (spin thread); True if a callback ran."""
        ran = False
        for endpoint in self._rt_endpoints():
            if endpoint.has_work():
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
        return self._rt_add(self._rt_publishers, Publisher(
            self, msg_type, self.resolve_topic_name(topic), as_profile(qos_profile)))

    def create_subscription(self, msg_type: type, topic: str, callback: Callable[[Any], None],
                            qos_profile, *, count_arrivals: bool = False,
                            **_ignored) -> Subscription:
        """Subscription calling ``callback(msg)`` on the spin thread for each message.

        ``count_arrivals=True`` (this backend only; tests and benchmarks) counts
        reader-queue overflow exactly with a DDS listener: never on a topic this
        process also publishes (see :class:`Subscription`).
        """
        self._rt_check_type(msg_type)
        if not callable(callback):
            raise TypeError(f'callback: expected a callable, got {callback!r}')
        return self._rt_add(self._rt_subscriptions, Subscription(
            self, msg_type, self.resolve_topic_name(topic), callback, as_profile(qos_profile),
            count_arrivals=count_arrivals))

    def create_timer(self, timer_period_sec: float, callback: Callable[[], None],
                     callback_group=None, clock=None, autostart: bool = True) -> Timer:
        """Timer calling ``callback()`` every ``timer_period_sec`` [s] on the spin thread."""
        if not callable(callback):
            raise TypeError(f'callback: expected a callable, got {callback!r}')
        return self._rt_add(self._rt_timers, Timer(self, timer_period_sec, callback, autostart),
                            graph=False)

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
        return self._rt_add(self._rt_services, Service(
            self, srv_type, self.resolve_topic_name(srv_name), callback, as_profile(qos_profile)))

    def create_client(self, srv_type: type, srv_name: str, *,
                      qos_profile=QOS_SERVICES_DEFAULT, callback_group=None) -> Client:
        """Client of ``srv_name`` (``wait_for_service``, ``call_async``, ``call``)."""
        return self._rt_add(self._rt_clients, Client(
            self, srv_type, self.resolve_topic_name(srv_name), as_profile(qos_profile)))

    @property
    def services(self) -> List[Service]:
        """The node's services (the parameter services included)."""
        return list(self._rt_services)

    @property
    def clients(self) -> List[Client]:
        """The node's clients."""
        return list(self._rt_clients)

    def destroy_publisher(self, publisher: Publisher) -> bool:
        """Delete a publisher; False if it is not this node's."""
        return self._rt_remove(self._rt_publishers, publisher)

    def destroy_subscription(self, subscription: Subscription) -> bool:
        """Delete a subscription; False if it is not this node's."""
        return self._rt_remove(self._rt_subscriptions, subscription)

    def destroy_timer(self, timer: Timer) -> bool:
        """Remove a timer; False if it is not this node's."""
        return self._rt_remove(self._rt_timers, timer, graph=False)

    def destroy_service(self, service: Service) -> bool:
        """Delete a service; False if it is not this node's."""
        return self._rt_remove(self._rt_services, service)

    def destroy_client(self, client: Client) -> bool:
        """Delete a client; False if it is not this node's."""
        return self._rt_remove(self._rt_clients, client)

    def _rt_add(self, entities: list, entity, *, graph: bool = True):
        """Keep ``entity`` in ``entities``, wake the executor; ``graph``: republish it."""
        with self._rt_lock:
            entities.append(entity)
        self._rt_changed(graph=graph)
        return entity

    def _rt_remove(self, entities: list, entity, *, graph: bool = True) -> bool:
        """Drop ``entity`` from ``entities`` and delete it; False if it is not there."""
        with self._rt_lock:
            if entity not in entities:
                return False
            entities.remove(entity)
        executor = self._rt_executor
        if executor is not None:
            executor.forget(entity)
        entity._delete()
        self._rt_changed(graph=graph)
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
        executor, self._rt_executor = self._rt_executor, None
        if executor is not None:
            executor.close()
        with self._rt_context.lock:
            if self in self._rt_context.nodes:
                self._rt_context.nodes.remove(self)
            if self._rt_guard is not None:
                self._rt_guard.set(True)
                self._rt_context.drop_guard(self._rt_guard)
        self._rt_context.publish_graph()

    def count_subscribers(self, topic_name: str) -> int:
        """DDS readers on ``topic_name`` in the whole domain, this process's included (as
        rclpy counts: whether or not a writer of this node matches them).
        """
        return self._rt_context.graph.count_readers(
            rosargs.dds_topic_name(self.resolve_topic_name(topic_name)))

    def count_publishers(self, topic_name: str) -> int:
        """DDS writers on ``topic_name`` in the whole domain, this process's included (as
        rclpy counts: whether or not a reader of this node matches them).
        """
        return self._rt_context.graph.count_writers(
            rosargs.dds_topic_name(self.resolve_topic_name(topic_name)))
