"""Haptic side of deformable_haptics: devices, the 1 kHz servo loop and its safety layer.

Its one job: read a haptic device every millisecond and write it a force that is
safe to feel. Modules, from the device up:

- :mod:`~haptic_bridge.device` (the device interface, its nominal data, samples,
  faults), :mod:`~haptic_bridge.frames` (device frame <-> ``haptic_base``),
  :mod:`~haptic_bridge.mock` and :mod:`~haptic_bridge.openhaptics` (the two devices),
  :mod:`~haptic_bridge.factory` (a picklable spec that opens one);
- :mod:`~haptic_bridge.coupling` (passivity clamp of the coupling gains),
  :mod:`~haptic_bridge.safety` (the force filter) with :mod:`~haptic_bridge.passivity`
  (the bound on the energy and the force reversals any proxy stream can inject),
  :mod:`~haptic_bridge.servo_core` (one tick, pure);
- :mod:`~haptic_bridge.replies` (which simulator replies a bridge renders: only those
  to its own poses; who else answers);
- :mod:`~haptic_bridge.shared` (the lock-free exchange), :mod:`~haptic_bridge.servo_loop`
  (the ticking loop), :mod:`~haptic_bridge.servo_runners` (in a thread or a process).

Nothing in this package imports ROS; the bridge node that puts it on the wire is
:mod:`deformable_haptics_ros.bridge_node`.
"""

from haptic_bridge.coupling import CouplingGains, clamp_coupling
from haptic_bridge.device import (
    DeviceError,
    DeviceFault,
    DeviceSample,
    HapticDevice,
    NominalData,
    WorkspaceBox,
)
from haptic_bridge.factory import DeviceKind, DeviceSpec, open_device
from haptic_bridge.mock import MockDevice, Scenario, ScenarioConfig
from haptic_bridge.safety import ForceSafety, SafetyConfig, SafetyStatus
from haptic_bridge.servo_core import ServoConfig, ServoCore
from haptic_bridge.servo_loop import ServoLoop, ServoOutput, interval_stats
from haptic_bridge.servo_runners import (
    ServoMode,
    ServoProcess,
    ServoRunner,
    ServoThread,
    make_runner,
)
from haptic_bridge.shared import ServoShared, ServoState

__all__ = [
    'CouplingGains',
    'DeviceError',
    'DeviceFault',
    'DeviceKind',
    'DeviceSample',
    'DeviceSpec',
    'ForceSafety',
    'HapticDevice',
    'MockDevice',
    'NominalData',
    'SafetyConfig',
    'SafetyStatus',
    'Scenario',
    'ScenarioConfig',
    'ServoConfig',
    'ServoCore',
    'ServoLoop',
    'ServoMode',
    'ServoOutput',
    'ServoProcess',
    'ServoRunner',
    'ServoShared',
    'ServoState',
    'ServoThread',
    'WorkspaceBox',
    'clamp_coupling',
    'interval_stats',
    'make_runner',
    'open_device',
]
