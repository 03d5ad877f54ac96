"""Hostile parameters and peers for the simulator node (issue 10, items 2, 5 and 6).

No accepted parameter can stall a step: the declared ranges are swept at their
extremes through the node's own parameter path (:func:`scene_from`); every
configuration is either refused with a message naming a parameter or steps within
the explicit substep cap. A few extremes run as processes that get poses and must
end on SIGINT with exit 0 (``stop``'s 30 s is a hang detector, not a timing bound).
``~/refine`` keeps within its limits; a second simulator or bridge is reported.
"""
import itertools
import re
import subprocess
import time

import numpy as np
import pytest

import node_processes
import ros_runtime as rt
from ros_runtime.msgs import Float64, PoseStamped, WrenchStamped

from deformable_haptics_ros import contract
from deformable_haptics_ros.node_parameters import EXIT_BAD_PARAMETERS
from deformable_haptics_ros.simulator_node import PARAMETERS
from deformable_haptics_ros.simulator_parameters import scene_from

HANG_S = 120.0        # start-up (kernels from the cache) on a loaded 2-core machine
TOP = np.array([0.0, 0.0, 0.051])
SIM = 'deformable_haptics_ros.simulator_node'

EXTREMES = {
    'moduli': (0.0, 1e9),         # material.surface_modulus_pa and inner_modulus_pa
    'material.mass_kg': (PARAMETERS['material.mass_kg'].lo, PARAMETERS['material.mass_kg'].hi),
    'rate_hz': (PARAMETERS['rate_hz'].lo, PARAMETERS['rate_hz'].hi),
    'max_substeps': (PARAMETERS['max_substeps'].lo, PARAMETERS['max_substeps'].hi),
    'integrator': ('implicit_euler', 'semi_implicit_euler'),
    'material.bulk_modulus_pa': (0.0, PARAMETERS['material.bulk_modulus_pa'].hi),
    'floating': (False, True),
}


def _params(**overrides):
    p = {name: spec.default for name, spec in PARAMETERS.items()}
    p.update(overrides)
    return p


def _configurations():
    for values in itertools.product(*EXTREMES.values()):
        case = dict(zip(EXTREMES, values))
        moduli = case.pop('moduli')
        case.update({'material.surface_modulus_pa': moduli,
                     'material.inner_modulus_pa': moduli})
        yield case


def test_every_extreme_configuration_is_refused_by_name_or_steps_within_the_cap():
    refused, accepted = [], []
    for case in _configurations():
        p = _params(subdivisions=1, **case)           # 42 nodes: the same bounds, cheaper
        try:
            scene = scene_from(p)
        except ValueError as exc:
            names = re.findall(r'"([a-z_.*]+)"', str(exc))
            assert names and all(n.rstrip('.*') in str(PARAMETERS.keys()) for n in names), exc
            refused.append((case, str(exc)))
            continue
        cap = p['max_substeps'] if p['integrator'] == 'semi_implicit_euler' else 1
        dt = 1.0 / p['rate_hz']
        for k in range(3):
            reply = scene.step(TOP - [0.0, 0.0, 0.002 * k], None, dt)
            assert reply.stats is None or reply.stats.substeps <= cap, case
            assert reply.answered or reply.problem, case
            if reply.answered:
                assert np.all(np.isfinite(reply.force_device)), case
        accepted.append(case)
    # Both outcomes happen, and the issue's two stalls are among the refused.
    assert accepted and refused
    explicit = [c for c, _ in refused if c['integrator'] == 'semi_implicit_euler']
    assert any(c['material.surface_modulus_pa'] == 1e9 and c['rate_hz'] == 1.0
               for c in explicit)


@pytest.mark.parametrize('overrides, names', [
    ({'integrator': 'semi_implicit_euler', 'material.surface_modulus_pa': 1e9,
      'material.inner_modulus_pa': 1e9, 'rate_hz': 50.0}, ('rate_hz', 'max_substeps')),
    ({'integrator': 'semi_implicit_euler', 'material.mass_kg': 1e-6}, ('material.*',)),
])
def test_the_issue_configurations_are_refused_with_the_parameters_and_the_remedy(overrides,
                                                                                  names):
    with pytest.raises(ValueError) as info:
        scene_from(_params(**overrides))
    text = str(info.value)
    assert all(f'"{n}"' in text for n in names) and 'substeps' in text
    assert 'implicit_euler' in text


def test_a_rate_that_keeps_within_the_cap_is_named_and_accepted():
    overrides = {'integrator': 'semi_implicit_euler', 'material.inner_modulus_pa': 3e5,
                 'subdivisions': 2, 'rate_hz': 50.0}
    with pytest.raises(ValueError, match=r'rate_hz >= ([0-9.e+]+)') as info:
        scene_from(_params(**overrides))
    rate = float(re.search(r'rate_hz >= ([0-9.e+]+)', str(info.value)).group(1))
    scene = scene_from(_params(**{**overrides, 'rate_hz': rate}))
    assert scene.step(TOP, None, 1.0 / rate).stats.substeps <= PARAMETERS['max_substeps'].default


# --- in process: live sets, ~/refine, peers ------------------------------------------------

def _set(node, **values):
    return node.set_parameters_atomically([rt.Parameter(n, value=v) for n, v in values.items()])


@pytest.mark.parametrize('values', [{'material.mass_kg': 1e-6}, {'rate_hz': 1.0},
                                    {'material.inner_modulus_pa': 1e9}])
def test_a_live_set_that_would_break_the_cap_is_refused_with_the_reason(make_simulator, values):
    node = make_simulator(integrator='semi_implicit_euler', subdivisions=2)
    model, dt = node.scene.model, node.dt
    result = _set(node, **values)
    assert not result.successful
    assert '"max_substeps"' in result.reason and 'substeps' in result.reason
    assert node.scene.model is model and node.dt == dt
    assert _set(node, **{'material.mass_kg': 0.3}).successful        # heavier: fine


def test_refine_requests_beyond_the_limits_are_refused_counted_and_in_diagnostics(make_simulator):
    node = make_simulator(subdivisions=2, **{'refine.min_interval_s': 60.0})
    msg = Float64()
    msg.data = 0.0
    for _ in range(3):                                   # three requests at once
        node._on_refine(msg)
    s = node.summary()
    assert s['refinements'] == 1 and s['refinements_refused'] == 2
    values = {kv.key: kv.value for kv in node.diagnostics_status().values}
    assert values['refinements_refused'] == '2'
    count = node.scene.model.particle_count
    assert _set(node, **{'refine.min_interval_s': 0.0, 'refine.max_nodes': count}).successful
    msg.data = 10.0                                      # the whole body
    node._on_refine(msg)
    assert node.scene.model.particle_count == count and node.summary()['refinements_refused'] == 3


def _spin_until(nodes, predicate, timeout_s=30.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not predicate():
        for n in nodes:
            rt.spin_once(n, timeout_sec=0.05)
    return predicate()


def test_a_second_bridge_is_reported(make_simulator):
    node = make_simulator(subdivisions=1)
    bridges = [rt.Node('bridge_a'), rt.Node('bridge_b')]
    try:
        bridges[0].create_publisher(PoseStamped, contract.TOPIC_POSE, rt.QOS_SENSOR_DATA)
        # One bridge: counted, and nothing to warn about.
        assert _spin_until([node, *bridges], lambda: not node.check_peers()
                           and node.peers[contract.TOPIC_POSE] == 1)
        bridges[1].create_publisher(PoseStamped, contract.TOPIC_POSE, rt.QOS_SENSOR_DATA)
        assert _spin_until([node, *bridges], lambda: node.check_peers() != [])
        [warning] = node.check_peers()
        assert '2 publishers on haptic/pose' in warning and 'one simulator serves one tool' \
            in warning
        status = node.diagnostics_status()
        values = {kv.key: kv.value for kv in status.values}
        assert '"haptic/pose": 2' in values['publishers'] and 'one tool' in status.message
    finally:
        for bridge in bridges:
            bridge.destroy_node()


def test_a_second_simulator_is_reported(make_simulator):
    node = make_simulator(subdivisions=1)
    other = rt.Node('other_simulator')          # answers on the same reply topics
    try:
        assert _spin_until([node, other], lambda: not node.check_peers()
                           and node.peers[contract.TOPIC_FEEDBACK] == 1)   # its own
        other.create_publisher(WrenchStamped, contract.TOPIC_FEEDBACK, rt.QOS_SENSOR_DATA)
        other.create_publisher(PoseStamped, contract.TOPIC_PROXY, rt.QOS_SENSOR_DATA)
        assert _spin_until([node, other], lambda: len(node.check_peers()) == 2)
        assert all('another simulator' in w for w in node.check_peers())
        assert 'another simulator' in node.diagnostics_status().message
    finally:
        other.destroy_node()


# --- as processes: start, poses, SIGINT -------------------------------------------------

def _wait_ready(proc, log_path):
    deadline = time.monotonic() + HANG_S
    while time.monotonic() < deadline and proc.poll() is None:
        with open(log_path) as fh:
            if 'ready:' in fh.read():
                return True
        time.sleep(0.2)
    return False


def _send_poses(node, pub, seconds, until=None):
    """Poses at ~300 Hz, lowering 2e-5 m each, for ``seconds`` or until ``until()``."""
    deadline = time.monotonic() + seconds
    msg = PoseStamped()
    msg.header.frame_id = contract.DEVICE_FRAME
    msg.pose.orientation.w = 1.0
    k = 0
    while time.monotonic() < deadline and not (until and until()):
        msg.header.stamp = node.get_clock().now().to_msg()
        msg.pose.position.z = 0.056 - 0.00002 * k
        pub.publish(msg)
        rt.spin_once(node, timeout_sec=0.003)
        k += 1


@pytest.mark.parametrize('args', [
    ('-p', 'integrator:=semi_implicit_euler', '-p', 'subdivisions:=2'),
    ('-p', 'material.surface_modulus_pa:=1e9', '-p', 'material.inner_modulus_pa:=1e9',
     '-p', 'material.bulk_modulus_pa:=1e9', '-p', 'material.mass_kg:=1e-6',
     '-p', 'newton_iterations:=20', '-p', 'cg_tolerance:=1e-12', '-p', 'rate_hz:=5000.0'),
    ('-p', 'floating:=true', '-p', 'material.surface_modulus_pa:=1e9',
     '-p', 'material.inner_modulus_pa:=1e9', '-p', 'rate_hz:=1.0'),
], ids=['explicit', 'implicit-extremes', 'floating-1Hz'])
@pytest.mark.slow
def test_accepted_extremes_answer_and_end_on_sigint(ros_domain, node_env, spawn_node, tmp_path,
                                                    args):
    log = tmp_path / 'sim.log'
    # Loopback discovery, as this process has it (conftest): the two must match.
    proc = spawn_node(SIM, log, *args,
                      env=dict(node_env, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST'))
    assert _wait_ready(proc, log), log.read_text()[-2000:]
    rt.init(args=['test'])
    node = rt.Node('pose_source')
    replies = []
    try:
        pub = node.create_publisher(PoseStamped, contract.TOPIC_POSE, rt.QOS_SENSOR_DATA)
        node.create_subscription(WrenchStamped, contract.TOPIC_FEEDBACK, replies.append,
                                 rt.QOS_SENSOR_DATA)
        # Poses until the first reply (discovery on a loaded machine: seconds), then 1 s more.
        _send_poses(node, pub, HANG_S, until=lambda: bool(replies))
        assert replies, log.read_text()[-2000:]
        _send_poses(node, pub, 1.0)
    finally:
        node.destroy_node()
        rt.try_shutdown()
    t0 = time.monotonic()
    rc = node_processes.stop(proc)            # SIGINT; killed after 30 s (a hang)
    print(f'{args}: exit {rc} {time.monotonic() - t0:.2f} s after SIGINT')
    assert rc == 0, log.read_text()[-2000:]


@pytest.mark.parametrize('args', [
    ('-p', 'integrator:=semi_implicit_euler', '-p', 'material.surface_modulus_pa:=1e9',
     '-p', 'material.inner_modulus_pa:=1e9', '-p', 'rate_hz:=50.0'),
    ('-p', 'integrator:=semi_implicit_euler', '-p', 'material.mass_kg:=1e-6'),
], ids=['stiff-50Hz', 'light-300Hz'])
@pytest.mark.slow
def test_the_issue_stalls_exit_2_naming_the_parameters(spawn_node, tmp_path, args):
    log = tmp_path / 'sim.log'
    proc = spawn_node(SIM, log, *args)
    try:
        rc = proc.wait(timeout=HANG_S)
    except subprocess.TimeoutExpired:          # still running: the configuration was taken
        rc = None
    text = log.read_text()
    assert rc == EXIT_BAD_PARAMETERS, text[-2000:]
    assert '"max_substeps"' in text and '"integrator"' in text and 'Traceback' not in text


def test_the_default_cap_admits_the_default_body_with_the_explicit_integrator():
    scene = scene_from(_params(integrator='semi_implicit_euler'))
    assert scene.check_step_work(1.0 / PARAMETERS['rate_hz'].default) <= \
        PARAMETERS['max_substeps'].default
