"""deformable_haptics_ros.conversions: every x_to_ros / x_from_ros pair round-trips.

On our messages.

The messages are ros_runtime.msgs classes (rclpy's under ROS, our IdlStructs
otherwise); where the class can serialize itself the round trip also goes
through the CDR bytes, so what a peer receives decodes to the same arrays.
"""
import json
import math

import numpy as np
import pytest

from ros_runtime.msgs import (DiagnosticStatus, KeyValue, Marker, Mesh, MeshTriangle, Point,
                              PointCloud2, PointField, Pose, PoseStamped, Time, Vector3, Wrench,
                              WrenchStamped)

from deformable_haptics_ros import conversions as conv
from deformable_sim import shapes

RNG = np.random.default_rng(20240611)


def _cloud_xyz(msg) -> np.ndarray:
    """The x, y, z float32 columns of a PointCloud2, decoded with numpy: (N, 3) float64 [m]."""
    rows = int(msg.width) * int(msg.height)
    # Explicit columns (point_step / 4): an empty cloud has no row to infer them from.
    raw = np.frombuffer(bytes(msg.data), dtype='<f4').reshape(rows, int(msg.point_step) // 4)
    return raw[:, :3].astype(np.float64)


def _wire(msg):
    """The message after a CDR round trip when its class can serialize (our IdlStructs)."""
    cls = type(msg)
    if hasattr(msg, 'serialize') and hasattr(cls, 'deserialize'):
        return cls.deserialize(msg.serialize())
    return msg


# --- stamps and points ---------------------------------------------------------------

@pytest.mark.parametrize('ns', [0, 1, 999_999_999, 1_000_000_000, 1_718_000_000_123_456_789])
def test_stamp_round_trip(ns):
    stamp = conv.ns_to_stamp(ns, Time())
    assert 0 <= stamp.nanosec < 1_000_000_000
    assert conv.stamp_to_ns(_wire(stamp)) == ns


@pytest.mark.parametrize('cls', [Point, Vector3])
def test_point_round_trip(cls):
    xyz = RNG.normal(size=3)
    back = conv.point_from_ros(_wire(conv.fill_point(cls(), xyz)))
    assert back.dtype == np.float64 and back.shape == (3,)
    np.testing.assert_array_equal(back, xyz)


# --- pose and wrench -------------------------------------------------------------------

def test_pose_round_trip_stamped_and_plain():
    position = np.array([0.012, -0.034, 0.0567])
    q = np.array([0.1, -0.2, 0.3, 0.9])
    q /= np.linalg.norm(q)
    msg = conv.pose_to_ros(PoseStamped(), position, q)
    p, o = conv.pose_from_ros(_wire(msg))
    np.testing.assert_array_equal(p, position)
    np.testing.assert_array_equal(o, q)
    # A bare Pose reads the same way (pose_from_ros accepts both).
    p2, o2 = conv.pose_from_ros(_wire(msg).pose)
    np.testing.assert_array_equal(p2, position)
    np.testing.assert_array_equal(o2, q)
    assert isinstance(msg.pose, Pose)


def test_pose_default_orientation_is_identity():
    _, o = conv.pose_from_ros(conv.pose_to_ros(PoseStamped(), (1.0, 2.0, 3.0)))
    np.testing.assert_array_equal(o, [0.0, 0.0, 0.0, 1.0])


def test_wrench_round_trip_stamped_and_plain():
    force, torque = RNG.normal(size=3), RNG.normal(size=3)
    msg = conv.wrench_to_ros(WrenchStamped(), force, torque)
    f, t = conv.wrench_from_ros(_wire(msg))
    np.testing.assert_array_equal(f, force)
    np.testing.assert_array_equal(t, torque)
    f2, t2 = conv.wrench_from_ros(_wire(msg).wrench)
    np.testing.assert_array_equal(f2, force)
    np.testing.assert_array_equal(t2, torque)
    assert isinstance(msg.wrench, Wrench)
    _, zero = conv.wrench_from_ros(conv.wrench_to_ros(WrenchStamped(), force))
    np.testing.assert_array_equal(zero, 0.0)


@pytest.mark.parametrize('bad', [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize('call, field', [
    (lambda v: conv.pose_to_ros(PoseStamped(), (0.0, v, 0.0)), 'position'),
    (lambda v: conv.pose_to_ros(PoseStamped(), (0.0, 0.0, 0.0), (0.0, 0.0, v, 1.0)),
     'orientation'),
    (lambda v: conv.wrench_to_ros(WrenchStamped(), (v, 0.0, 0.0)), 'force'),
    (lambda v: conv.wrench_to_ros(WrenchStamped(), (0.0, 0.0, 0.0), (0.0, 0.0, v)), 'torque'),
    (lambda v: conv.cloud_to_ros(PointCloud2(), [[0.0, 0.0, 0.0], [v, 0.0, 0.0]], PointField),
     'positions'),
    (lambda v: conv.marker_to_ros(Marker(), [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, v, 0.0]],
                                  [[0, 1, 2]], Point), 'positions'),
    (lambda v: conv.mesh_to_ros(Mesh(), [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, v]],
                                [[0, 1, 2]], Point, MeshTriangle), 'vertices'),
])
def test_non_finite_input_raises_value_error_naming_the_field(call, field, bad):
    with pytest.raises(ValueError, match=field.replace('.', r'\.')):
        call(bad)


def test_nothing_is_written_when_the_input_is_not_finite():
    msg = conv.pose_to_ros(PoseStamped(), (1.0, 2.0, 3.0))
    with pytest.raises(ValueError):
        conv.pose_to_ros(msg, (4.0, math.nan, 6.0))
    np.testing.assert_array_equal(conv.pose_from_ros(msg)[0], [1.0, 2.0, 3.0])


# --- mesh state ----------------------------------------------------------------------------

@pytest.fixture(scope='module')
def sphere():
    mesh = shapes.irregular_sphere(2, 0.05)
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)


def test_point_cloud_bytes_decode_back(sphere):
    vertices, _ = sphere
    positions = vertices + RNG.normal(scale=1e-3, size=vertices.shape)
    msg = _wire(conv.cloud_to_ros(PointCloud2(), positions, PointField))
    n = positions.shape[0]
    assert (msg.height, msg.width, msg.point_step, msg.row_step) == (1, n, 12, 12 * n)
    assert len(bytes(msg.data)) == 12 * n
    assert not msg.is_bigendian and msg.is_dense
    assert [(f.name, f.offset, f.datatype, f.count) for f in msg.fields] == [
        ('x', 0, PointField.FLOAT32 if hasattr(PointField, 'FLOAT32') else 7, 1),
        ('y', 4, 7, 1), ('z', 8, 7, 1)]
    back = _cloud_xyz(msg)
    assert back.shape == (n, 3) and back.dtype == np.float64
    # float32 on the wire: exact to float32 rounding.
    np.testing.assert_array_equal(back, positions.astype(np.float32).astype(np.float64))
    np.testing.assert_allclose(back, positions, rtol=1e-6, atol=1e-9)


def test_empty_point_cloud_round_trips():
    msg = _wire(conv.cloud_to_ros(PointCloud2(), np.zeros((0, 3)), PointField))
    assert msg.width == 0 and _cloud_xyz(msg).shape == (0, 3)


def test_marker_is_a_triangle_list_with_three_points_per_face(sphere):
    vertices, faces = sphere
    msg = _wire(conv.marker_to_ros(Marker(), vertices, faces, Point, ns='body', marker_id=3))
    assert msg.type == 11 and msg.action == 0          # TRIANGLE_LIST, ADD
    assert (msg.ns, msg.id) == ('body', 3)
    assert len(msg.points) == 3 * faces.shape[0]
    corners = np.array([[p.x, p.y, p.z] for p in msg.points])
    np.testing.assert_array_equal(corners, vertices[faces.reshape(-1)])
    assert msg.pose.orientation.w == 1.0 and msg.color.a == 1.0
    assert (msg.scale.x, msg.scale.y, msg.scale.z) == (1.0, 1.0, 1.0)


def test_mesh_has_one_triangle_per_face_and_every_vertex(sphere):
    vertices, faces = sphere
    msg = _wire(conv.mesh_to_ros(Mesh(), vertices, faces, Point, MeshTriangle))
    assert len(msg.triangles) == faces.shape[0]
    assert len(msg.vertices) == vertices.shape[0]
    np.testing.assert_array_equal([list(t.vertex_indices) for t in msg.triangles], faces)
    np.testing.assert_array_equal([[v.x, v.y, v.z] for v in msg.vertices], vertices)


def test_diagnostic_values_are_strings_json_for_containers():
    values = {'name': 'liver', 'count': 3, 'ratio': 0.000123456789, 'dropped': {'stale': 2},
              'translation': [0.0, 0.1, 0.0]}
    status = _wire(conv.diagnostic_values_to_ros(DiagnosticStatus(), values, KeyValue))
    got = {kv.key: kv.value for kv in status.values}
    assert list(got) == list(values)
    assert got['name'] == 'liver' and got['count'] == '3' and got['ratio'] == '0.000123457'
    assert json.loads(got['dropped']) == {'stale': 2}
    assert json.loads(got['translation']) == [0.0, 0.1, 0.0]
