"""The ContactModel message on the Cyclone path: layout, wire bytes and type hash.

Ground truth: the interface package's own ``.msg`` (deformable_haptics_interfaces/msg,
what colcon builds for rclpy nodes), the Jazzy ``.msg`` files it nests
(test/data/ros2_jazzy_interfaces), mcap-ros2-support's independent ROS 2 CDR codec,
and the type hash rosidl generated for that ``.msg`` when colcon built it.
"""
import random

from mcap_ros2._dynamic import generate_dynamic, serialize_dynamic
from mcap_ros2._vendor.rosidl_adapter.parser import parse_message_string
import pytest

from repo_paths import INTERFACES, REPO
from ros_runtime import _idl_msgs as msgs
from ros_runtime._typeinfo import Container, field_specs, ros_type_name
from ros_runtime.typehash import type_hash

MSG_FILE = REPO / 'deformable_haptics_interfaces' / 'msg' / 'ContactModel.msg'
ROS_TYPE = 'deformable_haptics_interfaces/msg/ContactModel'
NESTED = ('std_msgs/Header', 'builtin_interfaces/Time', 'geometry_msgs/Point',
          'geometry_msgs/Vector3')
ROSIDL_HASH = 'RIHS01_e3f5b12b84327947d2e9b6df889f7a6da7af9c30aebe94ca0babb0ce5cc2985b'
"""hash_string of ContactModel.json in the colcon install of the interface package
(rosidl_generator_type_description, Jazzy), for the .msg as committed."""


def _definition():
    """The 'ros2msg' schema text: the .msg, then each nested type."""
    parts = [MSG_FILE.read_text()]
    for name in NESTED:
        pkg, base = name.split('/')
        text = (INTERFACES / pkg / 'msg' / f'{base}.msg').read_text()
        parts.append('=' * 80 + f'\nMSG: {name}\n{text}')
    return '\n'.join(parts)


def _filled(seed):
    rng = random.Random(seed)
    m = msgs.ContactModel()
    m.header.stamp.sec = rng.randint(0, 2 ** 31 - 1)
    m.header.stamp.nanosec = rng.randint(0, 999_999_999)
    m.header.frame_id = 'haptic_base'
    m.sequence = rng.randint(0, 2 ** 64 - 1)
    m.in_contact = bool(seed % 2)
    m.sticking = not m.in_contact
    for point in (m.tool_position, m.proxy, m.contact_point, m.normal):
        point.x, point.y, point.z = (rng.uniform(-1, 1) for _ in range(3))
    m.tissue_stiffness_n_per_m = [rng.uniform(-500, 500) for _ in range(9)]
    m.coupling_stiffness_n_per_m = rng.uniform(0, 1000)
    m.friction_static = rng.uniform(0, 1)
    m.friction_kinetic = rng.uniform(0, 1)
    return m


def _plain(m):
    def point(p):
        return {'x': p.x, 'y': p.y, 'z': p.z}
    return {
        'header': {'stamp': {'sec': m.header.stamp.sec, 'nanosec': m.header.stamp.nanosec},
                   'frame_id': m.header.frame_id},
        'sequence': m.sequence, 'in_contact': m.in_contact,
        'tool_position': point(m.tool_position), 'proxy': point(m.proxy),
        'contact_point': point(m.contact_point), 'normal': point(m.normal),
        'tissue_stiffness_n_per_m': list(m.tissue_stiffness_n_per_m),
        'coupling_stiffness_n_per_m': m.coupling_stiffness_n_per_m,
        'friction_static': m.friction_static, 'friction_kinetic': m.friction_kinetic,
        'sticking': m.sticking,
    }


def test_layout_follows_the_interface_package_msg():
    spec = parse_message_string('deformable_haptics_interfaces', 'ContactModel',
                                MSG_FILE.read_text())
    expected = []
    for f in spec.fields:
        ft = f.type
        nested = None if ft.is_primitive_type() else f'{ft.pkg_name}/msg/{ft.type}'
        container = (Container.ARRAY if ft.is_fixed_size_array() else Container.SINGLE)
        expected.append((f.name, 'nested' if nested else ft.type, nested, container,
                         ft.array_size if ft.is_array else None))
    ours = [(s.name, s.base, ros_type_name(s.nested) if s.nested else None, s.container,
             s.length) for s in field_specs(msgs.ContactModel)]
    assert ours == expected
    assert msgs.ContactModel.__idl_typename__ == (
        'deformable_haptics_interfaces::msg::dds_::ContactModel_')


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_wire_bytes_match_mcap_codec_both_ways(seed):
    definition = _definition()
    encode = serialize_dynamic(ROS_TYPE, definition)[ROS_TYPE]
    decode = generate_dynamic(ROS_TYPE, definition)[ROS_TYPE]
    m = _filled(seed)
    data = m.serialize()
    assert data[:4] == b'\x00\x01\x00\x00'
    assert data == encode(_plain(m))
    back = msgs.ContactModel.deserialize(data)
    assert _plain(back) == _plain(m)
    theirs = decode(data)
    assert list(theirs.tissue_stiffness_n_per_m) == m.tissue_stiffness_n_per_m
    assert (theirs.proxy.x, theirs.sequence, theirs.sticking) == (m.proxy.x, m.sequence,
                                                                  m.sticking)
    assert msgs.ContactModel().serialize() == encode(_plain(msgs.ContactModel()))


def test_type_hash_is_rosidls():
    assert type_hash(msgs.ContactModel) == ROSIDL_HASH
