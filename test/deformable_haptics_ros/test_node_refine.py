"""Run-time refinement in the simulator node (issue 5, item 4), in process."""
import os

import numpy as np
import pytest

import ros_runtime as rt


@pytest.fixture
def node(monkeypatch):
    monkeypatch.setenv('ROS_DOMAIN_ID', str(150 + os.getpid() % 50))
    rt.init(args=['simulator', '--ros-args', '-p', 'rate_hz:=100.0'])
    from deformable_haptics_ros.simulator_node import SimulatorNode
    n = SimulatorNode()
    yield n
    n.destroy_node()
    rt.try_shutdown()


def test_refine_at_tool_keeps_shape_and_steps_on(node):
    node.sim.control.set_force(int(np.argmax(node.sim.state.particle_q[:, 2])), (0, 0, -0.3))
    for _ in range(20):
        node._step()
    before = node.sim.state.particle_q.copy()
    n_old = node.model.particle_count
    added = node.refine_at_tool(0.012)
    assert added > 0 and node.model.particle_count == n_old + added
    assert node.tool.model is node.model
    assert node.sim.control.particle_f.shape == (node.model.particle_count, 3)
    # Old nodes keep their deformed positions exactly: no visible jump.
    assert np.array_equal(node.sim.state.particle_q[:n_old], before)
    assert node.stats['refinements'] == 1
    for _ in range(10):
        node._step()
    assert np.all(np.isfinite(node.sim.state.particle_q))
    assert node.summary()['nodes'] == node.model.particle_count
