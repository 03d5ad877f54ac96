"""The simulator node with several tools (tools.*): topics per tool, routing, gates, errors.

In this process: one SimulatorNode with tools ``left`` and ``right`` on a 162-node
sphere, a probe node publishing each tool's poses and reading each tool's replies
over the runtime (the routing), and the node's own callbacks and step for the
per-tool gates and staleness.
"""
import math
import time

import numpy as np
import pytest

import ros_runtime as rt
from ros_runtime.msgs import Float64, PoseStamped, WrenchStamped

from deformable_haptics_ros import contract
from deformable_haptics_ros import conversions as conv
from deformable_haptics_ros import simulator_node as sim_node
from deformable_haptics_ros.node_parameters import EXIT_BAD_PARAMETERS

RADIUS = 0.05                                       # the default body: a 5 cm sphere
LEFT_IN = (-(RADIUS - 0.003), 0.0, 0.0)             # tool centre 8 mm into the -x side
RIGHT_IN = (RADIUS - 0.003, 0.0, 0.0)
RIGHT_OUT = (RADIUS + 0.05, 0.0, 0.0)
TWO = {'tools.names': ['left', 'right'], 'tools.device_frames': ['', 'right_base'],
       'subdivisions': 2, 'material.gravity': False}


def _pose(node, position, frame='haptic_base'):
    msg = PoseStamped()
    msg.header.frame_id = frame
    msg.header.stamp = node.get_clock().now().to_msg()
    return conv.pose_to_ros(msg, position)


def _spin_until(nodes, predicate, each, timeout_s=30.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not predicate():
        each()
        for n in nodes:
            rt.spin_once(n, timeout_sec=0.01)
    return predicate()


def _force(msg):
    f = msg.wrench.force
    return np.array([f.x, f.y, f.z])


def test_default_is_one_unnamed_tool_on_the_one_tool_topics(make_simulator):
    node = make_simulator(subdivisions=1)
    [tool] = node.tools
    assert tool.spec.name == '' and tool.spec.device_frame == contract.DEVICE_FRAME
    assert tool.pose_gate.topic == contract.TOPIC_POSE and node.pose_gate is tool.pose_gate
    assert len(node.scene.tools) == 1 and 'tools' not in node.summary()


def test_each_tool_is_answered_on_its_own_topics(make_simulator):
    node = make_simulator(**TWO)
    assert [t.spec.topic(contract.TOPIC_POSE) for t in node.tools] == [
        'left/haptic/pose', 'right/haptic/pose']
    probe = rt.Node('probe')
    try:
        seen = {f'/{name}/haptic/{kind}': [] for name in ('left', 'right')
                for kind in ('proxy', 'feedback')}
        for topic, store in seen.items():
            cls = WrenchStamped if topic.endswith('feedback') else PoseStamped
            probe.create_subscription(cls, topic, store.append, rt.QOS_SENSOR_DATA)
        pubs = {name: probe.create_publisher(PoseStamped, f'/{name}/haptic/pose',
                                             rt.QOS_SENSOR_DATA) for name in ('left', 'right')}
        coupling = probe.create_publisher(Float64, '/right/haptic/coupling', rt.QOS_LATCHED)
        k = Float64()
        k.data = 400.0
        coupling.publish(k)
        sent = {'left': set(), 'right': set()}

        def publish():
            for name, where, frame in (('left', LEFT_IN, 'haptic_base'),
                                       ('right', RIGHT_OUT, 'right_base')):
                msg = _pose(probe, where, frame)
                sent[name].add(conv.stamp_to_ns(msg.header.stamp))
                pubs[name].publish(msg)
            node._step()

        def done():
            return (all(len(v) >= 10 for v in seen.values())
                    and node.tools[1].coupling_announced == 400.0)

        assert _spin_until([probe, node], done, publish)
        # Each reply answers a pose of its own tool, in its own frame.
        for name, frame in (('left', 'haptic_base'), ('right', 'right_base')):
            for kind in ('proxy', 'feedback'):
                msgs = seen[f'/{name}/haptic/{kind}']
                assert {conv.stamp_to_ns(m.header.stamp) for m in msgs} <= sent[name]
                assert {m.header.frame_id for m in msgs} == {frame}
        left = _force(seen['/left/haptic/feedback'][-1])
        assert left[0] < -0.9 * np.linalg.norm(left) < 0.0        # pushes the left tool out
        assert all(np.all(_force(m) == 0.0) for m in seen['/right/haptic/feedback'])
        assert node.scene.tools[1].contact.k_coupling == 400.0
        assert node.scene.tools[0].contact.k_coupling == \
            contract.DEFAULT_COUPLING_STIFFNESS_N_PER_M
        s = node.summary()
        assert s['tools']['left']['contact_replies'] > 0
        assert s['tools']['right']['contact_replies'] == 0
        assert s['tools']['right']['device_frame'] == 'right_base'
        assert s['pose_received'] == s['tools']['left']['pose_received'] + \
            s['tools']['right']['pose_received']
        # One bridge (here the probe) and one simulator on each tool's topics: no warning.
        assert node.check_peers() == []
        assert node.peers['left/haptic/pose'] == node.peers['right/haptic/pose'] == 1
        assert node.peers['right/haptic/feedback'] == 1 and 'haptic/pose' not in node.peers
    finally:
        probe.destroy_node()


def test_gates_and_staleness_are_per_tool(make_simulator):
    node = make_simulator(**TWO)
    left, right = node.tools
    node._on_pose(_pose(node, RIGHT_IN, frame='haptic_base'), tool=right)   # not right_base
    assert right.pose_gate.accepted == 0 and sum(right.pose_gate.dropped.values()) == 1
    assert sum(left.pose_gate.dropped.values()) == 0
    sent = {t.spec.name: [] for t in node.tools}
    for t in node.tools:
        t.pub_feedback.publish = sent[t.spec.name].append
    for _ in range(5):
        node._on_pose(_pose(node, LEFT_IN), tool=left)
        node._on_pose(_pose(node, RIGHT_IN, frame='right_base'), tool=right)
        node._step()
    assert len(sent['left']) == len(sent['right']) == 5
    assert _force(sent['right'][-1])[0] > 0.0 and _force(sent['left'][-1])[0] < 0.0
    # The right tool's pose goes stale: it alone is released, the left keeps its contact.
    timeout_ns = int(node._params['input.timeout_s'] * 1e9)
    right.pose = (right.pose[0] - 2 * timeout_ns, *right.pose[1:])
    node._on_pose(_pose(node, LEFT_IN), tool=left)
    node._step()
    assert len(sent['right']) == 5 and len(sent['left']) == 6
    assert node.scene.tools[1].contact.proxy is None
    assert node.scene.tools[0].control.attach_nodes.size > 0
    np.testing.assert_array_equal(node.scene.sim.control.attach_nodes,
                                  node.scene.tools[0].control.attach_nodes)
    # A bad coupling on one tool is that tool's drop.
    bad = Float64()
    bad.data = math.nan
    node._on_coupling(bad, tool=right)
    assert right.coupling_dropped == 1 and left.coupling_dropped == 0
    assert node.summary()['coupling_dropped'] == 1


@pytest.mark.parametrize('override, words', [
    ('tools.names:=[left, left]', 'more than once'),
    ("tools.names:=['left/', right]", 'not a tool name'),
    ('tools.names:=[left, 2right]', 'not a tool name'),
    ('tools.device_frames:=[a, b]', '2 entries for 1 tools'),
    ('tools.scene_offsets_m:=[0.1, 0.0, 0.0, 0.0]', '4 numbers for 1 tools'),
])
def test_bad_tool_parameters_exit_non_zero_naming_them(ros_domain, capsys, override, words):
    code = sim_node.main(['simulator', '--ros-args', '-p', override, '-p', 'subdivisions:=1'])
    err = capsys.readouterr().err
    assert code == EXIT_BAD_PARAMETERS
    assert f'"{override.split(":=")[0]}"' in err and words in err, err
    rt.try_shutdown()


def test_force_mode_reads_each_tools_wrench_and_answers_it(make_simulator):
    node = make_simulator(**TWO, interaction='force')
    sent = {t.spec.name: [] for t in node.tools}
    for t in node.tools:
        t.pub_feedback.publish = sent[t.spec.name].append
    for tool, where, frame, fx in ((node.tools[0], LEFT_IN, 'haptic_base', 0.3),
                                   (node.tools[1], RIGHT_IN, 'right_base', -0.2)):
        node._on_pose(_pose(node, where, frame), tool=tool)
        wrench = WrenchStamped()
        wrench.header = _pose(node, where, frame).header
        wrench.wrench.force.x = fx
        node._on_wrench(wrench, tool=tool)
    node._step()
    np.testing.assert_allclose(_force(sent['left'][-1]), [-0.3, 0.0, 0.0])
    np.testing.assert_allclose(_force(sent['right'][-1]), [0.2, 0.0, 0.0])
    assert sent['right'][-1].header.frame_id == 'right_base'
    assert node.summary()['wrench_received'] == 2
