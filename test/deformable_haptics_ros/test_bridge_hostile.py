"""The bridge against a hostile or broken wire: whose replies it renders, spoofed proxy
streams, a second simulator, and its own death by SIGKILL (issue 10).
"""

import os
import signal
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

    assert _spin_until([peer.node], pushing, each=lambda: peer.answer((0.0, 0.0, 0.002))), \
        log.read_text()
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
