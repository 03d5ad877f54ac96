"""ROS 2 Jazzy message types as Cyclone DDS ``@final`` IdlStruct dataclasses.

Used when rclpy is not available (``ros_runtime.backend() == 'cyclonedds'``).
Each class mirrors the Jazzy ``.msg`` definition field by field: same names,
same order, same types (``char`` and ``byte`` are one octet, ``Time`` is
int32 sec + uint32 nanosec, fixed arrays vs sequences as declared), with the
DDS type name ``pkg::msg::dds_::Name_`` that ROS 2 peers expect. Every field
has a default, so ``WrenchStamped()`` followed by attribute assignment works
as with rclpy messages; constants (``Marker.TRIANGLE_LIST``,
``DiagnosticStatus.WARN``) are class attributes with rclpy's Python types
(``byte`` constants and fields are ``bytes`` of length 1, as in rclpy).

Values accepted when serializing: sequences of numbers as list, tuple,
``array.array``, numpy array or (for ``uint8[]``) ``bytes``; after
deserializing, numeric sequences are ``array.array`` (like rclpy), fixed-size
arrays are lists, strings are ``str``.

The definitions are written out by hand on purpose (the installed package
must not read ``.msg`` files); ``test/ros_runtime/test_ros_runtime_msgs.py`` checks them
against the Jazzy ``.msg`` files and against an independent CDR serializer.
"""
from dataclasses import dataclass, field
from typing import List

from cyclonedds.idl import IdlStruct
from cyclonedds.idl.annotations import final
import cyclonedds.idl.types as t

from ros_runtime._codec import install_codec
from ros_runtime._typeinfo import dds_type_name as _typename

__all__ = [
    'Time', 'Duration',
    'Header', 'ColorRGBA', 'Float64',
    'Point', 'Vector3', 'Quaternion', 'Pose', 'PoseStamped', 'Wrench', 'WrenchStamped',
    'Transform', 'TransformStamped',
    'CompressedImage', 'PointField', 'PointCloud2', 'Joy',
    'MeshTriangle', 'Mesh',
    'UVCoordinate', 'MeshFile', 'Marker', 'MarkerArray', 'TFMessage',
    'KeyValue', 'DiagnosticStatus', 'DiagnosticArray',
    'Gid', 'NodeEntitiesInfo', 'ParticipantEntitiesInfo',
    'ContactModel',
    'ALL_MESSAGE_TYPES', 'OUR_MESSAGE_TYPES',
]


# --- builtin_interfaces ------------------------------------------------------

@final
@dataclass
class Time(IdlStruct, typename=_typename('builtin_interfaces/msg/Time')):
    """builtin_interfaces/msg/Time: seconds and nanoseconds since the epoch."""

    sec: t.int32 = 0
    nanosec: t.uint32 = 0


@final
@dataclass
class Duration(IdlStruct, typename=_typename('builtin_interfaces/msg/Duration')):
    """builtin_interfaces/msg/Duration."""

    sec: t.int32 = 0
    nanosec: t.uint32 = 0


# --- std_msgs ----------------------------------------------------------------

@final
@dataclass
class Header(IdlStruct, typename=_typename('std_msgs/msg/Header')):
    """std_msgs/msg/Header: stamp and coordinate frame id."""

    stamp: Time = field(default_factory=Time)
    frame_id: str = ''


@final
@dataclass
class ColorRGBA(IdlStruct, typename=_typename('std_msgs/msg/ColorRGBA')):
    """std_msgs/msg/ColorRGBA, components in [0, 1]."""

    r: t.float32 = 0.0
    g: t.float32 = 0.0
    b: t.float32 = 0.0
    a: t.float32 = 0.0


@final
@dataclass
class Float64(IdlStruct, typename=_typename('std_msgs/msg/Float64')):
    """std_msgs/msg/Float64."""

    data: t.float64 = 0.0








# --- geometry_msgs -----------------------------------------------------------

@final
@dataclass
class Point(IdlStruct, typename=_typename('geometry_msgs/msg/Point')):
    """geometry_msgs/msg/Point [m]."""

    x: t.float64 = 0.0
    y: t.float64 = 0.0
    z: t.float64 = 0.0


@final
@dataclass
class Vector3(IdlStruct, typename=_typename('geometry_msgs/msg/Vector3')):
    """geometry_msgs/msg/Vector3."""

    x: t.float64 = 0.0
    y: t.float64 = 0.0
    z: t.float64 = 0.0


@final
@dataclass
class Quaternion(IdlStruct, typename=_typename('geometry_msgs/msg/Quaternion')):
    """geometry_msgs/msg/Quaternion (x, y, z, w); the default is the identity."""

    x: t.float64 = 0.0
    y: t.float64 = 0.0
    z: t.float64 = 0.0
    w: t.float64 = 1.0


@final
@dataclass
class Pose(IdlStruct, typename=_typename('geometry_msgs/msg/Pose')):
    """geometry_msgs/msg/Pose."""

    position: Point = field(default_factory=Point)
    orientation: Quaternion = field(default_factory=Quaternion)


@final
@dataclass
class PoseStamped(IdlStruct, typename=_typename('geometry_msgs/msg/PoseStamped')):
    """geometry_msgs/msg/PoseStamped."""

    header: Header = field(default_factory=Header)
    pose: Pose = field(default_factory=Pose)


@final
@dataclass
class Wrench(IdlStruct, typename=_typename('geometry_msgs/msg/Wrench')):
    """geometry_msgs/msg/Wrench: force [N] and torque [N m]."""

    force: Vector3 = field(default_factory=Vector3)
    torque: Vector3 = field(default_factory=Vector3)


@final
@dataclass
class WrenchStamped(IdlStruct, typename=_typename('geometry_msgs/msg/WrenchStamped')):
    """geometry_msgs/msg/WrenchStamped."""

    header: Header = field(default_factory=Header)
    wrench: Wrench = field(default_factory=Wrench)


@final
@dataclass
class Transform(IdlStruct, typename=_typename('geometry_msgs/msg/Transform')):
    """geometry_msgs/msg/Transform: translation [m] and rotation of a child frame."""

    translation: Vector3 = field(default_factory=Vector3)
    rotation: Quaternion = field(default_factory=Quaternion)


@final
@dataclass
class TransformStamped(IdlStruct, typename=_typename('geometry_msgs/msg/TransformStamped')):
    """geometry_msgs/msg/TransformStamped: header.frame_id is the parent frame."""

    header: Header = field(default_factory=Header)
    child_frame_id: str = ''
    transform: Transform = field(default_factory=Transform)










# --- sensor_msgs -------------------------------------------------------------

@final
@dataclass
class CompressedImage(IdlStruct, typename=_typename('sensor_msgs/msg/CompressedImage')):
    """sensor_msgs/msg/CompressedImage."""

    header: Header = field(default_factory=Header)
    format: str = ''
    data: t.sequence[t.uint8] = field(default_factory=list)


@final
@dataclass
class PointField(IdlStruct, typename=_typename('sensor_msgs/msg/PointField')):
    """sensor_msgs/msg/PointField: one field of a PointCloud2 point."""

    INT8 = 1
    UINT8 = 2
    INT16 = 3
    UINT16 = 4
    INT32 = 5
    UINT32 = 6
    FLOAT32 = 7
    FLOAT64 = 8

    name: str = ''
    offset: t.uint32 = 0
    datatype: t.uint8 = 0
    count: t.uint32 = 0


@final
@dataclass
class PointCloud2(IdlStruct, typename=_typename('sensor_msgs/msg/PointCloud2')):
    """sensor_msgs/msg/PointCloud2; ``data`` is row_step * height bytes."""

    header: Header = field(default_factory=Header)
    height: t.uint32 = 0
    width: t.uint32 = 0
    fields: t.sequence[PointField] = field(default_factory=list)
    is_bigendian: bool = False
    point_step: t.uint32 = 0
    row_step: t.uint32 = 0
    data: t.sequence[t.uint8] = field(default_factory=list)
    is_dense: bool = False


@final
@dataclass
class Joy(IdlStruct, typename=_typename('sensor_msgs/msg/Joy')):
    """sensor_msgs/msg/Joy: axes and buttons of a joystick-like device."""

    header: Header = field(default_factory=Header)
    axes: t.sequence[t.float32] = field(default_factory=list)
    buttons: t.sequence[t.int32] = field(default_factory=list)


# --- shape_msgs --------------------------------------------------------------

@final
@dataclass
class MeshTriangle(IdlStruct, typename=_typename('shape_msgs/msg/MeshTriangle')):
    """shape_msgs/msg/MeshTriangle: three vertex indices."""

    vertex_indices: t.array[t.uint32, 3] = field(default_factory=lambda: [0, 0, 0])


@final
@dataclass
class Mesh(IdlStruct, typename=_typename('shape_msgs/msg/Mesh')):
    """shape_msgs/msg/Mesh: triangles and vertices [m]."""

    triangles: t.sequence[MeshTriangle] = field(default_factory=list)
    vertices: t.sequence[Point] = field(default_factory=list)


# --- visualization_msgs ------------------------------------------------------

@final
@dataclass
class UVCoordinate(IdlStruct, typename=_typename('visualization_msgs/msg/UVCoordinate')):
    """visualization_msgs/msg/UVCoordinate."""

    u: t.float32 = 0.0
    v: t.float32 = 0.0


@final
@dataclass
class MeshFile(IdlStruct, typename=_typename('visualization_msgs/msg/MeshFile')):
    """visualization_msgs/msg/MeshFile: an embedded mesh file."""

    filename: str = ''
    data: t.sequence[t.uint8] = field(default_factory=list)


@final
@dataclass
class Marker(IdlStruct, typename=_typename('visualization_msgs/msg/Marker')):
    """visualization_msgs/msg/Marker (Jazzy: with texture and mesh_file)."""

    ARROW = 0
    CUBE = 1
    SPHERE = 2
    CYLINDER = 3
    LINE_STRIP = 4
    LINE_LIST = 5
    CUBE_LIST = 6
    SPHERE_LIST = 7
    POINTS = 8
    TEXT_VIEW_FACING = 9
    MESH_RESOURCE = 10
    TRIANGLE_LIST = 11
    ARROW_STRIP = 12
    ADD = 0
    MODIFY = 0
    DELETE = 2
    DELETEALL = 3

    header: Header = field(default_factory=Header)
    ns: str = ''
    id: t.int32 = 0
    type: t.int32 = 0
    action: t.int32 = 0
    pose: Pose = field(default_factory=Pose)
    scale: Vector3 = field(default_factory=Vector3)
    color: ColorRGBA = field(default_factory=ColorRGBA)
    lifetime: Duration = field(default_factory=Duration)
    frame_locked: bool = False
    points: t.sequence[Point] = field(default_factory=list)
    colors: t.sequence[ColorRGBA] = field(default_factory=list)
    texture_resource: str = ''
    texture: CompressedImage = field(default_factory=CompressedImage)
    uv_coordinates: t.sequence[UVCoordinate] = field(default_factory=list)
    text: str = ''
    mesh_resource: str = ''
    mesh_file: MeshFile = field(default_factory=MeshFile)
    mesh_use_embedded_materials: bool = False


@final
@dataclass
class MarkerArray(IdlStruct, typename=_typename('visualization_msgs/msg/MarkerArray')):
    """visualization_msgs/msg/MarkerArray."""

    markers: t.sequence[Marker] = field(default_factory=list)


# --- tf2_msgs ----------------------------------------------------------------

@final
@dataclass
class TFMessage(IdlStruct, typename=_typename('tf2_msgs/msg/TFMessage')):
    """tf2_msgs/msg/TFMessage: the message of /tf and /tf_static."""

    transforms: t.sequence[TransformStamped] = field(default_factory=list)




# --- diagnostic_msgs ---------------------------------------------------------

@final
@dataclass
class KeyValue(IdlStruct, typename=_typename('diagnostic_msgs/msg/KeyValue')):
    """diagnostic_msgs/msg/KeyValue."""

    key: str = ''
    value: str = ''


@final
@dataclass
class DiagnosticStatus(IdlStruct, typename=_typename('diagnostic_msgs/msg/DiagnosticStatus')):
    """diagnostic_msgs/msg/DiagnosticStatus; ``level`` is a 1-byte ``bytes``."""

    OK = b'\x00'
    WARN = b'\x01'
    ERROR = b'\x02'
    STALE = b'\x03'

    level: t.byte = b'\x00'
    name: str = ''
    message: str = ''
    hardware_id: str = ''
    values: t.sequence[KeyValue] = field(default_factory=list)


@final
@dataclass
class DiagnosticArray(IdlStruct, typename=_typename('diagnostic_msgs/msg/DiagnosticArray')):
    """diagnostic_msgs/msg/DiagnosticArray."""

    header: Header = field(default_factory=Header)
    status: t.sequence[DiagnosticStatus] = field(default_factory=list)


# --- rmw_dds_common ----------------------------------------------------------

@final
@dataclass
class Gid(IdlStruct, typename=_typename('rmw_dds_common/msg/Gid')):
    """rmw_dds_common/msg/Gid: 16-byte DDS GUID of an entity (Jazzy)."""

    data: t.array[t.uint8, 16] = field(default_factory=lambda: [0] * 16)


@final
@dataclass
class NodeEntitiesInfo(IdlStruct, typename=_typename('rmw_dds_common/msg/NodeEntitiesInfo')):
    """rmw_dds_common/msg/NodeEntitiesInfo: one node and its endpoints."""

    node_namespace: t.bounded_str[256] = ''
    node_name: t.bounded_str[256] = ''
    reader_gid_seq: t.sequence[Gid] = field(default_factory=list)
    writer_gid_seq: t.sequence[Gid] = field(default_factory=list)


@final
@dataclass
class ParticipantEntitiesInfo(IdlStruct,
                              typename=_typename('rmw_dds_common/msg/ParticipantEntitiesInfo')):
    """rmw_dds_common/msg/ParticipantEntitiesInfo, published on ros_discovery_info."""

    gid: Gid = field(default_factory=Gid)
    node_entities_info_seq: t.sequence[NodeEntitiesInfo] = field(default_factory=list)





# --- deformable_haptics_interfaces (this repository's interface package) ----------

@final
@dataclass
class ContactModel(IdlStruct,
                   typename=_typename('deformable_haptics_interfaces/msg/ContactModel')):
    """deformable_haptics_interfaces/msg/ContactModel: the local contact model of one reply.

    Mirrors ``deformable_haptics_interfaces/msg/ContactModel.msg`` (the colcon-built
    interface package); see that file for each field's meaning and unit.
    """

    header: Header = field(default_factory=Header)
    sequence: t.uint64 = 0
    in_contact: bool = False
    tool_position: Point = field(default_factory=Point)
    proxy: Point = field(default_factory=Point)
    contact_point: Point = field(default_factory=Point)
    normal: Vector3 = field(default_factory=Vector3)
    tissue_stiffness_n_per_m: t.array[t.float64, 9] = field(default_factory=lambda: [0.0] * 9)
    coupling_stiffness_n_per_m: t.float64 = 0.0
    friction_static: t.float64 = 0.0
    friction_kinetic: t.float64 = 0.0
    sticking: bool = False


OUR_MESSAGE_TYPES: List[type] = [ContactModel]
"""Messages of this repository's own interface package (not in the Jazzy set)."""

ALL_MESSAGE_TYPES: List[type] = [
    Time, Duration,
    Header, ColorRGBA, Float64,
    Point, Vector3, Quaternion, Pose, PoseStamped, Wrench, WrenchStamped,
    Transform, TransformStamped,
    CompressedImage, PointField, PointCloud2, Joy,
    MeshTriangle, Mesh,
    UVCoordinate, MeshFile, Marker, MarkerArray, TFMessage,
    KeyValue, DiagnosticStatus, DiagnosticArray,
    Gid, NodeEntitiesInfo, ParticipantEntitiesInfo,
]
"""Every message class defined here, dependencies before dependents."""

for _cls in ALL_MESSAGE_TYPES + OUR_MESSAGE_TYPES:
    install_codec(_cls)
del _cls
