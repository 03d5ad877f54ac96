"""The bridge against a hostile or broken wire: whose replies it renders, spoofed proxy
streams, a second simulator, and its own death by SIGKILL (issue 10).
"""

import os
import signal
import random
import time

import numpy as np
import pytest

import ros_runtime as rt
from ros_runtime.msgs import DiagnosticArray, PoseStamped

from deformable_haptics_ros import conversions as conv
from repo_paths import ROOT

CONFIG = os.path.join(ROOT, 'config', 'haptic_bridge.yaml')
WAIT_S = 30.0  # generous bound for process start and discovery on a loaded 2-core machine


@pytest.fixture
def ros(monkeypatch, domain_id):
    """This process in the module's domain; ``start(*ros_args)`` initialises ros_runtime."""
    monkeypatch.setenv('ROS_DOMAIN_ID', str(domain_id))
    monkeypatch.delenv('CYCLONEDDS_URI', raising=False)

    def start(*ros_args):
        rt.init(args=['test', '--ros-args', *ros_args])

    yield start
    rt.try_shutdown()


def _spin_until(nodes, predicate, timeout_s=WAIT_S, each=None, rng=None):
    """Spin ``nodes`` in turn until ``predicate``; with ``rng``, the nodes after the
    first in a new random order each round (so no node always publishes last).
    """
    deadline = time.monotonic() + timeout_s
    order = list(nodes)
    while time.monotonic() < deadline:
        if each is not None:
            each()
        if rng is not None:
            order[1:] = rng.sample(order[1:], len(order) - 1)
        for n in order:
            rt.spin_once(n, timeout_sec=0.002)
        if predicate():
            return True
    return predicate()


class Answerer:
    """A stand-in simulator: answers each pose it sees on haptic/pose with its stamp."""

    def __init__(self, name='answerer'):
        self.node = rt.Node(name)
        self.poses, self.diags = [], []
        self.node.create_subscription(PoseStamped, 'haptic/pose', self.poses.append,
                                      rt.QOS_SENSOR_DATA)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self.diags.append,
                                      rt.QOS_DEFAULT)
        self.proxy_pub = self.node.create_publisher(PoseStamped, 'haptic/proxy',
                                                    rt.QOS_SENSOR_DATA)

    def answer(self, offset):
        """Reply to the latest pose: its stamp, its position + ``offset`` [m]."""
        if not self.poses:
            return
        pose = self.poses[-1]
        msg = PoseStamped()
        msg.header.frame_id = pose.header.frame_id
        msg.header.stamp.sec, msg.header.stamp.nanosec = pose.header.stamp.sec, \
            pose.header.stamp.nanosec
        p = conv.point_from_ros(pose.pose.position) + np.asarray(offset)
        conv.pose_to_ros(msg, p)
        self.proxy_pub.publish(msg)

    def diag_values(self):
        """The latest bridge diagnostics as {key: value} ({} before the first)."""
        if not self.diags:
            return {}
        return {kv.key: kv.value for kv in self.diags[-1].status[0].values}


# --- SIGKILL of the bridge: the servo process ramps to zero and cleans up ---------------

def _children(pid):
    """Process ids whose parent is ``pid``."""
    out = []
    for entry in os.listdir('/proc'):
        if not entry.isdigit():
            continue
        try:
            with open(f'/proc/{entry}/stat') as fh:
                fields = fh.read().rsplit(')', 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(entry))
    return out


def _running(pid):
    """The process exists and is not a zombie."""
    try:
        with open(f'/proc/{pid}/stat') as fh:
            return fh.read().rsplit(')', 1)[1].split()[0] != 'Z'
    except OSError:
        return False


def _shm_blocks(pid):
    """The /dev/shm files process ``pid`` has mapped."""
    with open(f'/proc/{pid}/maps') as fh:
        return {line.split()[-1] for line in fh if '/dev/shm/' in line}


@pytest.mark.slow          # the bridge executable as a process, killed
def test_sigkill_of_the_bridge_ramps_the_force_to_zero_and_releases_the_shm(
        ros, spawn_node, node_env, tmp_path):
    record, log = tmp_path / 'forces.csv', tmp_path / 'bridge.log'
    bridge = spawn_node('deformable_haptics_ros.bridge_node', log, '--params-file', CONFIG,
                        '-p', f'servo.force_record_path:={record}', '-p',
                        'diagnostics_rate_hz:=10.0', '-p', 'servo.realtime_priority:=0',
                        env=dict(node_env, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST'))
    ros()
    peer = Answerer()

    def pushing():          # 2 mm proxy offset x 200 N/m = 0.4 N, ramped in
        force = peer.diag_values().get('force_n', '0 0 0').split()
        return abs(float(force[2]) - 0.4) < 1e-3

    try:
        assert _spin_until([peer.node], pushing,
                           each=lambda: peer.answer((0.0, 0.0, 0.002))), log.read_text()
    finally:
        peer.node.destroy_node()   # under rclpy a node outlives the context's shutdown
    servo = [pid for pid in _children(bridge.pid)
             if 'haptic_servo' in open(f'/proc/{pid}/cmdline').read()
             or _shm_blocks(pid)]
    assert servo, 'no servo process found'
    blocks = set().union(*(_shm_blocks(pid) for pid in servo))
    helpers = _children(bridge.pid)           # the servo process and the resource tracker
    assert blocks
    os.kill(bridge.pid, signal.SIGKILL)
    bridge.wait(timeout=10)
    deadline = time.monotonic() + WAIT_S
    while any(map(_running, helpers)) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(map(_running, helpers)), 'the servo process outlived its bridge'
    text = log.read_text()
    assert 'Traceback' not in text and 'BrokenPipeError' not in text, text
    assert 'leaked' not in text, text
    assert not any(os.path.exists(b) for b in blocks), blocks
    forces = np.loadtxt(record, delimiter=',', skiprows=1)
    magnitude = np.linalg.norm(forces[:, 1:], axis=1)
    assert magnitude[-1] == 0.0
    held = np.flatnonzero(magnitude > 0.39)
    assert held.size, 'the force never reached the held 0.4 N'
    tail = magnitude[held[-1]:]
    # A ramp, not a cut: the force falls in small steps, never rising, until it is zero.
    assert np.all(np.diff(tail) <= 1e-9)
    assert np.max(-np.diff(tail)) < 0.05, np.max(-np.diff(tail))


# --- two bridges on one simulator, a second simulator ----------------------------------

def _bridge(name, point):
    from deformable_haptics_ros.bridge_node import HapticBridgeNode
    return HapticBridgeNode(cli_args=['--ros-args', '-r', f'__node:={name}', '-p',
                                      f'mock.point:={point}'])


def test_two_bridges_on_one_simulator_render_free_space_and_drop_each_others_replies(ros):
    from deformable_haptics_ros.simulator_node import SimulatorNode
    # Both styli above the default body (a 5 cm sphere at the origin), 2 cm apart: a
    # reply to one bridge's pose, rendered by the other, would pull it 2 cm (0.88 N).
    ros('-p', 'servo.mode:=thread', '-p', 'servo.realtime_priority:=0')
    nodes = []
    try:
        nodes.append(SimulatorNode())
        a = _bridge('bridge_a', '[0.0, 0.0, 0.07]')
        nodes.append(a)
        b = _bridge('bridge_b', '[0.02, 0.0, 0.07]')
        nodes.append(b)
        bridges = (a, b)

        # One simulator has one tool: it answers whichever pose came last, so each bridge
        # gets replies to its own poses and to the other's. The bridges are spun in a
        # random order each round: in a fixed order the later one's pose is always the
        # last, and the other bridge would hardly ever get an answer of its own.
        rng = random.Random(20261216)

        def settled():
            return all(n.counters()['proxy_not_our_pose'] > 20
                       and n.counters()['proxy_free_space'] > 20 for n in bridges)

        assert _spin_until(nodes, settled, rng=rng), [n.counters() for n in bridges]
        _spin_until(nodes, lambda: False, timeout_s=1.0, rng=rng)
        for n in bridges:
            c = n.counters()
            assert c['proxy_dropped'] == 0 and c['feedback_not_our_pose'] > 20, c
            # Free space on both devices: not one tick of force, ever.
            assert n.runner.latest().peak_force_n == 0.0
    finally:
        for n in reversed(nodes):
            n.destroy_node()


def test_a_second_simulator_on_the_reply_topic_is_reported(ros):
    ros('-p', 'servo.mode:=thread', '-p', 'servo.realtime_priority:=0')
    bridge = _bridge('bridge', '[0.0, 0.0, 0.07]')
    first = second = None
    try:
        first = Answerer('simulator')
        nodes = [bridge, first.node]
        assert _spin_until(nodes, lambda: bridge.counters()['proxy_free_space'] > 20
                           and bridge.counters()['proxy_publishers'] == 1,
                           each=lambda: first.answer((0.0, 0.0, 0.0)))
        assert 'publishers' not in bridge.diagnostics_status().message
        second = Answerer('second_simulator')
        nodes.append(second.node)

        def reported():
            status = bridge.diagnostics_status()
            return bridge.counters()['proxy_publishers'] == 2 and status.level == status.WARN \
                and '2 publishers on haptic/proxy' in status.message

        def both():
            first.answer((0.0, 0.0, 0.0))
            second.answer((0.0, 0.0, 0.003))

        assert _spin_until(nodes, reported, each=both), bridge.diagnostics_status().message
    finally:
        bridge.destroy_node()
        for peer in (first, second):
            if peer is not None:
                peer.node.destroy_node()


# --- a spoofed proxy stream: the force may not chatter ---------------------------------

def test_a_spoofed_alternating_proxy_stream_cannot_make_the_force_chatter(ros):
    """Replies to the bridge's own poses (a spoofer reads haptic/pose), 5 mm to one side,
    then the other, flipping every 5 poses (before the bound: 157 sign changes in 3 s).
    """
    ros('-p', 'servo.mode:=thread', '-p', 'servo.realtime_priority:=0')
    bridge = _bridge('bridge', '[0.0, 0.0, 0.07]')
    spoofer = None
    try:
        spoofer = Answerer('spoofer')
        nodes = [bridge, spoofer.node]
        flips = [0]

        def spoof():
            flips[0] += 1
            spoofer.answer((0.0, 0.0, 0.005 if flips[0] // 5 % 2 else -0.005))

        assert _spin_until(nodes, lambda: bridge.counters()['proxy_received'] > 100, each=spoof)
        start = bridge.runner.device.recorded_forces().shape[0]
        _spin_until(nodes, lambda: False, timeout_s=3.0, each=spoof)
        record = bridge.runner.device.recorded_forces()[start:]
    finally:
        bridge.destroy_node()
        if spoofer is not None:
            spoofer.node.destroy_node()
    seconds = record[-1, 0] - record[0, 0]
    fz = record[:, 3]
    signs = np.sign(fz[np.abs(fz) > 0.1 * 0.88])
    changes = int(np.count_nonzero(np.diff(signs)))
    assert np.abs(fz).max() > 0.5                   # the stream does drive the device
    # At most safety.max_force_reversals_hz (20) reversals in any second.
    assert changes <= 20 * np.ceil(seconds), (changes, seconds)


# --- logging and counting that an input cannot blow up ---------------------------------

class _FlappingRunner:
    """A runner whose input turns stale and fresh again every poll."""

    alive = True

    def __init__(self):
        self.polls = 0

    def poll_events(self):
        return []

    def latest(self):
        self.polls += 1
        return type('Out', (), {'stale': self.polls % 2 == 0})()


def test_a_flapping_input_logs_at_most_one_stale_line_per_interval():
    from haptic_bridge.servo_health import ServoWatch
    watch, runner = ServoWatch(warn_interval_s=2.0), _FlappingRunner()
    lines = []
    for i in range(2000):              # 100 s of polls every 50 ms, a change at each one
        lines += watch.poll(runner, now=i * 0.05)
    assert 40 <= len(lines) <= 51, len(lines)
    assert any('changes since the last line' in text for _, text in lines)


class _ScriptedRunner:
    """A runner whose input is stale or fresh as a script says, by poll time."""

    alive = True

    def __init__(self, spells):
        self.spells, self.now = spells, 0.0      # [(until_s, stale)], ascending

    def poll_events(self):
        return []

    def latest(self):
        stale = next(st for until, st in self.spells if self.now < until)
        return type('Out', (), {'stale': stale})()


def test_a_stop_after_steady_input_is_said_at_once_even_inside_the_interval():
    from haptic_bridge.servo_health import ServoWatch
    # fresh; a 60 ms hiccup at 1.0 s (said); steady again; the simulator stops at 2.2 s,
    # 1.2 s after the last line: inside the 2 s interval, and still said at once.
    runner = _ScriptedRunner([(1.0, False), (1.06, True), (2.2, False), (9.0, True)])
    watch, said = ServoWatch(warn_interval_s=2.0, steady_s=0.5), []
    for i in range(300):
        runner.now = i * 0.01
        said += [(runner.now, text) for _, text in watch.poll(runner, now=runner.now)]
    stale_lines = [t for t, text in said if 'stale' in text]
    assert stale_lines[0] == pytest.approx(1.0) and len(stale_lines) == 2, said
    assert 2.2 <= stale_lines[1] < 2.25, said


def test_a_huge_frame_id_gives_bounded_log_lines(ros, capfd):
    ros('-p', 'servo.mode:=thread', '-p', 'servo.realtime_priority:=0')
    bridge = _bridge('bridge', '[0.0, 0.0, 0.07]')
    try:
        msg = PoseStamped()
        msg.header.frame_id = 'x' * (1 << 20)                   # 1 MiB
        conv.ns_to_stamp(bridge.get_clock().now().nanoseconds, msg.header.stamp)
        start = time.monotonic()
        for _ in range(200):
            bridge._on_proxy(msg)
        elapsed = time.monotonic() - start
        assert bridge.counters()['proxy_dropped'] == 200
        interval = bridge.proxy_gate.warn_interval_s
    finally:
        bridge.destroy_node()
    err = capfd.readouterr().err
    dropped = [line for line in err.splitlines() if 'dropped message' in line]
    assert 1 <= len(dropped) <= 1 + elapsed / interval           # throttled per reason
    assert max(map(len, err.splitlines())) < 4096


def test_a_flood_above_the_reader_queue_is_counted(ros):
    ros('-p', 'servo.mode:=thread', '-p', 'servo.realtime_priority:=0')
    bridge = _bridge('bridge', '[0.0, 0.0, 0.07]')
    flooder = None
    try:
        flooder = Answerer('flooder')
        nodes = [bridge, flooder.node]
        assert _spin_until(nodes, lambda: flooder.poses and bridge.count_publishers(
            'haptic/proxy') == 1)
        for _ in range(20000):          # far faster than the bridge takes them
            flooder.answer((0.0, 0.0, 0.0))

        def counted():
            c = bridge.counters()
            return c['proxy_reader_dropped'] + c['proxy_dropped'] > 0
        assert _spin_until(nodes, counted), bridge.counters()
    finally:
        bridge.destroy_node()
        if flooder is not None:
            flooder.node.destroy_node()


def test_the_injection_bounds_are_live_parameters_with_ranges(ros):
    ros('-p', 'servo.mode:=thread', '-p', 'servo.realtime_priority:=0')
    bridge = _bridge('bridge', '[0.0, 0.0, 0.07]')
    try:
        limiter = bridge.runner.loop.core.safety.limiter
        assert (limiter.max_power_w, limiter.max_reversals_hz) == (0.05, 20.0)
        results = bridge.set_parameters([rt.Parameter('safety.max_injected_power_w', value=0.2),
                                         rt.Parameter('safety.max_force_reversals_hz',
                                                      value=5.0)])
        assert all(r.successful for r in results), results
        assert _spin_until([bridge], lambda: bridge.runner.latest().settings_version >= 2)
        assert (limiter.max_power_w, limiter.max_reversals_hz) == (0.2, 5.0)
        values = {kv.key: kv.value for kv in bridge.diagnostics_status().values}
        assert values['max_injected_power_w'] == '0.2'
        for name, value in (('safety.max_injected_power_w', 5.0),
                            ('safety.max_force_reversals_hz', 0.0)):
            [result] = bridge.set_parameters([rt.Parameter(name, value=value)])
            assert not result.successful                  # outside the declared range
        assert (limiter.max_power_w, limiter.max_reversals_hz) == (0.2, 5.0)
    finally:
        bridge.destroy_node()
