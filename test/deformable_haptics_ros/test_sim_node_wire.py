"""The simulator executable on the wire: remapped topics and a namespace.

Two simulator processes run side by side on this module's own domain:
``-r haptic/pose:=other/pose`` and ``-r __ns:=/arm1``. The test process
publishes poses on /other/pose, /haptic/pose and /arm1/haptic/pose (each
with its own stamps) and checks which ones are answered on which feedback
topic; a raw DDS participant reads ``ros_discovery_info`` and the DDS
built-in endpoint topics to see each node's namespace and topic names.
"""
import os
import signal
import subprocess
import sys
import time

import pytest

from cyclonedds.builtin import (BuiltinDataReader, BuiltinTopicDcpsPublication,
                                BuiltinTopicDcpsSubscription)
from cyclonedds.core import Policy, Qos
from cyclonedds.domain import DomainParticipant
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic

import ros_runtime as rt
from ros_runtime import _idl_msgs
from ros_runtime.msgs import Mesh, PoseStamped, WrenchStamped

from deformable_haptics_ros import conversions as conv
from repo_paths import ROOT

# This module's own domain in 100..232 (232 is the highest Cyclone allows): no other test
# module, parallel run or running demo (domain 0) hears these nodes.
DOMAIN = str(100 + (os.getpid() + 29) % 133)
WAIT_S = 60.0   # upper bound for start-up and discovery on a loaded 2-core machine


def _env():
    env = dict(os.environ)
    for key in ('CYCLONEDDS_URI', 'ROS_LOCALHOST_ONLY', 'ROS_AUTOMATIC_DISCOVERY_RANGE',
                'ROS_STATIC_PEERS'):
        env.pop(key, None)
    env.update(ROS_DOMAIN_ID=DOMAIN, PYTHONPATH=ROOT)
    return env


def _spawn(log_path, *ros_args):
    log = open(log_path, 'w')
    return subprocess.Popen([sys.executable, '-m', 'deformable_haptics_ros.simulator_node',
                             '--ros-args',
                             '-p', 'rate_hz:=20.0', '-p', 'subdivisions:=2', *ros_args],
                            cwd=ROOT, env=_env(), stdout=log, stderr=subprocess.STDOUT)


def _stop(proc):
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=20)
    return proc.returncode


class Graph:
    """The ROS graph as a raw DDS participant sees it (ros_discovery_info + DCPS endpoints)."""

    def __init__(self, domain_id: int):
        self.participant = DomainParticipant(domain_id)
        info = Topic(self.participant, 'ros_discovery_info', _idl_msgs.ParticipantEntitiesInfo)
        # The type has no key: one history for every participant, so keep them all (with
        # keep-last 1 one peer's update would overwrite another's before we take it).
        self._info = DataReader(self.participant, info, qos=Qos(
            Policy.Reliability.Reliable(max_blocking_time=0), Policy.Durability.TransientLocal,
            Policy.History.KeepAll))
        self._pubs = BuiltinDataReader(self.participant, BuiltinTopicDcpsPublication)
        self._subs = BuiltinDataReader(self.participant, BuiltinTopicDcpsSubscription)
        self.participants = {}        # participant gid bytes -> ParticipantEntitiesInfo
        self.endpoints = {}           # endpoint GUID bytes -> DcpsEndpoint

    def poll(self) -> None:
        for sample in self._info.take(N=64):
            self.participants[bytes(sample.gid.data)] = sample
        for reader in (self._pubs, self._subs):
            for ep in reader.take(N=256):
                self.endpoints[ep.key.bytes] = ep

    def nodes(self):
        """{(namespace, name): {'participant', 'readers', 'writers'}}; topic names by GID."""
        out = {}
        for gid, info in self.participants.items():
            for n in info.node_entities_info_seq:
                out[(n.node_namespace, n.node_name)] = {
                    'participant': gid,
                    'reader_gids': [bytes(g.data) for g in n.reader_gid_seq],
                    'writer_gids': [bytes(g.data) for g in n.writer_gid_seq],
                }
        for entry in out.values():
            for kind in ('reader', 'writer'):
                entry[kind + 's'] = [self.endpoints[g].topic_name if g in self.endpoints else None
                                     for g in entry[kind + '_gids']]
        return out

    def close(self) -> None:
        self.participant.__del__()


@pytest.fixture(scope='module')
def run(tmp_path_factory):
    """Both simulators answering the test's poses; returns what was seen."""
    tmp = tmp_path_factory.mktemp('sim_wire')
    os.environ['ROS_DOMAIN_ID'] = DOMAIN       # for rt.init below; restored at the end
    old_env = {k: os.environ.pop(k, None) for k in ('CYCLONEDDS_URI', 'ROS_STATIC_PEERS',
                                                   'ROS_AUTOMATIC_DISCOVERY_RANGE',
                                                   'ROS_LOCALHOST_ONLY')}
    remapped = _spawn(tmp / 'remapped.log', '-r', 'haptic/pose:=other/pose')
    spaced = _spawn(tmp / 'spaced.log', '-r', '__ns:=/arm1')
    graph = None
    rt.init(args=['prober'])
    try:
        node = rt.Node('prober')
        graph = Graph(int(DOMAIN))
        seen = {t: [] for t in ('/haptic/feedback', '/haptic/proxy', '/arm1/haptic/feedback',
                                '/arm1/haptic/proxy')}
        topology = []
        for topic in seen:
            cls = WrenchStamped if topic.endswith('feedback') else PoseStamped
            node.create_subscription(cls, topic, seen[topic].append, rt.QOS_SENSOR_DATA)
        node.create_subscription(Mesh, '/arm1/mesh/topology', topology.append, rt.QOS_LATCHED)
        pubs = {t: node.create_publisher(PoseStamped, t, rt.QOS_SENSOR_DATA)
                for t in ('/other/pose', '/haptic/pose', '/arm1/haptic/pose')}
        sent = {t: set() for t in pubs}
        heights = {'/other/pose': 0.2, '/haptic/pose': 0.3, '/arm1/haptic/pose': 0.4}

        def stamps(topic):
            return {conv.stamp_to_ns(m.header.stamp) for m in seen[topic]}

        def done():
            nodes = graph.nodes()
            return (len(stamps('/haptic/feedback') & sent['/other/pose']) >= 5
                    and len(stamps('/arm1/haptic/feedback') & sent['/arm1/haptic/pose']) >= 5
                    and topology
                    and all(('/', 'simulator') in nodes and ('/arm1', 'simulator') in nodes
                            # ~/refine is the node's last endpoint: the entry is complete
                            and any(str(t).endswith('simulator/refine')
                                    for t in nodes[k]['readers'])
                            and None not in nodes[k]['readers'] + nodes[k]['writers']
                            for k in [('/', 'simulator'), ('/arm1', 'simulator')]))

        deadline = time.monotonic() + WAIT_S
        while time.monotonic() < deadline and not done():
            for proc, name in ((remapped, 'remapped'), (spaced, 'spaced')):
                if proc.poll() is not None:
                    pytest.fail(f'{name} simulator exited: ' + (tmp / f'{name}.log').read_text())
            for topic, pub in pubs.items():
                msg = PoseStamped()
                msg.header.frame_id = 'haptic_base'
                msg.header.stamp = node.get_clock().now().to_msg()
                conv.pose_to_ros(msg, (0.0, 0.0, heights[topic]))
                sent[topic].add(conv.stamp_to_ns(msg.header.stamp))
                pub.publish(msg)
            end = time.monotonic() + 0.02
            while time.monotonic() < end:
                rt.spin_once(node, timeout_sec=0.005)
            graph.poll()
        assert done(), 'simulators did not answer or were not discovered in time'
        yield {'seen': seen, 'sent': sent, 'heights': heights, 'nodes': graph.nodes(),
               'topology': topology, 'procs': (remapped, spaced)}
    finally:
        codes = [_stop(remapped), _stop(spaced)]
        if graph is not None:
            graph.close()
        rt.try_shutdown()
        os.environ.pop('ROS_DOMAIN_ID', None)
        os.environ.update({k: v for k, v in old_env.items() if v is not None})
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
