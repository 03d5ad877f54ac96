"""Service wire format, ids, QoS and type hashes of the Cyclone backend (no DDS traffic).

Ground truth: rmw_cyclonedds_cpp 2.2.2 (Jazzy) sources — serdata.hpp
(cdds_request_header_t), Serialization.cpp (serialize_top_level of a
cdds_request_wrapper_t), rmw_node.cpp (get_unique_csid, csid_to_string,
create_readwrite_qos) — and the hashes rosidl_generator_type_description 4.6.5
writes for rcl_interfaces and service_msgs of Jazzy.
"""
import struct

import pytest

from cyclonedds.core import Policy

from ros_runtime._cyclone_context import dds_qos
from ros_runtime import _cyclone_services as srv
from ros_runtime import _idl_rcl_interfaces as rcl
from ros_runtime import _parameter_services as ps
from ros_runtime import qos
from ros_runtime.parameters import ParameterDescriptor, ParameterType
from ros_runtime.typehash import type_hash

# Written by rosidl_generator_type_description (the Jazzy build's generator,
# run on rcl_interfaces 003987ec and its dependencies) into <Type>.json.
JAZZY_HASHES = {
    'rcl_interfaces/msg/FloatingPointRange':
        'RIHS01_e6af23a23c177fee5f3075c8b1e435162a9b63c863d78c06017460b49684262d',
    'rcl_interfaces/msg/IntegerRange':
        'RIHS01_f7b7fdc0f65f07702e099218e13288c3963bcb9345bde78b560e6cd19800fc5a',
    'rcl_interfaces/msg/ListParametersResult':
        'RIHS01_237ae3428413dcbcfb452b510c42355f3a2b021dc091afa3e18526d57022f1cd',
    'rcl_interfaces/msg/Log':
        'RIHS01_e28ce254ca8abc06abf92773b74602cdbf116ed34fbaf294fb9f81da9f318eac',
    'rcl_interfaces/msg/Parameter':
        'RIHS01_ddfe6442cffc462317adb5c92536a7b6dd55858c5c3e1e328165a6b73c2831af',
    'rcl_interfaces/msg/ParameterDescriptor':
        'RIHS01_52175dbfda6c51153101d33d2a9da05743f66f02d5ab2ca9ec4709b46b73d704',
    'rcl_interfaces/msg/ParameterEvent':
        'RIHS01_043e627780fcad87a22d225bc2a037361dba713fca6a6b9f4b869a5aa0393204',
    'rcl_interfaces/msg/ParameterType':
        'RIHS01_df29ed057a834862187be24dd187d981790ff3ea6502f4cd27b432cbc42c6d46',
    'rcl_interfaces/msg/ParameterValue':
        'RIHS01_115fc089a387e23c7ecd3525c9189c379109119d6ab82e8dfbde0fdf6a7f9b68',
    'rcl_interfaces/msg/SetParametersResult':
        'RIHS01_cfcc0fb0371ee5159b403960ef4300f8f9d2f1fd6117c8666b7f9654d528a9b1',
    'rcl_interfaces/srv/DescribeParameters':
        'RIHS01_845b484d71eb0673dae682f2e3ba3c4851a65a3dcfb97bddd82c5b57e91e4cff',
    'rcl_interfaces/srv/DescribeParameters_Event':
        'RIHS01_3deba64c035093033c690184834441551a53128ea2539f71f2596fbc4ed9de43',
    'rcl_interfaces/srv/DescribeParameters_Request':
        'RIHS01_05dd1c2bc87dec2627105c8070d6f9725c781a4f2ab852975bf105462b82b644',
    'rcl_interfaces/srv/DescribeParameters_Response':
        'RIHS01_ad6747319613c6131589e062e095b469a46cc764f7d0f12a001a49e6cd893995',
    'rcl_interfaces/srv/GetParameterTypes':
        'RIHS01_da199c878688b3e530bdfe3ca8f74cb9fa0c303101e980a9e8f260e25e1c80ca',
    'rcl_interfaces/srv/GetParameterTypes_Event':
        'RIHS01_9516adca0cc885d46a59c2362fb8eb5f4906b046518266f8c645b454b0dddc60',
    'rcl_interfaces/srv/GetParameterTypes_Request':
        'RIHS01_87d7ec5ef545d4daa289d500025d31fb2437bc8b8365ca367161c4dac4be33fd',
    'rcl_interfaces/srv/GetParameterTypes_Response':
        'RIHS01_ac1335dce67c478e669434f6ac2fbff34fcd529580f272d3006785ba8b54e47f',
    'rcl_interfaces/srv/GetParameters':
        'RIHS01_bf9803d5c74cf989a5de3e0c2e99444599a627c7ff75f97b8c05b01003675cbc',
    'rcl_interfaces/srv/GetParameters_Event':
        'RIHS01_84eeb9247b09067c35bd8750d5c8555b700e394a616737c4624f15ae02e64c4d',
    'rcl_interfaces/srv/GetParameters_Request':
        'RIHS01_135a9e1c3d7cebef792f6687d7ddf99949b21a0bd9a320d863a9110a3f5cf4d6',
    'rcl_interfaces/srv/GetParameters_Response':
        'RIHS01_9fa773b46e39cc5d02db6224d8fd520bb9caeeffc2b27c96c1e59431baba9f2a',
    'rcl_interfaces/srv/ListParameters':
        'RIHS01_3e6062bfbb27bfb8730d4cef2558221f51a11646d78e7bb30a1e83afac3aad9d',
    'rcl_interfaces/srv/ListParameters_Event':
        'RIHS01_89c5b5aaf68ec925ae9bbc5569ee21de82959b4d1496dbd498792ad825b9b292',
    'rcl_interfaces/srv/ListParameters_Request':
        'RIHS01_a1b0b5d6b967a5b8ac5bc8563c3ea678f349e312a6a4967227c5a96bc5ce38df',
    'rcl_interfaces/srv/ListParameters_Response':
        'RIHS01_31b937b82de3612426be79f231e386259f97e8dc843e3f2845288b4bfa296bdd',
    'rcl_interfaces/srv/SetParameters':
        'RIHS01_56eed9a67e169f9cb6c1f987bc88f868c14a8fc9f743a263bc734c154015d7e0',
    'rcl_interfaces/srv/SetParametersAtomically':
        'RIHS01_0e192ef259c07fc3c07a13191d27002222e65e00ccec653ca05e856f79285fcd',
    'rcl_interfaces/srv/SetParametersAtomically_Event':
        'RIHS01_42fc0821e6e8fcff2b150cefc7d8269f0ce65139e1dc715b15267a4bcf63a189',
    'rcl_interfaces/srv/SetParametersAtomically_Request':
        'RIHS01_db0bd950ed5ed867a0e90b225e44dea382d762c0762ff3e0ee842190042a59e5',
    'rcl_interfaces/srv/SetParametersAtomically_Response':
        'RIHS01_31b1a38c5b0b9d893ee24da45f69638f4561c78461d82d52750f429b534502b8',
    'rcl_interfaces/srv/SetParameters_Event':
        'RIHS01_5060f52369bcff7f9dbd6eca21ee521859e471e71b33a8a8df26d5236fe54a80',
    'rcl_interfaces/srv/SetParameters_Request':
        'RIHS01_130d46386b7e84ea9ecf60608a4d83cbe5e5cb7c6cc5b712b7a4e3a6c254e932',
    'rcl_interfaces/srv/SetParameters_Response':
        'RIHS01_7a0e8140a0b8d98308fa81a5403a766e610af29a239caf54b7553227906fc266',
    'service_msgs/msg/ServiceEventInfo':
        'RIHS01_41bcbbe07a75c9b52bc96bfd5c24d7f0fc0a08c0cb7921b3373c5732345a6f45',
}


def _ros_name(cls):
    from ros_runtime._typeinfo import ros_type_name
    return ros_type_name(cls)


@pytest.mark.parametrize('cls', rcl.ALL_MESSAGE_TYPES + rcl.ALL_SERVICE_TYPES,
                         ids=lambda c: c.__name__)
def test_type_hashes_equal_the_jazzy_generator(cls):
    assert type_hash(cls) == JAZZY_HASHES[_ros_name(cls)]


def test_every_jazzy_hash_has_a_class():
    ours = {_ros_name(c) for c in rcl.ALL_MESSAGE_TYPES + rcl.ALL_SERVICE_TYPES}
    assert ours == set(JAZZY_HASHES)


# --- request header ------------------------------------------------------------

def test_request_header_sits_between_encapsulation_and_payload():
    # cdds_request_header_t {uint64_t guid; int64_t seq;}, put_bytes in host
    # (little-endian) order right after the 4-byte XCDR1 header, then the struct.
    request = rcl.GetParameters.Request(names=['dt'])
    data = srv.encode_with_header(0x0123456789ABCDEF, 7, request)
    expected = (b'\x00\x01\x00\x00'                      # CDR_LE, options 0
                + bytes.fromhex('efcdab8967452301')      # guid, little endian
                + bytes.fromhex('0700000000000000')      # seq = 7
                + b'\x01\x00\x00\x00'                    # names: 1 element
                + b'\x03\x00\x00\x00dt\x00')             # "dt" with its NUL
    assert data == expected
    assert srv.decode_with_header(rcl.GetParameters.Request, data) == (
        0x0123456789ABCDEF, 7, request)


def test_header_keeps_the_payload_alignment():
    # 16 header bytes keep 8-byte alignment: the struct bytes are the message's own.
    response = rcl.GetParameters.Response(values=[ps.value_to_msg(ParameterType.DOUBLE, 0.25)])
    data = srv.encode_with_header(1, -2, response)
    assert data[4:20] == struct.pack('<Qq', 1, -2)
    assert data[20:] == response.serialize()[4:]
    guid, seq, back = srv.decode_with_header(rcl.GetParameters.Response, data)
    assert (guid, seq, back.values[0].double_value) == (1, -2, 0.25)


def test_wire_sample_class_names_the_dds_type_and_flags_bad_bytes():
    wire = srv._wire_type(rcl.SetParameters.Request)
    assert wire.__idl_typename__ == 'rcl_interfaces::srv::dds_::SetParameters_Request_'
    sample = srv._wire_sample(wire, 5, 9, rcl.SetParameters.Request())
    assert sample.serialize() == srv.encode_with_header(5, 9, rcl.SetParameters.Request())
    good = wire.deserialize(sample.serialize())
    assert (good.request_header_guid, good.request_header_seq, good.error) == (5, 9, None)
    for bad in (b'\x00\x01\x00\x00\x01', b'\x00\x00\x00\x00' + bytes(24),
                srv.encode_with_header(5, 9, rcl.SetParameters.Request())[:-2] + b'\xff\xff'):
        decoded = wire.deserialize(bad)
        assert decoded.error is not None and decoded.body is None


# --- ids, user data, topics ----------------------------------------------------

def test_client_service_id_is_guid_prefix_and_big_endian_counter():
    guid = bytes(range(0x10, 0x20))
    csid = srv.client_service_id(guid, 0x01020304)
    assert csid == guid[:12] + b'\x01\x02\x03\x04'
    # csid_to_string: std::hex, setw(2) on the first byte only (space fill), '.' between.
    assert srv.client_service_id_text(csid) == '10.11.12.13.14.15.16.17.18.19.1a.1b.1.2.3.4'
    assert srv.client_service_id_text(b'\x01' + bytes(15)) == ' 1' + '.0' * 15


def test_user_data_values():
    text = b'clientid= 1.2.3;typehash=RIHS01_ab;'
    assert srv.user_data_value(text, 'clientid') == ' 1.2.3'
    assert srv.user_data_value(text, 'typehash') == 'RIHS01_ab'
    assert srv.user_data_value(text, 'serviceid') is None
    assert srv.user_data_value(None, 'clientid') is None


def test_topic_names_as_rmw_make_fqtopic():
    assert srv.request_topic_name('/simulator/get_parameters') == (
        'rq/simulator/get_parametersRequest')
    assert srv.reply_topic_name('/arm1/simulator/get_parameters') == (
        'rr/arm1/simulator/get_parametersReply')


def test_service_qos_user_data_puts_the_id_before_the_type_hash():
    writer_qos = dds_qos(qos.QOS_PARAMETERS, type_hash_text='RIHS01_x',
                         extra_user_data='serviceid= 1.2;')
    assert writer_qos[Policy.Userdata].data == b'serviceid= 1.2;typehash=RIHS01_x;'
    assert writer_qos[Policy.History] == Policy.History.KeepLast(1000)
    assert writer_qos[Policy.Reliability].__class__ is Policy.Reliability.Reliable


def test_rosout_and_parameter_event_qos_as_rcl():
    assert (qos.QOS_ROSOUT.depth, qos.QOS_ROSOUT.durability, qos.QOS_ROSOUT.lifespan_sec) == (
        1000, qos.DurabilityPolicy.TRANSIENT_LOCAL, 10.0)
    assert qos.QOS_PARAMETER_EVENTS == qos.QoSProfile(depth=1000)
    assert srv.QOS_SERVICES_DEFAULT == qos.QoSProfile(depth=10)
    writer_qos = dds_qos(qos.QOS_ROSOUT, type_hash_text=None)
    assert writer_qos[Policy.Lifespan] == Policy.Lifespan(10_000_000_000)
    # Late joiners get up to 1000 lines, not Cyclone's default of one.
    assert writer_qos[Policy.DurabilityService].history == Policy.History.KeepLast(1000)
    with pytest.raises(ValueError, match='lifespan_sec'):
        qos.QoSProfile(lifespan_sec=0.0)


# --- parameter conversions -----------------------------------------------------

@pytest.mark.parametrize('type_, value', [
    (ParameterType.BOOL, True), (ParameterType.INTEGER, -3), (ParameterType.DOUBLE, 0.5),
    (ParameterType.STRING, 'liver'), (ParameterType.BYTE_ARRAY, [b'\x01', b'\xff']),
    (ParameterType.BOOL_ARRAY, [True, False]), (ParameterType.INTEGER_ARRAY, [1, 2]),
    (ParameterType.DOUBLE_ARRAY, [0.1, 0.2]), (ParameterType.STRING_ARRAY, ['a', 'b']),
    (ParameterType.NOT_SET, None)])
def test_parameter_values_round_trip_through_the_wire(type_, value):
    msg = ps.value_to_msg(type_, value)
    assert msg.type == int(type_)
    back = rcl.ParameterValue.deserialize(msg.serialize())
    assert ps.value_from_msg(back) == (type_, value)


def test_unknown_parameter_type_is_a_value_error():
    with pytest.raises(ValueError, match='ParameterType'):
        ps.value_from_msg(rcl.ParameterValue(type=42))


def test_descriptor_message_carries_ranges_and_flags():
    msg = ps.descriptor_to_msg('dt', ParameterType.DOUBLE, ParameterDescriptor(
        description='time step [s]', floating_point_range=(1e-5, 0.1), read_only=True,
        additional_constraints='stable'))
    assert (msg.name, msg.type, msg.description, msg.read_only, msg.additional_constraints) == (
        'dt', 3, 'time step [s]', True, 'stable')
    assert msg.floating_point_range == [rcl.FloatingPointRange(1e-5, 0.1, 0.0)]
    assert msg.integer_range == []
    msg = ps.descriptor_to_msg('n', ParameterType.INTEGER,
                               ParameterDescriptor(integer_range=(0, 10, 2)))
    assert msg.integer_range == [rcl.IntegerRange(0, 10, 2)] and msg.floating_point_range == []


NAMES = ['use_sim_time', 'dt', 'mesh.file', 'mesh.scale', 'mesh.refine.depth', 'meshy']


@pytest.mark.parametrize('prefixes, depth, names, prefixes_out', [
    ([], 0, NAMES, ['mesh', 'mesh.refine']),                      # everything
    ([], 1, ['use_sim_time', 'dt', 'meshy'], []),                  # top level only
    ([], 2, ['use_sim_time', 'dt', 'mesh.file', 'mesh.scale', 'meshy'], ['mesh']),
    (['mesh'], 0, ['mesh.file', 'mesh.scale', 'mesh.refine.depth'], ['mesh', 'mesh.refine']),
    (['mesh'], 1, ['mesh.file', 'mesh.scale'], ['mesh']),           # not 'meshy'
    (['dt'], 0, ['dt'], []),
    (['nothing'], 0, [], []),
])
def test_list_parameters_follows_rclpy(prefixes, depth, names, prefixes_out):
    result = ps.list_parameter_names(NAMES, prefixes, depth)
    assert (result.names, result.prefixes) == (names, prefixes_out)


def test_list_parameters_refuses_negative_depth():
    with pytest.raises(ValueError, match='depth'):
        ps.list_parameter_names(NAMES, [], -1)


def test_logger_sink_gets_written_lines_only():
    from ros_runtime._logging import RcutilsLogger
    from ros_runtime.rosargs import LogLevel
    logger = RcutilsLogger('simulator')
    seen = []
    logger.set_sink(lambda *line: seen.append(line))
    for _ in range(3):
        logger.warning('slow step', throttle_duration_sec=3600.0)  # only the first is written
    logger.debug('below the level')
    logger.get_child('contact').error('lost the proxy')
    assert [(name, level, msg) for name, level, _, msg, *_ in seen] == [
        ('simulator', LogLevel.WARN, 'slow step'),
        ('simulator.contact', LogLevel.ERROR, 'lost the proxy')]
    name, level, stamp_ns, msg, file, function, line = seen[0]
    assert file == __file__ and function == 'test_logger_sink_gets_written_lines_only'
    assert line > 0 and stamp_ns > 0
