"""Services of the Cyclone backend against a real ROS 2 Jazzy (rclpy, rmw_cyclonedds, ros2 CLI).

A Cyclone-backend node with parameters runs in a subprocess; rclpy clients
and the ``ros2`` CLI in this environment use its parameter services, read its
/rosout and /parameter_events, and a Cyclone client calls an rclpy service.
"""
import subprocess
import sys
import textwrap
import threading
import time

import pytest

from ros_required import require_ros

require_ros(__name__, need_cli=True)

import ros_runtime as rt  # noqa: E402
from node_processes import child_env, domain_for  # noqa: E402
from runtime_peers import start_peer, stop_peer  # noqa: E402

pytestmark = [pytest.mark.skipif(
    rt.backend() != 'rclpy', reason='DEFORMABLE_HAPTICS_BACKEND forces the Cyclone backend'),
    pytest.mark.slow]           # a Cyclone-backend node process and the ros2 CLI

DOMAIN = str(domain_for(__name__))
WAIT_S = 30.0  # upper bound for start-up and discovery (the ros2 CLI is slow to start)

NODE = textwrap.dedent("""
    import sys
    import ros_runtime as rt
    assert rt.backend() == 'cyclonedds'
    rt.init(sys.argv)
    node = rt.Node('cyc_params')
    node.declare_parameter('dt', 0.001, rt.ParameterDescriptor(
        description='time step [s]', floating_point_range=(1e-5, 0.1)))
    node.declare_parameter('mesh.file', 'liver.obj', rt.ParameterDescriptor(read_only=True))

    def announce(parameters):
        for parameter in parameters:
            node.get_logger().warning(f'{parameter.name} -> {parameter.value}')
        return rt.SetParametersResult(successful=True)
    node.add_on_set_parameters_callback(announce)
    print('READY', flush=True)
    rt.spin(node)
    node.destroy_node()
    rt.try_shutdown()
""")


def _env(**extra):
    return child_env(int(DOMAIN), inherit_pythonpath=True,
                     ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', **extra)


@pytest.fixture(scope='module')
def cyclone_node(tmp_path_factory):
    script = tmp_path_factory.mktemp('cyc') / 'cyc_params.py'
    script.write_text(NODE)
    proc = start_peer(script, env=_env(DEFORMABLE_HAPTICS_BACKEND='cyclonedds'),
                      what='Cyclone node')
    yield proc
    stop_peer(proc, timeout_s=WAIT_S, fail_if_stuck=False)


@pytest.fixture(scope='module')
def rclpy_node(cyclone_node, monkeypatch_module):
    import rclpy
    from rclpy.node import Node
    monkeypatch_module.setenv('ROS_DOMAIN_ID', DOMAIN)
    monkeypatch_module.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    rclpy.init()
    node = Node('rclpy_probe')
    yield node
    node.destroy_node()
    rclpy.try_shutdown()


@pytest.fixture(scope='module')
def monkeypatch_module():
    mp = pytest.MonkeyPatch()
    yield mp
    mp.undo()


def _call(node, srv_type, name, request):
    import rclpy
    client = node.create_client(srv_type, name)
    try:
        assert client.wait_for_service(timeout_sec=WAIT_S), name
        future = client.call_async(request)
        rclpy.spin_until_future_complete(node, future, timeout_sec=WAIT_S)
        assert future.done(), name
        return future.result()
    finally:
        node.destroy_client(client)


def _ros2(*args):
    return subprocess.run(['ros2', *args, '--no-daemon'], env=_env(), capture_output=True,
                          text=True, timeout=120)


def test_rclpy_clients_use_the_parameter_services(rclpy_node):
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import DescribeParameters, GetParameters, ListParameters, SetParameters
    names = _call(rclpy_node, ListParameters, '/cyc_params/list_parameters',
                  ListParameters.Request()).result.names
    assert set(names) == {'use_sim_time', 'dt', 'mesh.file'}
    values = _call(rclpy_node, GetParameters, '/cyc_params/get_parameters',
                   GetParameters.Request(names=['dt', 'mesh.file'])).values
    assert [(v.type, v.double_value, v.string_value) for v in values] == [
        (ParameterType.PARAMETER_DOUBLE, 0.001, ''), (ParameterType.PARAMETER_STRING, 0.0,
                                                      'liver.obj')]
    results = _call(rclpy_node, SetParameters, '/cyc_params/set_parameters', SetParameters.Request(
        parameters=[Parameter(name='dt', value=ParameterValue(
                        type=ParameterType.PARAMETER_DOUBLE, double_value=0.002)),
                    Parameter(name='dt', value=ParameterValue(
                        type=ParameterType.PARAMETER_DOUBLE, double_value=5.0)),
                    Parameter(name='mesh.file', value=ParameterValue(
                        type=ParameterType.PARAMETER_STRING, string_value='cow.obj'))])).results
    assert [r.successful for r in results] == [True, False, False]
    assert 'range' in results[1].reason and 'read-only' in results[2].reason
    descriptor = _call(rclpy_node, DescribeParameters, '/cyc_params/describe_parameters',
                       DescribeParameters.Request(names=['dt'])).descriptors[0]
    assert descriptor.description == 'time step [s]'
    assert (descriptor.floating_point_range[0].from_value,
            descriptor.floating_point_range[0].to_value) == (1e-5, 0.1)


def test_rclpy_subscribers_get_rosout_and_parameter_events(rclpy_node):
    import rclpy
    from rcl_interfaces.msg import Log, Parameter, ParameterEvent, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters
    from rclpy.qos import qos_profile_parameter_events
    from rclpy.qos import DurabilityPolicy, QoSProfile
    logs, events = [], []
    log_sub = rclpy_node.create_subscription(
        Log, '/rosout', logs.append,
        QoSProfile(depth=1000, durability=DurabilityPolicy.TRANSIENT_LOCAL))
    event_sub = rclpy_node.create_subscription(ParameterEvent, '/parameter_events',
                                               events.append, qos_profile_parameter_events)
    try:
        deadline = time.monotonic() + WAIT_S
        value = 0.003
        while time.monotonic() < deadline:
            _call(rclpy_node, SetParameters, '/cyc_params/set_parameters', SetParameters.Request(
                parameters=[Parameter(name='dt', value=ParameterValue(
                    type=ParameterType.PARAMETER_DOUBLE, double_value=value))]))
            for _ in range(10):
                rclpy.spin_once(rclpy_node, timeout_sec=0.05)
            if any(e.node == '/cyc_params' for e in events) and any(
                    m.name == 'cyc_params' and m.msg.startswith('dt -> ') for m in logs):
                break
            value += 0.001
        line = [m for m in logs if m.name == 'cyc_params' and m.msg.startswith('dt -> ')][0]
        assert line.level == Log.WARN and line.function == 'announce'
        event = [e for e in events if e.node == '/cyc_params'][0]
        assert [p.name for p in event.changed_parameters] == ['dt']
    finally:
        rclpy_node.destroy_subscription(log_sub)
        rclpy_node.destroy_subscription(event_sub)


def test_ros2_cli_lists_gets_and_sets(cyclone_node):
    services = _ros2('service', 'list')
    assert '/cyc_params/get_parameters' in services.stdout.split(), services.stderr
    listed = _ros2('param', 'list', '/cyc_params')
    assert ['dt', 'mesh.file', 'use_sim_time'] == sorted(listed.stdout.split()), listed.stderr
    assert 'Set parameter successful' in _ros2('param', 'set', '/cyc_params', 'dt', '0.004').stdout
    assert 'Double value is: 0.004' in _ros2('param', 'get', '/cyc_params', 'dt').stdout
    refused = _ros2('param', 'set', '/cyc_params', 'dt', '1')
    said = refused.stdout + refused.stderr  # ros2 param set reports a refusal on stderr
    assert 'Setting parameter failed' in said and 'expecting type DOUBLE' in said


def test_cyclone_client_calls_an_rclpy_service(rclpy_node, tmp_path):
    import rclpy
    from rcl_interfaces.srv import GetParameterTypes

    def answer(request, response):
        response.types = [len(name) for name in request.names]  # shows the request arrived
        return response
    service = rclpy_node.create_service(GetParameterTypes, '/probe/name_lengths', answer)
    stop = threading.Event()

    def spin():
        while not stop.is_set():
            rclpy.spin_once(rclpy_node, timeout_sec=0.05)
    spinner = threading.Thread(target=spin, daemon=True)
    spinner.start()
    script = tmp_path / 'client.py'
    script.write_text(textwrap.dedent("""
        import ros_runtime as rt
        from ros_runtime._idl_rcl_interfaces import GetParameterTypes

        rt.init([])
        node = rt.Node('cyc_client')
        client = node.create_client(GetParameterTypes, '/probe/name_lengths')
        assert client.wait_for_service(timeout_sec=30.0)
        reply = client.call(GetParameterTypes.Request(names=['a', 'from rclpy']),
                            timeout_sec=30.0)
        print('REPLY', list(reply.types), flush=True)
        node.destroy_node()
        rt.try_shutdown()
    """))
    try:
        done = subprocess.run([sys.executable, str(script)],
                              env=_env(DEFORMABLE_HAPTICS_BACKEND='cyclonedds'),
                              capture_output=True, text=True, timeout=120)
    finally:
        stop.set()
        spinner.join()
        rclpy_node.destroy_service(service)
    assert 'REPLY [1, 10]' in done.stdout, done.stderr
