"""The simulator node in this process: input gate, bad parameters, params files.

The wire-level checks (remaps, namespaces) that need the node in its own
process are in test_sim_node_wire.py.
"""
import math
import os
import subprocess
import sys

import numpy as np
import pytest
import yaml

import ros_runtime as rt
from ros_runtime.msgs import Float64, Header, PoseStamped

from deformable_haptics_ros import contract
from deformable_haptics_ros import conversions as conv
from deformable_haptics_ros import simulator_node as sim_node
from deformable_haptics_ros.input_gate import InputGate
from deformable_haptics_ros.node_parameters import EXIT_BAD_PARAMETERS
from deformable_haptics_ros.simulator_node import PARAMETERS, SimulatorNode
from deformable_sim.model import Scheme
import node_processes
from repo_paths import ROOT

CONFIG = os.path.join(ROOT, 'config', 'simulator.yaml')
NOW = 1_700_000_000_000_000_000        # an arbitrary "now" for the pure gate tests [ns]
MS = 1_000_000


@pytest.fixture
def ros_env(ros_domain):
    """Nodes of the test in the module's own domain (no other test module or a running
    demo hears them); ros_runtime shut down after it.
    """
    yield
    rt.try_shutdown()


@pytest.fixture
def make_node(ros_env):
    """SimulatorNode built from these ROS arguments; destroyed afterwards."""
    made = []

    def make(*ros_args):
        rt.init(args=['simulator', '--ros-args', *ros_args])
        made.append(SimulatorNode())
        return made[-1]
    yield make
    for node in made:
        node.destroy_node()


def _header(*, frame='haptic_base', stamp_ns=NOW):
    h = Header()
    h.frame_id = frame
    conv.ns_to_stamp(stamp_ns, h.stamp)
    return h


def _gate(**kwargs):
    options = dict(frame_id='haptic_base', max_age_s=0.5, max_rate_hz=100.0)
    options.update(kwargs)
    return InputGate('haptic/pose', **options)


def _offer(gate, header, now_ns):
    """What the node does with one message: check, then accept or count the drop."""
    reason = gate.check(header, now_ns)
    if reason is None:
        gate.accept(now_ns)
    else:
        gate.drop(reason)
    return reason


# --- InputGate ------------------------------------------------------------------------

def test_gate_accepts_a_fresh_message_in_the_device_frame():
    gate = _gate()
    for age_ms in (0, 1, 499, -499):      # slight clock skew either way is fine
        assert gate.check(_header(stamp_ns=NOW - age_ms * MS), NOW) is None


@pytest.mark.parametrize('header, words', [
    (_header(frame='world'), 'frame_id'),
    (_header(frame=''), 'frame_id'),
    (_header(stamp_ns=0), 'unstamped'),
    (_header(stamp_ns=NOW - 501 * MS), 'stale'),
    (_header(stamp_ns=NOW - 3600 * 1000 * MS), 'stale'),
    (_header(stamp_ns=NOW + 501 * MS), 'future'),
])
def test_gate_drops_wrong_frame_zero_stale_and_future_stamps(header, words):
    gate = _gate()
    reason = _offer(gate, header, NOW)
    assert reason is not None and words in reason
    assert gate.accepted == 0 and sum(gate.dropped.values()) == 1


def test_gate_stale_limit_follows_max_age():
    gate = _gate(max_age_s=0.01)
    assert gate.check(_header(stamp_ns=NOW - 9 * MS), NOW) is None
    assert 'stale' in gate.check(_header(stamp_ns=NOW - 11 * MS), NOW)


def test_gate_lets_a_burst_through_and_drops_a_sustained_flood():
    rate = 100.0
    gate = _gate(max_rate_hz=rate)
    # DDS hands over samples in batches: a burst of one second's worth passes.
    assert all(_offer(gate, _header(), NOW) is None for _ in range(100))
    # Then a 10x flood for 2 s (1 kHz): only the refill, rate * 2 s, gets through.
    accepted_before = gate.accepted
    reasons = [_offer(gate, _header(stamp_ns=NOW + k * MS), NOW + k * MS) for k in range(1, 2001)]
    through = gate.accepted - accepted_before
    assert abs(through - rate * 2.0) <= 1
    assert all('flood' in r for r in reasons if r is not None)
    assert gate.dropped == {'flood': 2000 - through}
    # After a quiet second the bucket is full again: the next burst passes.
    later = NOW + 3000 * MS
    assert all(_offer(gate, _header(stamp_ns=later), later) is None for _ in range(100))
    assert _offer(gate, _header(stamp_ns=later), later) is not None


def test_gate_counts_bad_messages_without_spending_rate_tokens():
    gate = _gate(max_rate_hz=10.0)
    for _ in range(1000):
        _offer(gate, _header(frame='wrong'), NOW)
    assert all(_offer(gate, _header(), NOW) is None for _ in range(10))


def test_gate_drop_counts_have_one_key_per_reason_whatever_the_values():
    """Summary and diagnostics count per reason; values (ages, frame names) must not split them."""
    gate = _gate()
    headers = ([_header(frame=f'frame_{i}') for i in range(5)]
               + [_header(stamp_ns=NOW - (600 + 37 * i) * MS) for i in range(5)]
               + [_header(stamp_ns=NOW + (600 + 37 * i) * MS) for i in range(5)]
               + [_header(stamp_ns=0) for _ in range(5)])
    for h in headers:
        assert _offer(gate, h, NOW) is not None
    assert len(gate.dropped) == 4, gate.dropped
    assert sorted(gate.dropped.values()) == [5, 5, 5, 5]


def test_gate_reject_warns_once_per_reason_and_interval():
    gate = _gate()
    stale = 'stale by 600 ms'
    first = gate.reject(stale, 10.0)
    assert first is not None and 'haptic/pose' in first and 'stale' in first
    assert gate.reject('stale by 700 ms', 10.5) is None           # same reason: throttled
    assert gate.reject('unstamped (header.stamp is zero)', 10.6) is not None   # another one
    again = gate.reject(stale, 12.1)                             # the interval has passed
    assert again is not None and '(3 so far)' in again
    assert gate.dropped == {'stale': 3, 'unstamped': 1}


def test_gate_cuts_an_offending_frame_id_in_the_reason():
    gate = _gate()
    reason = gate.check(_header(frame='x' * 100_000), NOW)
    assert 'frame_id' in reason and len(reason) < 200
    warning = gate.reject(reason, 0.0)
    assert len(warning) < 300


def _pose(frame='haptic_base', stamp_ns=NOW, position=(0.0, 0.0, 0.1), w=1.0):
    msg = PoseStamped()
    msg.header = _header(frame=frame, stamp_ns=stamp_ns)
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = position
    msg.pose.orientation.w = w
    return msg


@pytest.mark.parametrize('msg, words', [
    (_pose(position=(0.0, math.nan, 0.0)), 'NaN'),
    (_pose(w=math.inf), 'NaN'),
    (_pose(position=(3.0, 0.0, 0.0)), 'workspace'),
    (_pose(frame='world'), 'frame_id'),
])
def test_gate_checks_the_pose_payload(msg, words):
    reason = _gate().check_pose(msg, NOW, workspace_radius_m=2.0)
    assert reason is not None and words in reason
    assert _gate().check_pose(_pose(), NOW, workspace_radius_m=2.0) is None


# --- parameters: defaults, bad values ---------------------------------------------------

def test_yaml_defaults_match_declared_parameters():
    with open(CONFIG) as fh:
        tree = yaml.safe_load(fh)['simulator']['ros__parameters']

    def flatten(d, prefix=''):
        for k, v in d.items():
            if isinstance(v, dict):
                yield from flatten(v, prefix + k + '.')
            else:
                yield prefix + k, v
    params = dict(flatten(tree))
    assert set(params) == set(PARAMETERS)
    for name, value in params.items():
        default = PARAMETERS[name].default
        assert type(value) is type(default), name      # floats written as 1.0, not 1
        assert value == default, name


def _write_mesh(path, faces):
    cube = [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (0, 0, 1), (1, 0, 1), (1, 1, 1), (0, 1, 1)]
    with open(path, 'w') as fh:
        fh.writelines(f'v {x} {y} {z}\n' for x, y, z in cube)
        fh.writelines(f'f {a} {b} {c}\n' for a, b, c in faces)
    return str(path)


CUBE_FACES = [(1, 3, 2), (1, 4, 3), (5, 6, 7), (5, 7, 8), (1, 2, 6), (1, 6, 5), (2, 3, 7),
              (2, 7, 6), (3, 4, 8), (3, 8, 7), (4, 1, 5), (4, 5, 8)]


@pytest.mark.parametrize('override, name, words', [
    ('shape:=cube', 'shape', 'irregular_sphere'),
    ('scheme:=D', 'scheme', 'C_barycentric'),
    ('rate_hz:=9000.0', 'rate_hz', 'range'),
    ('rate_hz:=0.5', 'rate_hz', 'range'),
    ('rate_hz:=100', 'rate_hz', ''),                        # an integer where a double goes
    ('integrator:=rk4', 'integrator', 'implicit_euler'),
    ('interaction:=telepathy', 'interaction', 'contact'),
    ('device_to_scene.rotation_xyzw:=[0.0, 0.0, 1.0]', 'device_to_scene.rotation_xyzw', '4'),
    ('device_to_scene.rotation_xyzw:=[0.0, 0.0, 0.0, 0.0]', 'device_to_scene.rotation_xyzw', ''),
    ('device_to_scene.translation:=[1.0, 2.0]', 'device_to_scene.translation', '3'),
    ('mesh:=/nonexistent/body.obj', 'mesh', 'no such'),
    ('mesh:=' + ROOT, 'mesh', ''),                          # a directory, not a mesh file
])
def test_bad_parameter_exits_non_zero_naming_it(ros_env, capsys, override, name, words):
    code = sim_node.main(['simulator', '--ros-args', '-p', override])
    err = capsys.readouterr().err
    assert code == EXIT_BAD_PARAMETERS
    assert any(f in err for f in (f'"{name}"', f"'{name}'", f'{name}:')), err
    assert words in err


def test_malformed_mesh_files_exit_non_zero_naming_the_mesh(ros_env, capsys, tmp_path):
    not_watertight = _write_mesh(tmp_path / 'open_box.obj', CUBE_FACES[:-1])
    garbage = tmp_path / 'garbage.stl'
    garbage.write_bytes(b'\x00\x01 this is not a mesh' * 10)
    for path, words in ((not_watertight, 'watertight'), (str(garbage), '')):
        code = sim_node.main(['simulator', '--ros-args', '-p', f'mesh:={path}'])
        err = capsys.readouterr().err
        assert code == EXIT_BAD_PARAMETERS
        assert '"mesh"' in err and os.path.basename(path) in err, err
        assert words in err


def test_closed_mesh_file_is_loaded_and_scaled(make_node, tmp_path):
    path = _write_mesh(tmp_path / 'box.obj', CUBE_FACES)
    node = make_node('-p', f'mesh:={path}', '-p', 'mesh_scale:=0.04')
    assert node.scene.model.particle_count == 8
    extent = np.ptp(node.scene.model.particle_rest_q, axis=0)
    np.testing.assert_allclose(extent, [0.04, 0.04, 0.04], rtol=1e-12)


@pytest.mark.slow          # the simulator executable as a process
def test_executable_exits_non_zero_with_the_message_on_stderr(domain_id):
    env = node_processes.child_env(domain_id, inherit_pythonpath=True,
                                   ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    proc = subprocess.run([sys.executable, '-m', 'deformable_haptics_ros.simulator_node',
                           '--ros-args', '-p', 'scheme:=Q'], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == EXIT_BAD_PARAMETERS
    assert 'simulator:' in proc.stderr
    assert any(f in proc.stderr for f in ('"scheme"', "'scheme'")), proc.stderr


# --- parameters: params files and -p ----------------------------------------------------

PARAMS_FILE = """
/**:
  ros__parameters:
    rate_hz: 50.0
    tool:
      radius_m: 0.004
haptic_bridge:
  ros__parameters:
    scheme: A
    size_m: 0.5
simulator:
  ros__parameters:
    scheme: B
    subdivisions: 2
    device_frame: stylus_base
    device_to_scene:
      scale: 2.0
      translation: [0.0, 0.0, 0.1]
      rotation_xyzw: [0.0, 0.0, 0.7071067811865476, 0.7071067811865476]
    material:
      mass_kg: 0.3
"""


def test_params_file_wildcard_and_node_sections_apply(make_node, tmp_path):
    path = tmp_path / 'sim.yaml'
    path.write_text(PARAMS_FILE)
    node = make_node('--params-file', str(path), '-p', 'simulator:material.mass_kg:=0.25')
    get = lambda name: node.get_parameter(name).value        # noqa: E731
    # From /**:
    assert get('rate_hz') == 50.0 and node.dt == pytest.approx(0.02)
    assert node.scene.tool.radius == 0.004
    # From simulator: (and not from haptic_bridge:)
    assert get('scheme') == 'B' and node.scene.model.scheme is Scheme.B
    assert get('size_m') == PARAMETERS['size_m'].default
    assert get('subdivisions') == 2 and node.scene.model.particle_count == 162
    assert node.pose_gate.frame_id == 'stylus_base'
    # The transform is built from the file: 90 degrees about z, scale 2, 10 cm up.
    np.testing.assert_allclose(node.scene.transform.point_to_scene([0.01, 0.0, 0.0]),
                               [0.0, 0.02, 0.1], atol=1e-12)
    # A -p naming the node, after the file, wins (a global -p would lose to the file's
    # 'simulator:' section, as under rclpy).
    assert get('material.mass_kg') == 0.25
    assert float(np.sum(node.scene.model.particle_mass)) == pytest.approx(0.25)
    # Untouched parameters keep their declared defaults.
    assert get('input.max_age_s') == PARAMETERS['input.max_age_s'].default


def test_config_file_gives_the_declared_defaults(make_node):
    node = make_node('--params-file', CONFIG)
    for name, spec in PARAMETERS.items():
        assert node.get_parameter(name).value == spec.default, name
    assert node.scene.model.particle_count == 642


def test_pose_in_the_configured_frame_is_accepted_and_answered(make_node):
    node = make_node('-p', 'device_frame:=stylus_base', '-p', 'subdivisions:=2')
    msg = PoseStamped()
    msg.header.frame_id = 'stylus_base'
    msg.header.stamp = node.get_clock().now().to_msg()
    conv.pose_to_ros(msg, (0.0, 0.0, 0.2))
    node._on_pose(msg)
    wrong = PoseStamped()
    wrong.header.frame_id = 'haptic_base'
    wrong.header.stamp = node.get_clock().now().to_msg()
    node._on_pose(wrong)
    assert node.pose_gate.accepted == 1
    assert sum(node.pose_gate.dropped.values()) == 1
    node._step()
    summary = node.summary()
    assert summary['feedback_published'] == 1
    assert summary['peak_feedback_n'] == 0.0           # 20 cm above a 5 cm body: no contact
    assert summary['contact_replies'] == 0
    assert math.isfinite(summary['step_time_ms_median'])


# --- the coupling: announced by the bridge on haptic/coupling ---------------------------

def _press_once(node, z=0.047):
    sent = []
    node.pub_feedback.publish = sent.append
    msg = PoseStamped()
    msg.header.frame_id = 'haptic_base'
    msg.header.stamp = node.get_clock().now().to_msg()
    conv.pose_to_ros(msg, (0.0, 0.0, z))
    node._on_pose(msg)
    node._step()
    f = sent[-1].wrench.force
    return np.array([f.x, f.y, f.z])


def _coupling(k):
    msg = Float64()
    msg.data = k
    return msg


def test_coupling_is_the_contract_default_until_the_bridge_announces_one(make_node):
    node = make_node('-p', 'subdivisions:=2')
    values = {kv.key: kv.value for kv in node.diagnostics_status().values}
    assert float(values['coupling_stiffness_n_per_m']) == \
        contract.DEFAULT_COUPLING_STIFFNESS_N_PER_M
    assert values['coupling_source'].startswith('default')
    f_default = _press_once(node)
    assert f_default[2] > 0.0
    node._on_coupling(_coupling(4 * contract.DEFAULT_COUPLING_STIFFNESS_N_PER_M))
    values = {kv.key: kv.value for kv in node.diagnostics_status().values}
    assert float(values['coupling_stiffness_n_per_m']) == \
        4 * contract.DEFAULT_COUPLING_STIFFNESS_N_PER_M
    assert values['coupling_source'] == contract.TOPIC_COUPLING
    assert node.summary()['coupling_stiffness_n_per_m'] == node.scene.tool.k_coupling
    assert _press_once(node)[2] > f_default[2]                 # the stiffer spring pushes harder


def test_bad_coupling_values_are_dropped_and_counted(make_node):
    node = make_node('-p', 'subdivisions:=2')
    node._on_coupling(_coupling(350.0))
    for bad in (math.nan, math.inf, 0.0, -200.0):
        node._on_coupling(_coupling(bad))
    assert node.scene.coupling_stiffness_n_per_m == 350.0
    assert node.summary()['coupling_dropped'] == 4


def test_old_coupling_parameter_is_declared_and_ignored(make_node):
    node = make_node('-p', 'tool.coupling_stiffness_n_per_m:=900.0', '-p', 'subdivisions:=2')
    assert node.get_parameter('tool.coupling_stiffness_n_per_m').value == 900.0
    assert node.scene.coupling_stiffness_n_per_m == contract.DEFAULT_COUPLING_STIFFNESS_N_PER_M


# --- step_time: the body steps by the time between the poses it answers ----------------

def _pose_at(node, stamp_ns, z=0.2):
    msg = PoseStamped()
    msg.header.frame_id = 'haptic_base'
    conv.ns_to_stamp(stamp_ns, msg.header.stamp)
    conv.pose_to_ros(msg, (0.0, 0.0, z))
    node._on_pose(msg)


@pytest.mark.parametrize('mode', ['fixed', 'pose_stamps', 'auto'])
def test_step_time_pose_stamps_steps_the_body_by_the_poses_stamps(make_node, mode):
    node = make_node('-p', 'subdivisions:=2', '-p', f'step_time:={mode}')
    start = node.get_clock().now().nanoseconds - 100 * MS
    offsets_ms = [0, 2, 6, 9, 14]
    for offset in offsets_ms:
        _pose_at(node, start + offset * MS)
        node._step()
    summary = node.summary()
    if mode == 'auto':           # the default integrator, compiled backward Euler
        mode = 'pose_stamps'
    assert summary['step_time'] == mode and summary['steps'] == len(offsets_ms)
    elapsed = node.scene.sim.state.time
    if mode == 'fixed':
        assert elapsed == pytest.approx(len(offsets_ms) / 300.0)
    else:                        # the first step is 1 / rate_hz, then the stamps' gaps
        assert elapsed == pytest.approx(1 / 300.0 + offsets_ms[-1] * 1e-3, abs=1e-12)
        assert node.step_clock.body_time_s == pytest.approx(14e-3, abs=1e-12)
        assert summary['steps_clamped'] == 0 and summary['step_clock_resyncs'] == 1
    values = {kv.key: kv.value for kv in node.diagnostics_status().values}
    assert values['step_time'] == mode


def _pose_xyz(node, stamp_ns, xyz):
    msg = PoseStamped()
    msg.header.frame_id = 'haptic_base'
    conv.ns_to_stamp(stamp_ns, msg.header.stamp)
    conv.pose_to_ros(msg, xyz)
    node._on_pose(msg)


def _answered_points(node):
    """The device points the scene is asked to answer, one list entry per step."""
    points, step_tools = [], node.scene.step_tools

    def record(inputs, dt):
        points.append(None if inputs[0][0] is None else np.array(inputs[0][0], float))
        return step_tools(inputs, dt)
    node.scene.step_tools = record
    return points


@pytest.mark.parametrize('live', [False, True])
def test_tool_lead_answers_the_point_ahead_and_free_space_stays_on_the_pose(make_node, live):
    args = ('-p', 'subdivisions:=2') + (() if live else ('-p', 'tool.lead_s:=0.004'))
    node = make_node(*args)
    if live:
        [result] = node.set_parameters([rt.Parameter('tool.lead_s', value=0.004)])
        assert result.successful, result.reason
    points, proxies = _answered_points(node), []
    node.pub_proxy.publish = lambda m: proxies.append(conv.point_from_ros(m.pose.position))
    start = node.get_clock().now().nanoseconds - 100 * MS
    v = np.array([0.01, 0.0, -0.005])                 # 10 mm/s across, 5 mm/s down
    sent = []
    for offset_ms in (0, 3, 7, 10):                   # free space: 20 cm above the body
        sent.append(np.array([0.0, 0.0, 0.2]) + v * offset_ms * 1e-3)
        _pose_xyz(node, start + offset_ms * MS, tuple(sent[-1]))
        node._step()
    np.testing.assert_allclose(points[0], sent[0], atol=1e-12)      # one pose: no velocity
    for point, x in zip(points[1:], sent[1:]):
        np.testing.assert_allclose(point, x + 0.004 * v, atol=1e-9)
    # Free space: the proxy published is the pose sent (a bridge reads that as no contact).
    np.testing.assert_allclose(np.array(proxies), np.array(sent), atol=1e-12)
    summary = node.summary()
    assert summary['contact_replies'] == 0
    assert summary['lead_s'] == 0.004 and summary['lead_limited'] == 0
    values = {kv.key: kv.value for kv in node.diagnostics_status().values}
    assert float(values['lead_s']) == 0.004
    # The lead off again: the pose's own point.
    [result] = node.set_parameters([rt.Parameter('tool.lead_s', value=0.0)])
    assert result.successful, result.reason
    _pose_xyz(node, start + 13 * MS, (0.0, 0.0, 0.2))
    node._step()
    np.testing.assert_allclose(points[-1], [0.0, 0.0, 0.2], atol=1e-12)


def test_tool_lead_out_of_range_is_refused_naming_the_parameter(make_node):
    node = make_node('-p', 'subdivisions:=2')
    [result] = node.set_parameters([rt.Parameter('tool.lead_s', value=0.5)])
    assert not result.successful and 'tool.lead_s' in result.reason
    assert node.tools[0].lead.lead_s == 0.0


def test_step_time_pose_stamps_is_refused_with_bdf2_naming_the_parameter(make_node):
    with pytest.raises(ValueError, match='parameter "step_time".*compiled_bdf2'):
        make_node('-p', 'subdivisions:=2', '-p', 'step_time:=pose_stamps',
                  '-p', 'integrator:=compiled_bdf2')
    rt.try_shutdown()
    node = make_node('-p', 'subdivisions:=2', '-p', 'integrator:=compiled_bdf2')  # auto
    assert node.step_clock.mode.value == 'fixed'
