"""The bridge node end to end over the ros_runtime seam (Cyclone DDS without rclpy)."""

import importlib.util
import json
import math
import os
import time

import numpy as np
import pytest

import ros_runtime as rt
from ros_runtime.msgs import (
    DiagnosticArray,
    DiagnosticStatus,
    Float64,
    Joy,
    PoseStamped,
    WrenchStamped,
)

from deformable_haptics_ros import bridge_node as bridge
from deformable_haptics_ros.bridge_node import PARAMETERS, HapticBridgeNode
from haptic_bridge import ServoMode
from launch_helpers import config_sections
from repo_paths import ROOT, HD_DOUBLE

CONFIG = os.path.join(ROOT, 'config', 'haptic_bridge.yaml')
WAIT_S = 15.0  # generous bound for process start and discovery on a loaded 2-core machine

_spec = importlib.util.spec_from_file_location(
    'hd_double_build', os.fspath(HD_DOUBLE / 'build.py')
)
_build = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_build)


@pytest.fixture
def ros(ros_domain):
    """``start(*ros_args)`` initialises ros_runtime in the module's domain; shut down after."""

    def start(*ros_args):
        rt.init(args=['test', '--ros-args', *ros_args])

    yield start
    rt.try_shutdown()


class Peer:
    """Stands in for the simulator: publishes proxy/feedback, records what the bridge sends."""

    def __init__(self):
        self.node = rt.Node('peer')
        self.poses, self.wrenches, self.buttons, self.diags = [], [], [], []
        self.couplings = []
        self.node.create_subscription(
            Float64, 'haptic/coupling', self.couplings.append, rt.QOS_LATCHED
        )
        self.node.create_subscription(
            PoseStamped, 'haptic/pose', self.poses.append, rt.QOS_SENSOR_DATA
        )
        self.node.create_subscription(
            WrenchStamped, 'haptic/wrench', self.wrenches.append, rt.QOS_SENSOR_DATA
        )
        self.node.create_subscription(
            Joy, 'haptic/buttons', self.buttons.append, rt.QOS_SENSOR_DATA
        )
        self.node.create_subscription(
            DiagnosticArray, '/diagnostics', self.diags.append, rt.QOS_DEFAULT
        )
        self.proxy_pub = self.node.create_publisher(
            PoseStamped, 'haptic/proxy', rt.QOS_SENSOR_DATA
        )
        self.feedback_pub = self.node.create_publisher(
            WrenchStamped, 'haptic/feedback', rt.QOS_SENSOR_DATA
        )

    def proxy(self, position, *, frame='haptic_base', age_s=0.0, stamp=None):
        msg = PoseStamped()
        msg.header.frame_id = frame
        if stamp is None:
            ns = self.node.get_clock().now().nanoseconds - int(age_s * 1e9)
            msg.header.stamp.sec, msg.header.stamp.nanosec = (
                ns // 1_000_000_000,
                ns % 1_000_000_000,
            )
        else:
            msg.header.stamp.sec, msg.header.stamp.nanosec = stamp.sec, stamp.nanosec
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = position
        self.proxy_pub.publish(msg)

    def answer(self, offset):
        """Reply to the latest pose like the simulator: its stamp, its position + offset."""
        if self.poses:
            pose = self.poses[-1]
            p = pose.pose.position
            self.proxy(
                (p.x + offset[0], p.y + offset[1], p.z + offset[2]), stamp=pose.header.stamp
            )


def _spin_until(nodes, predicate, timeout_s=WAIT_S, each=None):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if each is not None:
            each()
        for n in nodes:
            rt.spin_once(n, timeout_sec=0.002)
        if predicate():
            return True
    return predicate()


def test_yaml_defaults_match_declared_parameters():
    params = config_sections('haptic_bridge.yaml')['haptic_bridge']
    assert set(params) == set(PARAMETERS)
    for name, value in params.items():
        default = PARAMETERS[name].default
        assert type(value) is type(default), name  # floats written as 1.0, not 1
        assert value == default, name
        assert PARAMETERS[name].description, name


def test_a_reply_overtaken_on_the_wire_is_dropped_and_the_newer_one_stays(ros):
    """Replies can arrive out of order (two DDS paths, a simulator answering from a
    queue): a proxy or feedback answering an older pose than one already rendered on
    its topic is dropped and counted, so the device never steps back to an older proxy.
    """
    ros('--params-file', CONFIG, '-p', 'servo.mode:=thread', '-p', 'servo.realtime_priority:=0',
        '-p', 'mock.point:=[0.01, 0.02, 0.03]')
    node = HapticBridgeNode()
    try:
        peer = Peer()
        nodes = [node, peer.node]
        assert _spin_until(nodes, lambda: len(peer.poses) > 20)

        def pushing():   # 2 mm proxy: k * 2 mm = 0.4 N up (default k = 200 N/m)
            out = node.runner.latest()
            return out is not None and abs(out.force[2] - 0.4) < 1e-6

        assert _spin_until(nodes, pushing, each=lambda: peer.answer((0.0, 0.0, 0.002)))
        # Answer one pose on both topics, then two older poses.
        i = len(peer.poses) - 1
        newest, older = peer.poses[i].header.stamp, peer.poses[i - 10].header.stamp
        counts = node.counters()
        wrench = WrenchStamped()
        wrench.header.frame_id = 'haptic_base'
        for topic, stamp in (('proxy', newest), ('feedback', newest)):
            if topic == 'proxy':
                peer.proxy((0.01, 0.02, 0.032), stamp=stamp)
            else:
                wrench.header.stamp.sec, wrench.header.stamp.nanosec = stamp.sec, stamp.nanosec
                peer.feedback_pub.publish(wrench)
            assert _spin_until(nodes, lambda: node.counters()[f'{topic}_received']
                               > counts[f'{topic}_received'])
        # The older pose answered 4 mm up (0.8 N) after the newer one: dropped on both.
        peer.proxy((0.01, 0.02, 0.034), stamp=older)
        wrench.header.stamp.sec, wrench.header.stamp.nanosec = older.sec, older.nanosec
        peer.feedback_pub.publish(wrench)
        assert _spin_until(nodes, lambda: node.counters()['proxy_overtaken'] == 1
                           and node.counters()['feedback_overtaken'] == 1), node.counters()
        # Answered as before, the device never renders the older pose's 0.8 N.
        peak = [0.0]

        def watch():
            peer.answer((0.0, 0.0, 0.002))
            peak[0] = max(peak[0], float(node.runner.latest().force[2]))

        _spin_until(nodes, lambda: False, timeout_s=0.3, each=watch)
        # Still (or again) the newer pose's 0.4 N: waited for, as a stall of this process
        # longer than input.timeout_s (50 ms, a fresh CI machine compiling kernels beside
        # it) ramps the force out until answers flow again.
        assert _spin_until(nodes, pushing, each=watch), (node.runner.latest().force, peak)
        assert peak[0] < 0.4 + 1e-6, (node.runner.latest().force, peak)
        c = node.counters()
        assert c['proxy_not_our_pose'] == 0 and c['proxy_dropped'] >= 1, c
    finally:
        node.destroy_node()


def test_bridge_node_end_to_end_with_mock_in_servo_process(ros, tmp_path):
    summary_path = tmp_path / 'summary.json'
    ros(
        '--params-file',
        CONFIG,
        '-p',
        'mock.point:=[0.01, 0.02, 0.03]',
        '-p',
        f'summary_path:={summary_path}',
        '-p',
        'diagnostics_rate_hz:=10.0',
    )
    node = HapticBridgeNode()
    destroyed = False
    try:
        assert node.servo_mode is ServoMode.PROCESS
        peer = Peer()
        nodes = [node, peer.node]
        assert _spin_until(nodes, lambda: len(peer.poses) > 20)
        pose = peer.poses[-1]
        assert pose.header.frame_id == 'haptic_base'
        np.testing.assert_allclose(
            [pose.pose.position.x, pose.pose.position.y, pose.pose.position.z], [0.01, 0.02, 0.03]
        )
        assert pose.pose.orientation.w == pytest.approx(1.0)
        assert _spin_until(nodes, lambda: peer.wrenches and peer.buttons)
        assert list(peer.buttons[-1].buttons) == [0, 0]

        # Proxy held 2 mm above the stylus by the surface -> k * 2 mm = 0.4 N up
        # (default k = 200 N/m, clamp 0.88 N).
        def pushing():
            out = node.runner.latest()
            return out is not None and abs(out.force[2] - 0.4) < 1e-6

        assert _spin_until(nodes, pushing, each=lambda: peer.answer((0.0, 0.0, 0.002)))
        assert not node.runner.latest().stale

        # Out of contact the proxy equals the pose it answers: free space, no spring, still fresh.
        def free():
            out = node.runner.latest()
            return not out.stale and np.all(np.abs(out.force) < 1e-9)

        assert _spin_until(nodes, free, each=lambda: peer.answer((0.0, 0.0, 0.0)))
        assert node.counters()['proxy_free_space'] > 0

        # A proxy with an unknown stamp answers another bridge's pose: dropped, counted.
        peer.proxy((0.01, 0.02, 0.032))
        assert _spin_until(nodes, lambda: node.counters()['proxy_not_our_pose'] == 1)
        assert _spin_until(nodes, pushing, each=lambda: peer.answer((0.0, 0.0, 0.002)))

        # Bad messages are dropped, counted, and never reach the servo loop.
        before = node.runner.latest().force.copy()
        dropped_before = dict(node.proxy_gate.dropped)
        peer.proxy((0.01, 0.02, 0.05), frame='world')
        peer.proxy((math.nan, 0.02, 0.05))
        peer.proxy((0.01, 0.02, 0.05), age_s=5.0)

        def new_drops():
            return {k: n - dropped_before.get(k, 0) for k, n in node.proxy_gate.dropped.items()
                    if n != dropped_before.get(k, 0)}
        # One of each (a loaded machine may also age a valid answer past input.max_age_s).
        assert _spin_until(nodes, lambda: {'wrong frame_id', 'NaN or inf in the pose',
                                           'stale'} <= set(new_drops())), new_drops()
        assert all(new_drops()[k] == 1 for k in ('wrong frame_id', 'NaN or inf in the pose'))
        np.testing.assert_allclose(node.runner.latest().force, before, atol=1e-6)

        # The simulator stops: the force ramps to zero, the node keeps running and says so.
        assert _spin_until(
            nodes, lambda: node.runner.latest().stale and np.all(node.runner.latest().force == 0.0)
        )
        peer.diags.clear()

        def warned():
            return any(
                s.level == DiagnosticStatus.WARN and 'stale' in s.message
                for d in peer.diags
                for s in d.status
            )

        assert _spin_until(nodes, warned)
        status = peer.diags[-1].status[0]
        values = {kv.key: kv.value for kv in status.values}
        assert status.name == 'haptic_bridge: servo loop'
        assert values['stale'] == 'True' and values['proxy_dropped'] == '3'
        assert float(values['tick_interval_median_ms']) > 0.0
        # The passivity observer's figures: the stylus held still, so no work either way.
        assert values['passivity_controller'] == 'True'
        assert values['passivity_limited_ticks'] == '0'
        assert float(values['injected_energy_total_j']) == 0.0 == float(values['contact_energy_j'])
        assert node.runner.alive
        node.destroy_node()
        destroyed = True
    finally:
        if not destroyed:
            node.destroy_node()
    summary = json.loads(summary_path.read_text())
    assert (
        summary['ticks'] > 0 and summary['poses_published'] > 0 and summary['proxy_received'] > 0
    )
    assert summary['proxy_dropped'] == 3 and summary['wrenches_published'] > 0
    assert summary['peak_force_n'] == pytest.approx(0.4, abs=1e-6)
    assert summary['fault'] == '' and summary['servo_mode'] == 'process'
    assert summary['injected_energy_j'] == 0.0 and summary['passivity_limited_ticks'] == 0
    assert summary['servo']['passivity_controller'] is True
    assert summary['device_info']['passivity_controller'] is True
    assert node.summary == summary


def test_bridge_node_on_hd_double_reports_device_fault(ros, tmp_path, monkeypatch):
    lib = _build.build_hd_double(tmp_path)
    monkeypatch.setenv('HD_DOUBLE_POSITION_MM', '10,20,30')
    monkeypatch.setenv('HD_DOUBLE_FAULT_AFTER_TICKS', '1500')
    ros(
        '-p',
        'device:=openhaptics',
        '-p',
        f'openhaptics.library_path:={lib}',
        '-p',
        'diagnostics_rate_hz:=10.0',
    )
    node = HapticBridgeNode()
    try:
        peer = Peer()
        nodes = [node, peer.node]
        assert _spin_until(nodes, lambda: len(peer.poses) > 5)
        p = peer.poses[-1].pose.position
        np.testing.assert_allclose(
            [p.x, p.y, p.z], [0.010, -0.030, 0.020]
        )  # device mm -> haptic_base m
        assert not peer.wrenches  # a real device reports no user force

        def errored():
            return any(
                s.level == DiagnosticStatus.ERROR and 'HD_DEVICE_FAULT' in s.message
                for d in peer.diags
                for s in d.status
            )

        assert _spin_until(nodes, errored, each=lambda: peer.proxy((0.010, -0.030, 0.025)))
        out = node.runner.latest()
        assert out.faulted and np.all(out.force == 0.0)
    finally:
        node.destroy_node()
    assert 'HD_DEVICE_FAULT' in node.summary['fault']


def test_main_exits_nonzero_when_the_device_will_not_open(ros_domain, tmp_path):
    status = bridge.main(
        [
            'haptic_bridge',
            '--ros-args',
            '-p',
            'device:=openhaptics',
            '-p',
            f'openhaptics.library_path:={tmp_path / "libHD.so"}',
        ]
    )
    assert status == 1
    assert not rt.ok()


@pytest.mark.parametrize(
    'arg',
    [
        'mock.scenario:=wiggle',
        'coupling.stiffness_n_per_m:=-5.0',
        'coupling.stiffness_n_per_m:=5',
        'servo.mode:=fiber',
        'mock.scenario:=replay',
    ],
)
def test_main_exits_nonzero_on_bad_parameters(ros_domain, arg):
    assert bridge.main(['haptic_bridge', '--ros-args', '-p', arg]) == 2
    assert not rt.ok()


def test_bridge_announces_the_stiffness_it_renders_on_haptic_coupling(ros):
    # 1000 N/m asked, the mock's nominal max is 400 N/m: the clamped value is announced.
    ros('-p', 'servo.mode:=thread', '-p', 'coupling.stiffness_n_per_m:=1000.0')
    node = HapticBridgeNode()
    try:
        peer = Peer()
        nodes = [node, peer.node]
        assert _spin_until(nodes, lambda: peer.couplings)
        assert peer.couplings[-1].data == 400.0 == node.device_info['stiffness_n_per_m']
        [result] = node.set_parameters([rt.Parameter('coupling.stiffness_n_per_m', value=150.0)])
        assert result.successful, result.reason
        assert _spin_until(nodes, lambda: peer.couplings[-1].data == 150.0)
        assert _spin_until(nodes, lambda: node.runner.latest().stiffness_n_per_m == 150.0)
    finally:
        node.destroy_node()


def test_an_old_parameter_name_is_still_accepted_with_a_warning(ros, capfd):
    ros('-p', 'stiffness_n_per_m:=150.0', '-p', 'servo_mode:=thread')
    node = HapticBridgeNode()
    try:
        assert node.get_parameter('coupling.stiffness_n_per_m').value == 150.0
        assert node.servo_mode is ServoMode.THREAD
        assert node.device_info['stiffness_n_per_m'] == 150.0
    finally:
        node.destroy_node()
    err = capfd.readouterr().err
    assert "'stiffness_n_per_m' is deprecated: use 'coupling.stiffness_n_per_m'" in err, err
    assert 'passivity controller on' in err, err          # the start report says so
