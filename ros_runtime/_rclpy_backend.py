"""The rclpy backend: the seam's names mapped onto plain rclpy.

This is the only module of the project that imports rclpy.
"""
import rclpy
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException
from rclpy.exceptions import (InvalidParameterTypeException,  # noqa: F401 - re-exported
                              InvalidParameterValueException)
from rclpy.node import Node  # noqa: F401 - re-exported
from rclpy.parameter import Parameter  # noqa: F401 - re-exported
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy,
                       qos_profile_sensor_data)
from rclpy.time import Time  # noqa: F401 - re-exported
from rclpy.utilities import remove_ros_args  # noqa: F401 - re-exported
from rcl_interfaces.msg import FloatingPointRange, IntegerRange
from rcl_interfaces.msg import ParameterDescriptor as _ParameterDescriptorMsg
from rcl_interfaces.msg import SetParametersResult  # noqa: F401 - re-exported

__all__ = ['init', 'shutdown', 'try_shutdown', 'ok', 'Node', 'spin', 'spin_once',
           'QOS_DEFAULT', 'QOS_SENSOR_DATA', 'QOS_LATCHED', 'ParameterDescriptor', 'Parameter',
           'SetParametersResult', 'Time', 'Duration', 'remove_ros_args',
           'InvalidParameterValueException', 'InvalidParameterTypeException']

QOS_DEFAULT = QoSProfile(depth=10, history=HistoryPolicy.KEEP_LAST,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
QOS_SENSOR_DATA = qos_profile_sensor_data
QOS_LATCHED = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)


def init(args=None, **kwargs) -> None:
    """rclpy.init(args=args)."""
    rclpy.init(args=args, **kwargs)


def shutdown() -> None:
    """rclpy.shutdown()."""
    rclpy.shutdown()


def try_shutdown() -> None:
    """rclpy.try_shutdown()."""
    rclpy.try_shutdown()


def ok() -> bool:
    """rclpy.ok()."""
    return rclpy.ok()


def spin(node) -> None:
    """rclpy.spin(node); Ctrl-C and external shutdown (SIGTERM) return normally."""
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass


def spin_once(node, timeout_sec=None) -> None:
    """rclpy.spin_once(node, timeout_sec=...); Ctrl-C and shutdown return normally."""
    try:
        rclpy.spin_once(node, timeout_sec=timeout_sec)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass


def ParameterDescriptor(*, description: str = '', read_only: bool = False,  # noqa: N802
                        floating_point_range=None, integer_range=None,
                        additional_constraints: str = '', dynamic_typing: bool = False):
    """rcl_interfaces/msg/ParameterDescriptor from the seam's keyword arguments.

    Ranges are ``(lo, hi)`` or ``(lo, hi, step)``, inclusive.
    """
    descriptor = _ParameterDescriptorMsg(
        description=description, read_only=read_only,
        additional_constraints=additional_constraints, dynamic_typing=dynamic_typing)
    if floating_point_range is not None:
        lo, hi, *step = floating_point_range
        descriptor.floating_point_range = [FloatingPointRange(
            from_value=float(lo), to_value=float(hi), step=float(step[0]) if step else 0.0)]
    if integer_range is not None:
        lo, hi, *step = integer_range
        descriptor.integer_range = [IntegerRange(
            from_value=int(lo), to_value=int(hi), step=int(step[0]) if step else 0)]
    return descriptor
