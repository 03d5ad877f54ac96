"""Haptic side of deformable_haptics: devices, the 1 kHz servo loop and its safety layer.

Nothing in this package imports ROS; the bridge node that puts it on the wire is
:mod:`deformable_haptics_ros.bridge_node`.
"""
from haptic_bridge.device import (
    DeviceError,
    DeviceFault,
    DeviceSample,
    HapticDevice,
    WorkspaceBox,
)

__all__ = [
    'DeviceError',
    'DeviceFault',
    'DeviceSample',
    'HapticDevice',
    'WorkspaceBox',
]
