"""haptic/contact on the wire: the simulator answers each pose with its contact model.

One simulator process (a small sphere, 30 Hz) on this module's domain; the test process
publishes poses in free space and pressed into the body and reads haptic/proxy,
haptic/feedback and haptic/contact. The contact model must carry the same stamp as the
proxy it goes with, the same proxy, and in contact a unit normal along the feedback
force and a symmetric positive-definite tissue stiffness. Then the bridge's conversion
turns it into the servo loop's proxy block and refuses a corrupted one.
"""
import numpy as np
import pytest

import ros_runtime as rt
from ros_runtime.msgs import ContactModel, PoseStamped, WrenchStamped

from deformable_haptics_ros import contract
from deformable_haptics_ros import conversions as conv
from deformable_haptics_ros.contact_conversions import contact_slots_from_ros
from haptic_bridge.local_model import LocalContactModel
from haptic_bridge.shared import ProxySlot
import node_processes
from ros_graph import joined_domain, spin_until

pytestmark = pytest.mark.slow          # a simulator process

WAIT_S = 90.0
RADIUS = 0.05                          # the default generated sphere [m]
FREE_Z = RADIUS + 0.02                 # tool centre 2 cm above the top [m]
PRESS_Z = RADIUS + 0.002               # the 5 mm tool 3 mm into the top [m]
ARGS = ('-p', 'rate_hz:=30.0', '-p', 'subdivisions:=2', '-p', 'contact.friction_static:=0.4',
        '-p', 'contact.friction_kinetic:=0.2')


@pytest.fixture(scope='module')
def seen(tmp_path_factory, domain_id, node_env):
    tmp = tmp_path_factory.mktemp('contact_topic')
    log = tmp / 'simulator.log'
    proc = node_processes.spawn_module('deformable_haptics_ros.simulator_node', log, *ARGS,
                                       env=node_env)
    out = {'proxy': {}, 'feedback': {}, 'contact': {}, 'sent': {}}
    try:
        with joined_domain(domain_id, 'contact_prober'):
            node = rt.Node('contact_prober')

            def keep(kind):
                return lambda m: out[kind].setdefault(conv.stamp_to_ns(m.header.stamp), m)
            node.create_subscription(PoseStamped, contract.TOPIC_PROXY, keep('proxy'),
                                     rt.QOS_SENSOR_DATA)
            node.create_subscription(WrenchStamped, contract.TOPIC_FEEDBACK, keep('feedback'),
                                     rt.QOS_SENSOR_DATA)
            node.create_subscription(ContactModel, contract.TOPIC_CONTACT, keep('contact'),
                                     rt.QOS_SENSOR_DATA)
            pub = node.create_publisher(PoseStamped, contract.TOPIC_POSE, rt.QOS_SENSOR_DATA)
            phase = {'z': FREE_Z}

            def send():
                msg = PoseStamped()
                msg.header.frame_id = contract.DEVICE_FRAME
                msg.header.stamp = node.get_clock().now().to_msg()
                msg.pose.position.z = phase['z']
                pub.publish(msg)
                out['sent'][conv.stamp_to_ns(msg.header.stamp)] = phase['z']
            node.create_timer(0.01, send)

            def answered(z):
                stamps = [s for s, h in out['sent'].items() if h == z]
                return sum(s in out['contact'] and s in out['proxy'] for s in stamps) >= 5
            assert spin_until(node, lambda: answered(phase['z']), timeout_s=WAIT_S,
                              procs=[(proc, log)]), 'no free-space contact models'
            phase['z'] = PRESS_Z
            assert spin_until(node, lambda: answered(phase['z']), timeout_s=WAIT_S,
                              procs=[(proc, log)]), 'no in-contact contact models'
            node.destroy_node()
    finally:
        node_processes.stop(proc)
    return out


def _pairs(seen, z):
    stamps = [s for s, h in seen['sent'].items() if h == z and s in seen['contact']
              and s in seen['proxy'] and s in seen['feedback']]
    return [(seen['contact'][s], seen['proxy'][s], seen['feedback'][s]) for s in stamps]


def test_free_space_model_is_the_tool_position(seen):
    pairs = _pairs(seen, FREE_Z)
    assert pairs
    for c, proxy, _ in pairs:
        assert not c.in_contact
        assert c.header.frame_id == contract.DEVICE_FRAME
        assert c.proxy.z == pytest.approx(FREE_Z) == proxy.pose.position.z
        assert (c.friction_static, c.friction_kinetic) == (0.4, 0.2)


def test_contact_model_matches_its_reply_and_is_physical(seen):
    pairs = _pairs(seen, PRESS_Z)
    assert pairs
    sequences = []
    for c, proxy, feedback in pairs:
        assert c.in_contact
        np.testing.assert_allclose([c.proxy.x, c.proxy.y, c.proxy.z],
                                   conv.point_from_ros(proxy.pose.position))
        n = np.array([c.normal.x, c.normal.y, c.normal.z])
        force = conv.wrench_from_ros(feedback)[0]
        assert np.linalg.norm(n) == pytest.approx(1.0)
        assert n @ force > 0.9 * np.linalg.norm(force) > 0.0    # pushes the tool out
        k = np.array(c.tissue_stiffness_n_per_m, dtype=float).reshape(3, 3)
        np.testing.assert_allclose(k, k.T, atol=1e-9 * np.abs(k).max())
        assert np.all(np.linalg.eigvalsh(k) > 0.0)
        assert c.coupling_stiffness_n_per_m == contract.DEFAULT_COUPLING_STIFFNESS_N_PER_M
        sequences.append(c.sequence)
    assert len(set(sequences)) == len(sequences)


def test_bridge_conversion_feeds_the_local_model_and_refuses_a_bad_model(seen):
    c, _, feedback = _pairs(seen, PRESS_Z)[-1]
    slots, why = contact_slots_from_ros(c, receipt_time=5.0)
    assert why == '' and LocalContactModel.has_model(slots)
    assert slots[ProxySlot.RECEIPT_TIME] == 5.0 and slots[ProxySlot.SEQUENCE] == c.sequence
    model = LocalContactModel()
    tool = np.array([c.tool_position.x, c.tool_position.y, c.tool_position.z])
    model.update(slots, tool, 0.0, c.coupling_stiffness_n_per_m)
    proxy, free = model.update(slots, tool, 1.0, c.coupling_stiffness_n_per_m)
    assert not free
    # At the pose it answers, the model renders the reply's own force.
    np.testing.assert_allclose(c.coupling_stiffness_n_per_m * (proxy - tool),
                               conv.wrench_from_ros(feedback)[0], rtol=1e-6, atol=1e-9)
    c.normal.x = float('nan')
    assert contact_slots_from_ros(c, receipt_time=5.0) == (None, 'non-finite contact model')
    c.normal.x, c.normal.z = 0.0, 2.0
    assert contact_slots_from_ros(c, 5.0)[1] == 'contact normal is not a unit vector'
