"""The parameter services, /parameter_events and /rosout of a Cyclone node, over DDS.

A node with parameters runs in a subprocess (its own participant, spinning);
this process is the client, with our Cyclone backend's Client and
Subscription, exactly as a ``ros2 param`` peer would see the node.
"""
import textwrap

import pytest

from ros_runtime import _cyclone_backend as cyc
from ros_runtime import _idl_rcl_interfaces as rcl
from ros_runtime import qos
from ros_runtime._cyclone_context import dds_qos
from ros_runtime._cyclone_services import Future
from ros_runtime._parameter_services import SERVICE_SUFFIXES, value_from_msg, value_to_msg
from ros_runtime.parameters import ParameterType
from node_processes import child_env, domain_for
from runtime_peers import spin_until, start_peer, stop_peer

pytestmark = pytest.mark.slow  # every test here talks to the parameter server process

DOMAIN = domain_for(__name__)
WAIT_S = 20.0  # upper bound for start-up and discovery on a loaded 2-core machine
ENV = {'ROS_DOMAIN_ID': str(DOMAIN), 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}

SERVER = textwrap.dedent("""
    import sys
    import ros_runtime as rt
    from ros_runtime.msgs import Float64

    rt.init(sys.argv)
    node = rt.Node('simulator')
    node.declare_parameter('dt', 0.001, rt.ParameterDescriptor(
        description='time step [s]', floating_point_range=(1e-5, 0.1)))
    node.declare_parameter('substeps', 4, rt.ParameterDescriptor(
        description='substeps per step', integer_range=(1, 64)))
    node.declare_parameter('mesh.file', 'liver.obj', rt.ParameterDescriptor(
        description='surface mesh', read_only=True))
    node.declare_parameter('mesh.scale', 0.01)
    node.declare_parameter('gains', [1.0, 2.0])
    node.declare_parameter('mode', 'press')

    def check_mode(parameters):
        for parameter in parameters:
            if parameter.name == 'mode':
                if parameter.value == 'explode':
                    return rt.SetParametersResult(successful=False,
                                                  reason='mode explode is not allowed')
                node.get_logger().warning(f'mode -> {parameter.value}')
        return rt.SetParametersResult(successful=True)
    node.add_on_set_parameters_callback(check_mode)
    node.create_subscription(Float64, 'ping', lambda msg: None, rt.QOS_DEFAULT)
    print('READY', flush=True)
    try:
        rt.spin(node)
    finally:
        print('dt', node.get_parameter('dt').value, flush=True)
        node.destroy_node()
        rt.try_shutdown()
""")


@pytest.fixture(scope='module')
def server(tmp_path_factory):
    path = tmp_path_factory.mktemp('server') / 'param_server.py'
    path.write_text(SERVER)
    env = child_env(DOMAIN, DEFORMABLE_HAPTICS_BACKEND='cyclonedds', **ENV)
    proc = start_peer(path, env=env, what='parameter server')
    yield proc
    stop_peer(proc, timeout_s=WAIT_S, fail_if_stuck=False)


@pytest.fixture(scope='module')
def client_node(server):
    cyc.init(['test'], environ=dict(ENV), install_signal_handlers=False)
    node = cyc.Node('param_client', start_parameter_services=False)
    yield node
    node.destroy_node()
    cyc.try_shutdown()


@pytest.fixture(scope='module')
def call(client_node):
    clients = {}

    def call(srv_type, suffix, request):
        client = clients.get(suffix)
        if client is None:
            client = clients[suffix] = client_node.create_client(
                srv_type, f'/simulator/{suffix}', qos_profile=qos.QOS_PARAMETERS)
            assert client.wait_for_service(timeout_sec=WAIT_S), suffix
        response = client.call(request, timeout_sec=WAIT_S)
        assert response is not None, f'no reply from /simulator/{suffix}'
        return response
    return call


def _param(name, type_, value):
    return rcl.Parameter(name=name, value=value_to_msg(type_, value))


def _get(call, *names):
    response = call(rcl.GetParameters, 'get_parameters',
                    rcl.GetParameters.Request(names=list(names)))
    return [value_from_msg(v) for v in response.values]


def _set(call, *parameters):
    response = call(rcl.SetParameters, 'set_parameters',
                    rcl.SetParameters.Request(parameters=list(parameters)))
    return [(r.successful, r.reason) for r in response.results]


def _wait_for(predicate, node=None, timeout_s=WAIT_S):
    return spin_until(cyc.spin_once, node, predicate, timeout_s)


def test_all_six_services_are_served(client_node):
    for suffix, srv_type in zip(SERVICE_SUFFIXES, (
            rcl.DescribeParameters, rcl.GetParameters, rcl.GetParameterTypes,
            rcl.ListParameters, rcl.SetParameters, rcl.SetParametersAtomically)):
        client = client_node.create_client(srv_type, f'/simulator/{suffix}')
        try:
            assert client.wait_for_service(timeout_sec=WAIT_S), suffix
        finally:
            client_node.destroy_client(client)


def test_list_shows_every_declared_parameter(call):
    result = call(rcl.ListParameters, 'list_parameters', rcl.ListParameters.Request()).result
    assert set(result.names) == {'use_sim_time', 'dt', 'substeps', 'mesh.file', 'mesh.scale',
                                 'gains', 'mode'}
    assert result.prefixes == ['mesh']
    only_mesh = call(rcl.ListParameters, 'list_parameters',
                     rcl.ListParameters.Request(prefixes=['mesh'], depth=1)).result
    assert sorted(only_mesh.names) == ['mesh.file', 'mesh.scale']


def test_get_returns_values_with_their_types(call):
    assert _get(call, 'substeps', 'mesh.file', 'gains', 'use_sim_time') == [
        (ParameterType.INTEGER, 4), (ParameterType.STRING, 'liver.obj'),
        (ParameterType.DOUBLE_ARRAY, [1.0, 2.0]), (ParameterType.BOOL, False)]


def test_get_of_an_undeclared_name_returns_no_values(call):
    # rclpy 7.1.3 ParameterService: any undeclared name empties the reply.
    assert _get(call, 'dt', 'no_such_parameter') == []


def test_set_in_range_succeeds_and_changes_the_value(call):
    assert _set(call, _param('substeps', ParameterType.INTEGER, 8)) == [(True, '')]
    assert _get(call, 'substeps') == [(ParameterType.INTEGER, 8)]


def test_set_refusals_carry_their_reason(call):
    results = _set(call,
                   _param('dt', ParameterType.DOUBLE, 0.5),                 # out of range
                   _param('dt', ParameterType.INTEGER, 1),                  # wrong type
                   _param('mesh.file', ParameterType.STRING, 'cow.obj'),    # read-only
                   _param('nope', ParameterType.BOOL, True),                # not declared
                   _param('dt', ParameterType.NOT_SET, None))               # static: no delete
    assert [ok for ok, _ in results] == [False] * 5
    assert 'range' in results[0][1] and 'dt' in results[0][1]
    assert 'DOUBLE' in results[1][1] and 'INTEGER' in results[1][1]
    assert 'read-only' in results[2][1]
    assert 'nope' in results[3][1] and 'declared' in results[3][1]
    assert 'undeclared' in results[4][1]
    assert _get(call, 'dt', 'mesh.file') == [(ParameterType.DOUBLE, 0.001),
                                            (ParameterType.STRING, 'liver.obj')]


def test_on_set_callback_refusal_reaches_the_client(call):
    assert _set(call, _param('mode', ParameterType.STRING, 'explode')) == [
        (False, 'mode explode is not allowed')]
    assert _get(call, 'mode') == [(ParameterType.STRING, 'press')]


def test_set_atomically_sets_all_or_none(call):
    def atomically(*parameters):
        return call(rcl.SetParametersAtomically, 'set_parameters_atomically',
                    rcl.SetParametersAtomically.Request(parameters=list(parameters))).result
    refused = atomically(_param('mesh.scale', ParameterType.DOUBLE, 0.02),
                         _param('substeps', ParameterType.INTEGER, 1000))
    assert not refused.successful and 'substeps' in refused.reason
    assert _get(call, 'mesh.scale') == [(ParameterType.DOUBLE, 0.01)]
    done = atomically(_param('mesh.scale', ParameterType.DOUBLE, 0.02),
                      _param('substeps', ParameterType.INTEGER, 16))
    assert (done.successful, done.reason) == (True, '')
    assert _get(call, 'mesh.scale', 'substeps') == [(ParameterType.DOUBLE, 0.02),
                                                   (ParameterType.INTEGER, 16)]


def test_describe_returns_description_ranges_and_read_only(call):
    descriptors = call(rcl.DescribeParameters, 'describe_parameters',
                       rcl.DescribeParameters.Request(names=['dt', 'substeps', 'mesh.file'])
                       ).descriptors
    dt, substeps, mesh_file = descriptors
    assert (dt.name, dt.type, dt.description, dt.read_only) == ('dt', 3, 'time step [s]', False)
    assert [(r.from_value, r.to_value) for r in dt.floating_point_range] == [(1e-5, 0.1)]
    assert [(r.from_value, r.to_value) for r in substeps.integer_range] == [(1, 64)]
    assert substeps.floating_point_range == []
    assert (mesh_file.type, mesh_file.read_only) == (4, True)
    assert call(rcl.DescribeParameters, 'describe_parameters',
                rcl.DescribeParameters.Request(names=['dt', 'nope'])).descriptors == []


def test_get_parameter_types(call):
    types = call(rcl.GetParameterTypes, 'get_parameter_types', rcl.GetParameterTypes.Request(
        names=['dt', 'substeps', 'mesh.file', 'gains', 'use_sim_time'])).types
    assert list(types) == [3, 2, 4, 8, 1]
    assert list(call(rcl.GetParameterTypes, 'get_parameter_types',
                     rcl.GetParameterTypes.Request(names=['nope'])).types) == []


def test_parameter_event_follows_a_set(call, client_node):
    events = []
    sub = client_node.create_subscription(rcl.ParameterEvent, '/parameter_events', events.append,
                                          qos.QOS_PARAMETER_EVENTS)
    try:
        assert _wait_for(lambda: sub.get_publisher_count() > 0)

        def changed():
            return [p for e in events if e.node == '/simulator' for p in e.changed_parameters
                    if p.name == 'dt']
        # The volatile event is lost if the node's writer has not matched our
        # reader yet (discovery is not symmetric in time): set until one arrives.
        sent = []
        for attempt in range(50):
            sent.append(0.002 + attempt * 1e-4)
            assert _set(call, _param('dt', ParameterType.DOUBLE, sent[-1])) == [(True, '')]
            if _wait_for(lambda: changed(), client_node, timeout_s=0.5):
                break
        assert changed()
        assert value_from_msg(changed()[0].value)[0] is ParameterType.DOUBLE
        assert value_from_msg(changed()[0].value)[1] in sent
        event = [e for e in events if e.node == '/simulator'][-1]
        assert event.stamp.sec > 0 and not event.new_parameters and not event.deleted_parameters
    finally:
        client_node.destroy_subscription(sub)


def test_rosout_carries_a_warning_logged_by_the_node(call, client_node):
    lines = []
    sub = client_node.create_subscription(rcl.Log, '/rosout', lines.append, qos.QOS_ROSOUT)
    try:
        assert _wait_for(lambda: sub.get_publisher_count() > 0)
        assert _set(call, _param('mode', ParameterType.STRING, 'poke')) == [(True, '')]

        def warned():
            return [m for m in lines if m.msg == 'mode -> poke']
        assert _wait_for(lambda: warned(), client_node)
        line = warned()[-1]
        assert (line.level, line.name) == (rcl.Log.WARN, 'simulator')
        assert line.file.endswith('param_server.py') and line.function == 'check_mode'
        assert line.line > 0 and line.stamp.sec > 0
    finally:
        client_node.destroy_subscription(sub)


def test_call_async_future_completes_while_spinning(client_node, server):
    client = client_node.create_client(rcl.GetParameters, '/simulator/get_parameters')
    try:
        assert client.wait_for_service(timeout_sec=WAIT_S)
        future = client.call_async(rcl.GetParameters.Request(names=['use_sim_time']))
        assert isinstance(future, Future)
        cyc.spin_until_future_complete(client_node, future, timeout_sec=WAIT_S)
        assert future.done()
        assert [value_from_msg(v) for v in future.result().values] == [
            (ParameterType.BOOL, False)]
    finally:
        client_node.destroy_client(client)


def test_malformed_request_is_dropped_and_the_service_keeps_answering(call, client_node):
    from cyclonedds.pub import DataWriter
    from ros_runtime._cyclone_services import _wire_sample as srv_wire_sample
    from ros_runtime._cyclone_services import _wire_type, request_topic_name
    wire = _wire_type(rcl.GetParameters.Request)
    topic = client_node.context.topic(request_topic_name('/simulator/get_parameters'), wire)
    writer = DataWriter(client_node.context.participant, topic,
                        qos=dds_qos(qos.QOS_PARAMETERS, type_hash_text=None))

    garbage = srv_wire_sample(wire, 0, 1, rcl.GetParameters.Request())
    # Cyclone itself refuses bytes that do not fit the type (a sequence longer
    # than the sample, a missing NUL); a name that is not UTF-8 gets through.
    garbage.serialize = lambda **_: (b'\x00\x01\x00\x00' + bytes(16) + b'\x01\x00\x00\x00'
                                     + b'\x03\x00\x00\x00\xff\xfe\x00')
    lines = []
    sub = client_node.create_subscription(rcl.Log, '/rosout', lines.append, qos.QOS_ROSOUT)
    try:
        assert _wait_for(lambda: writer.get_matched_subscriptions())
        writer.write(garbage)
        assert _wait_for(lambda: any('malformed request' in m.msg for m in lines), client_node)
        warning = [m for m in lines if 'malformed request' in m.msg][0]
        assert warning.level == rcl.Log.WARN and '/simulator/get_parameters' in warning.msg
        assert _get(call, 'use_sim_time') == [(ParameterType.BOOL, False)]
    finally:
        writer.__del__()
        client_node.destroy_subscription(sub)
    assert _get(call, 'mode')[0][0] is ParameterType.STRING


def test_services_and_clients_are_in_the_ros_graph(client_node):
    """ros2 service list reads the node's request readers / reply writers from here."""
    from cyclonedds.core import Policy, Qos
    from cyclonedds.sub import DataReader
    from ros_runtime._idl_msgs import ParticipantEntitiesInfo
    service = client_node.create_service(rcl.GetParameterTypes, '~/types_here',
                                         lambda request, response: response)
    client = client_node.create_client(rcl.ListParameters, '/simulator/list_parameters')
    topic = client_node.context.topic('ros_discovery_info', ParticipantEntitiesInfo)
    reader = DataReader(client_node.context.dds_subscriber, topic, qos=Qos(
        Policy.Reliability.Reliable(max_blocking_time=0), Policy.Durability.TransientLocal,
        Policy.History.KeepLast(1)))
    try:
        entry = None

        def found():
            nonlocal entry
            for sample in reader.take(N=16):
                for info in sample.node_entities_info_seq:
                    if info.node_name == 'param_client':
                        entry = info
            return entry is not None
        assert _wait_for(found)
        readers = {bytes(g.data) for g in entry.reader_gid_seq}
        writers = {bytes(g.data) for g in entry.writer_gid_seq}
        assert service._reader.guid.bytes in readers and service._writer.guid.bytes in writers
        assert client._reader.guid.bytes in readers and client._writer.guid.bytes in writers
        assert service.srv_name == '/param_client/types_here'
        assert service._reader.topic.name == 'rq/param_client/types_hereRequest'
        assert service._writer.topic.name == 'rr/param_client/types_hereReply'
    finally:
        client_node.destroy_client(client)
        client_node.destroy_service(service)
        reader.__del__()


def test_a_raising_callback_sends_no_reply_and_the_service_goes_on(client_node):
    def answer(request, response):
        if request.names == ['boom']:
            raise RuntimeError('boom')
        response.types = [len(request.names)]
        return response
    service = client_node.create_service(rcl.GetParameterTypes, '~/flaky', answer)
    client = client_node.create_client(rcl.GetParameterTypes, '~/flaky')
    lines = []
    rosout_sink = client_node.get_logger()._sink
    client_node.get_logger().set_sink(
        lambda name, level, stamp, msg, *where: lines.append((level, msg)))
    try:
        assert client.wait_for_service(timeout_sec=WAIT_S)
        failing = client.call_async(rcl.GetParameterTypes.Request(names=['boom']))
        good = client.call_async(rcl.GetParameterTypes.Request(names=['a', 'b']))
        cyc.spin_until_future_complete(client_node, good, timeout_sec=WAIT_S)
        assert list(good.result().types) == [2]
        # Requests are served in order: the first one was handled and not answered.
        assert not failing.done()
        assert any('RuntimeError: boom' in msg and '/param_client/flaky' in msg
                   for _, msg in lines)
    finally:
        client_node.get_logger().set_sink(rosout_sink)
        client_node.destroy_client(client)
        client_node.destroy_service(service)
