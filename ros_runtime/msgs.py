"""Message classes for node code, identical names under both backends.

Under rclpy these are the ROS 2 packages' own classes; otherwise the Cyclone
DDS IdlStructs of :mod:`ros_runtime._idl_msgs` (same fields, same wire bytes).
Construct and fill them the same way in both cases::

    from ros_runtime.msgs import WrenchStamped
    msg = WrenchStamped()
    msg.header.frame_id = 'haptic_base'
    msg.header.stamp = node.get_clock().now().to_msg()
    msg.wrench.force.x = 0.5  # [N]

Portable value types: lists (or ``bytes`` for ``uint8[]``) for sequences,
``bytes`` of length 1 for ``byte`` fields such as
``DiagnosticStatus.level`` (use the class constants ``DiagnosticStatus.WARN``).

The set is what the nodes, the demo and the benchmarks use, with the types
those messages nest (``Marker`` holds a ``CompressedImage`` and a
``MeshFile``), and the ``rmw_dds_common`` types of ``ros_discovery_info``.

``ContactModel`` is this repository's own message
(``deformable_haptics_interfaces/msg/ContactModel``): on the Cyclone path our IdlStruct;
under rclpy the class of the colcon-built interface package when it is sourced
(``colcon build --base-paths deformable_haptics_interfaces``, then source its
``install/setup.bash``), else None (a node then leaves its topic out and says so).
"""
from ros_runtime import backend as _backend

__all__ = [
    'Time', 'Duration', 'Header', 'ColorRGBA', 'Float64',
    'Point', 'Vector3', 'Quaternion', 'Pose', 'PoseStamped', 'Wrench', 'WrenchStamped',
    'Transform', 'TransformStamped', 'TFMessage', 'MarkerArray',
    'CompressedImage', 'PointField', 'PointCloud2', 'Joy', 'MeshTriangle', 'Mesh',
    'UVCoordinate', 'MeshFile', 'Marker',
    'KeyValue', 'DiagnosticStatus', 'DiagnosticArray',
    'Gid', 'NodeEntitiesInfo', 'ParticipantEntitiesInfo', 'ContactModel',
]

if _backend() == 'rclpy':
    from builtin_interfaces.msg import Duration, Time  # noqa: F401
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue  # noqa: F401
    from geometry_msgs.msg import (Point, Pose, PoseStamped, Quaternion,  # noqa: F401
                                   Transform, TransformStamped, Vector3, Wrench,
                                   WrenchStamped)
    from sensor_msgs.msg import CompressedImage, Joy, PointCloud2, PointField  # noqa: F401
    from shape_msgs.msg import Mesh, MeshTriangle  # noqa: F401
    from std_msgs.msg import ColorRGBA, Float64, Header  # noqa: F401
    from tf2_msgs.msg import TFMessage  # noqa: F401
    from visualization_msgs.msg import Marker, MarkerArray, MeshFile, UVCoordinate  # noqa: F401
    try:
        from rmw_dds_common.msg import Gid, NodeEntitiesInfo, ParticipantEntitiesInfo  # noqa
    except ImportError:  # only needed by the Cyclone backend
        from ros_runtime._idl_msgs import Gid, NodeEntitiesInfo, ParticipantEntitiesInfo  # noqa
    try:
        from deformable_haptics_interfaces.msg import ContactModel  # noqa: F401
    except ImportError:  # the interface package is not built and sourced
        ContactModel = None
else:
    from ros_runtime._idl_msgs import (  # noqa: F401
        ColorRGBA, CompressedImage, ContactModel, DiagnosticArray, DiagnosticStatus, Duration,
        Float64, Gid, Header, Joy, KeyValue, Marker, MarkerArray, Mesh, MeshFile, MeshTriangle,
        NodeEntitiesInfo, ParticipantEntitiesInfo, Point, PointCloud2, PointField, Pose,
        PoseStamped, Quaternion, TFMessage, Time, Transform, TransformStamped, UVCoordinate,
        Vector3, Wrench, WrenchStamped)
