"""Hostile wire against both nodes as processes: each bad sample is dropped, counted, survived.

One run per backend (the Cyclone path always; the rclpy path where a ROS 2
Jazzy install is sourced): the simulator (config/simulator.yaml) and the
bridge (config/haptic_bridge.yaml, the mock holding its stylus in free
space) as processes in one domain. The test process observes haptic/pose,
haptic/proxy, haptic/feedback and /diagnostics, and attacks the simulator on
haptic/pose and the bridge on haptic/proxy and haptic/feedback with:
- the decoder attacks of ``hostile_peer.EXPECTED_REASON`` (bad UTF-8 in
  frame_id, XCDR2 headers on XCDR1 bytes, big endian, truncated samples,
  a header only, a length past the end, a 1 MiB frame_id, Float64 bytes);
- samples that decode but the input gate refuses: a valid XCDR2 sample
  stamped at 1 s (stale) and a 60 000-byte frame_id (wrong frame_id);
- a wrong type on the topic name: a Float64 writer on each topic;
- a flood of 50 000 fresh samples per topic, as fast as a raw writer writes.

Then the bridge's poses must still be answered by the simulator (proxy and
feedback with the pose's stamp), nothing non-finite is published, both exit
0 on SIGINT, and the exit summaries count the drops by reason.

Limitations, by backend (what is asserted instead: the node lives on and
answers): PyPI Cyclone's writer refuses to send big endian, truncated,
header-only, length-past-end and Float64-bytes samples (``ddspy_write`` -3),
so they go on the wire only from an rclpy publisher, i.e. when the test
process runs the rclpy backend; PyPI Cyclone's reader then drops them itself
before a take, so a Cyclone-backend node cannot count them. A Float64 writer
never matches a reader of another type: nothing arrives to count. The
bridge's summary counts reader drops per input as one sum
(``proxy_reader_dropped``), not per reason.
"""
import json
import math
import os
import signal
import time

import numpy as np
import pytest

import ros_runtime as rt
from ros_runtime import _idl_msgs as idl
from ros_runtime.hang_watchdog import ENV_VAR as HANG_VAR
from ros_runtime.msgs import DiagnosticArray, Mesh, PoseStamped, WrenchStamped

from deformable_haptics_ros import conversions as conv
import hostile_samples as hs
import node_processes
from repo_paths import CONFIG
from ros_graph import joined_domain, spin_until
from ros_required import REQUIRE_VAR, missing_ros

pytestmark = pytest.mark.slow          # two node processes and 150 000 samples, per backend

WAIT_S = 60.0             # upper bound of each wait for an event on a loaded 2-core machine
PER_ATTACK = 3            # samples of each attack on each topic
FLOOD = 50_000            # samples of the flood on each topic
HOLD = (0.0, 0.0, 0.1)    # the mock stylus: 5 cm above the 5 cm body, free space [m]
FLOOD_X = 0.001           # flood poses 1 mm beside the stylus (told apart from the bridge's)
AFTER = 30                # bridge poses answered after the attacks that the run waits for
FRAME = 'haptic_base'

# topic -> (DDS type of the attacker, the node that reads it)
TARGETS = {'/haptic/pose': (idl.PoseStamped, 'simulator'),
           '/haptic/proxy': (idl.PoseStamped, 'bridge'),
           '/haptic/feedback': (idl.WrenchStamped, 'bridge')}
BACKENDS = ('cyclonedds', 'rclpy')
LOSS_REASONS = ('queue_overflow', 'queue_full', 'sample_lost', 'sample_rejected')
"""The runtime's reasons for samples lost before a take (ros_runtime.input_health)."""


def _rclpy_or_skip():
    """ros_required.require_ros for one parameter of the module's fixture."""
    why = missing_ros()
    if why:
        if os.environ.get(REQUIRE_VAR, '') not in ('', '0'):
            pytest.fail(f'{why}, but {REQUIRE_VAR} is set (make test-ros)')
        pytest.skip(why)


class Observer:
    """The test process's node: records poses, replies and diagnostics (spun by the run)."""

    def __init__(self):
        self.node = rt.Node('hostile_observer')
        self.poses, self.proxies, self.feedback = [], [], []   # (monotonic s, message)
        self.diagnostics = []                                  # (monotonic s, name, {k: v})
        self.topology = []
        n, sensor = self.node, rt.QOS_SENSOR_DATA
        n.create_subscription(PoseStamped, 'haptic/pose', self._keep(self.poses), sensor)
        n.create_subscription(PoseStamped, 'haptic/proxy', self._keep(self.proxies), sensor)
        n.create_subscription(WrenchStamped, 'haptic/feedback', self._keep(self.feedback),
                              sensor)
        n.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, rt.QOS_DEFAULT)
        n.create_subscription(Mesh, 'mesh/topology', self.topology.append, rt.QOS_LATCHED)

    @staticmethod
    def _keep(into):
        return lambda msg: into.append((time.monotonic(), msg))

    def _on_diag(self, msg):
        for s in msg.status:
            self.diagnostics.append((time.monotonic(), s.name,
                                     {kv.key: kv.value for kv in s.values}))

    def bridge_poses(self, since=-math.inf):
        """Stamps [ns] of the bridge's poses received after ``since`` (monotonic s)."""
        return [conv.stamp_to_ns(m.header.stamp) for t, m in self.poses
                if t > since and m.header.frame_id == FRAME
                and abs(m.pose.position.x - HOLD[0]) < FLOOD_X / 2]

    def answered(self, stamps):
        """The stamps among ``stamps`` answered on both haptic/proxy and haptic/feedback."""
        px = {conv.stamp_to_ns(m.header.stamp) for _, m in self.proxies}
        fb = {conv.stamp_to_ns(m.header.stamp) for _, m in self.feedback}
        return set(stamps) & px & fb

    def last_diag(self, prefix, since=-math.inf):
        """The values of the latest status named ``prefix...`` after ``since``, or None."""
        found = [v for t, name, v in self.diagnostics if t > since and name.startswith(prefix)]
        return found[-1] if found else None


class Attacker:
    """Raw writers on the three topics (PyPI Cyclone), rclpy raw publishers where rt is rclpy."""

    def __init__(self, domain_id, observer):
        first = None
        self.raw, self.wrong_type, self.rclpy = {}, {}, {}
        for topic, (msg_type, _) in TARGETS.items():
            writer = hs.hostile_peer.RawWriter(domain_id, topic, msg_type, participant=first)
            first = first or writer.participant
            self.raw[topic] = writer
            self.wrong_type[topic] = hs.hostile_peer.RawWriter(domain_id, topic, idl.Float64,
                                                               participant=first)
            if rt.backend() == 'rclpy':
                ros_type = PoseStamped if msg_type is idl.PoseStamped else WrenchStamped
                self.rclpy[topic] = observer.node.create_publisher(ros_type, topic,
                                                                   rt.QOS_DEFAULT)
        self.sent = {topic: {} for topic in TARGETS}     # topic -> {attack: samples sent}

    def send(self, topic, attack, data, count):
        """Write ``data`` ``count`` times on ``topic`` (by rclpy where PyPI Cyclone refuses)."""
        try:
            for _ in range(count):
                self.raw[topic].write(data)
        except RuntimeError:          # ddspy_write -3: Cyclone's type cannot parse it
            if topic not in self.rclpy:
                self.sent[topic].setdefault(attack, 0)
                return
            for _ in range(count):
                self.rclpy[topic].publish(data)
        self.sent[topic][attack] = self.sent[topic].get(attack, 0) + count

    def flood(self, topic, count):
        """``count`` fresh, valid samples as fast as the raw writer writes them; the time [s]."""
        msg_type = TARGETS[topic][0]
        t0 = time.monotonic()
        for i in range(count):
            if i % 200 == 0:       # re-stamped now and then: fresh, so they reach the gate
                msg = hs.stamped(msg_type, FRAME, stamp_ns=time.time_ns(), x=HOLD[0] + FLOOD_X)
                if msg_type is idl.PoseStamped:
                    msg.pose.position.y, msg.pose.position.z = HOLD[1], HOLD[2]
                data = msg.serialize()
            self.raw[topic].write(data)
        self.sent[topic]['flood'] = count
        return time.monotonic() - t0


def _node_env(backend, domain_id):
    # A node whose spin loop hangs dumps every thread's stack into its log and exits 1
    # (ros_runtime.hang_watchdog) well before this harness's WAIT_S gives up on it.
    watchdog = {HANG_VAR: '30'}
    if backend == 'rclpy':
        return node_processes.child_env(domain_id, inherit_pythonpath=True,
                                        DEFORMABLE_HAPTICS_BACKEND='rclpy', **watchdog)
    return node_processes.child_env(domain_id, DEFORMABLE_HAPTICS_BACKEND='cyclonedds',
                                    **watchdog)


def _read_json(path):
    if not os.path.exists(path):
        return None
    with open(path) as fh:
        return json.load(fh)


@pytest.fixture(scope='module', params=BACKENDS)
def attacked(request, tmp_path_factory):
    """Both nodes of one backend through every attack; what was sent, seen and summarised."""
    backend = request.param
    if backend == 'rclpy':
        _rclpy_or_skip()
    domain_id = node_processes.domain_for(f'{__name__}.{backend}')
    env = _node_env(backend, domain_id)
    tmp = tmp_path_factory.mktemp(f'hostile_{backend}')
    paths = {name: (str(tmp / f'{name}.log'), str(tmp / f'{name}_summary.json'))
             for name in ('simulator', 'bridge')}
    procs = {}
    try:
        with joined_domain(domain_id, 'hostile_observer'):
            observer = Observer()
            log, summary = paths['simulator']
            procs['simulator'] = node_processes.spawn_module(
                'deformable_haptics_ros.simulator_node', log,
                '--params-file', os.fspath(CONFIG / 'simulator.yaml'),
                '-p', f'summary_path:={summary}', env=env)
            watch = [(procs['simulator'], log)]
            assert spin_until(observer.node, lambda: observer.topology, timeout_s=WAIT_S,
                              procs=watch), 'simulator did not come up'
            log, summary = paths['bridge']
            procs['bridge'] = node_processes.spawn_module(
                'deformable_haptics_ros.bridge_node', log,
                '--params-file', os.fspath(CONFIG / 'haptic_bridge.yaml'),
                '-p', 'mock.scenario:=hold', '-p', f'mock.point:={list(HOLD)}',
                '-p', f'summary_path:={summary}', env=env)
            watch.append((procs['bridge'], log))
            attacker = Attacker(domain_id, observer)
            for topic, writer in attacker.raw.items():     # the node's reader and ours
                assert writer.wait_matched(2, timeout_s=WAIT_S), topic
            assert spin_until(observer.node, lambda: len(observer.answered(
                observer.bridge_poses())) >= AFTER and observer.last_diag('haptic_bridge'),
                timeout_s=WAIT_S, procs=watch), 'the simulator never answered the bridge'
            t_attack = time.monotonic()
            before = {'bridge': observer.last_diag('haptic_bridge')}
            for attack in hs.ATTACKS:
                for _ in range(PER_ATTACK):
                    for topic, (msg_type, _) in TARGETS.items():
                        data = hs.hostile_bytes(msg_type, attack, now_ns=time.time_ns())
                        attacker.send(topic, attack, data, 1)
                    # a pause per sample: the bridge's keep-last 5 inputs also carry the
                    # simulator's 300 Hz replies, and a busy machine may hold its spin
                    spin_until(observer.node, lambda: False, timeout_s=0.04)
            for topic, writer in attacker.wrong_type.items():
                for _ in range(PER_ATTACK):
                    writer.write(idl.Float64(data=3.0).serialize())
                attacker.sent[topic]['wrong_type'] = PER_ATTACK
            flood_s = {topic: attacker.flood(topic, FLOOD) for topic in TARGETS}
            t_after = time.monotonic()
            alive_after_attacks = {name: proc.poll() is None for name, proc in procs.items()}
            # Valid inputs still answered, and one diagnostics round of each node after it all.
            assert spin_until(observer.node, lambda: len(observer.answered(
                observer.bridge_poses(since=t_after))) >= AFTER
                and observer.last_diag('simulator', since=t_after + 1.0)
                and observer.last_diag('haptic_bridge', since=t_after + 1.0),
                timeout_s=WAIT_S, procs=watch), 'valid poses no longer answered after attacks'
            alive = {name: proc.poll() is None for name, proc in procs.items()}
            for proc in procs.values():
                proc.send_signal(signal.SIGINT)
            rc = {name: node_processes.stop(proc, sig=None, timeout_s=WAIT_S)
                  for name, proc in procs.items()}
            logs = {}
            for name, (log, _) in paths.items():
                with open(log) as fh:
                    logs[name] = fh.read()
            yield {'backend': backend, 'observer': observer, 'sent': attacker.sent,
                   'raw_rclpy': bool(attacker.rclpy), 'alive_after_attacks': alive_after_attacks,
                   'alive': alive, 'rc': rc, 'logs': logs, 'flood_s': flood_s,
                   't_attack': t_attack, 't_after': t_after, 'before': before,
                   'summary': {name: _read_json(summary)
                               for name, (_, summary) in paths.items()}}
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait(timeout=30)


# --- the nodes live on -------------------------------------------------------------------

def test_both_nodes_keep_running_through_every_attack(attacked):
    assert attacked['alive_after_attacks'] == {'simulator': True, 'bridge': True}, \
        attacked['logs']
    assert attacked['alive'] == {'simulator': True, 'bridge': True}, attacked['logs']


def test_both_nodes_exit_0_on_sigint_with_a_summary(attacked):
    assert attacked['rc'] == {'simulator': 0, 'bridge': 0}, attacked['logs']
    assert None not in attacked['summary'].values()


def test_the_simulator_still_answers_the_bridge_after_the_attacks(attacked):
    observer = attacked['observer']
    after = observer.bridge_poses(since=attacked['t_after'])
    assert len(observer.answered(after)) >= AFTER
    # Out of contact: zero force and the proxy on the stylus, for the bridge's own poses.
    stamps = set(after)
    for _, m in observer.feedback:
        if conv.stamp_to_ns(m.header.stamp) in stamps:
            f, t = conv.wrench_from_ros(m)
            np.testing.assert_array_equal(np.concatenate([f, t]), 0.0)
    for _, m in observer.proxies:
        if conv.stamp_to_ns(m.header.stamp) in stamps:
            np.testing.assert_allclose(conv.pose_from_ros(m)[0], HOLD, atol=1e-12)


def test_the_bridge_keeps_publishing_poses_and_accepting_replies(attacked):
    observer = attacked['observer']
    after = observer.bridge_poses(since=attacked['t_after'])
    assert len(after) >= AFTER and after == sorted(after)
    # Its replies input kept accepting the simulator's answers: a later diagnostics round
    # counts more received proxies than the last one before the attacks.
    before = int(attacked['before']['bridge']['proxy_received'])
    last = observer.last_diag('haptic_bridge', since=attacked['t_after'])
    assert int(last['proxy_received']) > before
    assert attacked['summary']['bridge']['proxy_received'] >= int(last['proxy_received'])


def test_nothing_non_finite_is_published(attacked):
    observer = attacked['observer']
    assert observer.poses and observer.proxies and observer.feedback and observer.diagnostics
    for _, m in observer.poses + observer.proxies:
        p, q = conv.pose_from_ros(m)
        assert np.all(np.isfinite(p)) and np.all(np.isfinite(q))
    for _, m in observer.feedback:
        f, t = conv.wrench_from_ros(m)
        assert np.all(np.isfinite(f)) and np.all(np.isfinite(t))
    for _, name, values in observer.diagnostics:
        for key, text in values.items():
            try:
                number = float(text)
            except ValueError:
                continue
            assert math.isfinite(number), (name, key, text)


# --- the drops are counted, by reason ------------------------------------------------------

def _decoder_reasons(attacked, topic):
    """{reason: samples sent} of the decoder attacks the node's reader can count."""
    out = {}
    for attack, reason in hs.hostile_peer.EXPECTED_REASON.items():
        sent = attacked['sent'][topic].get(attack, 0)
        if attack in ('truncated', 'header_only', 'length_past_end', 'wrong_type_bytes',
                      'big_endian', 'xcdr2_big_endian') and attacked['backend'] == 'cyclonedds':
            continue      # sent by rclpy only; PyPI Cyclone's reader drops them uncounted
        if attacked['backend'] == 'rclpy' and attack == 'length_past_end':
            reason = 'truncated'      # rclpy's deserialiser reports it so
        if sent:
            out[reason] = out.get(reason, 0) + sent
    return out


def test_the_simulator_counts_each_reader_drop_by_reason(attacked):
    """Each decoder attack the reader can see is counted under its reason (at most what was
    sent; at least one: a best-effort 1 MiB sample may lose a fragment on loopback).
    """
    dropped = attacked['summary']['simulator']['reader_dropped'].get('/haptic/pose', {})
    expected = _decoder_reasons(attacked, '/haptic/pose')
    assert {'utf8', 'encapsulation', 'string_size'} <= set(expected)
    for reason, sent in expected.items():
        assert reason in dropped, (reason, dropped)
        if reason != 'string_size':
            assert dropped[reason] >= 1, (reason, dropped)


def test_the_simulator_gate_counts_what_decodes_but_is_refused(attacked):
    """At least one of each (a best-effort 60 kB sample may lose a fragment); under rclpy the
    valid XCDR2 sample may be refused as 'encapsulation' instead of reaching the gate.
    """
    summary = attacked['summary']['simulator']
    dropped = summary['pose_dropped']
    refused_by_reader = summary['reader_dropped'].get('/haptic/pose', {})
    for attack, word in hs.GATE_ATTACKS.items():
        keys = [k for k in dropped if k.startswith(word)]
        if attack == 'xcdr2' and attacked['backend'] == 'rclpy' and not keys:
            assert refused_by_reader.get('encapsulation', 0) >= 1, (attack, summary)
            continue
        assert keys and dropped[keys[0]] >= 1, (attack, dropped)


def test_the_simulator_counts_the_flood(attacked):
    summary = attacked['summary']['simulator']
    flood = summary['pose_dropped'].get('flood', 0)
    reader = summary['reader_dropped'].get('/haptic/pose', {})
    overflow = sum(reader.get(reason, 0) for reason in LOSS_REASONS)
    assert flood + overflow > 0, summary
    assert flood + overflow <= FLOOD + PER_ATTACK * len(hs.ATTACKS), summary


def test_the_bridge_counts_reader_drops_on_both_inputs(attacked):
    """The bridge's summary sums its reader drops per input (and by reason, below)."""
    summary = attacked['summary']['bridge']
    for topic, name in (('/haptic/proxy', 'proxy'), ('/haptic/feedback', 'feedback')):
        expected = _decoder_reasons(attacked, topic)
        floor = len(expected) - ('string_size' in expected)   # one of each other reason
        assert summary[f'{name}_reader_dropped'] >= floor, (name, summary)


def test_the_bridge_gate_counts_what_decodes_but_is_refused_and_the_flood(attacked):
    summary = attacked['summary']['bridge']
    for name in ('proxy', 'feedback'):
        # stale XCDR2 samples and long frame_ids on each input: refused by the gate (at
        # least one of each: best-effort 60 kB samples may lose a fragment)
        assert summary[f'{name}_dropped'] >= len(hs.GATE_ATTACKS), summary
    # the proxy flood answers no pose of this bridge: dropped as not ours, or as a flood
    assert summary['proxy_not_our_pose'] + summary['proxy_dropped'] \
        + summary['proxy_reader_dropped'] > PER_ATTACK * len(hs.GATE_ATTACKS), summary


def test_the_bridge_summary_counts_reader_drops_by_reason(attacked):
    """Every reason of the attacks sent (a best-effort 1 MiB sample may lose a fragment
    on the way and never reach the reader, so string_size is not required).
    """
    dropped = attacked['summary']['bridge']['reader_dropped']
    for topic in ('/haptic/proxy', '/haptic/feedback'):
        for reason in set(_decoder_reasons(attacked, topic)) - {'string_size'}:
            assert dropped[topic].get(reason, 0) >= 1, (topic, reason, dropped)
