"""Which device to open, as a picklable spec (so a servo process can open it)."""

from __future__ import annotations

import dataclasses
import enum
import time
from typing import Callable, Optional

from haptic_bridge.device import HapticDevice
from haptic_bridge.mock import MockDevice, ScenarioConfig

__all__ = ['DeviceKind', 'DeviceSpec', 'open_device']


class DeviceKind(enum.Enum):
    """Device back ends."""

    MOCK = 'mock'
    OPENHAPTICS = 'openhaptics'

    @classmethod
    def parse(cls, value) -> 'DeviceKind':
        """Accept a DeviceKind or its name; raise ValueError listing the choices."""
        if isinstance(value, cls):
            return value
        try:
            return cls(str(value).strip().lower())
        except ValueError:
            raise ValueError(
                f'device must be one of {", ".join(k.value for k in cls)}, got {value!r}'
            ) from None


@dataclasses.dataclass(frozen=True)
class DeviceSpec:
    """Everything needed to construct a device.

    Attributes:
        kind: Back end.
        scenario: Mock motion.
        mock_fault_after_s: Mock: inject HD_DEVICE_FAULT after this time [s].
        library_path: OpenHaptics: path or soname of libHD.
        device_name: OpenHaptics: device name ('' = HD_DEFAULT_DEVICE).
    """

    kind: DeviceKind = DeviceKind.MOCK
    scenario: ScenarioConfig = dataclasses.field(default_factory=ScenarioConfig)
    mock_fault_after_s: Optional[float] = None
    library_path: str = 'libHD.so'
    device_name: str = ''

    def __post_init__(self) -> None:
        object.__setattr__(self, 'kind', DeviceKind.parse(self.kind))
        if not isinstance(self.scenario, ScenarioConfig):
            raise TypeError('scenario must be a ScenarioConfig')


def open_device(spec: DeviceSpec, *, clock: Callable[[], float] = time.monotonic) -> HapticDevice:
    """Construct (not start) the device a spec names.

    Args:
        spec: The device spec.
        clock: Mock clock [s].

    Returns:
        The device; call ``start()`` to open it.
    """
    if spec.kind is DeviceKind.MOCK:
        return MockDevice(spec.scenario, clock=clock, fault_after_s=spec.mock_fault_after_s)
    from haptic_bridge.openhaptics import OpenHapticsDevice

    return OpenHapticsDevice(library_path=spec.library_path, device_name=spec.device_name or None)
