"""The seam under rclpy, and rclpy <-> Cyclone backend interop (needs ROS 2 Jazzy)."""
import subprocess
import sys
import textwrap
import time

import pytest

from ros_required import require_ros

require_ros(__name__)

import ros_runtime as rt  # noqa: E402
from node_processes import child_env  # noqa: E402

pytestmark = pytest.mark.skipif(
    rt.backend() != 'rclpy', reason='DEFORMABLE_HAPTICS_BACKEND forces the Cyclone backend')



def test_names_are_plain_rclpy():
    from rclpy.node import Node
    from geometry_msgs.msg import WrenchStamped
    from ros_runtime import msgs
    assert rt.Node is Node
    assert msgs.WrenchStamped is WrenchStamped
    assert rt.QOS_SENSOR_DATA.depth == 5
    assert rt.QOS_LATCHED.depth == 1


def test_parameter_descriptor_maps_to_rcl_interfaces():
    d = rt.ParameterDescriptor(description='dt [s]', floating_point_range=(1e-5, 0.1))
    assert d.floating_point_range[0].from_value == 1e-5
    assert d.floating_point_range[0].to_value == 0.1
    i = rt.ParameterDescriptor(integer_range=(0, 10))
    assert (i.integer_range[0].from_value, i.integer_range[0].to_value) == (0, 10)


def test_bad_parameter_raises_naming_it():
    rt.init(args=['t', '--ros-args', '-p', 'dt:=5.0'])
    try:
        node = rt.Node('param_check')
        with pytest.raises(rt.InvalidParameterValueException, match='dt'):
            node.declare_parameter('dt', 0.001, rt.ParameterDescriptor(
                floating_point_range=(1e-5, 0.1)))
        node.destroy_node()
    finally:
        rt.try_shutdown()


@pytest.mark.slow          # a Cyclone-backend peer process
def test_rclpy_publisher_reaches_cyclone_backend_subscriber(tmp_path, ros_domain):
    script = tmp_path / 'listen.py'
    script.write_text(textwrap.dedent("""
        import sys
        import ros_runtime as rt
        from ros_runtime.msgs import WrenchStamped
        rt.init(sys.argv)
        node = rt.Node('cyclone_listener')
        got = []
        def heard(msg):
            got.append(msg.wrench.force.x)
            if len(got) == 5:
                print('GOT', got[-1], flush=True)
                node.context.request_shutdown()
        node.create_subscription(WrenchStamped, 'interop', heard, rt.QOS_SENSOR_DATA)
        print('READY', flush=True)
        rt.spin(node)
        rt.try_shutdown()
    """))
    env = child_env(ros_domain, DEFORMABLE_HAPTICS_BACKEND='cyclonedds',
                    ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    proc = subprocess.Popen([sys.executable, str(script)], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == 'READY'
    from ros_runtime.msgs import WrenchStamped
    rt.init(args=['t'])
    try:
        node = rt.Node('rclpy_talker')
        pub = node.create_publisher(WrenchStamped, 'interop', rt.QOS_SENSOR_DATA)
        deadline = time.monotonic() + 20.0
        i = 0
        while proc.poll() is None and time.monotonic() < deadline:
            msg = WrenchStamped()
            msg.wrench.force.x = float(i)
            pub.publish(msg)
            i += 1
            time.sleep(0.01)
        node.destroy_node()
    finally:
        rt.try_shutdown()
        if proc.poll() is None:
            proc.kill()
    out, err = proc.communicate()
    assert 'GOT' in out, err


@pytest.mark.parametrize('backend', ['rclpy', 'cyclonedds'])
def test_a_second_sigint_after_a_clean_stop_does_not_kill_the_node(tmp_path, ros_domain,
                                                                   backend):
    """``ros2 launch`` forwards Ctrl-C to nodes that got it from the terminal's group too:
    the second SIGINT, after spin() has returned and the context is shut down, must not
    kill the process (exit -2) before it finishes its exit.
    """
    script = tmp_path / 'twice.py'
    script.write_text(textwrap.dedent("""
        import os, signal, sys
        import ros_runtime as rt
        rt.init(sys.argv)
        node = rt.Node('twice')
        node.create_timer(0.01, lambda: os.kill(os.getpid(), signal.SIGINT))
        rt.spin(node)                        # the first SIGINT makes it return
        node.destroy_node()
        rt.try_shutdown()
        os.kill(os.getpid(), signal.SIGINT)  # the forwarded copy
        print('FINISHED', rt.backend(), flush=True)
    """))
    env = child_env(ros_domain, inherit_pythonpath=True, DEFORMABLE_HAPTICS_BACKEND=backend)
    proc = subprocess.run([sys.executable, str(script)], env=env, capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert f'FINISHED {backend}' in proc.stdout
