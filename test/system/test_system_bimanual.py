"""Two hands on one liver: one simulator with two tools, two mock bridges, as processes.

One run per module: the simulator with config/bimanual_simulator.yaml (tools ``left``
and ``right``) on the coarse SOFA liver (test/data/meshes/liver.obj, 139 nodes), and a
bridge with the mock device in namespace ``/left`` and one in ``/right``, so each talks
on its own tool's topics (``/left/haptic/pose`` ... ``/left/haptic/feedback``). The
``left`` hand presses the liver from below (along +z), the ``right`` one holds above it
for RIGHT_DELAY s, then presses from above (along -z); both hold. The right bridge
starts only once the left hand is in contact. The test process
observes both tools' poses and replies; at the end the bridges and the simulator are
stopped with SIGINT and their summaries and the mocks' force records are read.

Checked: each bridge gets replies to its own poses only; out of contact both render
exactly 0 N, also while the other hand presses; with both pressing, each force
opposes its own hand. Every wait waits for an event with a generous upper bound; no
assertion is about speed.
"""
import os

import numpy as np
import pytest
import trimesh

import ros_runtime as rt
from ros_runtime.msgs import Mesh, PoseStamped, WrenchStamped

from deformable_haptics_ros import conversions as conv
from deformable_sim.mesh import load_mesh, winding_number
import node_processes
from repo_paths import CONFIG, MESHES
from ros_graph import joined_domain, spin_until

pytestmark = pytest.mark.slow          # three node processes, about half a minute

WAIT_S = 60.0            # upper bound of each wait for an event on a loaded 2-core machine
LIVER = os.fspath(MESHES / 'liver.obj')
LIVER_SCALE = 0.01       # the file is in cm
TOOL_RADIUS = 0.005      # config/simulator.yaml's tool.radius_m [m]
# A vertical line through the liver where it is 3.9 cm thick (the coarse liver is thin:
# elsewhere a tool 6 mm deep comes within its radius of another face): each press
# starts 1.2 cm outside its side, the tool clear of every part of the surface by more
# than 5 mm, and ends 6 mm inside, 5.8 mm or more from every face.
LINE_XY = (-0.031, 0.028)
AXIS = 2                 # the presses go along z
DEPTH = 0.018            # [m]
SPEED = 0.02             # [m/s]
LEFT_DELAY = 0.5         # held at the start first [s]
RIGHT_DELAY = 2.0        # the right hand holds outside while the left one presses [s]
HOLD = 600.0             # held at full depth: the run ends long before [s]
PRESS = {'left': (np.array([*LINE_XY, -0.0284]), np.array([0.0, 0.0, 1.0]), LEFT_DELAY),
         'right': (np.array([*LINE_XY, 0.0346]), np.array([0.0, 0.0, -1.0]), RIGHT_DELAY)}
BOTH_HELD = 20           # replies per hand in contact at full depth, both held, at the end


class Observer:
    """Both tools' poses and replies, with receive times (spun by spin_until)."""

    def __init__(self):
        self.node = rt.Node('bimanual_observer')
        self.poses = {t: [] for t in PRESS}        # (stamp ns, receive s, x, y, z)
        self.feedback = {t: [] for t in PRESS}     # (stamp ns, receive s, fx, fy, fz, frame)
        self.proxies = {t: [] for t in PRESS}      # (stamp ns, x, y, z)
        self.topology = []
        n = self.node
        for tool in PRESS:
            n.create_subscription(PoseStamped, f'/{tool}/haptic/pose',
                                  lambda m, t=tool: self.poses[t].append(self._point(m)),
                                  rt.QOS_SENSOR_DATA)
            n.create_subscription(PoseStamped, f'/{tool}/haptic/proxy',
                                  lambda m, t=tool: self.proxies[t].append(
                                      self._point(m)[:1] + self._point(m)[2:]),
                                  rt.QOS_SENSOR_DATA)
            n.create_subscription(WrenchStamped, f'/{tool}/haptic/feedback',
                                  lambda m, t=tool: self.feedback[t].append(self._force(m)),
                                  rt.QOS_SENSOR_DATA)
        n.create_subscription(Mesh, 'mesh/topology', self.topology.append, rt.QOS_LATCHED)

    def _point(self, m):
        p = m.pose.position
        return (conv.stamp_to_ns(m.header.stamp), self._now(), p.x, p.y, p.z)

    def _force(self, m):
        f = m.wrench.force
        return (conv.stamp_to_ns(m.header.stamp), self._now(), f.x, f.y, f.z,
                m.header.frame_id)

    def _now(self):
        return self.node.get_clock().now().nanoseconds * 1e-9

    def answered(self, tool):
        """Feedback to this tool's poses the observer saw: (pose coordinate along AXIS
        (K,), receive s (K,), force (K, 3)).
        """
        x_by_stamp = {p[0]: p[2 + AXIS] for p in self.poses[tool]}
        rows = [(x_by_stamp[f[0]], f[1], *f[2:5]) for f in self.feedback[tool]
                if f[0] in x_by_stamp]
        arr = np.array(rows, dtype=float).reshape(-1, 5)
        return arr[:, 0], arr[:, 1], arr[:, 2:]

    def pressing(self, tool):
        """True once this tool got a reply with a force to one of its poses."""
        _, _, force = self.answered(tool)
        return bool(np.any(np.linalg.norm(force, axis=1) > 0))

    def held(self, tool, since=-np.inf):
        """Feedback in contact with the hand at full depth, received after ``since`` [s]:
        (receive s (K,), force (K, 3)).
        """
        x, t, force = self.answered(tool)
        start, direction, _ = PRESS[tool]
        bottom = start[AXIS] + DEPTH * direction[AXIS]
        keep = (np.abs(x - bottom) < 1e-9) & (np.linalg.norm(force, axis=1) > 0) & (t > since)
        return t[keep], force[keep]

    def both_held(self):
        """Feedback of each hand at full depth since the right one got there (the left one
        holds from before): {tool: (K, 3)}.
        """
        right_t, _ = self.held('right')
        since = right_t.min() if right_t.size else np.inf
        return {tool: self.held(tool, since)[1] for tool in PRESS}


def _bridge_args(tool, tmp):
    start, direction, delay = PRESS[tool]
    vector = lambda v: '[' + ', '.join(f'{float(c):.6f}' for c in v) + ']'    # noqa: E731
    return ('-r', f'__ns:=/{tool}', '-p', 'mock.scenario:=press',
            '-p', f'mock.point:={vector(start)}', '-p', f'mock.direction:={vector(direction)}',
            '-p', f'mock.depth_m:={DEPTH}', '-p', f'mock.speed_m_per_s:={SPEED}',
            '-p', f'mock.start_delay_s:={delay}', '-p', f'mock.hold_time_s:={HOLD}',
            # Each delay counts from the bridge's first reply, not from its start: two
            # bridges started at once on a loaded machine can come up seconds apart (a CI
            # run saw the left one press only 0.3 s before the right one left its start).
            '-p', 'mock.start_on_reply:=true',
            '-p', 'publish_wrench:=false',
            '-p', f'servo.force_record_path:={tmp / f"{tool}_forces.csv"}',
            '-p', f'summary_path:={tmp / f"{tool}_summary.json"}')


@pytest.fixture(scope='module')
def run(tmp_path_factory, domain_id, node_env):
    """The bimanual press, once; everything the tests look at."""
    tmp = tmp_path_factory.mktemp('bimanual')
    logs = {name: tmp / f'{name}.log' for name in ('simulator', *PRESS)}
    procs, out = {}, {}
    try:
        with joined_domain(domain_id, 'bimanual_observer'):
            observer = Observer()
            procs['simulator'] = node_processes.spawn_module(
                'deformable_haptics_ros.simulator_node', logs['simulator'],
                '--params-file', os.fspath(CONFIG / 'bimanual_simulator.yaml'),
                '-p', f'mesh:={LIVER}', '-p', f'mesh_scale:={LIVER_SCALE}',
                '-p', f'summary_path:={tmp / "simulator_summary.json"}', env=node_env)

            def alive():
                return [(procs[n], logs[n]) for n in procs]

            def pump(predicate):
                return spin_until(observer.node, predicate, timeout_s=WAIT_S, procs=alive())

            assert pump(lambda: observer.topology), 'simulator never came up'
            # The left bridge first, and the right one only once the left hand presses:
            # started together, two bridges on a loaded machine can come up seconds apart
            # (a CI run saw the left one's first reply 3.3 s after the right one's, so
            # the right hand left its start before the left one touched). The right hand
            # then waits RIGHT_DELAY from its first reply, outside, while the left holds.
            procs['left'] = node_processes.spawn_module(
                'deformable_haptics_ros.bridge_node', logs['left'], *_bridge_args('left', tmp),
                env=node_env)
            assert pump(lambda: observer.pressing('left')), \
                'the left hand never pressed the liver'
            procs['right'] = node_processes.spawn_module(
                'deformable_haptics_ros.bridge_node', logs['right'], *_bridge_args('right', tmp),
                env=node_env)
            assert pump(lambda: all(len(f) >= BOTH_HELD
                                    for f in observer.both_held().values())), \
                'both hands never held in contact together: ' + ', '.join(
                    f'{t}: {len(f)}' for t, f in observer.both_held().items())
            for tool in PRESS:                        # bridges first: each writes its record
                out[f'{tool}_rc'] = node_processes.stop(procs[tool])
            out['simulator_rc'] = node_processes.stop(procs['simulator'])
            for tool in PRESS:
                out[f'{tool}_summary'] = node_processes.read_json(tmp / f'{tool}_summary.json')
                out[f'{tool}_forces'] = np.loadtxt(tmp / f'{tool}_forces.csv', delimiter=',',
                                                   skiprows=1, ndmin=2)
            out['simulator_summary'] = node_processes.read_json(tmp / 'simulator_summary.json')
            out['observer'] = observer
            yield out
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait(timeout=30)


def test_the_presses_start_clear_of_the_liver_and_end_inside_it():
    mesh = load_mesh(LIVER, scale=LIVER_SCALE)
    surface = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    for start, direction, _ in PRESS.values():
        end = start + DEPTH * direction
        distance = trimesh.proximity.closest_point_naive(surface, np.array([start, end]))[1]
        assert winding_number(mesh.vertices, mesh.faces, start) == pytest.approx(0.0, abs=1e-6)
        assert distance[0] > TOOL_RADIUS + 1e-3            # clear of the surface
        assert winding_number(mesh.vertices, mesh.faces, end) == pytest.approx(1.0, abs=1e-6)


def test_every_node_exits_cleanly_and_the_simulator_served_both_tools(run):
    assert (run['simulator_rc'], run['left_rc'], run['right_rc']) == (0, 0, 0)
    tools = run['simulator_summary']['tools']
    assert set(tools) == set(PRESS)
    assert all(tools[t]['contact_replies'] > 0 and tools[t]['pose_received'] > 0
               for t in PRESS)


def test_each_bridge_gets_replies_to_its_own_poses_only(run):
    obs = run['observer']
    sent = {t: {p[0] for p in obs.poses[t]} for t in PRESS}
    for tool, other in (('left', 'right'), ('right', 'left')):
        stamps = {f[0] for f in obs.feedback[tool]} | {p[0] for p in obs.proxies[tool]}
        assert stamps & sent[tool] and not stamps & sent[other]
        assert {f[5] for f in obs.feedback[tool]} == {'haptic_base'}
        summary = run[f'{tool}_summary']
        assert summary['proxy_not_our_pose'] == summary['feedback_not_our_pose'] == 0, summary
        assert summary['proxy_received'] > 0


def test_out_of_contact_both_hands_render_zero_even_while_the_other_presses(run):
    obs = run['observer']
    left_x, left_t, left_f = obs.answered('left')
    pressing = left_t[np.linalg.norm(left_f, axis=1) > 0]
    right_x, right_t, right_f = obs.answered('right')
    right_free = right_x > PRESS['right'][0][AXIS] - 1e-9     # still at its start
    # The right hand's replies while it waits outside and the left hand presses: 0 N.
    overlap = right_free & (right_t > pressing.min()) & (right_t < pressing.max())
    assert overlap.sum() > 5, (
        'the left hand never pressed while the right one waited: left in contact from '
        f'{pressing.min():.3f} s to {pressing.max():.3f} s, right replies at its start from '
        f'{right_t[right_free].min():.3f} s to {right_t[right_free].max():.3f} s '
        f'({right_free.sum()} of {right_free.size})')
    np.testing.assert_array_equal(right_f[right_free], 0.0)
    np.testing.assert_array_equal(left_f[left_x < PRESS['left'][0][AXIS] + 1e-9], 0.0)
    # What the devices rendered while held at their starts (the right one for most of
    # the left hand's press): not one tick of force.
    for tool, (_, _, delay) in PRESS.items():
        t, f = run[f'{tool}_forces'][:, 0], run[f'{tool}_forces'][:, 1:]
        assert (t < delay - 0.05).sum() > 100
        np.testing.assert_array_equal(f[t < delay - 0.05], 0.0)


def test_both_pressing_each_force_opposes_its_own_hand(run):
    for tool, held in run['observer'].both_held().items():
        _, direction, delay = PRESS[tool]
        assert len(held) >= BOTH_HELD
        cosine = held @ direction / np.linalg.norm(held, axis=1)
        assert cosine.max() < -0.5, (tool, cosine.max())       # back out, against the press
        # The device's own rendered force at full depth pushes the same way (where it
        # renders one: a reply late on a loaded machine ramps it out for a while).
        t, f = run[f'{tool}_forces'][:, 0], run[f'{tool}_forces'][:, 1:]
        bottom = (t > delay + DEPTH / SPEED + 0.2) & (np.linalg.norm(f, axis=1) > 0)
        assert bottom.sum() > 100
        assert np.all(f[bottom] @ direction < 0.0)
