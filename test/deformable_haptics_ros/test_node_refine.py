"""Run-time refinement in the simulator node (issue 5, item 4), in process."""
import numpy as np
import pytest

import ros_runtime as rt


@pytest.fixture
def node(ros_domain):
    rt.init(args=['simulator', '--ros-args', '-p', 'rate_hz:=100.0'])
    from deformable_haptics_ros.simulator_node import SimulatorNode
    n = SimulatorNode()
    yield n
    n.destroy_node()
    rt.try_shutdown()


def test_refine_at_tool_keeps_shape_and_steps_on(node):
    scene = node.scene
    scene.sim.control.set_force(int(np.argmax(scene.sim.state.particle_q[:, 2])), (0, 0, -0.3))
    for _ in range(20):
        node._step()
    before = scene.sim.state.particle_q.copy()
    n_old = scene.model.particle_count
    added = node.refine_at_tool(0.012)
    assert added > 0 and scene.model.particle_count == n_old + added
    assert scene.tool.model is scene.model
    assert scene.sim.control.particle_f.shape == (scene.model.particle_count, 3)
    # Old nodes keep their deformed positions exactly: no visible jump.
    assert np.array_equal(scene.sim.state.particle_q[:n_old], before)
    assert node.summary()['refinements'] == 1
    for _ in range(10):
        node._step()
    assert np.all(np.isfinite(scene.sim.state.particle_q))
    assert node.summary()['nodes'] == scene.model.particle_count


def test_refine_topic_refines_and_republishes_the_topology(node):
    from ros_runtime.msgs import Float64
    sent = []
    node.pub_topology.publish = sent.append
    msg = Float64()
    msg.data = 0.0                          # 0: the refine.radius_m parameter
    node._on_refine(msg)
    assert node.summary()['refinements'] == 1
    assert len(sent) == 1 and len(sent[0].vertices) == node.scene.model.particle_count
