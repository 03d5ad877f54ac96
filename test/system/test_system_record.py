"""A run recorded as a rosbag2 MCAP bag, then replayed through the mock device.

Three processes over Cyclone DDS: the simulator (config/simulator.yaml), the bridge
with the mock circling (config/haptic_bridge.yaml), and, once the simulator answers the
bridge, ``record`` with its default topics for 10 s (``duration_s``, from its first
message). The test process only
waits (an observer node and the raw DDS graph). Then a second bridge replays the
bag (``mock.scenario:=replay``, ``mock.replay_bag``) with no simulator, and a second
``record`` takes its haptic/pose.

Checked: ``rosbags`` and the ``mcap`` reader list every topic of the run with its
type and the same count as metadata.yaml; every message decodes and re-encodes to
its bytes; and the replayed poses follow the recorded ones: after one time offset
(fitted, since the replay starts when the second bridge's device starts), each
replayed position is within REPLAY_TOLERANCE_M of the recorded trajectory at the
same time, over the whole run. ``ros2 bag`` is not in the Jazzy build here, so
it is not run. Under ``make test-ros`` the two recorders run on rclpy (the nodes stay
on Cyclone DDS), so the bags are the bytes rmw_cyclonedds handed over.
"""
import os
import time

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

import ros_runtime as rt
from ros_runtime.msgs import Mesh, PoseStamped

from deformable_haptics_ros import record
import node_processes
from repo_paths import CONFIG
from ros_graph import joined_domain, spin_until

pytestmark = pytest.mark.slow        # four node processes, about a minute and a half

WAIT_S = 90.0                        # upper bound of each wait on a loaded 2-core machine
FIRST_REPLY_S = 300.0                # the first reply comes after the kernels compile [s]
RECORD_S = 10.0                      # the recorded run [s]
CENTRE_Z = 0.065                     # the mock circles 1.5 cm above the body's top [m]
RADIUS_M, FREQUENCY_HZ = 0.01, 0.1   # one turn in 10 s: 6.3 mm/s along the circle
REPLAY_TOLERANCE_M = 0.5e-3
"""How far a replayed pose may be from the recorded trajectory at its time [m]. The
bridge stamps a pose when its timer sends it, after the servo tick whose sample it
carries; on this loaded machine that lag varies by tens of ms (the bridge summary's
gaps_over_5ms), in the recording and again in the replay: 50 ms at 6.3 mm/s is 0.3 mm."""
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
REQUIRED = {'/haptic/pose', '/haptic/proxy', '/haptic/feedback', '/haptic/coupling',
            '/haptic/buttons', '/mesh/points', '/mesh/topology', '/mesh/marker', '/diagnostics'}
"""Topics the simulator and the bridge always publish (mesh/* once a reader is there)."""


def _wait_exit(proc, log, timeout_s, others=()):
    """Wait for ``proc`` to exit; fail with a log if it does not, or if one of ``others``
    ((Popen, log) pairs that must stay up meanwhile) exits first. Its exit code.
    """
    deadline = time.monotonic() + timeout_s
    while proc.poll() is None:
        for other, other_log in others:
            if other.poll() is not None:
                with open(other_log) as fh:
                    pytest.fail(f'{other_log}: exited with {other.returncode}: '
                                f'{fh.read()[-3000:]}')
        if time.monotonic() > deadline:
            with open(log) as fh:
                pytest.fail(f'{log}: still running after {timeout_s} s: {fh.read()[-3000:]}')
        time.sleep(0.2)
    return proc.returncode


@pytest.fixture(scope='module')
def bags(tmp_path_factory, domain_id, node_env):
    """Record the press, replay it; {'run', 'replay': bag paths, logs}."""
    tmp = tmp_path_factory.mktemp('record')
    run_bag, replay_bag = tmp / 'run', tmp / 'replay'
    logs = {name: str(tmp / f'{name}.log') for name in
            ('simulator', 'bridge', 'record', 'replay_bridge', 'replay_record')}
    procs = {}

    # Under make test-ros the recorders run on rclpy (raw=True takes), the nodes on Cyclone.
    record_env = node_processes.child_env(domain_id, inherit_pythonpath=True) \
        if rt.backend() == 'rclpy' else node_env

    def spawn(name, module, *args):
        env = record_env if module.endswith('.record') else node_env
        procs[name] = node_processes.spawn_module(module, logs[name], *args, env=env)
        return procs[name], logs[name]

    try:
        with joined_domain(domain_id, 'record_test_observer'):
            node = rt.Node('record_test_observer')
            topology, proxies = [], []
            node.create_subscription(Mesh, 'mesh/topology', topology.append, rt.QOS_LATCHED)
            node.create_subscription(PoseStamped, 'haptic/proxy', proxies.append,
                                     rt.QOS_SENSOR_DATA)
            sim = spawn('simulator', 'deformable_haptics_ros.simulator_node',
                        '--params-file', os.fspath(CONFIG / 'simulator.yaml'))
            assert spin_until(node, lambda: topology, timeout_s=WAIT_S, procs=[sim])
            bridge = spawn('bridge', 'deformable_haptics_ros.bridge_node',
                           '--params-file', os.fspath(CONFIG / 'haptic_bridge.yaml'),
                           '-p', 'mock.scenario:=circle',
                           '-p', f'mock.point:=[0.0, 0.0, {CENTRE_Z}]',
                           '-p', f'mock.radius_m:={RADIUS_M}',
                           '-p', f'mock.frequency_hz:={FREQUENCY_HZ}')
            # The simulator answers the bridge's poses: record from now.
            assert spin_until(node, lambda: proxies, timeout_s=FIRST_REPLY_S,
                              procs=[sim, bridge])
            rec = spawn('record', 'deformable_haptics_ros.record',
                        '-p', f'output_path:={run_bag}', '-p', f'duration_s:={RECORD_S}')
            assert _wait_exit(*rec, timeout_s=WAIT_S + RECORD_S, others=[sim, bridge]) == 0
            for name in ('bridge', 'simulator'):
                node_processes.stop(procs[name])
            # The replay: its recorder first (it subscribes once the bridge publishes).
            rec2 = spawn('replay_record', 'deformable_haptics_ros.record',
                         '-p', f'output_path:={replay_bag}', '-p', "topics:=['haptic/pose']",
                         '-p', f'duration_s:={RECORD_S + 1.0}')
            replay = spawn('replay_bridge', 'deformable_haptics_ros.bridge_node',
                           '--params-file', os.fspath(CONFIG / 'haptic_bridge.yaml'),
                           '-p', 'mock.scenario:=replay', '-p', f'mock.replay_bag:={run_bag}')
            assert _wait_exit(*rec2, timeout_s=WAIT_S + RECORD_S, others=[replay]) == 0
            node_processes.stop(replay[0])
            node.destroy_node()
        yield {'run': run_bag, 'replay': replay_bag, 'logs': logs}
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait(timeout=30)


def _topics(bag):
    """{topic: (type, count)} as rosbags lists them."""
    with Reader(bag) as reader:
        return {c.topic: (c.msgtype, c.msgcount) for c in reader.connections}


def _poses(bag):
    """(stamps [s] (n,), positions [m] (n, 3)) of haptic/pose, decoded by rosbags."""
    rows = []
    with Reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic == '/haptic/pose']
        for conn, _, raw in reader.messages(connections=conns):
            m = TYPESTORE.deserialize_cdr(raw, conn.msgtype)
            p = m.pose.position
            rows.append((m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec, p.x, p.y, p.z))
    a = np.array(sorted(rows))
    return a[:, 0], a[:, 1:]


def test_rosbags_lists_every_topic_with_its_type_and_count(bags):
    topics = _topics(bags['run'])
    assert REQUIRED <= set(topics), f'missing {REQUIRED - set(topics)}; got {topics}'
    known = {rt_name if rt_name.startswith('/') else '/' + rt_name: t
             for rt_name, (t, _, _) in record.TOPIC_TYPES.items()}
    for name, (type_name, count) in topics.items():
        assert type_name == known[name], name
        assert count > 0, name
    info = yaml.safe_load((bags['run'] / 'metadata.yaml').read_text())
    info = info['rosbag2_bagfile_information']
    assert {t['topic_metadata']['name']: (t['topic_metadata']['type'], t['message_count'])
            for t in info['topics_with_message_count']} == topics
    assert info['message_count'] == sum(c for _, c in topics.values())
    # The run lasted RECORD_S: first to last message within it.
    assert 0.5 * RECORD_S < info['duration']['nanoseconds'] * 1e-9 <= RECORD_S + 0.5
    with open(bags['run'] / info['relative_file_paths'][0], 'rb') as stream:
        summary = make_reader(stream).get_summary()
    counts = summary.statistics.channel_message_counts
    assert {c.topic: (summary.schemas[c.schema_id].name, counts.get(cid, 0))
            for cid, c in summary.channels.items()} == topics


def test_every_recorded_message_decodes_to_its_bytes(bags):
    """rosbags decodes each message and encodes it back to the recorded bytes.

    Taken raw under rclpy, a message whose CDR length is not a multiple of 4 keeps the
    up to 3 zero bytes DDS pads its payload with (mesh/marker, mesh/points here), as
    rosbag2 would record it; rosbags writes the CDR without them.
    """
    n = 0
    with Reader(bags['run']) as reader:
        for conn, _, raw in reader.messages():
            raw = bytes(raw)
            msg = TYPESTORE.deserialize_cdr(raw, conn.msgtype)
            again = bytes(TYPESTORE.serialize_cdr(msg, conn.msgtype))
            pad = raw[len(again):]
            assert raw[:len(again)] == again and pad == bytes(len(pad)), conn.topic
            assert len(pad) == (-len(again)) % 4 or not pad, conn.topic
            n += 1
    assert n == sum(c for _, c in _topics(bags['run']).values())


def test_replay_reproduces_the_recorded_poses(bags):
    t_rec, x_rec = _poses(bags['run'])
    t_rep, x_rep = _poses(bags['replay'])
    t_rec, t_rep = t_rec - t_rec[0], t_rep - t_rep[0]
    # The recorded stylus went round its circle (most of one turn in RECORD_S).
    assert (np.ptp(x_rec[:, :2], axis=0) > RADIUS_M).all()
    assert np.allclose(x_rec[:, 2], CENTRE_Z)
    assert len(t_rep) > 0.5 * len(t_rec)

    def deviation(offset):
        """Largest |replayed - recorded(t + offset)| over the replayed poses in range [m]."""
        t = t_rep + offset
        inside = (t >= 0.0) & (t <= t_rec[-1])
        recorded = np.stack([np.interp(t[inside], t_rec, x_rec[:, i]) for i in range(3)], 1)
        return np.abs(x_rep[inside] - recorded).max(), inside

    # One offset for the whole replay: a coarse scan over +-2 s, then 0.1 ms steps.
    coarse = np.arange(-2.0, 2.0, 0.005)
    best = coarse[np.argmin([deviation(o)[0] for o in coarse])]
    fine = np.arange(best - 0.01, best + 0.01, 1e-4)
    offset = fine[np.argmin([deviation(o)[0] for o in fine])]
    worst, inside = deviation(offset)
    print(f'replay: {len(t_rep)} poses against {len(t_rec)} recorded, offset {offset:.4f} s, '
          f'largest deviation {worst * 1e3:.3f} mm over {inside.mean():.0%} of them')
    assert worst < REPLAY_TOLERANCE_M, f'replayed poses off by {worst * 1e3:.3f} mm'
    # The comparison covers the run: most of its duration, most of the circle.
    assert np.ptp(t_rep[inside]) > 0.8 * t_rec[-1]
    assert (np.ptp(x_rep[inside][:, :2], axis=0) > RADIUS_M).all()
    # After its end the replay holds the last recorded pose.
    after = t_rep + offset > t_rec[-1]
    assert np.abs(x_rep[after] - x_rec[-1]).max(initial=0.0) < REPLAY_TOLERANCE_M
