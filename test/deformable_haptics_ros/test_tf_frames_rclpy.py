"""/tf_static as a ROS 2 Jazzy TF listener sees it (needs a sourced ROS 2; make test-ros).

The simulator runs as a process on each backend; this process reads /tf_static with
a plain rclpy subscription with tf2_ros's static-listener QoS (transient-local,
reliable, keep-last 100) and tf2_msgs' own classes, joining after the simulator has
published: the frame ids and values must be those of the simulator's
device_to_scene parameters, and the Cyclone backend's bytes decode as rclpy's.
(tf2_ros itself is not in the Jazzy build here; ``ros2 run tf2_ros tf2_echo world
haptic_base`` reads the same topic with the same QoS.)
"""
import time

import numpy as np
import pytest

from ros_required import require_ros

require_ros(__name__)

import node_processes  # noqa: E402

pytestmark = pytest.mark.slow          # simulator processes

READY_S = 120.0          # a node process's start (imports, numba cache) on a loaded machine
SIMULATOR = 'deformable_haptics_ros.simulator_node'
ROTATION = np.array([0.0, 0.5, 0.0, 0.5])      # 90 degrees about y, not normalised


@pytest.fixture(scope='module')
def tf_listener(domain_id):
    """One rclpy node in the module's domain, on loopback like the children, for the module."""
    import os

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    with node_processes.domain_environ(domain_id):
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        context = rclpy.Context()
        rclpy.init(context=context)
        node = rclpy.create_node('tf_listener', context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        yield node, executor
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=context)


@pytest.mark.parametrize('backend', ['rclpy', 'cyclonedds'])
def test_rclpy_listener_reads_the_static_transform(tf_listener, domain_id, tmp_path, backend):
    node, executor = tf_listener
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from tf2_msgs.msg import TFMessage
    # The child discovers on loopback like this process (conftest), on either backend.
    env = node_processes.child_env(domain_id, inherit_pythonpath=backend == 'rclpy',
                                   DEFORMABLE_HAPTICS_BACKEND=backend, PYTHONUNBUFFERED='1',
                                   ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    log = tmp_path / 'simulator.log'
    proc = node_processes.spawn_module(
        SIMULATOR, log, '-p', 'subdivisions:=2', '-p', 'scene_frame:=world',
        '-p', 'device_to_scene.translation:=[0.25, 0.0, -0.125]',
        '-p', f'device_to_scene.rotation_xyzw:={ROTATION.tolist()}', env=env)
    try:
        # Join late: the sample must come from the simulator's transient-local history.
        deadline = time.monotonic() + READY_S
        while time.monotonic() < deadline and 'compiling kernels' not in log.read_text():
            assert proc.poll() is None, log.read_text()[-3000:]
            time.sleep(0.2)
        heard = []
        static_qos = QoSProfile(depth=100, history=HistoryPolicy.KEEP_LAST,
                                reliability=ReliabilityPolicy.RELIABLE,
                                durability=DurabilityPolicy.TRANSIENT_LOCAL)
        sub = node.create_subscription(TFMessage, '/tf_static', heard.append, static_qos)
        while time.monotonic() < deadline and not heard:
            executor.spin_once(timeout_sec=0.1)
        node.destroy_subscription(sub)
        assert heard, f'no /tf_static from the {backend} simulator:\n{log.read_text()[-3000:]}'
    finally:
        node_processes.stop(proc)
    transforms = [t for msg in heard for t in msg.transforms]
    assert [(t.header.frame_id, t.child_frame_id) for t in transforms] == [
        ('world', 'haptic_base')]
    tr = transforms[0].transform
    np.testing.assert_allclose([tr.translation.x, tr.translation.y, tr.translation.z],
                               [0.25, 0.0, -0.125])
    np.testing.assert_allclose([tr.rotation.x, tr.rotation.y, tr.rotation.z, tr.rotation.w],
                               ROTATION / np.linalg.norm(ROTATION), atol=1e-12)
    assert transforms[0].header.stamp.sec > 0
