"""The whole system, two processes: the simulator and the bridge with the mock device, pressing.

One run per module (as ``make demo`` does it): the simulator with
config/simulator.yaml (the default 5 cm sphere at the origin), the bridge
with config/haptic_bridge.yaml and the mock press from above. The test
process is a third participant: an observer node (poses, proxy, feedback,
diagnostics, the latched topology) and a raw DDS reader of the ROS graph.
Mid-press, during the hold at full depth, the simulator is killed with
SIGKILL; the bridge must go on, say so, and bring the device force to zero
within input_timeout_s + ramp_time_s. Then the bridge is stopped with SIGINT
and its exit summary and the mock's force record (CSV, scenario time) are read.

Every wait here waits for an event (a message, a discovery entry, an exit)
with a generous upper bound; no assertion is about speed.
"""
import os
import signal
import time

import numpy as np
import pytest
import yaml

from cyclonedds.core import Policy

import ros_runtime as rt
from ros_runtime import _idl_msgs
from ros_runtime.msgs import DiagnosticArray, Mesh, PoseStamped, WrenchStamped
from ros_runtime.typehash import type_hash

from deformable_haptics_ros import conversions as conv
import node_processes
from repo_paths import CONFIG
from ros_graph import Graph, joined_domain, spin_until

pytestmark = pytest.mark.slow          # the two node processes, about a minute

WAIT_S = 60.0    # upper bound of each wait for an event on a loaded 2-core machine

# The press, from above onto the default body (irregular sphere, radius 5 cm, at the origin).
START_Z = 0.065            # tool centre 1.5 cm above the nominal top: out of contact [m]
DEPTH = 0.025              # travel: down to z = 4 cm [m]
SPEED = 0.01               # [m/s]
START_DELAY = 1.5          # held at START_Z first [s]
HOLD = 4.0                 # held at full depth; the simulator is killed during the hold [s]
KILL_AFTER_HOLD_S = 0.5    # how long into the hold the kill comes (not asserted on)
BOTTOM_Z = START_Z - DEPTH


def _load_params(name):
    with open(os.path.join(CONFIG, f'{name}.yaml')) as fh:
        return yaml.safe_load(fh)[name]['ros__parameters']


SIM = _load_params('simulator')
BRIDGE = _load_params('haptic_bridge')
TOOL_RADIUS = SIM['tool']['radius_m']
TIMEOUT_PLUS_RAMP = BRIDGE['input']['timeout_s'] + BRIDGE['safety']['ramp_time_s']


class Observer:
    """Third participant: records what crosses the wire, with receive times (spun by _pump)."""

    def __init__(self):
        self.node = rt.Node('system_test_observer')
        self.poses = []          # (stamp ns, receive wall s, x, y, z)
        self.feedback = []       # (stamp ns, receive wall s, monotonic s, fx, fy, fz, frame)
        self.proxies = []        # (stamp ns, x, y, z, frame)
        self.diagnostics = []    # (receive wall s, status name, level, message, {key: value})
        self.topology = []
        n = self.node
        n.create_subscription(PoseStamped, 'haptic/pose', self._on_pose, rt.QOS_SENSOR_DATA)
        n.create_subscription(WrenchStamped, 'haptic/feedback', self._on_feedback,
                              rt.QOS_SENSOR_DATA)
        n.create_subscription(PoseStamped, 'haptic/proxy', self._on_proxy, rt.QOS_SENSOR_DATA)
        n.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, rt.QOS_DEFAULT)
        n.create_subscription(Mesh, 'mesh/topology', self.topology.append, rt.QOS_LATCHED)

    def _on_pose(self, m):
        p = m.pose.position
        self.poses.append((conv.stamp_to_ns(m.header.stamp), time.time(), p.x, p.y, p.z))

    def _on_feedback(self, m):
        f = m.wrench.force
        self.feedback.append((conv.stamp_to_ns(m.header.stamp), time.time(), time.monotonic(),
                              f.x, f.y, f.z, m.header.frame_id))

    def _on_proxy(self, m):
        p = m.pose.position
        self.proxies.append((conv.stamp_to_ns(m.header.stamp), p.x, p.y, p.z,
                             m.header.frame_id))

    def _on_diag(self, m):
        for s in m.status:
            level = s.level[0] if isinstance(s.level, (bytes, bytearray)) else int(s.level)
            self.diagnostics.append((time.time(), s.name, level, s.message,
                                     {kv.key: kv.value for kv in s.values}))


def _pump(observer, graph, predicate, procs=()):
    """Spin the observer and poll the graph until predicate() or WAIT_S [s]."""
    return spin_until(observer.node, predicate, timeout_s=WAIT_S, procs=procs, each=graph.poll)


@pytest.fixture(scope='module')
def press(tmp_path_factory, domain_id, node_env):
    """Run the press once; everything the tests look at."""
    tmp = tmp_path_factory.mktemp('press')
    sim_log, bridge_log = str(tmp / 'simulator.log'), str(tmp / 'bridge.log')
    bridge_summary, force_csv = str(tmp / 'bridge_summary.json'), str(tmp / 'forces.csv')
    sim = bridge = graph = None
    out = {}
    try:
        with joined_domain(domain_id, 'system_test_observer'):
            observer = Observer()
            graph = Graph(domain_id)
            sim = node_processes.spawn_module(
                'deformable_haptics_ros.simulator_node', sim_log,
                '--params-file', os.fspath(CONFIG / 'simulator.yaml'),
                '-p', f'summary_path:={tmp / "simulator_summary.json"}', env=node_env)
            # The simulator is up when its latched topology arrives: start the bridge then,
            # so the press's out-of-contact start is on the wire.
            assert _pump(observer, graph, lambda: observer.topology, [(sim, sim_log)])
            bridge = node_processes.spawn_module(
                'deformable_haptics_ros.bridge_node', bridge_log,
                '--params-file', os.fspath(CONFIG / 'haptic_bridge.yaml'),
                '-p', 'mock.scenario:=press', '-p', f'mock.point:=[0.0, 0.0, {START_Z}]',
                '-p', 'mock.direction:=[0.0, 0.0, -1.0]',
                '-p', f'mock.depth_m:={DEPTH}',
                '-p', f'mock.speed_m_per_s:={SPEED}',
                '-p', f'mock.start_delay_s:={START_DELAY}',
                '-p', f'mock.hold_time_s:={HOLD}', '-p', 'publish_wrench:=false',
                '-p', f'servo.force_record_path:={force_csv}',
                '-p', f'summary_path:={bridge_summary}', env=node_env)
            procs = [(sim, sim_log), (bridge, bridge_log)]
            # Both nodes fully in the graph (their last-created readers listed and resolved).
            assert _pump(observer, graph,
                         lambda: graph.complete('simulator', 'rt/simulator/refine')
                         and graph.complete('haptic_bridge', 'rt/haptic/feedback'), procs), \
                'nodes not complete on ros_discovery_info'
            out['graph'] = {name: graph.node(name) for name in ('simulator', 'haptic_bridge')}
            out['endpoints'] = dict(graph.endpoints)
            # Down to full depth, then a little into the hold.
            assert _pump(observer, graph, lambda: observer.poses
                         and observer.poses[-1][4] <= BOTTOM_Z + 1e-9, procs), \
                'press never arrived'
            t_hold = time.monotonic()
            _pump(observer, graph, lambda: time.monotonic() > t_hold + KILL_AFTER_HOLD_S, procs)
            out['kill_wall'] = time.time()
            out['kill_mono'] = time.monotonic()
            sim.send_signal(signal.SIGKILL)
            sim.wait(timeout=30)
            zero_by = out['kill_wall'] + TIMEOUT_PLUS_RAMP
            procs = [(bridge, bridge_log)]

            def stale_reported():
                return any(t > out['kill_wall'] and name.startswith('haptic_bridge')
                           and 'stale' in message
                           for t, name, _, message, _ in observer.diagnostics)

            def stale_logged():
                # A stale line after a steady fresh spell is logged at once; if the input
                # flapped just before the kill (a loaded host), the line is throttled to
                # one per ServoWatch.warn_interval_s (2 s): it comes within that.
                with open(bridge_log) as fh:
                    return any(line.startswith('[WARN]') and 'proxy/feedback stale' in line
                               and float(line.split('] [', 2)[1]) > out['kill_wall']
                               for line in fh)

            # The bridge says so on /diagnostics and in its log, and keeps publishing poses
            # well past the deadline.
            assert _pump(observer, graph, lambda: stale_reported() and observer.poses
                         and observer.poses[-1][0] * 1e-9 > zero_by + 0.5
                         and stale_logged(), procs), \
                'bridge stopped publishing or never reported the loss'
            out['bridge_alive_after_kill'] = bridge.poll() is None
            out['bridge_rc'] = node_processes.stop(bridge)
            out['bridge_summary'] = node_processes.read_json(bridge_summary) \
                if os.path.exists(bridge_summary) else None
            out['forces'] = np.loadtxt(force_csv, delimiter=',', skiprows=1, ndmin=2)
            with open(bridge_log) as fh:
                out['bridge_log'] = fh.read()
            out['observer'] = observer
            out['sim_rc'] = sim.returncode
            yield out
    finally:
        for proc in (sim, bridge):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait(timeout=30)
        if graph is not None:
            graph.close()


# --- helpers over the recorded run ------------------------------------------------------

def _surface_top(press):
    """Highest rest node of the body [m] (from the latched mesh/topology)."""
    return max(v.z for v in press['observer'].topology[0].vertices)


def _answered(press):
    """Feedback before the kill with the device height of the pose it answers.

    Returns:
        (device z [m] (K,), force [N] (K, 3)) for feedback whose pose the observer saw.
    """
    obs = press['observer']
    z_by_stamp = {p[0]: p[4] for p in obs.poses}
    rows = [(z_by_stamp[f[0]], f[3], f[4], f[5]) for f in obs.feedback
            if f[0] in z_by_stamp and f[1] < press['kill_wall']]
    arr = np.array(rows).reshape(-1, 4)
    return arr[:, 0], arr[:, 1:]


def _scenario_offset_s(press):
    """Wall-clock time of scenario time 0 of the mock device [s].

    While moving, the mock is at START_Z - SPEED (t - START_DELAY): each pose seen
    gives its scenario time; its stamp is taken at or after the sample, so the
    smallest stamp - scenario time is the offset (up to one servo tick).
    """
    poses = np.array([(p[0] * 1e-9, p[4]) for p in press['observer'].poses])
    moving = (poses[:, 1] < START_Z - 1e-6) & (poses[:, 1] > BOTTOM_Z + 1e-6)
    assert moving.sum() > 100, 'too few poses seen during the approach to place the kill'
    t_scenario = START_DELAY + (START_Z - poses[moving, 1]) / SPEED
    return float(np.min(poses[moving, 0] - t_scenario))


# --- (a) the press produces the right force -----------------------------------------------

def test_feedback_is_zero_before_the_stylus_reaches_the_surface(press):
    z, force = _answered(press)
    free = z - TOOL_RADIUS > _surface_top(press) + 1e-3
    assert free.sum() > 0, 'no feedback seen while out of contact'
    np.testing.assert_array_equal(force[free], 0.0)


def test_feedback_points_along_the_outward_normal_and_grows_with_depth(press):
    z, force = _answered(press)
    mag = np.linalg.norm(force, axis=1)
    touching = mag > 0
    assert touching.sum() > 20, 'too little feedback in contact'
    # A press from above: the reaction on the tool points up, +z.
    cosine = force[touching, 2] / mag[touching]
    assert cosine.min() > 0.9, cosine.min()
    # Deeper is harder. While the stylus moves down (in the hold the body relaxes), the
    # mean |F| over each deeper quarter of the answers in contact is above the first
    # quarter's, and the deeper half's above the shallower half's. Not quarter by quarter:
    # a starved host can stall the simulator (340 ms seen with six busy processes beside
    # the test on two cores); the body loses that time (StepClock resyncs to the poses),
    # so the tool lands a few mm deeper on a body that had no time to give way, the force
    # jumps, and it then relaxes while the stylus goes on down (CI, stop 25: quarters
    # 0.27, 0.73, 1.01, 0.99 N).
    moving = touching & (z > BOTTOM_Z + 1e-6)
    z_in, mag_in = z[moving], mag[moving]
    top = z_in.max()
    assert top - BOTTOM_Z > 5e-3, 'contact covered too little of the press'
    # Quarters of the answers, shallowest first (the stall leaves a gap in the travel).
    order = np.argsort(-z_in, kind='stable')
    means = [float(mag_in[q].mean()) for q in np.array_split(order, 4)]
    assert min(means[1:]) > means[0], means
    assert means[2] + means[3] > means[0] + means[1], means
    # At full depth the force stays well above the first touch.
    hold = touching & (z <= BOTTOM_Z + 1e-6)
    assert hold.sum() > 0 and mag[hold].min() > means[0]


def test_feedback_and_proxy_are_stamped_with_the_pose_they_answer(press):
    obs = press['observer']
    pose_stamps = {p[0] for p in obs.poses}
    fb = {f[0] for f in obs.feedback}
    proxies = {p[0] for p in obs.proxies}
    # The observer misses some 1 kHz poses (sensor QoS), but most answers match one it saw.
    assert len(fb & pose_stamps) > 0.5 * len(fb)
    assert len(proxies & fb) > 0.9 * len(fb)
    assert all(f[6] == 'haptic_base' for f in obs.feedback)
    assert all(p[4] == 'haptic_base' for p in obs.proxies)
    # In contact from above the proxy stays on the surface: above the device point.
    z_by_stamp = {p[0]: p[4] for p in obs.poses}
    lifted = [p[3] - z_by_stamp[p[0]] for p in obs.proxies if p[0] in z_by_stamp]
    assert min(lifted) > -1e-9


def test_rendered_device_force_pushes_up_in_contact_and_is_zero_at_rest_out_of_contact(press):
    forces = press['forces']
    t, f = forces[:, 0], forces[:, 1:]
    mag = np.linalg.norm(f, axis=1)
    kill_s = press['kill_wall'] - _scenario_offset_s(press)
    # Held still above the body (before the press moves): no force at all.
    np.testing.assert_array_equal(f[t < START_DELAY - 0.05], 0.0)
    # In contact (the hold at full depth, before the kill): up, and clamped to the device.
    hold = (t > START_DELAY + DEPTH / SPEED + 0.1) & (t < kill_s - 0.01)
    assert hold.sum() > 100
    assert np.all(f[hold, 2] / mag[hold] > 0.9)
    clamp = press['bridge_summary']['device_info']['force_clamp_n']
    assert mag.max() <= clamp + 1e-9
    assert mag[hold].min() > 0


# --- (b) the simulator dies mid-press -------------------------------------------------------

def test_killing_the_simulator_leaves_the_bridge_running_and_publishing(press):
    assert press['sim_rc'] == -signal.SIGKILL
    assert press['bridge_alive_after_kill']
    late = [p for p in press['observer'].poses
            if p[0] * 1e-9 > press['kill_wall'] + TIMEOUT_PLUS_RAMP]
    assert len(late) > 10
    assert press['bridge_rc'] == 0


def test_the_bridge_reports_the_loss(press):
    obs = press['observer']
    after = [d for d in obs.diagnostics
             if d[0] > press['kill_wall'] and d[1].startswith('haptic_bridge')]
    stale = [d for d in after if 'stale' in d[3]]
    assert stale and stale[0][2] >= 1                     # WARN or worse
    assert stale[-1][4]['stale'] == 'True'
    # ... and in its log, after the kill: '[WARN] [sec.nsec] [haptic_bridge]: ... stale ...'.
    warned = [float(line.split('] [', 2)[1]) for line in press['bridge_log'].splitlines()
              if line.startswith('[WARN]') and 'proxy/feedback stale' in line]
    assert any(t > press['kill_wall'] for t in warned), press['bridge_log']
    summary = press['bridge_summary']
    assert summary is not None, 'no exit summary after SIGINT'
    assert summary['node'] == 'haptic_bridge' and summary['fault'] == ''
    assert summary['feedback_received'] > 0 and summary['ticks'] > 0
    assert summary['servo']['stale_ticks'] > 0


def _last_input_change_s(t, force, before_s):
    """Scenario time of the last proxy/feedback arrival the force record shows [s].

    In the hold the device is still, so the rendered force changes only when a new
    proxy arrives (it turns the force a little) or when the safety layer fades it
    (a pure scaling: the direction stays). The last change that is not a scaling,
    before ``before_s``, is the last input's arrival.
    """
    unit = force / np.maximum(np.linalg.norm(force, axis=1), 1e-300)[:, None]
    # A new proxy turns the force by ~1e-4 rad or more; the fade's rounding in the
    # 9-digit CSV stays below 1e-8.
    turned = np.linalg.norm(np.cross(unit[1:], unit[:-1]), axis=1) > 1e-6
    idx = np.nonzero(turned & (t[1:] < before_s))[0]
    return float(t[idx[-1] + 1]) if idx.size else -np.inf


def test_device_force_reaches_zero_within_timeout_plus_ramp_of_the_kill(press):
    forces = press['forces']
    t, f = forces[:, 0], forces[:, 1:]
    mag = np.linalg.norm(f, axis=1)
    kill_s = press['kill_wall'] - _scenario_offset_s(press)
    # Not vacuous: the device was pushing when the simulator died.
    before = (t > kill_s - 0.05) & (t < kill_s)
    assert before.sum() > 10 and mag[before].min() > 0
    zero = np.nonzero((mag == 0) & (t > kill_s))[0]
    assert zero.size, 'the device force never reached zero after the kill'
    t_zero = float(t[zero[0]])
    # A reply the simulator sent just before it died may still be on its way; the bridge
    # times out from the last arrival, which the record shows (see _last_input_change_s).
    t_ref = max(kill_s, _last_input_change_s(t, f, t_zero))
    after = t >= t_ref + TIMEOUT_PLUS_RAMP + 2e-3        # + two servo ticks of sampling
    assert after.sum() > 100
    np.testing.assert_array_equal(mag[after], 0.0)
    # And it stays zero: nothing comes back while the simulator is gone.
    np.testing.assert_array_equal(mag[t >= t_zero], 0.0)


# --- (c) the graph ------------------------------------------------------------------------

EXPECTED = {
    'simulator': {
        'readers': {'rt/haptic/pose': PoseStamped, 'rt/simulator/refine': None},
        'writers': {'rt/haptic/feedback': WrenchStamped, 'rt/haptic/proxy': PoseStamped,
                    'rt/mesh/marker': None, 'rt/mesh/points': None, 'rt/mesh/topology': Mesh,
                    'rt/diagnostics': DiagnosticArray}},
    'haptic_bridge': {
        'readers': {'rt/haptic/proxy': PoseStamped, 'rt/haptic/feedback': WrenchStamped},
        'writers': {'rt/haptic/pose': PoseStamped, 'rt/haptic/wrench': WrenchStamped,
                    'rt/haptic/buttons': None, 'rt/diagnostics': DiagnosticArray}},
}


@pytest.mark.parametrize('name', sorted(EXPECTED))
def test_discovery_info_lists_each_node_with_its_endpoint_gids(press, name):
    entry = press['graph'][name]
    assert entry is not None
    for kind in ('readers', 'writers'):
        topics = [ep.topic_name for ep in entry[kind]]
        assert set(EXPECTED[name][kind]) <= set(topics), (kind, topics)
        for ep in entry[kind]:
            # Each GID is a live DDS endpoint of the participant that announced the node.
            assert ep.participant_key.bytes == entry['participant']
            cls = EXPECTED[name][kind].get(ep.topic_name)
            if cls is not None:
                # The hash is the type's (our IdlStruct of it, whichever backend the nodes run).
                idl = getattr(_idl_msgs, cls.__name__)
                assert ep.qos[Policy.Userdata].data == f'typehash={type_hash(idl)};'.encode()
                assert ep.type_name.endswith('::dds_::' + cls.__name__ + '_')
    # Nothing of the participant is missing from the node entry (besides ros_discovery_info).
    listed = {ep.key.bytes for ep in entry['readers'] + entry['writers']}
    own = {key for key, ep in press['endpoints'].items()
           if ep.participant_key.bytes == entry['participant']
           and ep.topic_name != 'ros_discovery_info'}
    assert own == listed


def test_nodes_are_separate_participants(press):
    assert press['graph']['simulator']['participant'] != press['graph']['haptic_bridge'][
        'participant']
