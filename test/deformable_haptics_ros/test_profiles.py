"""The parameter profiles: config/transparent_*.yaml is the transparency benchmark's scheme.

``ros2 launch deformable_haptics teleop.launch.py profile:=transparent`` and
``make demo PROFILE=transparent`` load config/transparent_simulator.yaml and
config/transparent_bridge.yaml after the nodes' own files. Checked without ROS: every
value is a declared parameter and valid, and the two nodes' settings with the overlays
are those of the scheme ``static_k_b0_penalty_lead`` that ``benchmarks transparency``
measures (so the figures quoted for the profile are the profile's).
"""
import dataclasses
import math

import pytest

from benchmarks import transparency
from deformable_haptics_ros import demo
from deformable_haptics_ros.bridge_parameters import PARAMETERS as BRIDGE_PARAMETERS, \
    servo_config
from deformable_haptics_ros.node_parameters import check_value
from deformable_haptics_ros.simulator_parameters import PARAMETERS as SIM_PARAMETERS, \
    ContactModelStiffness, scene_from, step_time_from
from deformable_sim.scene import ContactSprings, ReplyForce
from deformable_sim.step_clock import StepTime
from launch_helpers import config_sections
from repo_paths import CONFIG

SCHEME = next(s for s in transparency.SCHEMES if s[0] == 'static_k_b0_penalty_lead')
NODES = {'simulator': ('simulator.yaml', SIM_PARAMETERS),
         'haptic_bridge': ('haptic_bridge.yaml', BRIDGE_PARAMETERS)}


def _params(node, profile):
    """The node's parameter values: declared defaults, its config file, the overlay."""
    file, declared = NODES[node]
    p = {name: spec.default for name, spec in declared.items()}
    p.update(config_sections(file)[node])
    p.update(config_sections(f'{profile}_{"bridge" if node == "haptic_bridge" else node}'
                             '.yaml')[node])
    return {name: check_value(name, declared[name], value) for name, value in p.items()}


@pytest.mark.parametrize('profile', [p for p in demo.PROFILES if p != 'default'])
@pytest.mark.parametrize('node', NODES)
def test_every_overlay_value_is_a_declared_valid_parameter(profile, node):
    short = 'bridge' if node == 'haptic_bridge' else node
    assert (CONFIG / f'{profile}_{short}.yaml').is_file()
    overlay = config_sections(f'{profile}_{short}.yaml')
    assert set(overlay) == {node}
    declared = NODES[node][1]
    for name, value in overlay[node].items():
        assert name in declared, name
        check_value(name, declared[name], value)          # raises on a bad value


def test_the_transparent_simulator_is_the_benchmarks_scheme():
    p = _params('simulator', 'transparent')
    _, _, _, sim_coupling, reply, options = SCHEME
    assert p['tool.solve_coupling_n_per_m'] == sim_coupling
    assert ReplyForce(p['tool.reply_force']) is reply is ReplyForce.BODY_REACTION
    assert ContactSprings(p['tool.contact_springs']) is options['contact_springs']
    assert ContactModelStiffness(p['tool.contact_model_stiffness']).horizon_s \
        == options['contact_stiffness_horizon_s'] == math.inf
    assert step_time_from(p) is options['step_time'] is StepTime.POSE_STAMPS
    assert p['tool.lead_s'] == options['lead_s'] > 0.0
    scene = scene_from({**p, 'subdivisions': 1})
    assert scene.reply_force is ReplyForce.BODY_REACTION
    assert scene.contact_springs is ContactSprings.PENALTY
    assert scene.contact_stiffness_horizon_s == math.inf
    assert scene.tools[0].contact.k_coupling == sim_coupling


def test_the_transparent_bridge_is_the_benchmarks_servo():
    # Every servo setting but the loop thread's scheduling priority, which renders nothing.
    bridge = servo_config(_params('haptic_bridge', 'transparent'))
    assert dataclasses.replace(bridge, realtime_priority=SCHEME[2].realtime_priority) \
        == SCHEME[2]
    assert SCHEME[2].local_model                      # renders the stiff k_c


def test_the_default_profile_adds_nothing():
    assert demo._overlay('/config', 'default', 'simulator') == []
    assert demo._overlay('/config', 'transparent', 'bridge') == [
        '--params-file', '/config/transparent_bridge.yaml']
