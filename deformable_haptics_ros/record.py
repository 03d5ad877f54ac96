"""``record``: write a run's topics to a rosbag2 MCAP bag, as ``ros2 bag record -s mcap`` does.

A node (``recorder``) that subscribes to the requested topics once a publisher
of each appears on the graph (checked every :data:`DISCOVERY_PERIOD_S`, as
rosbag2 polls discovery) and writes every message it receives, serialized, to
``<output_path>/<name>_0.mcap`` with ``metadata.yaml`` beside it
(:mod:`deformable_haptics_ros.rosbag2_format`). Topics nobody publishes never
get a channel. It stops on Ctrl-C / SIGTERM, or ``duration_s`` after the first
message, and always closes the bag (summary, statistics, metadata.yaml) first.

Usage::

    record --ros-args -p output_path:=run1 -p duration_s:=10.0
    record --ros-args -p output_path:=run2 -p topics:="['haptic/pose', 'mesh/marker']"
    python -m deformable_haptics_ros.record --ros-args -p output_path:=run1

Parameters (read-only): ``output_path`` (bag directory, must not exist; ''
gives ``rosbag2_YYYY_MM_DD-HH_MM_SS`` in the working directory, rosbag2's
name), ``topics`` (names relative to the recorder's namespace; default every
topic of the contract, :data:`DEFAULT_TOPICS`), ``duration_s`` (0: until
stopped), ``queue_depth`` (reader history per topic).

Bytes: under rclpy each message is taken serialized (``raw=True``) and
written as received, as rosbag2 does (with the up to 3 zero bytes DDS pads a
payload to a multiple of 4 with). On the Cyclone DDS backend a subscription
hands decoded messages, so each is re-serialized with the runtime's codec: the
CDR received, without that trailing padding, for a sender that writes zero
padding between fields (ours: encode, decode and encode again give the same
bytes, test/deformable_haptics_ros/test_record.py). ``publish_time`` is
the sample's DDS source timestamp, ``log_time`` the receive time.
"""
from __future__ import annotations

import copy
import dataclasses
import os
import sys
import time
from typing import Dict, List, Optional, Tuple

import ros_runtime as rt
from ros_runtime import msgs

from deformable_haptics_ros import contract
from deformable_haptics_ros.node_parameters import (
    Param, declare_parameters, report_bad_parameters,
    report_security_refusal, start_runtime)
from deformable_haptics_ros.rosbag2_format import (
    INFINITE_DURATION_NS, BagWriter, OfferedQos, TopicInfo)

NODE_NAME = 'recorder'
DISCOVERY_PERIOD_S = 0.1
"""How often the recorder looks for publishers of the topics it does not record yet [s]."""

# name -> (ROS type, ros_runtime.msgs class name, the QoS our nodes offer on it).
TOPIC_TYPES: Dict[str, Tuple[str, str, str]] = {
    contract.TOPIC_POSE: ('geometry_msgs/msg/PoseStamped', 'PoseStamped', 'QOS_SENSOR_DATA'),
    contract.TOPIC_PROXY: ('geometry_msgs/msg/PoseStamped', 'PoseStamped', 'QOS_SENSOR_DATA'),
    contract.TOPIC_FEEDBACK: ('geometry_msgs/msg/WrenchStamped', 'WrenchStamped',
                              'QOS_SENSOR_DATA'),
    contract.TOPIC_WRENCH: ('geometry_msgs/msg/WrenchStamped', 'WrenchStamped',
                            'QOS_SENSOR_DATA'),
    contract.TOPIC_BUTTONS: ('sensor_msgs/msg/Joy', 'Joy', 'QOS_SENSOR_DATA'),
    contract.TOPIC_COUPLING: ('std_msgs/msg/Float64', 'Float64', 'QOS_LATCHED'),
    'mesh/points': ('sensor_msgs/msg/PointCloud2', 'PointCloud2', 'QOS_SENSOR_DATA'),
    'mesh/topology': ('shape_msgs/msg/Mesh', 'Mesh', 'QOS_LATCHED'),
    'mesh/marker': ('visualization_msgs/msg/Marker', 'Marker', 'QOS_DEFAULT'),
    contract.TOPIC_TOOL_MARKERS: ('visualization_msgs/msg/MarkerArray', 'MarkerArray',
                                  'QOS_DEFAULT'),
    '/diagnostics': ('diagnostic_msgs/msg/DiagnosticArray', 'DiagnosticArray', 'QOS_DEFAULT'),
    '/tf_static': ('tf2_msgs/msg/TFMessage', 'TFMessage', 'QOS_LATCHED'),
    '/tf': ('tf2_msgs/msg/TFMessage', 'TFMessage', 'QOS_DEFAULT'),
}
"""The topics ``record`` knows: the contract's, the mesh topics, diagnostics and TF."""

DEFAULT_TOPICS = list(TOPIC_TYPES)

PARAMETERS = {
    'output_path': Param('', 'bag directory to create ("" = rosbag2_YYYY_MM_DD-HH_MM_SS)'),
    'topics': Param(DEFAULT_TOPICS, 'topics to record (relative to the namespace); each is '
                    'subscribed once a publisher appears'),
    'duration_s': Param(0.0, 'stop this long after the first message [s] (0 = until '
                        'Ctrl-C / SIGTERM)', lo=0.0, hi=1e7),
    'queue_depth': Param(1000, 'reader history per topic [messages]', lo=1, hi=100000),
}


def default_bag_name(now: Optional[float] = None) -> str:
    """rosbag2's default bag directory name, ``rosbag2_YYYY_MM_DD-HH_MM_SS`` (local time)."""
    return time.strftime('rosbag2_%Y_%m_%d-%H_%M_%S', time.localtime(now))


def _policy(value) -> str:
    name = getattr(value, 'name', str(value))
    return name.lower()


def _duration_ns(value) -> int:
    if value is None:
        return INFINITE_DURATION_NS
    if isinstance(value, (int, float)):          # the Cyclone backend: seconds
        return int(round(value * 1e9))
    ns = int(getattr(value, 'nanoseconds', 0))  # rclpy Duration
    return INFINITE_DURATION_NS if ns <= 0 else ns


def offered_qos(qos) -> OfferedQos:
    """An :class:`OfferedQos` from a QoS profile of either backend."""
    return OfferedQos(
        history=_policy(qos.history), depth=int(qos.depth),
        reliability=_policy(qos.reliability), durability=_policy(qos.durability),
        deadline_ns=_duration_ns(getattr(qos, 'deadline', None)),
        lifespan_ns=_duration_ns(getattr(qos, 'lifespan', getattr(qos, 'lifespan_sec', None))),
        liveliness=_policy(getattr(qos, 'liveliness', 'automatic')),
        liveliness_lease_duration_ns=_duration_ns(
            getattr(qos, 'liveliness_lease_duration', None)),
        avoid_ros_namespace_conventions=bool(
            getattr(qos, 'avoid_ros_namespace_conventions', False)))


def reader_qos(depth: int, *, reliable: bool, transient_local: bool):
    """A keep-last ``depth`` reader profile of the running backend."""
    reliability = (rt.QOS_DEFAULT if reliable else rt.QOS_SENSOR_DATA).reliability
    durability = (rt.QOS_LATCHED if transient_local else rt.QOS_DEFAULT).durability
    if dataclasses.is_dataclass(rt.QOS_DEFAULT):   # the Cyclone backend's frozen profile
        return dataclasses.replace(rt.QOS_DEFAULT, depth=depth, reliability=reliability,
                                   durability=durability)
    qos = copy.copy(rt.QOS_DEFAULT)                # an rclpy QoSProfile
    qos.depth, qos.reliability, qos.durability = depth, reliability, durability
    return qos


class Recorder(rt.Node):
    """The recording node; :meth:`close` finishes the bag.

    Raises (at construction):
        ValueError: an unknown topic or a bag directory that exists, naming the parameter.
    """

    def __init__(self, **node_kwargs):
        super().__init__(NODE_NAME, **node_kwargs)
        p = self.params = declare_parameters(self, PARAMETERS)
        unknown = [t for t in p['topics'] if t not in TOPIC_TYPES
                   and t.lstrip('/') not in TOPIC_TYPES and '/' + t not in TOPIC_TYPES]
        if unknown or not p['topics']:
            raise ValueError(f"parameter 'topics': {unknown or 'empty list'} not recordable; "
                             f"known topics: {', '.join(TOPIC_TYPES)}")
        self.wanted: Dict[str, Tuple[str, type, str]] = {}
        for name in dict.fromkeys(p['topics']):
            key = name if name in TOPIC_TYPES else (
                name.lstrip('/') if name.lstrip('/') in TOPIC_TYPES else '/' + name)
            type_name, class_name, qos_name = TOPIC_TYPES[key]
            cls = getattr(msgs, class_name, None)
            if cls is None:
                self.get_logger().warning(f'{name}: {type_name} is not available in this '
                                          'runtime; not recorded')
                continue
            self.wanted[self.resolve_topic_name(name)] = (type_name, cls, qos_name)
        path = p['output_path'] or default_bag_name()
        try:
            self.bag = BagWriter(path, ros_distro=os.environ.get('ROS_DISTRO') or 'jazzy')
        except (FileExistsError, OSError) as exc:
            raise ValueError(f"parameter 'output_path': {exc}") from None
        self.raw = rt.backend() == 'rclpy'
        self.duration_ns = int(round(p['duration_s'] * 1e9))
        self.done = False
        self._recording: Dict[str, object] = {}
        self._first_ns: Optional[int] = None
        try:
            self._discover()
        except BaseException:
            self.bag.close()
            raise
        self.create_timer(DISCOVERY_PERIOD_S, self._discover)
        self.get_logger().info(f'recording {len(self.wanted)} topics to {path}')

    # --- discovery ------------------------------------------------------------------------
    def _offers(self, topic: str, qos_name: str) -> Tuple[List[OfferedQos], str]:
        """(offered profiles, type hash) of the topic's publishers now ([] when none)."""
        info = getattr(self, 'get_publishers_info_by_topic', None)
        if info is not None:   # rclpy: what discovery says, as rosbag2 reads it
            endpoints = info(topic)
            hashes = [str(e.topic_type_hash) for e in endpoints
                      if getattr(e, 'topic_type_hash', None) is not None]
            return [offered_qos(e.qos_profile) for e in endpoints], (hashes[0] if hashes else '')
        count = self.count_publishers(topic)
        from ros_runtime.typehash import type_hash
        cls = self.wanted[topic][1]
        return [offered_qos(getattr(rt, qos_name))] * count, type_hash(cls)

    def _discover(self) -> None:
        for topic, (type_name, cls, qos_name) in self.wanted.items():
            if topic in self._recording:
                continue
            offered, type_hash_text = self._offers(topic, qos_name)
            if not offered:
                continue
            reliable = all(o.reliability == 'reliable' for o in offered)
            latched = all(o.durability == 'transient_local' for o in offered)
            self.bag.add_topic(TopicInfo(topic, type_name, offered, type_hash_text))
            qos = reader_qos(self.params['queue_depth'], reliable=reliable,
                             transient_local=latched)
            if self.raw:
                self._recording[topic] = self.create_subscription(
                    cls, topic, self._raw_callback(topic), qos, raw=True)
            else:
                self._recording[topic] = self.create_subscription(
                    cls, topic, self._decoded_callback(topic), qos)
            self.get_logger().info(f'subscribed to {topic} ({type_name})')
        if self._first_ns is not None and self.duration_ns and \
                time.time_ns() > self._first_ns + self.duration_ns:
            self.done = True

    # --- messages -------------------------------------------------------------------------
    def _raw_callback(self, topic: str):
        def on_message(data, info) -> None:
            sent = info.get('source_timestamp') if isinstance(info, dict) else None
            self._write(topic, data, sent)
        return on_message

    def _decoded_callback(self, topic: str):
        def on_message(msg) -> None:
            info = getattr(msg, 'sample_info', None)
            sent = getattr(info, 'source_timestamp', None)
            self._write(topic, msg.serialize(), sent)
        return on_message

    def _write(self, topic: str, data: bytes, sent_ns: Optional[int]) -> None:
        if self.done:
            return
        now = time.time_ns()
        if self._first_ns is None:
            self._first_ns = now
        elif self.duration_ns and now > self._first_ns + self.duration_ns:
            self.done = True
            return
        self.bag.write(topic, data, now, sent_ns if sent_ns else now)

    def close(self) -> None:
        """Close the bag (summary and metadata.yaml); log what it holds."""
        path, count = self.bag.close()
        counts = ', '.join(f'{t.name} {t.message_count}' for t in self.bag.topics.values())
        self.get_logger().info(f'bag {os.fspath(path)}: {count} messages ({counts or "none"})')


def main(args=None) -> int:
    """Entry point: record until Ctrl-C / SIGTERM or ``duration_s``. Returns the exit status."""
    if (status := start_runtime(NODE_NAME, args)) is not None:
        return status
    node, status = None, 0
    try:
        node = Recorder()
        while rt.ok() and not node.done:
            rt.spin_once(node, timeout_sec=0.1)
    except KeyboardInterrupt:
        pass
    except rt.SecurityError as exc:
        status = report_security_refusal(NODE_NAME, exc)
    except rt.PARAMETER_ERRORS as exc:
        status = report_bad_parameters(NODE_NAME, exc)
    finally:
        if node is not None:
            try:
                node.close()
            finally:
                node.destroy_node()
        rt.try_shutdown()
    return status


if __name__ == '__main__':
    sys.exit(main())
