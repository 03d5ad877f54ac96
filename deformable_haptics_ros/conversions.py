"""Pure conversions between core arrays and ROS messages (duck-typed, no ROS import).

Every function takes or fills message objects created by the caller (rclpy's
classes or ros_runtime's IdlStructs: same field names), so this module is
testable without ROS. ``x_from_ros`` return numpy arrays; ``x_to_ros`` fill a
message in place and return it. Nothing non-finite is ever written: the
``*_to_ros`` functions raise ValueError instead. Frames and their transforms are
the core's (:mod:`deformable_sim.transform`); nothing here rotates anything.
"""
from __future__ import annotations

import json

import numpy as np

__all__ = [
    'stamp_to_ns', 'ns_to_stamp', 'point_from_ros', 'pose_from_ros', 'wrench_from_ros',
    'fill_point', 'pose_to_ros', 'wrench_to_ros', 'cloud_to_ros', 'marker_to_ros',
    'mesh_to_ros', 'diagnostic_values_to_ros', 'check_finite',
]


def check_finite(name: str, values) -> np.ndarray:
    """Array of ``values``; ValueError naming ``name`` if any entry is NaN or inf."""
    arr = np.asarray(values, dtype=np.float64)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f'{name} is not finite: {arr.tolist()}')
    return arr


def stamp_to_ns(stamp) -> int:
    """builtin_interfaces/Time -> integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(ns: int, stamp):
    """Fill a builtin_interfaces/Time from integer nanoseconds."""
    stamp.sec = int(ns // 1_000_000_000)
    stamp.nanosec = int(ns % 1_000_000_000)
    return stamp


def point_from_ros(p) -> np.ndarray:
    """geometry_msgs Point/Vector3 -> (3,) [m]."""
    return np.array([p.x, p.y, p.z], dtype=np.float64)


def fill_point(p, xyz):
    """Set x, y, z of a Point/Vector3 from (3,)."""
    p.x, p.y, p.z = float(xyz[0]), float(xyz[1]), float(xyz[2])
    return p


def pose_from_ros(msg) -> tuple[np.ndarray, np.ndarray]:
    """geometry_msgs/PoseStamped or Pose -> (position (3,) [m], quaternion xyzw (4,))."""
    pose = msg.pose if hasattr(msg, 'pose') else msg
    q = pose.orientation
    return point_from_ros(pose.position), np.array([q.x, q.y, q.z, q.w], dtype=np.float64)


def wrench_from_ros(msg) -> tuple[np.ndarray, np.ndarray]:
    """geometry_msgs/WrenchStamped or Wrench -> (force (3,) [N], torque (3,) [N m])."""
    w = msg.wrench if hasattr(msg, 'wrench') else msg
    return point_from_ros(w.force), point_from_ros(w.torque)


def pose_to_ros(msg, position, quaternion_xyzw=(0.0, 0.0, 0.0, 1.0)):
    """Fill a PoseStamped's pose (header left to the caller)."""
    position = check_finite('position', position)
    quaternion_xyzw = check_finite('orientation', quaternion_xyzw)
    fill_point(msg.pose.position, position)
    o = msg.pose.orientation
    o.x, o.y, o.z, o.w = (float(v) for v in quaternion_xyzw)
    return msg


def wrench_to_ros(msg, force, torque=(0.0, 0.0, 0.0)):
    """Fill a WrenchStamped's wrench (header left to the caller)."""
    fill_point(msg.wrench.force, check_finite('force', force))
    fill_point(msg.wrench.torque, check_finite('torque', torque))
    return msg


def cloud_to_ros(msg, positions, point_field_cls):
    """Fill a sensor_msgs/PointCloud2 with x, y, z float32 of positions (N, 3) [m]."""
    positions = np.asarray(positions)
    if not np.all(np.isfinite(positions)):
        raise ValueError('positions are not finite')
    n = positions.shape[0]
    fields = []
    for k, name in enumerate('xyz'):
        pf = point_field_cls()
        pf.name = name
        pf.offset = 4 * k
        pf.datatype = 7          # FLOAT32
        pf.count = 1
        fields.append(pf)
    msg.fields = fields
    msg.height = 1
    msg.width = n
    msg.is_bigendian = False
    msg.point_step = 12
    msg.row_step = 12 * n
    msg.is_dense = True
    msg.data = np.ascontiguousarray(positions, dtype='<f4').tobytes()
    return msg


def marker_to_ros(msg, positions, triangles, point_cls, *, ns='deformable', marker_id=0,
                  rgba=(0.9, 0.55, 0.5, 1.0)):
    """Fill a visualization_msgs/Marker TRIANGLE_LIST of the surface.

    Positions (N, 3) [m], triangles (F, 3) vertex indices: three points per face.
    """
    positions = np.asarray(positions)
    if not np.all(np.isfinite(positions)):
        raise ValueError('positions are not finite')
    corners = positions[np.asarray(triangles).reshape(-1)]
    pts = []
    for x, y, z in corners.tolist():
        p = point_cls()
        p.x, p.y, p.z = x, y, z
        pts.append(p)
    msg.ns = ns
    msg.id = int(marker_id)
    msg.type = 11                # TRIANGLE_LIST
    msg.action = 0               # ADD
    msg.pose.orientation.w = 1.0
    msg.scale.x = msg.scale.y = msg.scale.z = 1.0
    msg.color.r, msg.color.g, msg.color.b, msg.color.a = (float(c) for c in rgba)
    msg.points = pts
    return msg


def mesh_to_ros(msg, vertices, triangles, point_cls, triangle_cls):
    """Fill a shape_msgs/Mesh with vertices (N, 3) [m] and triangles (F, 3)."""
    vertices = np.asarray(vertices)
    if not np.all(np.isfinite(vertices)):
        raise ValueError('vertices are not finite')
    verts = []
    for x, y, z in vertices.tolist():
        p = point_cls()
        p.x, p.y, p.z = x, y, z
        verts.append(p)
    tris = []
    for a, b, c in np.asarray(triangles).tolist():
        t = triangle_cls()
        t.vertex_indices = [a, b, c]
        tris.append(t)
    msg.vertices = verts
    msg.triangles = tris
    return msg



def diagnostic_values_to_ros(status, values: dict, key_value_cls):
    """Fill a diagnostic_msgs/DiagnosticStatus's values from ``{key: value}``.

    Strings go as they are, floats as ``%.6g``, dicts and lists as JSON, anything
    else through ``str``.
    """
    kvs = []
    for key, value in values.items():
        kv = key_value_cls()
        kv.key = str(key)
        if isinstance(value, (dict, list)):
            kv.value = json.dumps(value)
        elif isinstance(value, float):
            kv.value = f'{value:.6g}'
        else:
            kv.value = str(value)
        kvs.append(kv)
    status.values = kvs
    return status
