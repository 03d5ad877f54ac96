"""rosbag2 MCAP bags as ROS 2 Jazzy's rosbag2 writes them: schemas, QoS text, metadata.yaml.

A bag is a directory ``<dir>/`` holding ``<name>_0.mcap`` (``name`` = the
directory's name) and ``metadata.yaml``:

- the MCAP file has profile ``ros2``; one schema per message type, named
  ``pkg/msg/Name``, encoding ``ros2msg``, whose data is the type's ``.msg`` text
  followed by every type it depends on, each after a line of 80 ``=`` and a
  line ``MSG: pkg/Name`` (:func:`ros2msg_definition`, the algorithm of
  rosbag2_cpp's ``LocalMessageDefinitionSource``: depth first, each message's
  dependencies in sorted order, each type once); one channel per topic
  (message encoding ``cdr``, metadata ``offered_qos_profiles`` (YAML text)
  and ``topic_type_hash`` (REP-2011 ``RIHS01_...``)); each message the
  serialized CDR bytes with ``log_time`` = receive time and ``publish_time`` =
  send time [ns since the epoch]; a metadata record ``rosbag2`` with
  ``ROS_DISTRO``; chunked, uncompressed;
- ``metadata.yaml`` is version 9 (Jazzy): ``rosbag2_bagfile_information`` with
  storage_identifier ``mcap``, duration, starting_time, message_count,
  topics_with_message_count (each topic's name, type, serialization_format,
  offered_qos_profiles as a list of profiles, type_description_hash,
  message_count), compression fields, relative_file_paths, files, custom_data
  and ros_distro.

The ``.msg`` texts come from this package (``interfaces/``, unmodified Jazzy
files), so recording needs no ROS install. Writing uses the ``mcap`` library
(:class:`BagWriter`); nothing here imports ROS.
"""
from __future__ import annotations

import dataclasses
import functools
import os
import pathlib
import re
from typing import Dict, List, Optional, Sequence, Tuple

import yaml

__all__ = ['BagWriter', 'METADATA_FILE', 'METADATA_VERSION', 'OfferedQos', 'TopicInfo',
           'INFINITE_DURATION_NS', 'bag_file_name', 'qos_profiles_text', 'ros2msg_definition']

METADATA_FILE = 'metadata.yaml'
METADATA_VERSION = 9
"""rosbag2 metadata version of ROS 2 Jazzy (QoS policies as names, profiles as a list)."""

INFINITE_DURATION_NS = 9223372036854775807
"""RMW_DURATION_INFINITE [ns]: written as sec 9223372036, nsec 854775807."""

CHUNK_SIZE_BYTES = 768 * 1024
"""MCAP chunk size [bytes] (the C++ McapWriterOptions default rosbag2 uses)."""

INTERFACES = pathlib.Path(__file__).resolve().parent / 'interfaces'
"""The shipped ``.msg`` files: ``interfaces/<pkg>/msg/<Name>.msg``."""

_SEPARATOR = '=' * 80 + '\n'
# rosbag2_cpp's MSG_FIELD_TYPE_REGEX: the type at the start of a line (before an array
# suffix and the field name).
_FIELD_TYPE = re.compile(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+')
_PRIMITIVES = frozenset({'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8',
                         'int16', 'uint16', 'int32', 'uint32', 'int64', 'uint64', 'string'})
_NAME = r'[a-zA-Z][a-zA-Z0-9_]*'
_TYPE_NAME = re.compile(rf'^({_NAME})/(?:({_NAME})/)?({_NAME})$')


def _msg_path(type_name: str) -> pathlib.Path:
    match = _TYPE_NAME.match(type_name)
    if match is None:
        raise ValueError(f'message type {type_name!r}: expected "pkg/msg/Name" or "pkg/Name"')
    pkg, kind, name = match.group(1), match.group(2) or 'msg', match.group(3)
    return INTERFACES / pkg / kind / f'{name}.msg'


@functools.lru_cache(maxsize=None)
def _msg_text(type_name: str) -> str:
    path = _msg_path(type_name)
    if not path.is_file():
        raise ValueError(f'no .msg definition of {type_name!r} in {INTERFACES} '
                         '(add the unmodified Jazzy file there to record this type)')
    return path.read_text(encoding='utf-8')


def _dependencies(text: str, package: str) -> List[str]:
    found = set()
    for match in _FIELD_TYPE.finditer(text):
        name = match.group(1)
        if name in _PRIMITIVES:
            continue
        found.add(name if '/' in name else f'{package}/{name}')
    return sorted(found)


@functools.lru_cache(maxsize=None)
def ros2msg_definition(type_name: str) -> str:
    """The ``ros2msg`` schema text of ``type_name`` (``'geometry_msgs/msg/PoseStamped'``).

    Raises:
        ValueError: a malformed type name, or a type (or one it uses) with no shipped
            ``.msg`` file.
    """
    seen = set()

    def append(name: str, depth: int) -> str:
        if depth <= 0:
            raise ValueError(f'{type_name}: definitions nest too deeply')
        text = _msg_text(name)
        out = text
        for dep in _dependencies(text, _TYPE_NAME.match(name).group(1)):
            if dep not in seen:
                seen.add(dep)
                out += '\n' + _SEPARATOR + f'MSG: {dep}\n' + append(dep, depth - 1)
        return out

    return append(type_name, 50)


@dataclasses.dataclass(frozen=True)
class OfferedQos:
    """One publisher's offered QoS, as rosbag2 records it.

    Attributes:
        history: ``'keep_last'``, ``'keep_all'`` or ``'unknown'``.
        depth: history depth (0 when unknown).
        reliability: ``'reliable'`` or ``'best_effort'``.
        durability: ``'volatile'`` or ``'transient_local'``.
        deadline_ns, lifespan_ns, liveliness_lease_duration_ns: [ns];
            :data:`INFINITE_DURATION_NS` for none.
        liveliness: ``'automatic'`` or ``'manual_by_topic'``.
    """

    history: str = 'keep_last'
    depth: int = 10
    reliability: str = 'reliable'
    durability: str = 'volatile'
    deadline_ns: int = INFINITE_DURATION_NS
    lifespan_ns: int = INFINITE_DURATION_NS
    liveliness: str = 'automatic'
    liveliness_lease_duration_ns: int = INFINITE_DURATION_NS
    avoid_ros_namespace_conventions: bool = False

    def as_dict(self) -> dict:
        """The profile as rosbag2's YAML (policy names, durations as sec / nsec)."""
        def duration(ns: int) -> dict:
            return {'sec': int(ns) // 1_000_000_000, 'nsec': int(ns) % 1_000_000_000}
        return {'history': self.history, 'depth': int(self.depth),
                'reliability': self.reliability, 'durability': self.durability,
                'deadline': duration(self.deadline_ns), 'lifespan': duration(self.lifespan_ns),
                'liveliness': self.liveliness,
                'liveliness_lease_duration': duration(self.liveliness_lease_duration_ns),
                'avoid_ros_namespace_conventions': bool(self.avoid_ros_namespace_conventions)}


def qos_profiles_text(profiles: Sequence[OfferedQos]) -> str:
    """The ``offered_qos_profiles`` channel metadata: the list of profiles as YAML text."""
    if not profiles:
        return ''
    return yaml.safe_dump([p.as_dict() for p in profiles], sort_keys=False,
                          default_flow_style=False).rstrip('\n')


@dataclasses.dataclass
class TopicInfo:
    """One recorded topic.

    Attributes:
        name: fully qualified topic name (``'/haptic/pose'``).
        type_name: ``'pkg/msg/Name'``.
        offered: the publishers' offered QoS profiles (one per publisher seen).
        type_hash: REP-2011 hash ``'RIHS01_...'`` ('' when unknown).
        message_count: messages written.
    """

    name: str
    type_name: str
    offered: List[OfferedQos]
    type_hash: str = ''
    message_count: int = 0
    channel_id: int = -1


def bag_file_name(bag_dir: os.PathLike) -> str:
    """The MCAP file name rosbag2 gives the first file of ``bag_dir``: ``<name>_0.mcap``."""
    return f'{pathlib.Path(bag_dir).name}_0.mcap'


class BagWriter:
    """Writes one rosbag2 bag directory (MCAP storage, metadata version 9).

    Args:
        bag_dir: the bag directory to create [path]; it must not exist (as rosbag2).
        ros_distro: written to ``metadata.yaml`` and the MCAP ``rosbag2`` record.

    Raises:
        FileExistsError: ``bag_dir`` exists.
        OSError: the directory or file cannot be created.
    """

    def __init__(self, bag_dir: os.PathLike, *, ros_distro: str = 'jazzy'):
        from mcap.writer import CompressionType, Writer   # the 'bag' extra
        self.bag_dir = pathlib.Path(bag_dir)
        if self.bag_dir.exists():
            raise FileExistsError(f'bag directory {os.fspath(self.bag_dir)!r} already exists: '
                                  'choose a new path (rosbag2 never writes into an old bag)')
        self.ros_distro = ros_distro
        self.bag_dir.mkdir(parents=True)
        self.file_name = bag_file_name(self.bag_dir)
        self._stream = open(self.bag_dir / self.file_name, 'wb')
        self._writer = Writer(self._stream, chunk_size=CHUNK_SIZE_BYTES,
                              compression=CompressionType.NONE)
        self._writer.start(profile='ros2', library='deformable_haptics record (mcap-python)')
        self._writer.add_metadata('rosbag2', {'ROS_DISTRO': ros_distro})
        self._schemas: Dict[str, int] = {}
        self.topics: Dict[str, TopicInfo] = {}
        self.first_ns: Optional[int] = None
        self.last_ns: Optional[int] = None
        self.closed = False

    def add_topic(self, topic: TopicInfo) -> None:
        """Register a topic (its schema once per type, its channel).

        Raises:
            ValueError: the topic is already registered, or its type has no definition.
        """
        if topic.name in self.topics:
            raise ValueError(f'topic {topic.name!r} is already in the bag')
        schema_id = self._schemas.get(topic.type_name)
        if schema_id is None:
            schema_id = self._writer.register_schema(
                name=topic.type_name, encoding='ros2msg',
                data=ros2msg_definition(topic.type_name).encode('utf-8'))
            self._schemas[topic.type_name] = schema_id
        topic.channel_id = self._writer.register_channel(
            topic=topic.name, message_encoding='cdr', schema_id=schema_id,
            metadata={'offered_qos_profiles': qos_profiles_text(topic.offered),
                      'topic_type_hash': topic.type_hash})
        self.topics[topic.name] = topic

    def write(self, topic_name: str, data: bytes, log_time_ns: int,
              publish_time_ns: Optional[int] = None) -> None:
        """Append one serialized message (CDR with its 4-byte header) of a registered topic.

        Args:
            topic_name: a topic given to :meth:`add_topic`.
            data: the serialized message.
            log_time_ns: receive time [ns since the epoch].
            publish_time_ns: send time [ns]; None: the receive time.
        """
        topic = self.topics[topic_name]
        log_time_ns = int(log_time_ns)
        self._writer.add_message(
            channel_id=topic.channel_id, log_time=log_time_ns, data=bytes(data),
            publish_time=log_time_ns if publish_time_ns is None else int(publish_time_ns),
            sequence=0)
        topic.message_count += 1
        if self.first_ns is None or log_time_ns < self.first_ns:
            self.first_ns = log_time_ns
        if self.last_ns is None or log_time_ns > self.last_ns:
            self.last_ns = log_time_ns

    @property
    def message_count(self) -> int:
        """Messages written so far."""
        return sum(t.message_count for t in self.topics.values())

    def metadata(self) -> dict:
        """The ``metadata.yaml`` document (``{'rosbag2_bagfile_information': {...}}``)."""
        start = self.first_ns or 0
        duration = 0 if self.first_ns is None else self.last_ns - self.first_ns
        count = self.message_count
        topics = [{'topic_metadata': {
            'name': t.name, 'type': t.type_name, 'serialization_format': 'cdr',
            'offered_qos_profiles': [p.as_dict() for p in t.offered],
            'type_description_hash': t.type_hash}, 'message_count': t.message_count}
            for t in self.topics.values()]
        return {'rosbag2_bagfile_information': {
            'version': METADATA_VERSION,
            'storage_identifier': 'mcap',
            'duration': {'nanoseconds': duration},
            'starting_time': {'nanoseconds_since_epoch': start},
            'message_count': count,
            'topics_with_message_count': topics,
            'compression_format': '',
            'compression_mode': '',
            'relative_file_paths': [self.file_name],
            'files': [{'path': self.file_name,
                       'starting_time': {'nanoseconds_since_epoch': start},
                       'duration': {'nanoseconds': duration},
                       'message_count': count}],
            'custom_data': None,
            'ros_distro': self.ros_distro,
        }}

    def close(self) -> Tuple[pathlib.Path, int]:
        """Finish the MCAP file (summary, statistics) and write ``metadata.yaml``.

        Returns:
            (bag directory, messages written). A second call does nothing.
        """
        if not self.closed:
            self.closed = True
            try:
                self._writer.finish()
            finally:
                self._stream.close()
            text = yaml.safe_dump(self.metadata(), sort_keys=False, default_flow_style=False)
            tmp = self.bag_dir / (METADATA_FILE + '.tmp')
            tmp.write_text(text, encoding='utf-8')
            tmp.replace(self.bag_dir / METADATA_FILE)
        return self.bag_dir, self.message_count
