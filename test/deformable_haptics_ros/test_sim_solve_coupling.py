"""tool.solve_coupling_n_per_m and tool.reply_force on the simulator node.

In this process: a SimulatorNode on a 162-node sphere solving with its own k_c and
answering with the body's reaction, a probe node announcing a different coupling,
publishing poses pressed into the top and reading haptic/proxy, haptic/feedback and
haptic/contact over the runtime.
"""
import time

import numpy as np
import pytest

import ros_runtime as rt
from ros_runtime.msgs import ContactModel, Float64, PoseStamped, WrenchStamped

from deformable_haptics_ros import contract
from deformable_haptics_ros import conversions as conv
from deformable_sim.scene import ReplyForce

RADIUS = 0.05                           # the default generated sphere [m]
PRESS = (0.0, 0.0, RADIUS + 0.002)      # the 5 mm tool 3 mm into the top [m]
K_SOLVE = 5000.0


def _xyz(v):
    return np.array([v.x, v.y, v.z])


@pytest.mark.skipif(ContactModel is None, reason='haptic/contact needs the colcon-built '
                    'deformable_haptics_interfaces under rclpy')
def test_solve_coupling_is_the_contact_models_k_c_whatever_the_bridge_announces(make_simulator):
    node = make_simulator(**{'subdivisions': 2, 'material.gravity': False,
                  'tool.solve_coupling_n_per_m': K_SOLVE, 'tool.reply_force': 'body_reaction'})
    assert node.scene.reply_force is ReplyForce.BODY_REACTION
    assert node.scene.tools[0].contact.k_coupling == K_SOLVE
    probe = rt.Node('probe')
    try:
        seen = {'proxy': {}, 'feedback': {}, 'contact': {}}
        for kind, cls in (('proxy', PoseStamped), ('feedback', WrenchStamped),
                          ('contact', ContactModel)):
            probe.create_subscription(
                cls, getattr(contract, f'TOPIC_{kind.upper()}'),
                lambda m, kind=kind: seen[kind].setdefault(conv.stamp_to_ns(m.header.stamp), m),
                rt.QOS_SENSOR_DATA)
        pose_pub = probe.create_publisher(PoseStamped, contract.TOPIC_POSE, rt.QOS_SENSOR_DATA)
        coupling = probe.create_publisher(Float64, contract.TOPIC_COUPLING, rt.QOS_LATCHED)
        k = Float64()
        k.data = 400.0
        coupling.publish(k)
        sent = {}

        def publish():
            msg = PoseStamped()
            msg.header.frame_id = contract.DEVICE_FRAME
            msg.header.stamp = probe.get_clock().now().to_msg()
            conv.pose_to_ros(msg, PRESS)
            sent[conv.stamp_to_ns(msg.header.stamp)] = msg
            pose_pub.publish(msg)
            node._step()

        def done():
            answered = [s for s in seen['contact'] if s in seen['proxy'] and s in seen['feedback']
                        and seen['contact'][s].in_contact]
            return len(answered) >= 10 and node.coupling_announced == 400.0

        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and not done():
            publish()
            for n in (probe, node):
                rt.spin_once(n, timeout_sec=0.01)
        assert done()
        # The announcement is recorded but not solved with: the simulator's k_c stays.
        assert node.scene.tools[0].contact.k_coupling == K_SOLVE
        assert node.diagnostics_status() is not None
        stamps = [s for s in seen['contact'] if s in seen['proxy'] and s in seen['feedback']
                  and seen['contact'][s].in_contact]
        for s in stamps:
            model, proxy = seen['contact'][s], _xyz(seen['proxy'][s].pose.position)
            force = _xyz(seen['feedback'][s].wrench.force)
            assert model.coupling_stiffness_n_per_m == pytest.approx(K_SOLVE)
            np.testing.assert_allclose(_xyz(model.proxy), proxy, atol=1e-12)
            # The reply is k_c (proxy - tool) with the simulator's k_c, pushing the tool out.
            np.testing.assert_allclose(force, K_SOLVE * (proxy - np.array(PRESS)), rtol=1e-6,
                                       atol=1e-9)
            assert force[2] >= 0.0             # a contact does not pull (3 mm in at once)
        assert force[2] > 0.0
    finally:
        probe.destroy_node()


def test_an_unknown_reply_force_is_refused(make_simulator):
    with pytest.raises(Exception, match='tool.reply_force'):
        make_simulator(**{'subdivisions': 1, 'tool.reply_force': 'reaction'})
