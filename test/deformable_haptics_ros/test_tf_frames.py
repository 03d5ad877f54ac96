"""The simulator's TF (tf_frames.py): /tf_static, /tf, the transform taken from TF, markers.

The node runs in this process on the backend ``make test`` has (Cyclone DDS without
a sourced ROS 2); a second node of the test reads what it publishes the way a TF
listener does (/tf_static: transient-local, reliable, joining after the publish).
The same /tf_static check against a real rclpy subscriber, with the simulator on
either backend, is test_tf_frames_rclpy.py.
"""
import time

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import ros_runtime as rt
from ros_runtime.msgs import MarkerArray, PoseStamped, TFMessage, Time, TransformStamped

from deformable_haptics_ros import contract
from deformable_haptics_ros import conversions as conv
from deformable_haptics_ros.simulator_node import SimulatorNode
from deformable_haptics_ros.tf_frames import (StaticTransforms, TOPIC_TF, TOPIC_TF_STATIC,
                                              transform_to_ros)

SMALL = ('-p', 'subdivisions:=2', '-p', 'rate_hz:=100.0')
WAIT_S = 30.0                    # discovery and a first step on a loaded 2-core machine
STATIC_QOS = rt.QOS_LATCHED      # keep-last 1, reliable, transient-local: tf2_ros's static QoS


@pytest.fixture
def ros_env(ros_domain):
    yield
    rt.try_shutdown()


@pytest.fixture
def nodes(ros_env):
    """make(*ros_args) -> (simulator, a test node); both destroyed afterwards."""
    made = []

    def make(*ros_args):
        rt.init(args=['simulator', '--ros-args', *SMALL, *ros_args])
        sim = SimulatorNode()
        peer = rt.Node('tf_peer')
        made.extend([sim, peer])
        return sim, peer
    yield make
    for node in made:
        node.destroy_node()


def _spin_until(done, *nodes, timeout_s=WAIT_S, each=None):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if each is not None:
            each()
        for node in nodes:
            rt.spin_once(node, timeout_sec=0.005)
        if done():
            return True
    return False


def _transforms(messages):
    return {(t.header.frame_id, t.child_frame_id): t for m in messages for t in m.transforms}


def _vector(v):
    return np.array([v.x, v.y, v.z])


def _quat(q):
    return np.array([q.x, q.y, q.z, q.w])


# --- the static tree, without DDS ---------------------------------------------------------

def _ts(parent, child, t, q):
    return transform_to_ros(TransformStamped(), parent, child, t, q, Time(sec=1))


def _message(*transforms):
    msg = TFMessage()
    msg.transforms = list(transforms)
    return msg


def _matrix(t, q):
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = Rotation.from_quat(q).as_matrix(), t
    return m


def test_lookup_composes_a_chain_and_a_common_ancestor():
    q_rack = Rotation.from_euler('z', 30, degrees=True).as_quat()
    q_dev = Rotation.from_euler('x', -45, degrees=True).as_quat()
    q_cam = Rotation.from_euler('y', 10, degrees=True).as_quat()
    tree = StaticTransforms()
    assert tree.add(_message(_ts('world', 'rack', (1.0, 0.0, 0.5), q_rack),
                             _ts('rack', 'haptic_base', (0.0, 0.2, 0.1), q_dev),
                             _ts('world', 'camera', (0.0, -1.0, 2.0), q_cam))) == 3
    expected = _matrix((1.0, 0.0, 0.5), q_rack) @ _matrix((0.0, 0.2, 0.1), q_dev)
    t, q = tree.lookup('world', 'haptic_base')
    np.testing.assert_allclose(_matrix(t, q), expected, atol=1e-12)
    # camera <- haptic_base goes up to world and down again.
    t, q = tree.lookup('camera', 'haptic_base')
    np.testing.assert_allclose(_matrix(t, q),
                               np.linalg.inv(_matrix((0.0, -1.0, 2.0), q_cam)) @ expected,
                               atol=1e-12)
    # The identity for a frame in itself, None for a frame nobody connected.
    t, q = tree.lookup('/world', 'world')
    np.testing.assert_allclose(_matrix(t, q), np.eye(4), atol=1e-12)
    assert tree.lookup('world', 'elsewhere') is None


def test_degenerate_and_looping_transforms_do_not_break_the_lookup():
    tree = StaticTransforms()
    zero = TransformStamped()        # all-zero quaternion: no rotation at all
    zero.header.frame_id, zero.child_frame_id = 'world', 'bad'
    zero.transform.rotation.w = 0.0
    same = _ts('a', 'a', (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
    assert tree.add(_message(zero, same)) == 0
    tree.add(_message(_ts('a', 'b', (1.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)),
                      _ts('b', 'a', (1.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))))
    assert tree.lookup('world', 'a') is None         # a loop, and no way to world
    t, _ = tree.lookup('b', 'a')
    np.testing.assert_allclose(t, (1.0, 0.0, 0.0))


# --- the node on DDS ---------------------------------------------------------------------

ROTATION = [0.0, 0.0, 1.0, 1.0]          # 90 degrees about z, not normalised


@pytest.mark.parametrize('frames', [('world', 'haptic_base'), ('map', 'omni_base')])
def test_tf_static_carries_the_device_to_scene_transform(nodes, frames):
    scene_frame, device_frame = frames
    sim, peer = nodes('-p', 'device_to_scene.translation:=[0.1, -0.2, 0.3]',
                      '-p', f'device_to_scene.rotation_xyzw:={ROTATION}',
                      '-p', f'scene_frame:={scene_frame}', '-p', f'device_frame:={device_frame}')
    for _ in range(20):              # the simulator publishes before anyone listens
        rt.spin_once(sim, timeout_sec=0.005)
    heard = []
    peer.create_subscription(TFMessage, TOPIC_TF_STATIC, heard.append, STATIC_QOS)
    assert _spin_until(lambda: heard, sim, peer), 'no /tf_static for a late joiner'
    found = _transforms(heard)
    assert list(found) == [(scene_frame, device_frame)]
    ts = found[(scene_frame, device_frame)]
    np.testing.assert_allclose(_vector(ts.transform.translation), (0.1, -0.2, 0.3))
    np.testing.assert_allclose(_quat(ts.transform.rotation),
                               np.array(ROTATION) / np.sqrt(2.0), atol=1e-12)
    assert ts.header.stamp.sec > 0
    # It is the transform the step uses: a device point maps to the same scene point.
    p_device = np.array([0.01, 0.02, 0.03])
    via_tf = Rotation.from_quat(_quat(ts.transform.rotation)).apply(p_device) + \
        _vector(ts.transform.translation)
    np.testing.assert_allclose(via_tf, sim.scene.transform.point_to_scene(p_device),
                               atol=1e-12)


def test_tf_static_follows_a_live_device_to_scene_set(nodes):
    sim, peer = nodes()
    heard = []
    peer.create_subscription(TFMessage, TOPIC_TF_STATIC, heard.append, STATIC_QOS)
    assert _spin_until(lambda: heard, sim, peer)
    result = sim.set_parameters([rt.Parameter('device_to_scene.translation',
                                              value=[0.0, 0.0, -0.25])])
    assert result[0].successful
    assert _spin_until(lambda: len(heard) >= 2, sim, peer)
    ts = _transforms(heard[-1:])[('world', 'haptic_base')]
    np.testing.assert_allclose(_vector(ts.transform.translation), (0.0, 0.0, -0.25))


def _pose_publisher(peer, position):
    pub = peer.create_publisher(PoseStamped, contract.TOPIC_POSE, rt.QOS_SENSOR_DATA)

    def send():
        msg = PoseStamped()
        msg.header.frame_id = 'haptic_base'
        msg.header.stamp = peer.get_clock().now().to_msg()
        pub.publish(conv.pose_to_ros(msg, position))
    return send


def test_transform_from_tf_static_holds_the_tool_until_it_arrives(nodes, capfd):
    sim, peer = nodes('-p', 'tf.device_frame_from_tf:=true', '-p', 'tf.wait_s:=0.3',
                      '-p', 'device_to_scene.scale:=2.0')
    assert sim.frames.pub_static is None          # the robot stack owns world -> haptic_base
    replies = []
    peer.create_subscription(PoseStamped, contract.TOPIC_PROXY, replies.append,
                             rt.QOS_SENSOR_DATA)
    send = _pose_publisher(peer, (0.0, 0.0, 0.01))
    # No transform yet: poses are held, nothing is answered, and after tf.wait_s an error
    # names the frames and the fix.
    _spin_until(lambda: False, sim, peer, timeout_s=2.0, each=send)
    assert not replies and sim.frames.held_steps > 0
    assert 'waiting for world -> haptic_base' in sim.frames.describe()['device_transform_source']
    err = capfd.readouterr().err
    assert 'no world -> haptic_base on /tf_static after' in err, err[-2000:]
    assert 'tf.device_frame_from_tf:=false' in err
    # A robot stack's static chain world -> rack -> haptic_base, sent with tf2_ros's QoS.
    q_rack = Rotation.from_euler('z', 90, degrees=True).as_quat()
    q_dev = Rotation.from_euler('x', 180, degrees=True).as_quat()
    static = peer.create_publisher(TFMessage, TOPIC_TF_STATIC, STATIC_QOS)
    static.publish(_message(_ts('world', 'rack', (0.0, 0.0, 0.2), q_rack),
                            _ts('rack', 'haptic_base', (0.1, 0.0, 0.0), q_dev)))
    assert _spin_until(lambda: sim.frames.ready, sim, peer, each=send)
    expected = _matrix((0.0, 0.0, 0.2), q_rack) @ _matrix((0.1, 0.0, 0.0), q_dev)
    transform = sim.scene.transform
    np.testing.assert_allclose(transform.translation, expected[:3, 3], atol=1e-12)
    np.testing.assert_allclose(transform.rotation, expected[:3, :3], atol=1e-12)
    assert transform.scale == 2.0                   # the scale stays the parameter's
    # Now the tool moves again: poses are answered.
    assert _spin_until(lambda: replies, sim, peer, each=send)
    # A live set of the translation parameter does not override TF's transform.
    assert sim.set_parameters([rt.Parameter('device_to_scene.translation',
                                            value=[5.0, 5.0, 5.0])])[0].successful
    np.testing.assert_allclose(sim.scene.transform.translation, expected[:3, 3], atol=1e-12)


def test_tool_and_proxy_frames_and_markers(nodes):
    sim, peer = nodes('-p', 'tf.publish_tool:=true', '-p', 'tf.rate_hz:=50.0',
                      '-p', 'device_to_scene.translation:=[0.0, 0.0, 0.01]',
                      '-p', 'input.timeout_s:=0.2')
    tfs, markers = [], []
    peer.create_subscription(TFMessage, TOPIC_TF, tfs.append, rt.QOS_DEFAULT)
    peer.create_subscription(MarkerArray, contract.TOPIC_TOOL_MARKERS, markers.append,
                             rt.QOS_DEFAULT)
    tool_device = np.array([0.0, 0.0, 0.02])      # 2 cm up, inside the 5 cm body: contact
    send = _pose_publisher(peer, tool_device)

    def in_contact():
        return markers and len(markers[-1].markers) == 3 and tfs
    assert _spin_until(in_contact, sim, peer, each=send)
    tool_scene = sim.scene.transform.point_to_scene(tool_device)
    frames = _transforms(tfs[-1:])
    assert set(frames) == {('world', 'haptic_tool'), ('world', 'haptic_proxy')}
    np.testing.assert_allclose(_vector(frames[('world', 'haptic_tool')].transform.translation),
                               tool_scene, atol=1e-12)
    tool, proxy, arrow = markers[-1].markers
    assert {m.header.frame_id for m in (tool, proxy, arrow)} == {'world'}
    assert {m.ns for m in (tool, proxy, arrow)} == {'tool'}          # one unnamed tool
    assert (tool.type, proxy.type, arrow.type) == (2, 2, 0)          # SPHERE, SPHERE, ARROW
    np.testing.assert_allclose(_vector(tool.pose.position), tool_scene, atol=1e-12)
    assert tool.scale.x == pytest.approx(2 * 0.005)                 # the tool's diameter
    proxy_scene = _vector(proxy.pose.position)
    assert np.linalg.norm(proxy_scene - tool_scene) > 1e-3         # held on the surface
    assert proxy.color.g > proxy.color.b                            # green: in contact
    # The arrow starts at the tool and is the coupling force k (proxy - tool), 200 N/m
    # by default, times markers.force_scale_m_per_n (0.01 m/N).
    start, end = (_vector(p) for p in arrow.points)
    np.testing.assert_allclose(start, tool_scene, atol=1e-12)
    np.testing.assert_allclose(end - start, 0.01 * 200.0 * (proxy_scene - tool_scene),
                               rtol=1e-9, atol=1e-12)
    # Released (no poses for input.timeout_s): the markers are cleared, /tf goes quiet.
    n_tf = len(tfs)

    def cleared():
        return markers[-1].markers and markers[-1].markers[0].action == 3    # DELETEALL
    assert _spin_until(cleared, sim, peer)
    assert [(m.ns, m.action) for m in markers[-1].markers] == [('tool', 3)]
    count = len(tfs)
    _spin_until(lambda: False, sim, peer, timeout_s=0.5)
    assert len(tfs) == count >= n_tf


# --- several tools (tools.*) --------------------------------------------------------------

TWO_TOOLS = ('-p', 'tools.names:=[left, right]', '-p', "tools.device_frames:=['', right_base]",
             '-p', 'tools.scene_offsets_m:=[0.0, 0.0, 0.0, 0.02, 0.0, 0.0]')
RIGHT_OFFSET = np.array([0.02, 0.0, 0.0])
LEFT_DEVICE = np.array([-0.045, 0.0, 0.0])         # 5 mm into the 5 cm sphere's -x side
RIGHT_DEVICE = np.array([0.025, 0.0, 0.0])         # + the offset: 5 mm into its +x side


def _feed(sim, *which):
    """Give the named tools a fresh pose each (their callbacks, as a bridge's would)."""
    for tool, where in zip(sim.tools, (LEFT_DEVICE, RIGHT_DEVICE)):
        if tool.spec.name in which:
            msg = PoseStamped()
            msg.header.frame_id = tool.spec.device_frame
            msg.header.stamp = sim.get_clock().now().to_msg()
            sim._on_pose(conv.pose_to_ros(msg, where), tool=tool)


def test_two_tools_each_have_a_static_frame_tool_frames_and_markers(nodes):
    sim, peer = nodes(*TWO_TOOLS, '-p', 'tf.publish_tool:=true', '-p', 'tf.rate_hz:=50.0',
                      '-p', 'device_to_scene.translation:=[0.0, 0.0, 0.001]',
                      '-p', 'input.timeout_s:=0.2')
    statics, tfs, markers = [], [], []
    peer.create_subscription(TFMessage, TOPIC_TF_STATIC, statics.append, STATIC_QOS)
    peer.create_subscription(TFMessage, TOPIC_TF, tfs.append, rt.QOS_DEFAULT)
    peer.create_subscription(MarkerArray, contract.TOPIC_TOOL_MARKERS, markers.append,
                             rt.QOS_DEFAULT)
    # /tf_static: one transform per tool's device frame, the right one moved by its offset.
    assert _spin_until(lambda: statics, sim, peer)
    found = _transforms(statics)
    assert set(found) == {('world', 'haptic_base'), ('world', 'right_base')}
    base = np.array([0.0, 0.0, 0.001])
    np.testing.assert_allclose(_vector(found[('world', 'haptic_base')].transform.translation),
                               base)
    np.testing.assert_allclose(_vector(found[('world', 'right_base')].transform.translation),
                               base + RIGHT_OFFSET)
    # Both tools pressed: each has its frames on /tf and its markers in its namespace.
    scene_at = {'left': sim.scene.tools[0].transform.point_to_scene(LEFT_DEVICE),
                'right': sim.scene.tools[1].transform.point_to_scene(RIGHT_DEVICE)}
    np.testing.assert_allclose(scene_at['right'], base + RIGHT_DEVICE + RIGHT_OFFSET)

    def both_shown():
        return (markers and len(markers[-1].markers) == 6 and tfs
                and len(tfs[-1].transforms) == 4)
    assert _spin_until(both_shown, sim, peer, each=lambda: _feed(sim, 'left', 'right'))
    frames = {t.child_frame_id: _vector(t.transform.translation) for t in tfs[-1].transforms}
    assert set(frames) == {'left/haptic_tool', 'left/haptic_proxy',
                           'right/haptic_tool', 'right/haptic_proxy'}
    by_ns = {}
    for m in markers[-1].markers:
        by_ns.setdefault(m.ns, {})[m.id] = m
    assert {ns: sorted(ids) for ns, ids in by_ns.items()} == {'left/tool': [0, 1, 2],
                                                              'right/tool': [0, 1, 2]}
    # Each hand's force arrow has its own colour: the first tool's is the one-tool red.
    colours = {ns: tuple(round(getattr(m[2].color, c), 6) for c in 'rgba')
               for ns, m in by_ns.items()}
    assert colours['left/tool'] == pytest.approx(conv.FORCE_RGBA)
    assert colours['right/tool'] != colours['left/tool']
    for name in ('left', 'right'):
        np.testing.assert_allclose(frames[f'{name}/haptic_tool'], scene_at[name], atol=1e-12)
        np.testing.assert_allclose(_vector(by_ns[f'{name}/tool'][0].pose.position),
                                   scene_at[name], atol=1e-12)
        np.testing.assert_allclose(_vector(by_ns[f'{name}/tool'][1].pose.position),
                                   frames[f'{name}/haptic_proxy'], atol=1e-12)
    # The right tool is released (no poses for input.timeout_s): its markers alone are
    # deleted, the left's stay; /tf carries the left's frames only.
    def right_cleared():
        return any(m.ns == 'right/tool' and m.action == 2 for m in markers[-1].markers)
    assert _spin_until(right_cleared, sim, peer, each=lambda: _feed(sim, 'left'))
    last = markers[-1].markers
    assert sorted(m.id for m in last if m.ns == 'right/tool' and m.action == 2) == [0, 1, 2]
    assert all(m.action == 0 for m in last if m.ns == 'left/tool')
    assert any(m.ns == 'left/tool' for m in last)
    count = len(tfs)
    assert _spin_until(lambda: len(tfs) > count + 2, sim, peer, each=lambda: _feed(sim, 'left'))
    assert {t.child_frame_id for t in tfs[-1].transforms} == {'left/haptic_tool',
                                                             'left/haptic_proxy'}
    assert not any(m.action == 2 for m in markers[-1].markers)       # deleted once


def test_two_tools_from_tf_each_wait_for_their_own_frame(nodes, capfd):
    sim, peer = nodes(*TWO_TOOLS, '-p', 'tf.device_frame_from_tf:=true', '-p', 'tf.wait_s:=0.1')
    frames = sim.frames
    sent = {t.spec.name: [] for t in sim.tools}
    for t in sim.tools:
        t.pub_feedback.publish = sent[t.spec.name].append
    # Only the left tool's frame has arrived: the left is answered, the right held.
    q_left = Rotation.from_euler('z', 90, degrees=True).as_quat()
    frames._on_static(_message(_ts('world', 'haptic_base', (0.0, 0.0, 0.1), q_left)))
    assert frames.tool_ready(0) and not frames.tool_ready(1) and not frames.ready
    for _ in range(3):
        _feed(sim, 'left', 'right')
        sim._step()
    assert len(sent['left']) == 3 and not sent['right'] and frames.held_steps == 3
    assert frames.describe()['device_transform_source'] == \
        'waiting for world -> right_base on /tf_static'
    time.sleep(0.15)
    frames._check_wait()
    err = capfd.readouterr().err
    assert 'no world -> right_base on /tf_static' in err and 'tools right stay' in err, err
    np.testing.assert_allclose(sim.scene.transform.translation, (0.0, 0.0, 0.1), atol=1e-12)
    left_proxy = sim.scene.tools[0].contact.proxy
    # The right tool's frame through a chain: it alone is placed (its offset added), the
    # left keeps its transform and its contact.
    q_rack = Rotation.from_euler('x', 180, degrees=True).as_quat()
    frames._on_static(_message(_ts('world', 'rack', (0.3, 0.0, 0.0), q_rack),
                               _ts('rack', 'right_base', (0.0, 0.1, 0.0), (0, 0, 0, 1))))
    assert frames.ready
    right = sim.scene.tools[1].transform
    np.testing.assert_allclose(right.translation, np.array([0.3, -0.1, 0.0]) + RIGHT_OFFSET,
                               atol=1e-12)
    np.testing.assert_allclose(right.rotation, Rotation.from_quat(q_rack).as_matrix(),
                               atol=1e-12)
    np.testing.assert_allclose(sim.scene.tools[0].transform.rotation,
                               Rotation.from_quat(q_left).as_matrix(), atol=1e-12)
    assert left_proxy is not None and sim.scene.tools[0].contact.proxy is left_proxy
    _feed(sim, 'left', 'right')
    sim._step()
    assert len(sent['left']) == 4 and len(sent['right']) == 1
    assert frames.describe()['device_transform_source'] == \
        '/tf_static (world -> haptic_base, world -> right_base)'


def test_two_tools_sharing_a_frame_with_different_offsets_are_warned(nodes, capfd):
    sim, _ = nodes('-p', 'tools.names:=[left, right]',
                   '-p', 'tools.scene_offsets_m:=[0.0, 0.0, 0.0, 0.02, 0.0, 0.0]')
    assert [(t.header.frame_id, t.child_frame_id)
            for t in sim.frames.static_message().transforms] == [('world', 'haptic_base')]
    err = capfd.readouterr().err
    assert "tools 'left' and 'right' share device frame haptic_base" in err, err
    assert 'tools.device_frames' in err
