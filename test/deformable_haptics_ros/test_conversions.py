"""deformable_haptics_ros.conversions: every x_to_ros / x_from_ros pair round-trips, on our messages.

The messages are ros_runtime.msgs classes (rclpy's under ROS, our IdlStructs
otherwise); where the class can serialize itself the round trip also goes
through the CDR bytes, so what a peer receives decodes to the same arrays.
"""
import math

import numpy as np
import pytest

from ros_runtime.msgs import (Marker, Mesh, MeshTriangle, Point, PointCloud2, PointField, Pose,
                              PoseStamped, Time, Vector3, Wrench, WrenchStamped)

from deformable_haptics_ros import conversions as conv
from deformable_sim import shapes

RNG = np.random.default_rng(20240611)
# 120 degrees about (1, 1, 1)/sqrt(3): maps x -> y -> z -> x, easy to check by hand.
ROT_120_XYZW = (0.5, 0.5, 0.5, 0.5)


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
    (lambda v: conv.DeviceToScene(translation=(0.0, v, 0.0)), 'device_to_scene.translation'),
    (lambda v: conv.DeviceToScene(rotation_xyzw=(0.0, 0.0, v, 1.0)),
     'device_to_scene.rotation_xyzw'),
    (lambda v: conv.DeviceToScene(scale=v), 'device_to_scene.scale'),
    (lambda v: conv.DeviceToScene(force_scale=v), 'device_to_scene.force_scale'),
])
def test_non_finite_input_raises_value_error_naming_the_field(call, field, bad):
    with pytest.raises(ValueError, match=field.replace('.', r'\.')):
        call(bad)


def test_nothing_is_written_when_the_input_is_not_finite():
    msg = conv.pose_to_ros(PoseStamped(), (1.0, 2.0, 3.0))
    with pytest.raises(ValueError):
        conv.pose_to_ros(msg, (4.0, math.nan, 6.0))
    np.testing.assert_array_equal(conv.pose_from_ros(msg)[0], [1.0, 2.0, 3.0])


# --- device to scene ---------------------------------------------------------------------

def test_rotation_of_the_transform_is_the_quaternion_not_its_transpose():
    r = conv.quaternion_to_matrix(ROT_120_XYZW)
    np.testing.assert_allclose(r @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(r @ [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], atol=1e-15)
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-15)
    # Not normalised on input: the direction is what counts.
    np.testing.assert_allclose(conv.quaternion_to_matrix([2.0 * c for c in ROT_120_XYZW]), r)
    with pytest.raises(ValueError, match='quaternion'):
        conv.quaternion_to_matrix((0.0, 0.0, 0.0, 0.0))


def test_device_to_scene_point_with_rotation_scale_and_translation():
    t = conv.DeviceToScene(translation=(0.1, -0.2, 0.3), rotation_xyzw=ROT_120_XYZW, scale=2.5)
    # x_s = s R x_d + t, by hand: R (1, 0, 0) = (0, 1, 0).
    np.testing.assert_allclose(t.point_to_scene([0.01, 0.0, 0.0]), [0.1, -0.2 + 0.025, 0.3],
                               atol=1e-15)
    for _ in range(20):
        p = RNG.uniform(-0.2, 0.2, size=3)
        scene = t.point_to_scene(p)
        np.testing.assert_allclose(t.point_to_device(scene), p, atol=1e-15)
        np.testing.assert_allclose(t.point_to_scene(t.point_to_device(scene)), scene, atol=1e-15)
        # Distances scale by s.
        p2 = RNG.uniform(-0.2, 0.2, size=3)
        assert np.linalg.norm(t.point_to_scene(p2) - scene) == pytest.approx(
            2.5 * np.linalg.norm(p2 - p), rel=1e-12)


def test_device_to_scene_force_with_rotation_and_force_scale():
    t = conv.DeviceToScene(translation=(5.0, 5.0, 5.0), rotation_xyzw=ROT_120_XYZW, scale=3.0,
                           force_scale=0.5)
    # Forces ignore translation and length scale: rotated back, times force_scale.
    np.testing.assert_allclose(t.force_to_device([0.0, 2.0, 0.0]), [0.5 * 2.0, 0.0, 0.0],
                               atol=1e-15)
    np.testing.assert_allclose(t.force_to_scene([1.0, 0.0, 0.0]), [0.0, 2.0, 0.0], atol=1e-15)
    for _ in range(20):
        f = RNG.normal(size=3)
        np.testing.assert_allclose(t.force_to_device(t.force_to_scene(f)), f, atol=1e-14)
        np.testing.assert_allclose(t.force_to_scene(t.force_to_device(f)), f, atol=1e-14)
        # Rotation keeps the magnitude; only force_scale changes it.
        assert np.linalg.norm(t.force_to_device(f)) == pytest.approx(0.5 * np.linalg.norm(f))


def test_identity_transform_is_the_default():
    t = conv.DeviceToScene()
    p = RNG.normal(size=3)
    np.testing.assert_array_equal(t.point_to_scene(p), p)
    np.testing.assert_array_equal(t.force_to_device(p), p)


@pytest.mark.parametrize('kwargs, field', [
    ({'translation': (0.0, 0.0)}, 'device_to_scene.translation'),
    ({'rotation_xyzw': (0.0, 0.0, 1.0)}, 'device_to_scene.rotation_xyzw'),
    ({'scale': 0.0}, 'device_to_scene.scale'),
    ({'scale': -1.0}, 'device_to_scene.scale'),
    ({'force_scale': -0.1}, 'device_to_scene.force_scale'),
])
def test_device_to_scene_rejects_bad_shapes_and_ranges(kwargs, field):
    with pytest.raises(ValueError, match=field.replace('.', r'\.')):
        conv.DeviceToScene(**kwargs)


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
    back = conv.unpack_cloud_xyz(msg)
    assert back.shape == (n, 3) and back.dtype == np.float64
    # float32 on the wire: exact to float32 rounding.
    np.testing.assert_array_equal(back, positions.astype(np.float32).astype(np.float64))
    np.testing.assert_allclose(back, positions, rtol=1e-6, atol=1e-9)


def test_empty_point_cloud_round_trips():
    msg = _wire(conv.cloud_to_ros(PointCloud2(), np.zeros((0, 3)), PointField))
    assert msg.width == 0 and conv.unpack_cloud_xyz(msg).shape == (0, 3)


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
