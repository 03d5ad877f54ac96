"""Recording runs as rosbag2 MCAP bags, and reading a bag's poses back for the mock replay.

The bags are checked with two readers this package does not write: ``rosbags``
(a rosbag2 implementation: metadata.yaml, MCAP, its own CDR codec and Jazzy
type store) and the ``mcap`` reader with ``mcap-ros2-support``'s decoder built
from the bag's own schemas. ``ros2 bag`` (rosbag2) is not part of the Jazzy
build here, so it is not run. The schema text follows rosbag2_cpp's
LocalMessageDefinitionSource; each section is checked against the Jazzy .msg
files in test/data/ros2_jazzy_interfaces.

The in-process recorder test runs on the backend in use: the Cyclone DDS runtime
under ``make test``, rclpy (``raw=True`` subscriptions) under ``make test-ros``.
"""
import signal
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

import ros_runtime as rt
from ros_runtime.msgs import Float64, PoseStamped
from ros_runtime.typehash import type_hash

from deformable_haptics_ros import bridge_parameters, record, rosbag2_format as fmt
from deformable_haptics_ros.bag_replay import load_pose_trajectory, read_poses
from deformable_haptics_ros.rosbag2_format import BagWriter, OfferedQos, TopicInfo
from haptic_bridge.mock import MockDevice, ReplayTrajectory, ScenarioConfig
from repo_paths import INTERFACES

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
SEPARATOR = '=' * 80


# --- schemas ------------------------------------------------------------------------------

def _sections(text):
    """[(type name or None for the top level, text)] of a ros2msg schema."""
    parts = text.split('\n' + SEPARATOR + '\n')
    out = [(None, parts[0])]
    for part in parts[1:]:
        head, _, body = part.partition('\n')
        assert head.startswith('MSG: ')
        out.append((head[len('MSG: '):], body))
    return out


def test_schema_follows_rosbag2_order_and_jazzy_texts():
    """PoseStamped: its text, then depth first, each message's dependencies sorted by name."""
    sections = _sections(fmt.ros2msg_definition('geometry_msgs/msg/PoseStamped'))
    assert [name for name, _ in sections] == [
        None, 'geometry_msgs/Pose', 'geometry_msgs/Point', 'geometry_msgs/Quaternion',
        'std_msgs/Header', 'builtin_interfaces/Time']
    assert sections[0][1] == (INTERFACES / 'geometry_msgs/msg/PoseStamped.msg').read_text()
    for name, body in sections[1:]:
        pkg, msg = name.split('/')
        assert body == (INTERFACES / pkg / 'msg' / f'{msg}.msg').read_text(), name


@pytest.mark.parametrize('type_name', sorted({t for t, _, _ in record.TOPIC_TYPES.values()}))
def test_every_recordable_type_has_a_schema_mcap_can_decode_with(type_name):
    text = fmt.ros2msg_definition(type_name)
    names = [name for name, _ in _sections(text)[1:]]
    assert len(names) == len(set(names)), 'a dependency appears twice'
    for name, body in _sections(text)[1:]:
        pkg, msg = name.split('/')
        shipped = fmt.INTERFACES / pkg / 'msg' / f'{msg}.msg'
        reference = INTERFACES / pkg / 'msg' / f'{msg}.msg'
        if reference.exists():        # tf2_msgs is shipped but not in test/data
            assert shipped.read_bytes() == reference.read_bytes(), name
    from mcap_ros2._dynamic import generate_dynamic
    assert type_name.replace('/msg/', '/') in {k.replace('/msg/', '/') for k in
                                              generate_dynamic(type_name, text)}


def test_unknown_type_is_refused_naming_what_to_add():
    with pytest.raises(ValueError, match=r'no \.msg definition of .*Nope'):
        fmt.ros2msg_definition('geometry_msgs/msg/Nope')
    with pytest.raises(ValueError, match='expected "pkg/msg/Name"'):
        fmt.ros2msg_definition('not a type')


# --- writer and metadata.yaml -----------------------------------------------------------------

def _pose(stamp_ns, x, frame='haptic_base'):
    msg = PoseStamped()
    msg.header.frame_id = frame
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(stamp_ns), 1_000_000_000)
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = x
    msg.pose.orientation.w = 1.0
    return msg


def _cdr(msg):
    """The CDR bytes of a message of the backend in use."""
    if hasattr(msg, 'serialize'):
        return msg.serialize()
    from rclpy.serialization import serialize_message   # under rclpy only
    return serialize_message(msg)


T0 = 1_700_000_000_000_000_000
SENSOR = OfferedQos(depth=5, reliability='best_effort')
LATCHED = OfferedQos(depth=1, durability='transient_local')


def _write_bag(path, poses=((0, (0.0, 0.0, 0.06)), (1_000_000, (0.0, 0.0, 0.059)),
                            (2_000_000, (0.0, 0.0, 0.058)))):
    writer = BagWriter(path)
    writer.add_topic(TopicInfo('/haptic/pose', 'geometry_msgs/msg/PoseStamped', [SENSOR],
                               type_hash(_idl('PoseStamped'))))
    writer.add_topic(TopicInfo('/haptic/coupling', 'std_msgs/msg/Float64', [LATCHED, LATCHED],
                               type_hash(_idl('Float64'))))
    coupling = Float64()
    coupling.data = 200.0
    writer.write('/haptic/coupling', _cdr(coupling), T0 - 5_000, T0 - 6_000)
    for dt, x in poses:
        writer.write('/haptic/pose', _cdr(_pose(T0 + dt, x)), T0 + dt + 300, T0 + dt + 100)
    return writer


def _idl(name):
    from ros_runtime import _idl_msgs
    return getattr(_idl_msgs, name)


def test_metadata_yaml_has_the_jazzy_fields(tmp_path):
    bag = tmp_path / 'run1'
    _write_bag(bag).close()
    assert sorted(p.name for p in bag.iterdir()) == ['metadata.yaml', 'run1_0.mcap']
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['version'] == 9
    assert info['storage_identifier'] == 'mcap'
    assert info['relative_file_paths'] == ['run1_0.mcap']
    assert info['message_count'] == 4
    assert info['starting_time'] == {'nanoseconds_since_epoch': T0 - 5_000}
    assert info['duration'] == {'nanoseconds': 2_000_300 + 5_000}
    assert info['files'] == [{'path': 'run1_0.mcap',
                              'starting_time': {'nanoseconds_since_epoch': T0 - 5_000},
                              'duration': {'nanoseconds': 2_005_300}, 'message_count': 4}]
    assert (info['compression_format'], info['compression_mode']) == ('', '')
    assert info['ros_distro'] == 'jazzy' and info['custom_data'] is None
    topics = {t['topic_metadata']['name']: t for t in info['topics_with_message_count']}
    assert {n: t['message_count'] for n, t in topics.items()} == {
        '/haptic/pose': 3, '/haptic/coupling': 1}
    pose = topics['/haptic/pose']['topic_metadata']
    assert pose['type'] == 'geometry_msgs/msg/PoseStamped'
    assert pose['serialization_format'] == 'cdr'
    assert pose['type_description_hash'] == type_hash(_idl('PoseStamped'))
    assert pose['type_description_hash'].startswith('RIHS01_')
    assert pose['offered_qos_profiles'] == [{
        'history': 'keep_last', 'depth': 5, 'reliability': 'best_effort',
        'durability': 'volatile', 'deadline': {'sec': 9223372036, 'nsec': 854775807},
        'lifespan': {'sec': 9223372036, 'nsec': 854775807}, 'liveliness': 'automatic',
        'liveliness_lease_duration': {'sec': 9223372036, 'nsec': 854775807},
        'avoid_ros_namespace_conventions': False}]
    coupling = topics['/haptic/coupling']['topic_metadata']['offered_qos_profiles']
    assert [(q['durability'], q['depth']) for q in coupling] == [('transient_local', 1)] * 2


def test_rosbags_and_mcap_read_the_bag_as_written(tmp_path):
    bag = tmp_path / 'run2'
    _write_bag(bag).close()
    with Reader(bag) as reader:
        assert {c.topic: (c.msgtype, c.msgcount) for c in reader.connections} == {
            '/haptic/pose': ('geometry_msgs/msg/PoseStamped', 3),
            '/haptic/coupling': ('std_msgs/msg/Float64', 1)}
        qos = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
        assert [q.depth for q in qos['/haptic/pose']] == [5]
        seen = []
        for conn, log_ns, raw in reader.messages():
            msg = TYPESTORE.deserialize_cdr(raw, conn.msgtype)
            assert bytes(TYPESTORE.serialize_cdr(msg, conn.msgtype)) == bytes(raw)
            seen.append((conn.topic, log_ns, msg))
    assert [t for t, _, _ in seen] == ['/haptic/coupling'] + ['/haptic/pose'] * 3
    assert seen[0][2].data == 200.0
    assert [m.pose.position.z for _, _, m in seen[1:]] == [0.06, 0.059, 0.058]
    assert [log for _, log, _ in seen[1:]] == [T0 + 300, T0 + 1_000_300, T0 + 2_000_300]
    with open(bag / 'run2_0.mcap', 'rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == 'ros2'
        summary = reader.get_summary()
        assert {s.name: s.encoding for s in summary.schemas.values()} == {
            'geometry_msgs/msg/PoseStamped': 'ros2msg', 'std_msgs/msg/Float64': 'ros2msg'}
        for channel in summary.channels.values():
            assert channel.message_encoding == 'cdr'
            assert channel.metadata['topic_type_hash'].startswith('RIHS01_')
            assert yaml.safe_load(channel.metadata['offered_qos_profiles'])[0]['liveliness'] \
                == 'automatic'
        times = [(m.log_time, m.publish_time) for _, _, m, _ in
                 reader.iter_decoded_messages(topics=['/haptic/pose'])]
        assert times[0] == (T0 + 300, T0 + 100)
        assert [r.metadata for r in reader.iter_metadata()] == [{'ROS_DISTRO': 'jazzy'}]


def test_writer_refuses_an_existing_directory(tmp_path):
    with pytest.raises(FileExistsError, match='already exists'):
        BagWriter(tmp_path)


def test_codec_reencodes_received_bytes_identically():
    """What the Cyclone recorder relies on: decode then encode gives the bytes received."""
    from ros_runtime import _idl_msgs
    from ros_runtime._codec import deserialize
    for topic, (type_name, class_name, _) in record.TOPIC_TYPES.items():
        cls = getattr(_idl_msgs, class_name, None)
        if cls is None:
            continue
        msg = cls()
        if class_name == 'PoseStamped':
            msg.header.frame_id = 'haptic_base'
            msg.header.stamp.sec, msg.header.stamp.nanosec = 1_700_000_000, 123
            msg.pose.position.x, msg.pose.orientation.w = -0.2, 1.0
        data = msg.serialize()
        assert deserialize(cls, data).serialize() == data, topic
        assert bytes(TYPESTORE.serialize_cdr(TYPESTORE.deserialize_cdr(data, type_name),
                                             type_name)) == data, topic


# --- replay: bag -> trajectory -> mock device ---------------------------------------------------

def test_bag_poses_become_the_mock_replay(tmp_path):
    bag = tmp_path / 'run3'
    _write_bag(bag).close()
    stamps, positions, frame = read_poses(bag)
    assert frame == 'haptic_base'
    assert list(stamps - T0) == [0, 1_000_000, 2_000_000]
    trajectory = load_pose_trajectory(bag, frame_id='haptic_base')
    assert np.allclose(trajectory.time_s, [0.0, 0.001, 0.002])
    assert np.array_equal(trajectory.position_m[:, 2], [0.06, 0.059, 0.058])
    now = [0.0]
    device = MockDevice(ScenarioConfig(kind='replay', replay=trajectory), clock=lambda: now[0])
    device.start()
    now[0] = 0.0015
    sample = device.read()
    assert sample.position[2] == pytest.approx(0.0585)
    device.stop()
    # The same file given as one .mcap, without its directory's metadata.
    assert np.array_equal(load_pose_trajectory(bag / 'run3_0.mcap').position_m,
                          trajectory.position_m)


def test_bridge_parameter_reads_the_bag(tmp_path):
    bag = tmp_path / 'run4'
    _write_bag(bag).close()
    p = {name: spec.default for name, spec in bridge_parameters.PARAMETERS.items()}
    p.update({'mock.scenario': 'replay', 'mock.replay_bag': str(bag),
              'device_frame': 'haptic_base'})
    spec = bridge_parameters.device_spec(p)
    assert np.array_equal(spec.scenario.replay.position_m[:, 2], [0.06, 0.059, 0.058])
    p['mock.scenario'] = 'hold'
    with pytest.raises(ValueError, match=r"'mock\.\*'.*set it to \"replay\""):
        bridge_parameters.device_spec(p)
    p.update({'mock.scenario': 'replay', 'mock.replay_bag': str(tmp_path / 'missing')})
    with pytest.raises(ValueError, match=r"parameter 'mock\.replay_bag': bag .*missing.* does "
                                         'not exist'):
        bridge_parameters.device_spec(p)


def _replay_error(path, **kwargs):
    with pytest.raises(ValueError) as info:
        load_pose_trajectory(path, **kwargs)
    text = str(info.value)
    assert '\n' not in text
    return text


def test_missing_or_corrupt_bags_are_refused_clearly(tmp_path):
    good = tmp_path / 'good'
    _write_bag(good).close()
    data = (good / 'good_0.mcap').read_bytes()
    assert 'does not exist' in _replay_error(tmp_path / 'nothing')
    (tmp_path / 'empty').mkdir()
    assert 'not a rosbag2 bag' in _replay_error(tmp_path / 'empty')
    assert 'bag path is empty' in _replay_error('')

    def bag_with(name, mcap_bytes=None, metadata=None):
        path = tmp_path / name
        path.mkdir()
        meta = (good / 'metadata.yaml').read_text().replace('good_0.mcap', f'{name}_0.mcap')
        (path / 'metadata.yaml').write_text(meta if metadata is None else metadata)
        if mcap_bytes is not None:
            (path / f'{name}_0.mcap').write_bytes(mcap_bytes)
        return path

    assert 'not a readable MCAP file (InvalidMagic' in _replay_error(
        bag_with('garbage', b'not an mcap file at all' * 10))
    assert 'not a readable MCAP file' in _replay_error(
        bag_with('truncated', data[:len(data) // 2]))
    assert 'names' in _replay_error(bag_with('nofile'))
    assert 'metadata.yaml is not rosbag2 metadata' in _replay_error(
        bag_with('badyaml', data, metadata='{{{ not yaml'))
    sqlite = (good / 'metadata.yaml').read_text().replace('storage_identifier: mcap',
                                                          'storage_identifier: sqlite3')
    assert "storage is 'sqlite3'" in _replay_error(bag_with('sqlite', data, metadata=sqlite))
    one = tmp_path / 'one'
    _write_bag(one, poses=((0, (0.0, 0.0, 0.06)),)).close()
    assert 'holds 1 haptic/pose messages; a replay needs at least 2' in _replay_error(one)
    assert "not the device frame 'base'" in _replay_error(good, frame_id='base')
    nopose = tmp_path / 'nopose'
    writer = BagWriter(nopose)
    writer.add_topic(TopicInfo('/haptic/coupling', 'std_msgs/msg/Float64', [LATCHED]))
    writer.close()
    assert 'needs exactly one geometry_msgs/msg/PoseStamped topic' in _replay_error(nopose)


def test_replay_trajectory_given_directly_is_checked():
    with pytest.raises(ValueError, match='strictly increase'):
        ReplayTrajectory(time_s=[0.0, 0.0], position_m=np.zeros((2, 3)))
    with pytest.raises(ValueError, match=r'shape \(2, 3\)'):
        ReplayTrajectory(time_s=[0.0, 1.0], position_m=np.zeros((3, 3)))
    with pytest.raises(ValueError, match='NaN'):
        ReplayTrajectory(time_s=[0.0, 1.0], position_m=[[0, 0, 0], [0, np.nan, 0]])
    ok = ReplayTrajectory(time_s=[0.0, 1.0], position_m=np.zeros((2, 3)))
    with pytest.raises(ValueError, match='not both'):
        ScenarioConfig(kind='replay', replay=ok, replay_path='x.csv')


# --- the recorder node, in this process ---------------------------------------------------------

def _spin(nodes, predicate, timeout_s=30.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not predicate():
        for node in nodes:
            rt.spin_once(node, timeout_sec=0.005)
    return predicate()


def test_recorder_node_records_what_it_receives(ros_domain, tmp_path):
    bag = tmp_path / 'live'
    rt.init(args=['test', '--ros-args', '-p', f'output_path:={bag}',
                  '-p', "topics:=['haptic/pose', 'haptic/coupling', 'mesh/marker']"])
    try:
        talker = rt.Node('record_test_talker')
        poses = talker.create_publisher(PoseStamped, 'haptic/pose', rt.QOS_SENSOR_DATA)
        coupling = talker.create_publisher(Float64, 'haptic/coupling', rt.QOS_LATCHED)
        k = Float64()
        k.data = 321.0
        coupling.publish(k)             # before the recorder exists: latched
        recorder = record.Recorder()
        assert _spin([recorder, talker], lambda: len(recorder.bag.topics) == 2
                     and poses.get_subscription_count() >= 1
                     and coupling.get_subscription_count() >= 1)
        sent = [_pose(time.time_ns() + i, (0.001 * i, 0.0, 0.06)) for i in range(50)]
        for msg in sent:
            poses.publish(msg)
            rt.spin_once(recorder, timeout_sec=0.001)
        assert _spin([recorder, talker], lambda: recorder.bag.topics['/haptic/pose']
                     .message_count >= 50 and recorder.bag.topics['/haptic/coupling']
                     .message_count >= 1)
        recorder.close()
        recorder.destroy_node()
        talker.destroy_node()
    finally:
        rt.try_shutdown()
    with Reader(bag) as reader:
        # mesh/marker had no publisher: no channel.
        assert {c.topic: c.msgcount for c in reader.connections} == {
            '/haptic/pose': 50, '/haptic/coupling': 1}
        got = [(conn.topic, raw) for conn, _, raw in reader.messages()]
    raw_poses = [raw for topic, raw in got if topic == '/haptic/pose']
    assert raw_poses == [_cdr(m) for m in sent]
    values = [TYPESTORE.deserialize_cdr(raw, 'std_msgs/msg/Float64').data
              for topic, raw in got if topic == '/haptic/coupling']
    assert values == [321.0]


def test_recorder_refuses_unknown_topics_and_an_existing_bag(ros_domain, tmp_path):
    rt.init(args=['test', '--ros-args', '-p', f'output_path:={tmp_path}',
                  '-p', "topics:=['haptic/nope']"])
    try:
        with pytest.raises(ValueError, match=r"parameter 'topics': \['haptic/nope'\]"):
            record.Recorder()
    finally:
        rt.try_shutdown()
    rt.init(args=['test', '--ros-args', '-p', f'output_path:={tmp_path}'])
    try:
        with pytest.raises(ValueError, match=r"parameter 'output_path': .*already exists"):
            record.Recorder()
    finally:
        rt.try_shutdown()


def test_default_bag_name_is_rosbag2s():
    assert record.default_bag_name(0.0).startswith('rosbag2_19')
    assert len(record.default_bag_name()) == len('rosbag2_2026_01_01-00_00_00')


def test_bag_dir_name_gives_the_file_name():
    assert fmt.bag_file_name(Path('/x/run7')) == 'run7_0.mcap'


@pytest.mark.slow
@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_record_process_closes_its_bag_when_stopped(spawn_node, tmp_path, sig):
    bag, log = tmp_path / 'stopped', tmp_path / 'record.log'
    proc = spawn_node('deformable_haptics_ros.record', log, '-p', f'output_path:={bag}')
    deadline = time.monotonic() + 60.0
    while 'recording' not in log.read_text() and time.monotonic() < deadline:
        assert proc.poll() is None, log.read_text()
        time.sleep(0.1)
    proc.send_signal(sig)
    assert proc.wait(timeout=30) == 0, log.read_text()
    assert 'bag ' in log.read_text()
    with Reader(bag) as reader:          # summary and metadata.yaml were written
        assert reader.message_count == 0


def test_record_process_with_a_bad_parameter_exits_2(spawn_node, tmp_path):
    log = tmp_path / 'record.log'
    proc = spawn_node('deformable_haptics_ros.record', log, '-p', f'output_path:={tmp_path}')
    assert proc.wait(timeout=60) == 2
    assert "recorder: parameter 'output_path':" in log.read_text()
    assert 'already exists' in log.read_text()
