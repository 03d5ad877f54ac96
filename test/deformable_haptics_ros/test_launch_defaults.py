"""The default configs press the default object: the press starts outside it and ends inside.

``ros2 launch deformable_haptics teleop.launch.py scenario:=press`` runs both
nodes on config/simulator.yaml and config/haptic_bridge.yaml; this checks the
geometry of that default press without ROS: the mock press path in the device
frame, taken to the scene by the simulator's device_to_scene transform,
against the simulator's default body and tool radius.
"""
import pytest

from deformable_haptics_ros.node_parameters import check_value
from deformable_haptics_ros.simulator_parameters import PARAMETERS as SIM_PARAMETERS, scene_from
from deformable_sim.mesh import winding_number
from haptic_bridge.mock import Scenario, ScenarioConfig
from launch_helpers import config_sections, surface_distance


@pytest.fixture(scope='module')
def scene():
    """Default body (rest mesh), tool radius and device-to-scene transform."""
    p = {name: spec.default for name, spec in SIM_PARAMETERS.items()}
    p.update(config_sections('simulator.yaml')['simulator'])
    p = {name: check_value(name, SIM_PARAMETERS[name], value) if name in SIM_PARAMETERS
         else value for name, value in p.items()}
    scene = scene_from(p)
    model = scene.model
    return model.particle_rest_q, model.tri_indices, float(p['tool.radius_m']), scene.transform


@pytest.fixture(scope='module')
def press():
    """Start and end of the default press, device frame [m]."""
    b = config_sections('haptic_bridge.yaml')['haptic_bridge']
    config = ScenarioConfig(kind=Scenario.PRESS, point=b['mock.point'],
                            direction=b['mock.direction'], depth_m=b['mock.depth_m'])
    return config.point, config.point + config.depth_m * config.direction


def test_default_press_starts_with_the_tool_clear_of_the_object(scene, press):
    vertices, faces, tool_radius, transform = scene
    start = transform.point_to_scene(press[0])
    assert winding_number(vertices, faces, start) == pytest.approx(0.0, abs=1e-6)  # outside
    assert surface_distance(vertices, faces, start) > tool_radius  # not even touching


def test_default_press_ends_inside_the_object(scene, press):
    vertices, faces, tool_radius, transform = scene
    end = transform.point_to_scene(press[1])
    assert winding_number(vertices, faces, end) == pytest.approx(1.0, abs=1e-6)   # inside
    # The tool centre ends deeper than its own radius: the god-object proxy stays on the
    # surface, so the coupling spring is stretched and the feedback force is not zero.
    assert surface_distance(vertices, faces, end) > tool_radius
