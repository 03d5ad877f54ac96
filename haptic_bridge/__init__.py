"""Haptic side of deformable_haptics: devices, the 1 kHz servo loop and its safety layer.

Nothing in this package imports ROS except :mod:`haptic_bridge.node`, which goes
through the ``ros_runtime`` seam.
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
