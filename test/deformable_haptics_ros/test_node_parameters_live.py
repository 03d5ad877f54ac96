"""Parameters set at run time (`ros2 param set`): live ones change behaviour, read-only ones
refuse.

The nodes run in this process on the Cyclone DDS backend; sets go through the node's own
``set_parameters`` / ``set_parameters_atomically`` (what the parameter services call).
"""
import json
import time

import numpy as np
import pytest

import ros_runtime as rt
from ros_runtime.msgs import PoseStamped

from deformable_haptics_ros import conversions as conv
from deformable_haptics_ros.simulator_node import (LIVE_PARAMETERS, PARAMETERS as SIM_PARAMETERS,
                                                  SimulatorNode)
from haptic_bridge.mock import MockDevice, ScenarioConfig
from deformable_haptics_ros.bridge_node import PARAMETERS as BRIDGE_PARAMETERS, HapticBridgeNode
from haptic_bridge import ServoMode
from haptic_bridge.servo_core import ServoConfig
from haptic_bridge.servo_loop import ServoLoop, ServoOutput
from haptic_bridge.shared import ServoShared
from fake_clock import FakeClock

WAIT_S = 15.0   # generous bound for the servo process to start on a loaded 2-core machine
# 162 nodes: the same physics, quicker steps; every step 1 / rate_hz, so that two nodes
# given the same poses step alike whatever the stamps (step_time auto follows them).
SMALL = ('-p', 'subdivisions:=2', '-p', 'step_time:=fixed')


@pytest.fixture
def ros(ros_domain):
    """``start(*ros_args)`` initialises ros_runtime in the module's domain and returns the
    list the test puts its nodes in; they are destroyed afterwards.
    """
    made = []

    def start(*ros_args):
        rt.init(args=['test', '--ros-args', *ros_args])
        return made
    yield start
    for node in made:
        node.destroy_node()
    rt.try_shutdown()


def _param(name, value):
    return rt.Parameter(name, value=value)


def _set(node, name, value):
    [result] = node.set_parameters([_param(name, value)])
    return result


def _values(status):
    return {kv.key: kv.value for kv in status.values}


# --- simulator ------------------------------------------------------------------------

def _sim(made, **overrides):
    node = SimulatorNode(parameter_overrides=[_param(n, v) for n, v in overrides.items()])
    made.append(node)
    return node


def _press(node, steps=4, device=(0.0, 0.0, 0.047)):
    """Hold the tool 8 mm into the top of the body for ``steps`` steps.

    Returns:
        (last reaction force on the tool in the device frame [N], node positions [m]).
    """
    sent = []
    node.pub_feedback.publish = sent.append
    for _ in range(steps):
        msg = PoseStamped()
        msg.header.frame_id = 'haptic_base'
        msg.header.stamp = node.get_clock().now().to_msg()
        conv.pose_to_ros(msg, device)
        node._on_pose(msg)
        node._step()
    f = sent[-1].wrench.force
    return np.array([f.x, f.y, f.z]), node.scene.sim.state.particle_q.copy()


@pytest.mark.parametrize('name, value', [
    ('tool.radius_m', 0.007),          # the coupling is the bridge's: test_sim_node.py
    ('tool.contact_stiffness_n_per_m', 8000.0),
    ('material.inner_modulus_pa', 12000.0),
    ('material.mass_damping_per_s', 40.0),
])
def test_sim_live_set_behaves_as_the_value_given_at_start_up(ros, name, value):
    made = ros(*SMALL)
    default, started_with, live = _sim(made), _sim(made, **{name: value}), _sim(made)
    result = _set(live, name, value)
    assert result.successful, result.reason
    assert live.get_parameter(name).value == value
    f_default, q_default = _press(default)
    f_started, q_started = _press(started_with)
    f_live, q_live = _press(live)
    np.testing.assert_allclose(f_live, f_started, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(q_live, q_started, rtol=0, atol=1e-12)
    assert f_default[2] > 0.0                       # in contact: pushed back up
    assert not np.allclose(q_live, q_default, rtol=0, atol=1e-9)    # and the value matters
    # /diagnostics shows the value the step now uses.
    group, field = name.split('.')
    assert json.loads(_values(live.diagnostics_status())[group])[field] == value


def test_sim_material_set_keeps_the_body_where_it_is(ros):
    node = _sim(ros(*SMALL))
    _, q_pressed = _press(node)
    assert _set(node, 'material.surface_modulus_pa', 900.0).successful
    np.testing.assert_array_equal(node.scene.sim.state.particle_q, q_pressed)
    assert node.scene.model.material.surface_modulus_pa == 900.0
    assert node.scene.tool.model is node.scene.model and node.scene.sim.model is node.scene.model


def test_sim_rate_sets_change_the_timer_periods(ros):
    node = _sim(ros(*SMALL))
    step_timer, diag_timer = node.step_timer, node.diagnostics_timer
    assert _set(node, 'rate_hz', 150.0).successful
    assert node.dt == pytest.approx(1.0 / 150.0)
    assert node.step_timer is not step_timer and step_timer.is_canceled()
    assert node.step_timer.timer_period_ns == round(1e9 / 150.0)
    assert _set(node, 'diagnostics_rate_hz', 4.0).successful
    assert node.diagnostics_timer is not diag_timer and diag_timer.is_canceled()
    assert node.diagnostics_timer.timer_period_ns == round(1e9 / 4.0)
    assert _set(node, 'mesh_rate_hz', 5.0).successful
    assert node.mesh_timer.timer_period_ns == round(1e9 / 5.0)
    assert _values(node.diagnostics_status())['rate_hz'] == '150'


def test_sim_input_limits_apply_to_the_next_message(ros):
    node = _sim(ros(*SMALL))
    old = PoseStamped()
    old.header.frame_id = 'haptic_base'
    conv.ns_to_stamp(node.get_clock().now().nanoseconds - 300_000_000, old.header.stamp)
    node._on_pose(old)
    assert node.pose_gate.accepted == 1                     # 0.3 s old, limit 0.5 s
    assert _set(node, 'input.max_age_s', 0.1).successful
    node._on_pose(old)
    assert node.pose_gate.accepted == 1 and node.pose_gate.dropped == {'stale': 1}


@pytest.mark.parametrize('name, value, words', [
    ('device_to_scene.rotation_xyzw', [0.0, 0.0, 0.0, 0.0], 'device_to_scene'),
    ('device_to_scene.translation', [1.0, 2.0], 'device_to_scene.translation'),
    ('rate_hz', 9000.0, 'range'),                       # refused by the declared range
    ('tool.radius_m', 0.0, 'range'),
])
def test_sim_invalid_value_is_refused_and_nothing_changes(ros, name, value, words):
    made = ros(*SMALL)
    node = _sim(made)
    before = node.get_parameter(name).value
    transform, tool, dt = node.scene.transform, node.scene.tool, node.dt
    result = _set(node, name, value)
    assert not result.successful and words in result.reason, result.reason
    assert node.get_parameter(name).value == before
    assert node.scene.transform is transform and node.scene.tool is tool and node.dt == dt
    f, _ = _press(node)
    f_default, _ = _press(_sim(made))
    np.testing.assert_allclose(f, f_default, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize('name, value', [
    ('mesh', 'other.obj'), ('shape', 'icosphere'), ('subdivisions', 4), ('scheme', 'A'),
    ('integrator', 'semi_implicit_euler'), ('interaction', 'force'), ('floating', True),
    ('device_frame', 'stylus_base'),
])
def test_sim_read_only_parameter_is_refused_with_the_reason(ros, name, value):
    node = _sim(ros(*SMALL))
    before = node.get_parameter(name).value
    result = _set(node, name, value)
    assert not result.successful and 'read-only' in result.reason, result.reason
    assert node.get_parameter(name).value == before
    assert node.pose_gate.frame_id == 'haptic_base' and node.scene.model.particle_count == 162


def test_sim_descriptors_mark_exactly_the_live_parameters_writable(ros):
    node = _sim(ros(*SMALL))
    assert LIVE_PARAMETERS <= set(SIM_PARAMETERS)
    for name in SIM_PARAMETERS:
        assert node.get_parameter_descriptor(name).read_only == (name not in LIVE_PARAMETERS), name


def test_sim_batch_with_one_bad_value_applies_nothing(ros):
    made = ros(*SMALL)
    node = _sim(made)
    dt, timer = node.dt, node.step_timer
    batches = [
        [_param('tool.contact_stiffness_n_per_m', 8000.0), _param('rate_hz', 150.0),
         _param('device_to_scene.rotation_xyzw', [0.0, 0.0, 0.0, 0.0])],     # refused by the node
        # the second one is read-only
        [_param('tool.contact_stiffness_n_per_m', 8000.0), _param('mesh', 'other.obj')],
        [_param('material.inner_modulus_pa', 9000.0), _param('cg_tolerance', 0.5)],   # range
    ]
    for batch in batches:
        result = node.set_parameters_atomically(batch)
        assert not result.successful and result.reason
    assert node.get_parameter('tool.contact_stiffness_n_per_m').value == 2000.0
    assert node.get_parameter('material.inner_modulus_pa').value == 3000.0
    assert node.scene.tool.k_contact == 2000.0
    assert node.scene.model.material.inner_modulus_pa == 3000.0
    assert node.dt == dt and node.step_timer is timer
    f, q = _press(node)
    f_default, q_default = _press(_sim(made))
    np.testing.assert_allclose(f, f_default, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(q, q_default, rtol=0, atol=1e-12)
    # The same batch without the bad value applies as a whole.
    result = node.set_parameters_atomically(batches[0][:2])
    assert result.successful, result.reason
    assert node.scene.tool.k_contact == 8000.0 and node.dt == pytest.approx(1.0 / 150.0)


# --- servo loop: the settings block -----------------------------------------------------

def test_servo_loop_takes_live_settings_at_the_next_tick():
    clock = FakeClock(50.0)
    shared = ServoShared(ring_size=4096)
    config = ServoConfig(stiffness_n_per_m=200.0, damping_ns_per_m=0.0, ramp_time_s=0.05)
    loop = ServoLoop(MockDevice(ScenarioConfig(kind='hold'), clock=clock), config, shared,
                     clock=clock, sleep=clock.sleep)
    loop.open()
    out = np.zeros(shared.output.n)

    def tick():
        clock.t += 1e-3
        shared.proxy.write(np.array([0.0, 0.0, 0.002, clock.t, 0.0]))   # 2 mm above the stylus
        force = loop.tick()
        shared.output.read(out)
        return force, ServoOutput.from_slots(out)

    for _ in range(100):
        force, status = tick()
    np.testing.assert_allclose(force, [0.0, 0.0, 0.4])                 # 200 N/m x 2 mm
    assert status.settings_version == 0 and status.stiffness_n_per_m == 200.0
    config = ServoConfig(stiffness_n_per_m=100.0, damping_ns_per_m=0.0)
    shared.settings.write(config.live_settings())
    force, status = tick()
    np.testing.assert_allclose(force, [0.0, 0.0, 0.2])                 # within one tick's slew
    assert status.settings_version == 1 and status.stiffness_n_per_m == 100.0
    # A lower clamp holds from the next tick, however far the slew limit would allow.
    shared.settings.write(ServoConfig(stiffness_n_per_m=400.0, damping_ns_per_m=0.0,
                                      max_force_n=0.1).live_settings())
    force, status = tick()
    assert np.linalg.norm(force) == pytest.approx(0.1) and status.force_clamp_n == 0.1
    assert loop.core.config.max_force_n == 0.1 and loop.core.gains.stiffness_n_per_m == 400.0


# --- haptic bridge ----------------------------------------------------------------------

def _bridge(made):
    node = HapticBridgeNode()
    made.append(node)
    return node


def _proxy(node, offset=(0.0, 0.0, 0.002), age_s=0.0):
    """Hand the bridge a proxy ``offset`` [m] from where the mock holds the stylus,
    answering the latest pose it sent (its stamp, ``age_s`` [s] earlier).
    """
    out, sent = node.runner.latest(), node.replies.latest()
    if out is None or sent is None:
        return
    msg = PoseStamped()
    msg.header.frame_id = 'haptic_base'
    conv.ns_to_stamp(sent[0] - int(age_s * 1e9), msg.header.stamp)
    conv.pose_to_ros(msg, out.sample.position + np.asarray(offset))
    node._on_proxy(msg)


def _until(node, predicate, timeout_s=WAIT_S):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        _proxy(node)
        rt.spin_once(node, timeout_sec=0.002)
        if predicate(node.runner.latest()):
            return True
    return predicate(node.runner.latest())


def _pushing(newtons):
    return lambda out: out is not None and abs(out.force[2] - newtons) < 1e-6


def test_bridge_live_stiffness_reaches_the_servo_process(ros):
    node = _bridge(ros())
    assert node.servo_mode is ServoMode.PROCESS
    assert _until(node, _pushing(0.4))                          # 200 N/m x 2 mm
    assert _set(node, 'coupling.stiffness_n_per_m', 100.0).successful
    assert _until(node, _pushing(0.2))                          # 100 N/m x 2 mm
    out = node.runner.latest()
    assert out.stiffness_n_per_m == 100.0 and out.settings_version == 1
    diag = _values(node.diagnostics_status())
    assert float(diag['stiffness_n_per_m']) == 100.0 and diag['coupling_clamp'] == 'none'


def test_bridge_gains_beyond_the_device_bounds_are_clamped_with_the_reason(ros):
    """As at start-up: the gains are clamped, the reason is logged and shown in /diagnostics."""
    node = _bridge(ros('-p', 'servo.mode:=thread'))
    # The mock's nominal max stiffness is 400 N/m.
    assert _set(node, 'coupling.stiffness_n_per_m', 1000.0).successful
    assert _until(node, _pushing(0.8))                          # 400 N/m x 2 mm
    assert node.runner.latest().stiffness_n_per_m == 400.0
    diag = _values(node.diagnostics_status())
    assert 'nominal max stiffness 400' in diag['coupling_clamp'], diag['coupling_clamp']
    assert float(diag['stiffness_n_per_m']) == 400.0
    # k T/2 + |b| > 0.9 x 4 N s/m
    assert _set(node, 'coupling.damping_ns_per_m', 5.0).successful
    assert _until(node, lambda out: out.settings_version == 2)
    out = node.runner.latest()
    assert 0.0 < out.damping_ns_per_m < 5.0
    assert out.stiffness_n_per_m * 1e-3 / 2 + out.damping_ns_per_m == pytest.approx(0.9 * 4.0)
    diag = _values(node.diagnostics_status())
    assert 'exceeds' in diag['coupling_clamp']
    assert float(diag['damping_ns_per_m']) == out.damping_ns_per_m
    # Back inside the bounds: nothing clamped any more.
    assert _set(node, 'coupling.damping_ns_per_m', 0.5).successful
    assert _set(node, 'coupling.stiffness_n_per_m', 300.0).successful
    assert _until(node, _pushing(0.6))
    assert _values(node.diagnostics_status())['coupling_clamp'] == 'none'


def test_bridge_node_side_settings_apply(ros):
    node = _bridge(ros('-p', 'servo.mode:=thread'))
    pose_timer, diag_timer = node.pose_timer, node.diagnostics_timer
    assert _set(node, 'pose_rate_hz', 250.0).successful
    assert node.pose_timer is not pose_timer and pose_timer.is_canceled()
    assert node.pose_timer.timer_period_ns == round(1e9 / 250.0)
    assert _set(node, 'diagnostics_rate_hz', 5.0).successful
    assert node.diagnostics_timer.timer_period_ns == round(1e9 / 5.0) and diag_timer.is_canceled()
    assert _until(node, lambda out: node.counters()['proxy_received'] > 0)
    _proxy(node, age_s=0.3)
    assert node.counters()['proxy_dropped'] == 0                # limit 0.5 s
    assert _set(node, 'input.max_age_s', 0.1).successful
    _proxy(node, age_s=0.3)
    assert node.counters()['proxy_dropped'] == 1


def test_bridge_invalid_value_or_bad_batch_changes_nothing(ros):
    node = _bridge(ros('-p', 'servo.mode:=thread'))
    assert _until(node, _pushing(0.4))
    pose_timer = node.pose_timer
    assert not _set(node, 'coupling.stiffness_n_per_m', -5.0).successful     # declared range
    result = node.set_parameters_atomically([_param('coupling.stiffness_n_per_m', 100.0),
                                             _param('safety.slew_rate_n_per_s', 5000.0)])
    assert not result.successful and 'slew_rate_n_per_s' in result.reason
    result = node.set_parameters_atomically([_param('coupling.stiffness_n_per_m', 100.0),
                                             _param('device', 'openhaptics')])
    assert not result.successful and 'read-only' in result.reason
    # Behind the declared ranges the node checks what the servo core checks (k <= 1e5 N/m).
    result = node._on_set_parameters([_param('pose_rate_hz', 250.0),
                                      _param('coupling.stiffness_n_per_m', 2e5)])
    assert not result.successful and 'stiffness_n_per_m' in result.reason
    assert node.get_parameter('coupling.stiffness_n_per_m').value == 200.0
    assert node.servo_config.stiffness_n_per_m == 200.0 and node.pose_timer is pose_timer
    assert node.runner.shared.settings.version == 0                         # nothing sent
    assert _until(node, _pushing(0.4))
    assert node.runner.latest().stiffness_n_per_m == 200.0


@pytest.mark.parametrize('name, value', [
    ('device', 'openhaptics'), ('openhaptics.library_path', 'other.so'), ('servo.mode', 'thread'),
    ('servo.realtime_priority', 10), ('device_frame', 'stylus_base'),
    ('mock.scenario', 'press'), ('mock.depth_m', 0.02),
    ('servo.force_record_path', '/tmp/forces.csv'),
    ('stiffness_n_per_m', 100.0),      # an old name: accepted at start-up only
])
def test_bridge_read_only_parameter_is_refused_with_the_reason(ros, name, value):
    node = _bridge(ros('-p', 'servo.mode:=thread'))
    before = node.get_parameter(name).value
    result = _set(node, name, value)
    assert not result.successful and 'read-only' in result.reason, result.reason
    assert node.get_parameter(name).value == before
    assert node.servo_mode is ServoMode.THREAD and node.device_frame == 'haptic_base'
    assert node.spec.kind.value == 'mock' and node.spec.scenario.kind.value == 'hold'
    assert node.runner.alive


def test_bridge_descriptors_are_live_or_read_only_as_declared(ros):
    node = _bridge(ros('-p', 'servo.mode:=thread'))
    for name, spec in BRIDGE_PARAMETERS.items():
        assert node.get_parameter_descriptor(name).read_only == (not spec.live), name
