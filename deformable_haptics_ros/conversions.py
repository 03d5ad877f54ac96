"""Pure conversions between core arrays and ROS messages (duck-typed, no ROS import).

Every function takes or fills message objects created by the caller (rclpy's
classes or ros_runtime's IdlStructs: same field names), so this module is
testable without ROS. ``x_from_ros`` return numpy arrays; ``x_to_ros`` fill a
message in place and return it. Nothing non-finite is ever written: the
``*_to_ros`` functions raise ValueError instead. Frames and their transforms are
the core's (:mod:`deformable_sim.transform`); nothing here rotates anything.
"""
from __future__ import annotations

import functools
import json

import numpy as np

__all__ = [
    'stamp_to_ns', 'ns_to_stamp', 'point_from_ros', 'pose_from_ros', 'wrench_from_ros',
    'fill_point', 'pose_to_ros', 'wrench_to_ros', 'cloud_to_ros', 'marker_to_ros',
    'displacement_levels', 'displacement_palette', 'tool_markers_to_ros', 'clear_markers_to_ros',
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


DISPLACEMENT_LEVELS = 256
"""Colour steps of the displacement ramp (one shared ColorRGBA object each)."""

_RAMP_STOPS = np.array([     # viridis at 0, 1/4, 1/2, 3/4, 1 (dark blue -> green -> yellow)
    [0.267, 0.005, 0.329], [0.229, 0.322, 0.546], [0.128, 0.567, 0.551],
    [0.369, 0.789, 0.383], [0.993, 0.906, 0.144]])


def displacement_levels(positions, rest_positions, full_scale_m: float,
                        levels: int = DISPLACEMENT_LEVELS) -> np.ndarray:
    """Per-node colour step of the displacement |x - x_rest|: 0 at rest, ``levels - 1`` at
    ``full_scale_m`` and beyond.

    Args:
        positions, rest_positions: node positions now and at rest [m], (N, 3) each.
        full_scale_m: the displacement drawn with the last colour [m], > 0.

    Returns:
        (N,) int64 in [0, levels).

    Raises:
        ValueError: shapes that differ, or a full scale that is not a positive number.
    """
    positions, rest = np.asarray(positions, float), np.asarray(rest_positions, float)
    if positions.shape != rest.shape:
        raise ValueError(f'rest positions {rest.shape} do not match positions {positions.shape}')
    if not (np.isfinite(full_scale_m) and full_scale_m > 0):
        raise ValueError(f'displacement full scale must be > 0 [m], got {full_scale_m!r}')
    d = positions - rest
    magnitude = np.sqrt(np.einsum('ij,ij->i', d, d))
    step = np.minimum(magnitude * ((levels - 1) / full_scale_m), levels - 1)
    return np.rint(step).astype(np.int64)


@functools.lru_cache(maxsize=8)
def displacement_palette(color_cls, levels: int = DISPLACEMENT_LEVELS) -> tuple:
    """``levels`` std_msgs/ColorRGBA objects of the ramp (opaque), made once per class.

    Markers share these objects: never change one.
    """
    t = np.linspace(0.0, 1.0, levels)
    stops = np.linspace(0.0, 1.0, len(_RAMP_STOPS))
    rgb = np.stack([np.interp(t, stops, _RAMP_STOPS[:, k]) for k in range(3)], axis=1)
    palette = []
    for r, g, b in rgb.tolist():
        c = color_cls()
        c.r, c.g, c.b, c.a = r, g, b, 1.0
        palette.append(c)
    return tuple(palette)


def _refill_points(points: list, corners: np.ndarray, point_cls) -> list:
    """``points`` refilled in place when it holds len(corners) ``point_cls``; else new ones."""
    rows = corners.tolist()
    if len(points) != len(rows) or (points and type(points[0]) is not point_cls):
        points = [point_cls() for _ in rows]
    for p, (x, y, z) in zip(points, rows):
        p.x, p.y, p.z = x, y, z
    return points


def marker_to_ros(msg, positions, triangles, point_cls, *, ns='deformable', marker_id=0,
                  rgba=(0.9, 0.55, 0.5, 1.0), rest_positions=None, full_scale_m=0.01,
                  color_cls=None):
    """Fill a visualization_msgs/Marker TRIANGLE_LIST of the surface.

    Positions (N, 3) [m], triangles (F, 3) vertex indices: three points per face. With
    ``rest_positions`` (N, 3) [m] (and ``color_cls``, std_msgs/ColorRGBA) every corner
    is coloured by its node's displacement from rest (:func:`displacement_levels`, full
    scale ``full_scale_m`` [m]); without, the whole surface is ``rgba``.

    Refill the same message each publish: its Point objects are reused when the
    surface keeps its face count (only their coordinates change), and the colours
    are references to the shared :func:`displacement_palette`, so a publish makes
    no message objects, only the coordinate lists.
    """
    positions = np.asarray(positions)
    if not np.all(np.isfinite(positions)):
        raise ValueError('positions are not finite')
    flat = np.asarray(triangles).reshape(-1)
    msg.points = _refill_points(msg.points, positions[flat], point_cls)
    if rest_positions is not None:
        if color_cls is None:
            raise ValueError('marker_to_ros: rest_positions given without color_cls '
                             '(std_msgs/ColorRGBA) to colour by')
        palette = displacement_palette(color_cls)
        levels = displacement_levels(positions, rest_positions, full_scale_m)
        msg.colors = [palette[k] for k in levels[flat].tolist()]
        rgba = (1.0, 1.0, 1.0, 1.0)
    else:
        msg.colors = []
    msg.ns = ns
    msg.id = int(marker_id)
    msg.type = 11                # TRIANGLE_LIST
    msg.action = 0               # ADD
    msg.pose.orientation.w = 1.0
    msg.scale.x = msg.scale.y = msg.scale.z = 1.0
    msg.color.r, msg.color.g, msg.color.b, msg.color.a = (float(c) for c in rgba)
    return msg


def _sphere(marker, header, ns, marker_id, centre, diameter_m, rgba):
    marker.header.frame_id, marker.header.stamp = header.frame_id, header.stamp
    marker.ns, marker.id, marker.type, marker.action = ns, int(marker_id), 2, 0  # SPHERE, ADD
    fill_point(marker.pose.position, check_finite('marker position', centre))
    marker.pose.orientation.w = 1.0
    marker.scale.x = marker.scale.y = marker.scale.z = float(diameter_m)
    marker.color.r, marker.color.g, marker.color.b, marker.color.a = (float(c) for c in rgba)
    return marker


TOOL_RGBA = (0.75, 0.75, 0.8, 0.45)
"""The tool sphere: translucent grey (it sinks into the body; the proxy stays outside)."""
PROXY_RGBA = {False: (0.2, 0.45, 0.95, 0.9), True: (0.15, 0.85, 0.3, 0.95)}
"""The proxy sphere, out of contact (blue) and in contact (green)."""
FORCE_RGBA = (0.95, 0.2, 0.15, 1.0)
"""The feedback force arrow (red)."""
TOOL_FORCE_RGBA = (FORCE_RGBA, (1.0, 0.6, 0.0, 1.0), (0.85, 0.2, 0.85, 1.0),
                   (0.95, 0.9, 0.1, 1.0))
"""The force arrow of tool 0, 1, 2, 3 (then again): red, orange, magenta, yellow, so two
hands on one body are told apart in RViz (one tool: red, as ever)."""


def tool_markers_to_ros(msg, marker_cls, point_cls, header, *, tool, proxy, force,
                        radius_m, in_contact, force_scale_m_per_n, ns='tool',
                        force_rgba=FORCE_RGBA):
    """Fill a visualization_msgs/MarkerArray with the tool, its proxy and the feedback force.

    All in the scene frame (``header``: frame and stamp of every marker): id 0 the tool
    sphere at ``tool`` (left out when None: force mode), id 1 the proxy sphere, id 2
    an arrow from the tool (the proxy without a tool) along ``force`` with length
    |force| * ``force_scale_m_per_n``, coloured ``force_rgba`` (r, g, b, a in 0..1; a
    tool's own: :data:`TOOL_FORCE_RGBA`). Positions [m] (3,), force [N] (3,), both
    already in the scene frame; radius_m is the tool's [m].
    """
    markers = []
    diameter = 2.0 * float(radius_m)
    if tool is not None:
        markers.append(_sphere(marker_cls(), header, ns, 0, tool, diameter, TOOL_RGBA))
    markers.append(_sphere(marker_cls(), header, ns, 1, proxy, diameter,
                           PROXY_RGBA[bool(in_contact)]))
    start = check_finite('arrow start', proxy if tool is None else tool)
    end = start + float(force_scale_m_per_n) * check_finite('force', force)
    arrow = marker_cls()
    arrow.header.frame_id, arrow.header.stamp = header.frame_id, header.stamp
    arrow.ns, arrow.id, arrow.type, arrow.action = ns, 2, 0, 0          # ARROW, ADD
    arrow.pose.orientation.w = 1.0
    arrow.points = [fill_point(point_cls(), start), fill_point(point_cls(), end)]
    # Shaft and head diameters, head length [m]: a fraction of the tool size.
    arrow.scale.x, arrow.scale.y, arrow.scale.z = 0.3 * diameter, 0.6 * diameter, 0.6 * diameter
    arrow.color.r, arrow.color.g, arrow.color.b, arrow.color.a = (float(c) for c in force_rgba)
    markers.append(arrow)
    msg.markers = markers
    return msg


def clear_markers_to_ros(msg, marker_cls, header, *, ns='tool'):
    """Fill a MarkerArray with one DELETEALL marker (the tool was released)."""
    marker = marker_cls()
    marker.header.frame_id, marker.header.stamp = header.frame_id, header.stamp
    marker.ns, marker.action = ns, 3                                   # DELETEALL
    msg.markers = [marker]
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
