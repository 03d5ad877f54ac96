"""REP-2011 type hashes computed from our message definitions."""
import json

from ros_runtime import _idl_msgs as msgs
from ros_runtime.typehash import type_description, type_hash

# Values a real ROS 2 Jazzy reports (docs/ROS2_WIRE.md).
KNOWN = {
    msgs.WrenchStamped: 'RIHS01_8dc3deaf06b2ab281f9f9a742a8961c328ca7cec16e3fd6586d3a5c83fa78f77',
    msgs.PoseStamped: 'RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8',
}


def test_known_jazzy_hashes():
    for cls, expected in KNOWN.items():
        assert type_hash(cls) == expected, cls.__name__


def test_description_lists_referenced_types_sorted_without_defaults():
    description = type_description(msgs.WrenchStamped)
    names = [d['type_name'] for d in description['referenced_type_descriptions']]
    assert names == sorted(names) == [
        'builtin_interfaces/msg/Time', 'geometry_msgs/msg/Vector3', 'geometry_msgs/msg/Wrench',
        'std_msgs/msg/Header']
    header = description['referenced_type_descriptions'][3]
    assert header['fields'][1] == {'name': 'frame_id', 'type': {
        'type_id': 17, 'capacity': 0, 'string_capacity': 0, 'nested_type_name': ''}}
    assert 'default_value' not in json.dumps(description)


def test_field_type_ids_for_arrays_sequences_and_bounded_strings():
    mesh_triangle = type_description(msgs.MeshTriangle)['type_description']['fields'][0]['type']
    assert (mesh_triangle['type_id'], mesh_triangle['capacity']) == (7 + 48, 3)  # uint32[3]
    joy = type_description(msgs.Joy)['type_description']['fields']
    assert joy[1]['type']['type_id'] == 10 + 144  # float32[]
    node_info = type_description(msgs.NodeEntitiesInfo)['type_description']['fields']
    assert (node_info[0]['type']['type_id'], node_info[0]['type']['string_capacity']) == (21, 256)
    assert node_info[2]['type'] == {'type_id': 1 + 144, 'capacity': 0, 'string_capacity': 0,
                                    'nested_type_name': 'rmw_dds_common/msg/Gid'}
    status = type_description(msgs.DiagnosticStatus)['type_description']['fields']
    assert status[0]['type']['type_id'] == 16  # byte


def test_every_message_has_a_distinct_hash():
    hashes = {cls: type_hash(cls) for cls in msgs.ALL_MESSAGE_TYPES}
    assert all(h.startswith('RIHS01_') and len(h) == 7 + 64 for h in hashes.values())
    # Point and Vector3 have identical fields but different names, so differ.
    assert len(set(hashes.values())) == len(hashes)
