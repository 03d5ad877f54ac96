"""Wire conformance of ros_runtime's Cyclone DDS message classes.

Ground truth: the Jazzy .msg files in test/data/ros2_jazzy_interfaces,
parsed with the rosidl_adapter parser vendored in mcap-ros2-support, and that
package's independent ROS 2 CDR serializer / deserializer.
"""
import array
import math
import pathlib
import random
import re

import pytest

from mcap_ros2._dynamic import generate_dynamic, serialize_dynamic
from mcap_ros2._vendor.rosidl_adapter.parser import parse_message_string

from ros_runtime import _idl_msgs as msgs
from ros_runtime._typeinfo import Container, field_specs, ros_type_name

INTERFACES = pathlib.Path(__file__).parent / 'data' / 'ros2_jazzy_interfaces'
SEPARATOR = '=' * 80


def _definition_text(ros_type):
    """Text of the .msg (or one half of a .srv) for 'pkg/msg/Name' or 'pkg/srv/Name_Request'."""
    pkg, kind, name = ros_type.split('/')
    if kind == 'srv':
        base, part = name.rsplit('_', 1)
        text = (INTERFACES / pkg / 'srv' / f'{base}.srv').read_text()
        request, response = re.split(r'^---\s*$', text, maxsplit=1, flags=re.MULTILINE)
        return request if part == 'Request' else response
    return (INTERFACES / pkg / 'msg' / f'{name}.msg').read_text()


def _parse(ros_type):
    pkg, _, name = ros_type.split('/')
    return parse_message_string(pkg, name, _definition_text(ros_type))


def _expected_type(field_type):
    """(base, nested ros type, container, length, string bound) from a parsed .msg field."""
    base = field_type.type
    nested = None
    if not field_type.is_primitive_type():
        nested = f'{field_type.pkg_name}/msg/{field_type.type}'
        base = 'nested'
    elif base == 'char':
        base = 'uint8'  # rosidl maps msg `char` to IDL uint8
    if not field_type.is_array:
        container, length = Container.SINGLE, None
    elif field_type.is_fixed_size_array():
        container, length = Container.ARRAY, field_type.array_size
    else:
        container, length = Container.SEQUENCE, field_type.array_size
    return base, nested, container, length, field_type.string_upper_bound


@pytest.mark.parametrize('cls', msgs.ALL_MESSAGE_TYPES, ids=lambda c: c.__name__)
def test_fields_match_jazzy_definition(cls):
    spec = _parse(ros_type_name(cls))
    fields = list(spec.fields)
    if not fields:  # rosidl gives empty messages one uint8 member
        expected = [('structure_needs_at_least_one_member', ('uint8', None, Container.SINGLE, None, None))]
    else:
        expected = [(f.name, _expected_type(f.type)) for f in fields]
    ours = [(s.name, (s.base, ros_type_name(s.nested) if s.nested else None, s.container,
                      s.length, s.string_bound)) for s in field_specs(cls)]
    assert ours == expected


@pytest.mark.parametrize('cls', msgs.ALL_MESSAGE_TYPES, ids=lambda c: c.__name__)
def test_constants_and_defaults_match_jazzy_definition(cls):
    spec = _parse(ros_type_name(cls))
    for constant in spec.constants:
        ours = getattr(cls, constant.name)
        if constant.type == 'byte':
            assert ours == bytes([constant.value]), constant.name
        else:
            assert ours == constant.value, constant.name
    instance = cls()
    for f in spec.fields:
        if f.default_value is not None:
            assert getattr(instance, f.name) == f.default_value, f.name


def test_dds_type_names_follow_ros_convention():
    assert msgs.WrenchStamped.__idl_typename__ == 'geometry_msgs::msg::dds_::WrenchStamped_'
    assert msgs.ParticipantEntitiesInfo.__idl_typename__ == (
        'rmw_dds_common::msg::dds_::ParticipantEntitiesInfo_')
    assert msgs.Trigger_Response.__idl_typename__ == 'std_srvs::srv::dds_::Trigger_Response_'


def _dependencies(cls, seen=None):
    seen = [] if seen is None else seen
    for s in field_specs(cls):
        if s.nested is not None and s.nested not in seen:
            seen.append(s.nested)
            _dependencies(s.nested, seen)
    return seen


def _concatenated_definition(cls):
    """The mcap/rosbag2 'ros2msg' schema: main text, then each dependency."""
    parts = [_definition_text(ros_type_name(cls))]
    for dep in _dependencies(cls):
        pkg, _, name = ros_type_name(dep).split('/')
        parts.append(f'{SEPARATOR}\nMSG: {pkg}/{name}\n{_definition_text(ros_type_name(dep))}')
    return '\n'.join(parts)


def _populate(cls, rng, depth=0):
    """An instance with every field set to a non-default, exactly representable value."""
    msg = cls()
    for s in field_specs(cls):
        if s.name == 'structure_needs_at_least_one_member':
            continue  # rosidl's placeholder in empty messages is always 0
        def one():
            if s.base == 'nested':
                return _populate(s.nested, rng, depth + 1)
            if s.base == 'string':
                bound = s.string_bound or 12
                return ''.join(rng.choice('abcxyz_/äü') for _ in range(rng.randint(0, min(bound, 12))))
            if s.base == 'bool':
                return rng.random() < 0.5
            if s.base == 'byte':
                return bytes([rng.randint(0, 127)])
            if s.base in ('uint8', 'char'):
                return rng.randint(0, 127)  # mcap writes char as int8
            if s.base == 'int8':
                return rng.randint(-128, 127)
            if s.base.startswith('int'):
                bits = int(s.base[3:])
                return rng.randint(-2 ** (bits - 1), 2 ** (bits - 1) - 1)
            if s.base.startswith('uint'):
                return rng.randint(0, 2 ** int(s.base[4:]) - 1)
            if s.base == 'float32':
                return rng.randint(-1000, 1000) / 8.0
            return rng.uniform(-1e3, 1e3)
        if s.container is Container.SINGLE:
            value = one()
        elif s.container is Container.ARRAY:
            value = [one() for _ in range(s.length)]
        else:
            value = [one() for _ in range(rng.randint(0, 3 if depth < 2 else 1))]
        setattr(msg, s.name, value)
    return msg


def _plain(msg):
    """A nested dict of plain values (the form mcap's serializer takes)."""
    out = {}
    for s in field_specs(type(msg)):
        value = getattr(msg, s.name)

        def conv(v):
            if s.base == 'nested':
                return _plain(v)
            if s.base == 'byte':
                return v[0]
            return v
        if s.container is Container.SINGLE:
            out[s.name] = conv(value)
        else:
            out[s.name] = [conv(v) for v in value]
    return out


def _assert_plain_equal(ours, theirs, path='msg'):
    if isinstance(ours, dict):
        for key, value in ours.items():
            if key == 'structure_needs_at_least_one_member':
                continue  # not a field of the .msg, so decoders do not return it
            other = theirs[key] if isinstance(theirs, dict) else getattr(theirs, key)
            _assert_plain_equal(value, other, f'{path}.{key}')
    elif isinstance(ours, list):
        other = list(theirs)
        assert len(ours) == len(other), path
        for i, (a, b) in enumerate(zip(ours, other)):
            _assert_plain_equal(a, b, f'{path}[{i}]')
    elif isinstance(ours, float):
        assert math.isclose(ours, theirs, rel_tol=0, abs_tol=0) or ours == theirs, path
    else:
        assert ours == theirs, path


@pytest.mark.parametrize('seed', [0, 1, 2])
@pytest.mark.parametrize('cls', msgs.ALL_MESSAGE_TYPES, ids=lambda c: c.__name__)
def test_bytes_equal_independent_serializer(cls, seed):
    rng = random.Random(seed * 1000 + msgs.ALL_MESSAGE_TYPES.index(cls))
    msg = _populate(cls, rng)
    name = ros_type_name(cls)
    encoder = serialize_dynamic(name, _concatenated_definition(cls))[name]
    ours = msg.serialize()
    theirs = encoder(_plain(msg))
    assert ours[:4] == b'\x00\x01\x00\x00'  # XCDR1 little endian
    assert ours == theirs
    # And the default-constructed message.
    assert cls().serialize() == encoder(_plain(cls()))


@pytest.mark.parametrize('cls', msgs.ALL_MESSAGE_TYPES, ids=lambda c: c.__name__)
def test_roundtrip_and_independent_decoder(cls):
    rng = random.Random(7)
    msg = _populate(cls, rng)
    data = msg.serialize()
    back = cls.deserialize(data)
    _assert_plain_equal(_plain(msg), _plain(back))
    name = ros_type_name(cls)
    decoded = generate_dynamic(name, _concatenated_definition(cls))[name](data)
    _assert_plain_equal(_plain(msg), decoded)


def _has_byte_field(cls):
    return any(s.base == 'byte' or (s.nested and _has_byte_field(s.nested)) for s in field_specs(cls))


@pytest.mark.parametrize('cls', [c for c in msgs.ALL_MESSAGE_TYPES if not _has_byte_field(c)],
                         ids=lambda c: c.__name__)
def test_bytes_equal_cyclonedds_own_serializer(cls):
    """Our fast codec writes what cyclonedds-python's generic machinery writes."""
    msg = _populate(cls, random.Random(3))
    assert msg.serialize() == cls.__idl__.serialize(msg)


def test_numeric_sequences_accept_numpy_bytes_and_array():
    np = pytest.importorskip('numpy')
    cloud = msgs.PointCloud2()
    points = np.arange(12, dtype=np.float32).reshape(4, 3)
    cloud.data = points.tobytes()
    from_bytes = cloud.serialize()
    cloud.data = np.frombuffer(points.tobytes(), dtype=np.uint8)
    assert cloud.serialize() == from_bytes
    cloud.data = list(points.tobytes())
    assert cloud.serialize() == from_bytes
    joy = msgs.Joy(axes=np.array([0.5, -1.0], dtype=np.float64), buttons=array.array('i', [1, 0]))
    assert msgs.Joy.deserialize(joy.serialize()).axes == array.array('f', [0.5, -1.0])
    mesh = msgs.Mesh(triangles=[msgs.MeshTriangle(vertex_indices=np.array([0, 1, 2]))])
    assert msgs.Mesh.deserialize(mesh.serialize()).triangles[0].vertex_indices == [0, 1, 2]


def test_bad_values_raise_with_field_name():
    with pytest.raises(ValueError, match='vertex_indices'):
        msgs.MeshTriangle(vertex_indices=[1, 2]).serialize()
    with pytest.raises(TypeError, match='frame_id'):
        msgs.Header(frame_id=3).serialize()
    with pytest.raises(ValueError, match='node_name'):
        msgs.NodeEntitiesInfo(node_name='n' * 300).serialize()
    with pytest.raises(TypeError, match='axes'):
        msgs.Joy(axes=['a']).serialize()


def test_big_endian_payload_is_refused_clearly():
    with pytest.raises(ValueError, match='little-endian'):
        msgs.Float64.deserialize(b'\x00\x00\x00\x00' + bytes(8))
