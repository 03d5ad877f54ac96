"""The device interface every haptic device (mock or OpenHaptics) implements.

All quantities crossing this interface are SI and in the ROS frame
``haptic_base`` (x right, y away from the user, z up): positions [m],
velocities [m/s], forces [N]. Device-native units and frames stay inside the
binding (see :mod:`haptic_bridge.frames`).
"""

from __future__ import annotations

import abc
import dataclasses
from typing import Callable, Optional, Sequence

import numpy as np

__all__ = [
    'ButtonReport',
    'DeviceError',
    'DeviceFault',
    'DeviceSample',
    'HapticDevice',
    'NominalData',
    'ServoTick',
    'WorkspaceBox',
]


@dataclasses.dataclass(frozen=True)
class DeviceError:
    """One error record reported by a device.

    Attributes:
        code: Native error code (for OpenHaptics the ``HDerror`` value, e.g.
            0x0300); 0 for devices without native codes.
        name: Symbolic name, e.g. ``'HD_DEVICE_FAULT'``.
        internal_code: Vendor-internal error code (``HDErrorInfo.internalErrorCode``).
        message: Human-readable description.
    """

    code: int
    name: str
    internal_code: int = 0
    message: str = ''

    def __str__(self) -> str:
        text = f'{self.name} (0x{self.code:04X})'
        if self.internal_code:
            text += f' internal {self.internal_code}'
        if self.message:
            text += f': {self.message}'
        return text


class DeviceFault(RuntimeError):
    """Raised when a device cannot open or faults while running.

    Attributes:
        errors: The error records that explain the fault, newest first.
    """

    def __init__(self, message: str, errors: Sequence[DeviceError] = ()):
        self.errors = tuple(errors)
        if self.errors:
            message = f'{message}: ' + '; '.join(str(e) for e in self.errors)
        super().__init__(message)

    @property
    def error_names(self) -> tuple[str, ...]:
        """Symbolic names of the errors, newest first."""
        return tuple(e.name for e in self.errors)


@dataclasses.dataclass(frozen=True)
class WorkspaceBox:
    """Axis-aligned workspace box in the ``haptic_base`` frame.

    Attributes:
        minimum: Lower corner [m], shape (3,).
        maximum: Upper corner [m], shape (3,).
    """

    minimum: np.ndarray
    maximum: np.ndarray

    def __post_init__(self) -> None:
        lo = np.asarray(self.minimum, dtype=float).reshape(-1)
        hi = np.asarray(self.maximum, dtype=float).reshape(-1)
        if lo.shape != (3,) or hi.shape != (3,):
            raise ValueError('WorkspaceBox: minimum and maximum must have shape (3,)')
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise ValueError('WorkspaceBox: corners must be finite')
        if np.any(hi < lo):
            raise ValueError(f'WorkspaceBox: maximum {hi} is below minimum {lo} on some axis')
        object.__setattr__(self, 'minimum', lo)
        object.__setattr__(self, 'maximum', hi)

    def contains(self, position: np.ndarray) -> bool:
        """Whether ``position`` [m], shape (3,), lies inside the box (borders included)."""
        p = np.asarray(position, dtype=float)
        return bool(np.all(p >= self.minimum) and np.all(p <= self.maximum))


@dataclasses.dataclass(frozen=True)
class NominalData:
    """What a device says about itself: model and vendor limits, SI, ``haptic_base``.

    Attributes:
        model_name: Device model, e.g. ``'Touch'``.
        max_force_n: Peak force the device can exert [N].
        max_continuous_force_n: Force it can hold indefinitely [N], > 0; the safety clamp.
        damping_ns_per_m: Device damping used for the passivity bound [N s/m], >= 0.
        max_stiffness_n_per_m: Highest stiffness the vendor says it renders [N/m], or None.
        workspace: Reachable workspace [m].
    """

    model_name: str
    max_force_n: float
    max_continuous_force_n: float
    damping_ns_per_m: float
    max_stiffness_n_per_m: Optional[float]
    workspace: WorkspaceBox


@dataclasses.dataclass(frozen=True)
class DeviceSample:
    """One reading of the stylus, in the ``haptic_base`` frame.

    Attributes:
        position: Stylus tip position [m], shape (3,).
        velocity: Stylus tip velocity [m/s], shape (3,).
        rotation: Stylus orientation, rotation matrix mapping stylus axes to
            ``haptic_base``, shape (3, 3).
        buttons: Button bit mask (bit 0 = button 1).
        timestamp: Time of the reading on the device's clock [s].
        user_force: Force the user applies [N], shape (3,), for force-input
            mode; None when the device cannot tell (real devices).
    """

    position: np.ndarray
    velocity: np.ndarray
    rotation: np.ndarray
    buttons: int
    timestamp: float
    user_force: Optional[np.ndarray] = None


ServoTick = Callable[[DeviceSample], np.ndarray]
"""A servo-loop step: device sample in, force command [N], shape (3,), out."""


class ButtonReport:
    """When to report the stylus buttons: at once when they change, else at a rate.

    Args:
        count: Buttons reported (Phantom / Touch class devices have two).
    """

    def __init__(self, count: int = 2):
        self.count = int(count)
        self._last: Optional[int] = None
        self._last_s = -float('inf')

    def due(self, buttons: int, now_s: float, rate_hz: float) -> Optional[list]:
        """The button states (0/1, button 1 first) to report now, or None.

        Args:
            buttons: Button bit mask (bit 0 = button 1).
            now_s: Monotonic time [s].
            rate_hz: Report rate while nothing changes [Hz].
        """
        if buttons == self._last and now_s - self._last_s < 1.0 / rate_hz:
            return None
        self._last, self._last_s = buttons, now_s
        return [int((buttons >> i) & 1) for i in range(self.count)]


class HapticDevice(abc.ABC):
    """A haptic device as the servo loop sees it.

    Life cycle: construct, :meth:`start` (opens the device, reads its nominal
    limits), then either the caller polls :meth:`read` / :meth:`write_force`
    at the servo rate (``scheduler_driven`` False, e.g. the mock), or the
    device's own scheduler calls a tick installed with :meth:`schedule_servo`
    (``scheduler_driven`` True, e.g. OpenHaptics, whose servo thread is the
    only place forces may be set). :meth:`stop` leaves the device at zero force.

    The nominal limits (:class:`NominalData`) are valid after :meth:`start`.
    """

    #: True when the device's own scheduler drives the servo tick.
    scheduler_driven: bool = False

    #: Set by the device: in its constructor (mock) or by :meth:`start` (OpenHaptics).
    _nominal: Optional[NominalData] = None

    @property
    def nominal(self) -> NominalData:
        """The nominal data (raises RuntimeError before the device has read it)."""
        if self._nominal is None:
            raise RuntimeError(
                f'{type(self).__name__}: the nominal data is read at start(); '
                'start the device first'
            )
        return self._nominal

    @property
    def model_name(self) -> str:
        """Device model, e.g. ``'Touch'``."""
        return self.nominal.model_name

    @property
    def nominal_max_force_n(self) -> float:
        """Peak force the device can exert [N]."""
        return self.nominal.max_force_n

    @property
    def nominal_max_continuous_force_n(self) -> float:
        """Force the device can hold indefinitely [N]; the safety clamp."""
        return self.nominal.max_continuous_force_n

    @property
    def device_damping_ns_per_m(self) -> float:
        """Device damping used for the passivity bound [N s/m]."""
        return self.nominal.damping_ns_per_m

    @property
    def nominal_max_stiffness_n_per_m(self) -> Optional[float]:
        """Highest stiffness the vendor says the device renders [N/m], or None."""
        return self.nominal.max_stiffness_n_per_m

    @property
    def workspace(self) -> WorkspaceBox:
        """Reachable workspace in ``haptic_base`` [m]."""
        return self.nominal.workspace

    @property
    def servo_period_s(self) -> float:
        """Servo period [s] (1 ms for every supported device)."""
        return 1e-3

    @abc.abstractmethod
    def start(self) -> None:
        """Open the device. Raises DeviceFault with the reason if it cannot."""

    @abc.abstractmethod
    def stop(self) -> None:
        """Zero the force and close the device. Safe to call twice."""

    @abc.abstractmethod
    def read(self) -> DeviceSample:
        """Read the current stylus state. Raises DeviceFault on a device fault."""

    @abc.abstractmethod
    def write_force(self, force: np.ndarray) -> None:
        """Command a force [N], shape (3,), in ``haptic_base``.

        Raises DeviceFault on a device fault (the device is then at zero force).
        """

    @property
    def fault(self) -> Optional[DeviceFault]:
        """The latched fault, if the device faulted (None otherwise)."""
        return None

    def on_first_reply(self) -> None:
        """The first simulator reply reached the servo loop (a hook for scripted devices)."""

    def schedule_servo(self, tick: ServoTick) -> None:
        """Install ``tick`` to be called by the device's scheduler each servo period.

        Only for ``scheduler_driven`` devices. A tick that raises, or a device
        fault, stops force output and latches :attr:`fault`.
        """
        raise NotImplementedError(f'{type(self).__name__} is polled; call read()/write_force()')

    def unschedule_servo(self) -> None:
        """Remove the tick installed by :meth:`schedule_servo` (force left at zero)."""
        raise NotImplementedError(f'{type(self).__name__} is polled; call read()/write_force()')

    def __enter__(self) -> 'HapticDevice':
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
