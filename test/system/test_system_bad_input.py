"""Bad input to a running simulator process: it drops it, counts it, and goes on.

The simulator runs as its own process (config/simulator.yaml, with
``input.max_rate_hz`` lowered to 200 Hz so a flood from one Python publisher
is a flood). The test process publishes on haptic/pose, in turn: NaN and inf
poses, poses in the wrong frame, stale, future and zero stamps, poses far
outside the workspace, a flood of 20 000 messages, then valid poses. It
records every haptic/feedback, haptic/proxy and /diagnostics message.
"""
import json
import math
import os
import signal
import time

import numpy as np
import pytest

import ros_runtime as rt
from ros_runtime.msgs import DiagnosticArray, Mesh, PoseStamped, WrenchStamped

from deformable_haptics_ros import conversions as conv
import node_processes
from repo_paths import CONFIG
from ros_graph import joined_domain, spin_until

pytestmark = pytest.mark.slow          # a simulator process and 20 000 messages

WAIT_S = 60.0             # upper bound of each wait for an event on a loaded 2-core machine
MAX_RATE_HZ = 200.0
PER_KIND = 30             # bad messages of each kind
FLOOD = 20_000
VALID_Z = 0.2             # valid poses: 20 cm above the 5 cm body, in the 2 m workspace [m]

# kind -> (a word of the drop reason in the summary, how to spoil a fresh, valid pose)
BAD = {
    'nan': ('NaN', lambda m, i, now: _set(m, position=(math.nan, 0.0, VALID_Z) if i % 3 == 0
                                          else (0.0, math.inf, VALID_Z) if i % 3 == 1
                                          else None, orientation=(0.0, 0.0, math.nan, 1.0)
                                          if i % 3 == 2 else None)),
    'wrong_frame': ('frame', lambda m, i, now: _set(m, frame=('world', 'map', '')[i % 3])),
    'stale': ('stale', lambda m, i, now: _set(m, stamp_ns=now - 2_000_000_000 - i * 1_000_000)),
    'future': ('future', lambda m, i, now: _set(m, stamp_ns=now + 2_000_000_000 + i * 1_000_000)),
    'unstamped': ('unstamped', lambda m, i, now: _set(m, stamp_ns=0)),
    'outside': ('workspace', lambda m, i, now: _set(m, position=((100.0, 0.0, 0.0),
                                                                 (0.0, 0.0, -2.5))[i % 2])),
}


def _set(msg, *, position=None, orientation=None, frame=None, stamp_ns=None):
    # Straight into the fields: conversions.pose_to_ros refuses non-finite values.
    if position is not None:
        p = msg.pose.position
        p.x, p.y, p.z = position
    if orientation is not None:
        o = msg.pose.orientation
        o.x, o.y, o.z, o.w = orientation
    if frame is not None:
        msg.header.frame_id = frame
    if stamp_ns is not None:
        conv.ns_to_stamp(stamp_ns, msg.header.stamp)
    return msg


class Actor:
    """Publishes poses (good and bad) and records the simulator's every reply."""

    def __init__(self):
        self.node = rt.Node('bad_actor')
        self.pub = self.node.create_publisher(PoseStamped, 'haptic/pose', rt.QOS_SENSOR_DATA)
        self.feedback, self.proxies, self.diagnostics, self.topology = [], [], [], []
        self.node.create_subscription(WrenchStamped, 'haptic/feedback', self.feedback.append,
                                      rt.QOS_SENSOR_DATA)
        self.node.create_subscription(PoseStamped, 'haptic/proxy', self.proxies.append,
                                      rt.QOS_SENSOR_DATA)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag,
                                      rt.QOS_DEFAULT)
        self.node.create_subscription(Mesh, 'mesh/topology', self.topology.append, rt.QOS_LATCHED)

    def _on_diag(self, msg):
        for s in msg.status:
            if s.name.startswith('simulator'):
                self.diagnostics.append((time.monotonic(), {kv.key: kv.value for kv in s.values}))

    def now_ns(self):
        return self.node.get_clock().now().nanoseconds

    def pose(self, position=(0.0, 0.0, VALID_Z)):
        msg = PoseStamped()
        msg.header.frame_id = 'haptic_base'
        conv.ns_to_stamp(self.now_ns(), msg.header.stamp)
        conv.pose_to_ros(msg, position)
        return msg

    def spin_for(self, seconds):
        end = time.monotonic() + seconds
        while True:
            rt.spin_once(self.node, timeout_sec=0.001)
            if time.monotonic() >= end:
                return


@pytest.fixture(scope='module')
def abuse(tmp_path_factory, domain_id, node_env):
    """The simulator through the bad poses, the flood and the valid ones; what it did."""
    tmp = tmp_path_factory.mktemp('bad_input')
    log, summary = str(tmp / 'simulator.log'), str(tmp / 'simulator_summary.json')
    proc = None
    try:
        with joined_domain(domain_id, 'bad_actor'):
            actor = Actor()
            proc = node_processes.spawn_module(
                'deformable_haptics_ros.simulator_node', log,
                '--params-file', os.fspath(CONFIG / 'simulator.yaml'),
                '-p', f'input.max_rate_hz:={MAX_RATE_HZ}', '-p', f'summary_path:={summary}',
                env=node_env)
            assert spin_until(actor.node, lambda: actor.topology
                              and actor.pub.get_subscription_count() >= 1,
                              timeout_s=WAIT_S, procs=[(proc, log)]), \
                'simulator did not come up'
            # Matched on our side is not yet matched on the simulator's: send valid poses until
            # one is answered, so the bad ones below all reach it.
            valid = set()

            def answered(count):
                fb = {conv.stamp_to_ns(m.header.stamp) for m in actor.feedback}
                px = {conv.stamp_to_ns(m.header.stamp) for m in actor.proxies}
                return len(fb & px & valid) >= count

            def send_valid():
                msg = actor.pose()
                valid.add(conv.stamp_to_ns(msg.header.stamp))
                actor.pub.publish(msg)
                actor.spin_for(0.01)        # + spin_until's 10 ms: 50 Hz, << input.max_rate_hz

            assert spin_until(actor.node, lambda: answered(1), timeout_s=WAIT_S,
                              procs=[(proc, log)], each=send_valid), \
                'simulator never answered a valid pose'
            warm_up = len(valid)
            # The warm-up pose stays fresh for input.timeout_s and is answered meanwhile.
            actor.spin_for(0.3)
            sent = {kind: set() for kind in BAD}
            # Bad messages a few milliseconds apart, so each one reaches the simulator's callback
            # (its reader keeps the last 50 of this best-effort topic).
            for kind, (_, spoil) in BAD.items():
                for i in range(PER_KIND):
                    msg = spoil(actor.pose(), i, actor.now_ns())
                    sent[kind].add(conv.stamp_to_ns(msg.header.stamp))
                    actor.pub.publish(msg)
                    actor.spin_for(0.003)
            t_flood = time.monotonic()
            flood = set()
            for i in range(FLOOD):
                msg = actor.pose((0.0, 0.0, VALID_Z + 0.1))
                flood.add(conv.stamp_to_ns(msg.header.stamp))
                actor.pub.publish(msg)
                if i % 500 == 0:
                    rt.spin_once(actor.node, timeout_sec=0.0)

            def diag_after_flood():
                return any(t > t_flood and 'flood' in d.get('pose_dropped', '')
                           for t, d in actor.diagnostics)

            spin_until(actor.node, lambda: answered(warm_up + 20) and diag_after_flood(),
                       timeout_s=WAIT_S, procs=[(proc, log)], each=send_valid)
            alive = proc.poll() is None
            proc.send_signal(signal.SIGINT)
            rc = proc.wait(timeout=WAIT_S)
            with open(log) as fh:
                text = fh.read()
            yield {'actor': actor, 'sent': sent, 'flood': flood, 'valid': valid, 'alive': alive,
                   'rc': rc, 'log': text, 'warm_up': warm_up,
                   'summary': json.load(open(summary)) if os.path.exists(summary) else None}
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait(timeout=30)


def _stamps(msgs):
    return [conv.stamp_to_ns(m.header.stamp) for m in msgs]


def test_simulator_keeps_running_and_answers_the_valid_poses(abuse):
    assert abuse['alive'] and abuse['rc'] == 0, abuse['log']
    actor, valid = abuse['actor'], abuse['valid']
    fb, px = set(_stamps(actor.feedback)), set(_stamps(actor.proxies))
    assert len(fb & px & valid) >= abuse['warm_up'] + 20
    # Out of contact: no force, and the proxy is the tool position itself.
    for m in actor.feedback:
        if conv.stamp_to_ns(m.header.stamp) in valid:
            f, t = conv.wrench_from_ros(m)
            np.testing.assert_array_equal(np.concatenate([f, t]), 0.0)
    for m in actor.proxies:
        if conv.stamp_to_ns(m.header.stamp) in valid:
            np.testing.assert_allclose(conv.pose_from_ros(m)[0], [0.0, 0.0, VALID_Z], atol=1e-12)


def test_no_bad_pose_is_ever_answered(abuse):
    actor = abuse['actor']
    answered = set(_stamps(actor.feedback)) | set(_stamps(actor.proxies))
    # Every reply carries the stamp of a pose that was fine (a valid one or a flood one that
    # got through the rate limit), none of a bad one.
    assert answered <= abuse['valid'] | abuse['flood']
    for kind, stamps in abuse['sent'].items():
        assert not answered & stamps, kind


def test_nothing_non_finite_is_ever_published(abuse):
    actor = abuse['actor']
    assert actor.feedback and actor.proxies and actor.diagnostics
    for m in actor.feedback:
        f, t = conv.wrench_from_ros(m)
        assert np.all(np.isfinite(f)) and np.all(np.isfinite(t))
        assert m.header.frame_id == 'haptic_base'
    for m in actor.proxies:
        p, q = conv.pose_from_ros(m)
        assert np.all(np.isfinite(p)) and np.all(np.isfinite(q))
        assert m.header.frame_id == 'haptic_base'
    for _, values in actor.diagnostics:
        for key, text in values.items():
            try:
                number = float(text)
            except ValueError:
                continue
            assert math.isfinite(number), (key, text)


def test_exit_summary_counts_the_drops_per_reason(abuse):
    summary = abuse['summary']
    assert summary is not None, 'no summary after SIGINT'
    dropped = summary['pose_dropped']
    words = {kind: word for kind, (word, _) in BAD.items()}
    words['flood'] = 'flood'
    # One counter per reason, nothing else.
    assert len(dropped) == len(words), dropped
    for kind, word in words.items():
        keys = [k for k in dropped if word in k]
        assert len(keys) == 1, (kind, dropped)
        count = dropped[keys[0]]
        sent = len(abuse['flood']) if kind == 'flood' else PER_KIND
        if kind == 'stale':
            # Flood samples that waited in the reader queue (keep-last 50) past
            # input.max_age_s are stale by the time they are read, and counted so.
            sent += len(abuse['flood'])
        assert 1 <= count <= sent, (kind, count)
    # The flood was mostly refused; what got through the rate limit was answered normally.
    assert dropped['flood'] > summary['pose_received'] - len(abuse['valid'])
    total = FLOOD + len(BAD) * PER_KIND + len(abuse['valid'])
    assert summary['pose_received'] + sum(dropped.values()) <= total
    assert summary['pose_received'] >= len(set(_stamps(abuse['actor'].feedback)))
    assert summary['feedback_published'] > 0 and summary['diverged_resets'] == 0


def test_diagnostics_and_log_report_the_drops(abuse):
    last = abuse['actor'].diagnostics[-1][1]
    counted = json.loads(last['pose_dropped'])
    assert {'flood'} <= set(counted) and len(counted) == len(BAD) + 1
    # The throttled warning names the topic and the reason.
    warnings = [line for line in abuse['log'].splitlines()
                if '[WARN]' in line and 'haptic/pose: dropped message:' in line]
    assert warnings
    assert any(word in warnings[0] for word, _ in BAD.values())
