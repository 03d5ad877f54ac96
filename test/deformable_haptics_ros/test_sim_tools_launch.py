"""launch/bimanual.launch.py's configs: two tools, two bridges pressing the default body.

``ros2 launch deformable_haptics bimanual.launch.py`` runs the simulator on
config/simulator.yaml then config/bimanual_simulator.yaml, and a bridge in each
tool's namespace on config/bimanual_bridges.yaml. Without ROS this checks that the
files name declared parameters, that each bridge's section reaches the bridge in
its namespace, and the geometry: each mock press, taken to the scene by its tool's
transform, starts with the tool clear of the default body and ends inside it, on
its own side.
"""
import ast
import os

import numpy as np
import pytest

from deformable_haptics_ros.bridge_parameters import PARAMETERS as BRIDGE_PARAMETERS
from deformable_haptics_ros.node_parameters import check_value
from deformable_haptics_ros.simulator_parameters import PARAMETERS as SIM_PARAMETERS, scene_from
from deformable_sim.mesh import winding_number
from haptic_bridge.mock import Scenario, ScenarioConfig
from launch_helpers import config_sections, surface_distance
from repo_paths import ROOT
from ros_runtime.rosargs import node_selector_matches

LAUNCH = os.path.join(ROOT, 'launch', 'bimanual.launch.py')


def _launch_tools():
    """The TOOLS constant of the launch file (read without importing ``launch``)."""
    tree = ast.parse(open(LAUNCH).read())
    for node in tree.body:
        if isinstance(node, ast.Assign) and node.targets[0].id == 'TOOLS':
            return list(ast.literal_eval(node.value))
    raise AssertionError('no TOOLS in the launch file')


@pytest.fixture(scope='module')
def scene():
    p = {name: spec.default for name, spec in SIM_PARAMETERS.items()}
    p.update(config_sections('simulator.yaml')['simulator'])
    p.update(config_sections('bimanual_simulator.yaml')['simulator'])
    p = {name: check_value(name, SIM_PARAMETERS[name], value) for name, value in p.items()}
    return scene_from(p)


def _press(tool):
    b = {name: spec.default for name, spec in BRIDGE_PARAMETERS.items()}
    b.update(config_sections('bimanual_bridges.yaml')[f'/{tool}/haptic_bridge'])
    assert Scenario(b['mock.scenario']) is Scenario.PRESS
    config = ScenarioConfig(kind=Scenario.PRESS, point=b['mock.point'],
                            direction=b['mock.direction'], depth_m=b['mock.depth_m'])
    return config.point, config.point + config.depth_m * config.direction


def test_the_files_name_declared_parameters_and_the_namespaced_bridges():
    tools = _launch_tools()
    assert set(config_sections('bimanual_simulator.yaml')['simulator']) <= set(SIM_PARAMETERS)
    assert config_sections('bimanual_simulator.yaml')['simulator']['tools.names'] == tools
    bridges = config_sections('bimanual_bridges.yaml')
    assert set(bridges) == {f'/{tool}/haptic_bridge' for tool in tools}
    for key, values in bridges.items():
        assert set(values) <= set(BRIDGE_PARAMETERS), key
        # Each section reaches its own bridge only (a plain `haptic_bridge:` would not).
        assert [t for t in tools if node_selector_matches(key, f'/{t}/haptic_bridge')] == \
            [key.split('/')[1]]


@pytest.mark.parametrize('index, tool', list(enumerate(_launch_tools())))
def test_each_press_starts_clear_of_the_body_and_ends_inside_on_its_side(scene, index, tool):
    model = scene.model
    vertices, faces = model.particle_rest_q, model.tri_indices
    radius = scene.tools[index].contact.radius
    assert scene.tools[index].name == tool
    transform = scene.tools[index].transform
    start, end = (transform.point_to_scene(p) for p in _press(tool))
    assert winding_number(vertices, faces, start) == pytest.approx(0.0, abs=1e-6)  # outside
    assert surface_distance(vertices, faces, start) > radius            # not even touching
    assert winding_number(vertices, faces, end) == pytest.approx(1.0, abs=1e-6)    # inside
    assert surface_distance(vertices, faces, end) > radius    # the proxy stays behind
    # The two hands press opposite sides and never meet: left ends at x < 0, right x > 0.
    assert np.sign(end[0]) == (-1.0 if tool == 'left' else 1.0)
