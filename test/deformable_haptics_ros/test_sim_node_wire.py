"""The simulator executable on the wire: remapped topics and a namespace.

Two simulator processes run side by side on this module's own domain:
``-r haptic/pose:=other/pose`` and ``-r __ns:=/arm1``. The test process
publishes poses on /other/pose, /haptic/pose and /arm1/haptic/pose (each
with its own stamps) and checks which ones are answered on which feedback
topic; a raw DDS participant reads ``ros_discovery_info`` and the DDS
built-in endpoint topics to see each node's namespace and topic names.
"""
import time

import pytest

import ros_runtime as rt
from ros_runtime.msgs import Mesh, PoseStamped, WrenchStamped

from deformable_haptics_ros import conversions as conv
import node_processes
from ros_graph import Graph, joined_domain, spin_until

pytestmark = pytest.mark.slow          # two simulator processes

WAIT_S = 60.0   # upper bound for start-up and discovery on a loaded 2-core machine
SMALL = ('-p', 'rate_hz:=20.0', '-p', 'subdivisions:=2')
SIMULATOR = 'deformable_haptics_ros.simulator_node'


@pytest.fixture(scope='module')
def run(tmp_path_factory, domain_id, node_env):
    """Both simulators answering the test's poses; returns what was seen."""
    tmp = tmp_path_factory.mktemp('sim_wire')
    logs = {name: tmp / f'{name}.log' for name in ('remapped', 'spaced')}
    procs = {'remapped': node_processes.spawn_module(
                 SIMULATOR, logs['remapped'], *SMALL, '-r', 'haptic/pose:=other/pose',
                 env=node_env),
             'spaced': node_processes.spawn_module(
                 SIMULATOR, logs['spaced'], *SMALL, '-r', '__ns:=/arm1', env=node_env)}
    graph = None
    try:
        with joined_domain(domain_id, 'prober'):
            node = rt.Node('prober')
            graph = Graph(domain_id)
            seen = {t: [] for t in ('/haptic/feedback', '/haptic/proxy',
                                    '/arm1/haptic/feedback', '/arm1/haptic/proxy')}
            topology = []
            for topic in seen:
                cls = WrenchStamped if topic.endswith('feedback') else PoseStamped
                node.create_subscription(cls, topic, seen[topic].append, rt.QOS_SENSOR_DATA)
            node.create_subscription(Mesh, '/arm1/mesh/topology', topology.append,
                                     rt.QOS_LATCHED)
            pubs = {t: node.create_publisher(PoseStamped, t, rt.QOS_SENSOR_DATA)
                    for t in ('/other/pose', '/haptic/pose', '/arm1/haptic/pose')}
            sent = {t: set() for t in pubs}
            heights = {'/other/pose': 0.2, '/haptic/pose': 0.3, '/arm1/haptic/pose': 0.4}
            last_sent = [0.0]

            def stamps(topic):
                return {conv.stamp_to_ns(m.header.stamp) for m in seen[topic]}

            def publish_and_poll():
                if time.monotonic() - last_sent[0] >= 0.02:       # each topic at ~50 Hz
                    last_sent[0] = time.monotonic()
                    for topic, pub in pubs.items():
                        msg = PoseStamped()
                        msg.header.frame_id = 'haptic_base'
                        msg.header.stamp = node.get_clock().now().to_msg()
                        conv.pose_to_ros(msg, (0.0, 0.0, heights[topic]))
                        sent[topic].add(conv.stamp_to_ns(msg.header.stamp))
                        pub.publish(msg)
                graph.poll()

            def done():
                # ~/refine is the node's last endpoint: with it the entry is complete.
                return (len(stamps('/haptic/feedback') & sent['/other/pose']) >= 5
                        and len(stamps('/arm1/haptic/feedback') & sent['/arm1/haptic/pose']) >= 5
                        and topology
                        and graph.complete('simulator', 'rt/simulator/refine')
                        and graph.complete('simulator', 'rt/arm1/simulator/refine', '/arm1'))

            assert spin_until(node, done, timeout_s=WAIT_S, each=publish_and_poll,
                              procs=[(procs[k], logs[k]) for k in procs]), \
                'simulators did not answer or were not discovered in time'
            yield {'seen': seen, 'sent': sent, 'heights': heights, 'topology': topology,
                   'nodes': {key: graph.topics('simulator', key[0])
                             for key in [('/', 'simulator'), ('/arm1', 'simulator')]}}
    finally:
        codes = [node_processes.stop(procs[k], timeout_s=20) for k in ('remapped', 'spaced')]
        if graph is not None:
            graph.close()
    assert codes == [0, 0], codes


def _answered(run, feedback_topic):
    return {conv.stamp_to_ns(m.header.stamp) for m in run['seen'][feedback_topic]}


def test_remapped_pose_topic_is_the_one_the_simulator_answers(run):
    answered = _answered(run, '/haptic/feedback')
    assert answered and answered <= run['sent']['/other/pose']
    # Poses on the unremapped name reach no simulator: none of their stamps is answered.
    assert not answered & run['sent']['/haptic/pose']
    assert not _answered(run, '/arm1/haptic/feedback') & run['sent']['/haptic/pose']
    # The proxy answers the same poses, at their height (20 cm up: out of contact).
    proxies = run['seen']['/haptic/proxy']
    assert {conv.stamp_to_ns(m.header.stamp) for m in proxies} <= run['sent']['/other/pose']
    assert all(m.pose.position.z == pytest.approx(0.2, abs=1e-9) for m in proxies)


def test_remapped_node_reads_other_pose_only(run):
    entry = run['nodes'][('/', 'simulator')]
    assert 'rt/other/pose' in entry['readers']
    assert 'rt/haptic/pose' not in entry['readers']
    assert {'rt/haptic/feedback', 'rt/haptic/proxy', 'rt/mesh/topology',
            'rt/diagnostics'} <= set(entry['writers'])


def test_namespace_puts_every_relative_topic_under_arm1(run):
    answered = _answered(run, '/arm1/haptic/feedback')
    assert answered and answered <= run['sent']['/arm1/haptic/pose']
    assert all(m.header.frame_id == 'haptic_base' for m in run['seen']['/arm1/haptic/feedback'])
    assert len(run['topology'][0].triangles) == 320          # subdivisions 2: 320 faces
    entry = run['nodes'][('/arm1', 'simulator')]
    readers, writers = set(entry['readers']), set(entry['writers'])
    assert 'rt/arm1/haptic/pose' in readers
    assert 'rt/arm1/simulator/refine' in readers               # ~/refine: private name
    assert {'rt/arm1/haptic/feedback', 'rt/arm1/haptic/proxy', 'rt/arm1/mesh/marker',
            'rt/arm1/mesh/points', 'rt/arm1/mesh/topology'} <= writers
    assert 'rt/diagnostics' in writers                          # absolute: not namespaced
    assert not any(t.startswith('rt/haptic') or t.startswith('rt/mesh')
                   for t in readers | writers)
