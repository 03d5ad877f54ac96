"""ctypes binding of the OpenHaptics HD API (libHD.so) and the device built on it.

Types, constant values, units and the column-major transform follow
shared/docs/OPENHAPTICS.md (checked against the 3.00.66 headers):

* handles and enums are ``unsigned int``; ``HDSchedulerHandle`` is
  ``unsigned long`` (restype ``c_ulong``, or handles get truncated);
* ``HDErrorInfo`` is returned by value; ``hdGetError`` is drained (newest
  first) after every step and each error is reported by its HD name;
* positions are mm and velocities mm/s (converted to m, m/s here), forces N;
* ``HD_CURRENT_TRANSFORM`` is column-major: ``R(i, j) = T[4 * j + i]``;
* device frame (x right, y up, z toward the user) -> ``haptic_base`` through
  :mod:`haptic_bridge.frames` only.

The device is scheduler driven: the servo tick runs inside an
``hdScheduleAsynchronous`` callback (the HD servo thread, the only place
forces may be set), bracketed by ``hdBeginFrame`` / ``hdEndFrame``. Any HD
error seen in that callback stops force output: the force is set to zero in
a frame of its own, the callback returns ``HD_CALLBACK_DONE`` and the fault is
latched in :attr:`OpenHapticsDevice.fault`.
"""

from __future__ import annotations

import ctypes
import math
import threading
import time
from typing import Callable, Optional

import numpy as np

from deformable_haptics_common.validation import check_int
from haptic_bridge.device import (
    DeviceError,
    DeviceFault,
    DeviceSample,
    HapticDevice,
    NominalData,
    ServoTick,
    WorkspaceBox,
)
from haptic_bridge.frames import device_to_ros, ros_to_device, rotation_device_to_ros

__all__ = [
    'HD',
    'HD_ERROR_NAMES',
    'HDErrorInfo',
    'HDLibrary',
    'OpenHapticsDevice',
    'hd_error_name',
]


class HD:
    """HD constants (values from the OpenHaptics 3.00.66 headers)."""

    # errors
    SUCCESS = 0x0000
    INVALID_ENUM = 0x0100
    INVALID_VALUE = 0x0101
    INVALID_OPERATION = 0x0102
    INVALID_INPUT_TYPE = 0x0103
    BAD_HANDLE = 0x0104
    WARM_MOTORS = 0x0200
    EXCEEDED_MAX_FORCE = 0x0201
    EXCEEDED_MAX_FORCE_IMPULSE = 0x0202
    EXCEEDED_MAX_VELOCITY = 0x0203
    FORCE_ERROR = 0x0204
    DEVICE_FAULT = 0x0300
    DEVICE_ALREADY_INITIATED = 0x0301
    COMM_ERROR = 0x0302
    COMM_CONFIG_ERROR = 0x0303
    TIMER_ERROR = 0x0304
    ILLEGAL_BEGIN = 0x0400
    ILLEGAL_END = 0x0401
    FRAME_ERROR = 0x0402
    INVALID_PRIORITY = 0x0500
    SCHEDULER_FULL = 0x0501
    INVALID_LICENSE = 0x0600
    # state
    CURRENT_BUTTONS = 0x2000
    CURRENT_SAFETY_SWITCH = 0x2001
    CURRENT_INKWELL_SWITCH = 0x2002
    CURRENT_POSITION = 0x2050
    CURRENT_VELOCITY = 0x2051
    CURRENT_TRANSFORM = 0x2052
    CURRENT_ANGULAR_VELOCITY = 0x2053
    CURRENT_JACOBIAN = 0x2054
    CURRENT_JOINT_ANGLES = 0x2100
    CURRENT_GIMBAL_ANGLES = 0x2150
    LAST_OFFSET = 0x200
    # identity
    VERSION = 0x2500
    DEVICE_MODEL_TYPE = 0x2501
    DEVICE_DRIVER_VERSION = 0x2502
    DEVICE_VENDOR = 0x2503
    DEVICE_SERIAL_NUMBER = 0x2504
    DEVICE_FIRMWARE_VERSION = 0x2505
    MAX_WORKSPACE_DIMENSIONS = 0x2550
    USABLE_WORKSPACE_DIMENSIONS = 0x2551
    TABLETOP_OFFSET = 0x2552
    INPUT_DOF = 0x2553
    OUTPUT_DOF = 0x2554
    CALIBRATION_STYLE = 0x2555
    # forces
    UPDATE_RATE = 0x2600
    INSTANTANEOUS_UPDATE_RATE = 0x2601
    NOMINAL_MAX_STIFFNESS = 0x2602
    NOMINAL_MAX_FORCE = 0x2603
    NOMINAL_MAX_CONTINUOUS_FORCE = 0x2604
    MOTOR_TEMPERATURE = 0x2605
    SOFTWARE_VELOCITY_LIMIT = 0x2606
    SOFTWARE_FORCE_IMPULSE_LIMIT = 0x2607
    FORCE_RAMPING_RATE = 0x2608
    NOMINAL_MAX_DAMPING = 0x2609
    CURRENT_FORCE = 0x2700
    CURRENT_TORQUE = 0x2701
    CURRENT_JOINT_TORQUE = 0x2703
    CURRENT_GIMBAL_TORQUE = 0x2704
    LAST_FORCE = 0x2800
    # enable caps
    FORCE_OUTPUT = 0x4000
    MAX_FORCE_CLAMPING = 0x4001
    FORCE_RAMPING = 0x4002
    SOFTWARE_FORCE_LIMIT = 0x4003
    ONE_FRAME_LIMIT = 0x4004
    # misc
    CALLBACK_DONE = 0
    CALLBACK_CONTINUE = 1
    WAIT_CHECK_STATUS = 0
    WAIT_INFINITE = 1
    MAX_SCHEDULER_PRIORITY = 65535
    MIN_SCHEDULER_PRIORITY = 0
    DEFAULT_SCHEDULER_PRIORITY = 32767
    CALIBRATION_OK = 0x5000
    CALIBRATION_NEEDS_UPDATE = 0x5001
    CALIBRATION_NEEDS_MANUAL_INPUT = 0x5002
    CALIBRATION_ENCODER_RESET = 1 << 0
    CALIBRATION_AUTO = 1 << 1
    CALIBRATION_INKWELL = 1 << 2
    DEVICE_BUTTON_1 = 1
    DEVICE_BUTTON_2 = 2
    DEVICE_BUTTON_3 = 4
    DEVICE_BUTTON_4 = 8
    INVALID_HANDLE = 0xFFFFFFFF


_ERROR_CONSTANTS = (
    'SUCCESS',
    'INVALID_ENUM',
    'INVALID_VALUE',
    'INVALID_OPERATION',
    'INVALID_INPUT_TYPE',
    'BAD_HANDLE',
    'WARM_MOTORS',
    'EXCEEDED_MAX_FORCE',
    'EXCEEDED_MAX_FORCE_IMPULSE',
    'EXCEEDED_MAX_VELOCITY',
    'FORCE_ERROR',
    'DEVICE_FAULT',
    'DEVICE_ALREADY_INITIATED',
    'COMM_ERROR',
    'COMM_CONFIG_ERROR',
    'TIMER_ERROR',
    'ILLEGAL_BEGIN',
    'ILLEGAL_END',
    'FRAME_ERROR',
    'INVALID_PRIORITY',
    'SCHEDULER_FULL',
    'INVALID_LICENSE',
)

#: HDerror value -> 'HD_...' name, built from the constants above.
HD_ERROR_NAMES = {getattr(HD, n): 'HD_' + n for n in _ERROR_CONSTANTS}


def hd_error_name(code: int) -> str:
    """The HD name of an error code ('HD_UNKNOWN_ERROR_0x....' if not in the headers)."""
    return HD_ERROR_NAMES.get(int(code), f'HD_UNKNOWN_ERROR_0x{int(code):04X}')


class HDErrorInfo(ctypes.Structure):
    """``struct { HDerror errorCode; int internalErrorCode; HHD hHD; }`` (12 bytes)."""

    _fields_ = [
        ('errorCode', ctypes.c_uint),
        ('internalErrorCode', ctypes.c_int),
        ('hHD', ctypes.c_uint),
    ]


#: ``HDCallbackCode (*)(void *)``; plain C convention on x86-64 (stdcall is ignored there).
HDSchedulerCallback = ctypes.CFUNCTYPE(ctypes.c_uint, ctypes.c_void_p)

_c_double_p = ctypes.POINTER(ctypes.c_double)
_c_int_p = ctypes.POINTER(ctypes.c_int)
_c_ubyte_p = ctypes.POINTER(ctypes.c_ubyte)

# name: (restype, argtypes)
_PROTOTYPES = {
    'hdInitDevice': (ctypes.c_uint, [ctypes.c_char_p]),
    'hdMakeCurrentDevice': (None, [ctypes.c_uint]),
    'hdDisableDevice': (None, [ctypes.c_uint]),
    'hdGetCurrentDevice': (ctypes.c_uint, []),
    'hdBeginFrame': (None, [ctypes.c_uint]),
    'hdEndFrame': (None, [ctypes.c_uint]),
    'hdGetError': (HDErrorInfo, []),
    'hdGetErrorString': (ctypes.c_char_p, [ctypes.c_uint]),
    'hdEnable': (None, [ctypes.c_uint]),
    'hdDisable': (None, [ctypes.c_uint]),
    'hdIsEnabled': (ctypes.c_ubyte, [ctypes.c_uint]),
    'hdGetDoublev': (None, [ctypes.c_uint, _c_double_p]),
    'hdGetIntegerv': (None, [ctypes.c_uint, _c_int_p]),
    'hdGetBooleanv': (None, [ctypes.c_uint, _c_ubyte_p]),
    'hdGetString': (ctypes.c_char_p, [ctypes.c_uint]),
    'hdSetDoublev': (None, [ctypes.c_uint, _c_double_p]),
    'hdCheckCalibration': (ctypes.c_uint, []),
    'hdUpdateCalibration': (None, [ctypes.c_uint]),
    'hdStartScheduler': (None, []),
    'hdStopScheduler': (None, []),
    'hdScheduleAsynchronous': (
        ctypes.c_ulong,
        [HDSchedulerCallback, ctypes.c_void_p, ctypes.c_uint],
    ),
    'hdScheduleSynchronous': (None, [HDSchedulerCallback, ctypes.c_void_p, ctypes.c_uint]),
    'hdUnschedule': (None, [ctypes.c_ulong]),
    'hdWaitForCompletion': (ctypes.c_ubyte, [ctypes.c_ulong, ctypes.c_uint]),
    'hdGetSchedulerTimeStamp': (ctypes.c_double, []),
}


class HDLibrary:
    """libHD loaded with ctypes, every used function typed.

    Args:
        path: Path or soname of the library (e.g. ``'libHD.so'``).

    Raises:
        DeviceFault: The library cannot be loaded or lacks a symbol.
    """

    def __init__(self, path: str):
        try:
            self.cdll = ctypes.CDLL(path)
        except OSError as exc:
            raise DeviceFault(
                f'cannot load the OpenHaptics library {path!r} ({exc}); install OpenHaptics '
                'or set the library path parameter'
            ) from None
        for name, (restype, argtypes) in _PROTOTYPES.items():
            try:
                fn = getattr(self.cdll, name)
            except AttributeError:
                raise DeviceFault(f'{path!r} has no symbol {name}; is it libHD?') from None
            fn.restype = restype
            fn.argtypes = argtypes
            setattr(self, name, fn)
        self.path = path

    def drain_errors(self) -> list[DeviceError]:
        """Pop every pending HD error (newest first) as DeviceError records."""
        errors = []
        for _ in range(256):  # the stack is finite; never loop forever on a broken library
            info = self.hdGetError()
            if info.errorCode == HD.SUCCESS:
                break
            try:
                text = self.hdGetErrorString(info.errorCode)
                text = text.decode(errors='replace') if text else ''
            except Exception:  # noqa: BLE001 - the text is only informative
                text = ''
            errors.append(
                DeviceError(
                    code=int(info.errorCode),
                    name=hd_error_name(info.errorCode),
                    internal_code=int(info.internalErrorCode),
                    message=text,
                )
            )
        return errors


class OpenHapticsDevice(HapticDevice):
    """A Phantom/Touch-class device through OpenHaptics.

    Args:
        library_path: Path or soname of libHD.
        device_name: HD device name (e.g. ``'Default PHANToM'``); None for
            ``HD_DEFAULT_DEVICE``.
        servo_priority: Scheduler priority of the servo callback.
        clock: Time source for :attr:`DeviceSample.timestamp` when the
            scheduler time stamp is unavailable [s].
    """

    scheduler_driven = True

    def __init__(
        self,
        *,
        library_path: str = 'libHD.so',
        device_name: Optional[str] = None,
        servo_priority: int = HD.MAX_SCHEDULER_PRIORITY,
        clock: Callable[[], float] = time.monotonic,
    ):
        if not isinstance(library_path, str) or not library_path:
            raise ValueError('library_path must be a non-empty path or soname of libHD')
        if device_name is not None and not isinstance(device_name, str):
            raise TypeError('device_name must be a string or None')
        self.servo_priority = check_int(
            'servo_priority',
            servo_priority,
            lo=HD.MIN_SCHEDULER_PRIORITY,
            hi=HD.MAX_SCHEDULER_PRIORITY,
        )
        self.library_path = library_path
        self.device_name = device_name or None
        self._clock = clock
        self.lib: Optional[HDLibrary] = None
        self._handle: Optional[int] = None
        self._scheduler_started = False
        self._fault: Optional[DeviceFault] = None
        self._servo_cb = None  # keep the CFUNCTYPE alive while C may call it
        self._servo_handle: Optional[int] = None
        self._servo_tick: Optional[ServoTick] = None
        self._servo_stop = threading.Event()
        self._sync_cb = HDSchedulerCallback(self._sync_trampoline)
        self._sync_fn: Optional[Callable[[], None]] = None
        self._sync_exc: Optional[BaseException] = None
        # Preallocated buffers for the servo callback (no allocation in ctypes calls).
        self._pos = (ctypes.c_double * 3)()
        self._vel = (ctypes.c_double * 3)()
        self._xf = (ctypes.c_double * 16)()
        self._force = (ctypes.c_double * 3)()
        self._buttons = ctypes.c_int(0)
        self._pos_np = np.frombuffer(self._pos, dtype=np.float64)
        self._vel_np = np.frombuffer(self._vel, dtype=np.float64)
        self._xf_np = np.frombuffer(self._xf, dtype=np.float64)
        self._force_np = np.frombuffer(self._force, dtype=np.float64)
        self._zero_force = (ctypes.c_double * 3)(0.0, 0.0, 0.0)
        self.calibration_updated = False

    # The nominal data (HapticDevice.nominal) is read by start(). HD_NOMINAL_MAX_DAMPING
    # is what the passivity bound uses as the device damping: the HD API does not expose
    # the mechanism's own viscous damping, and the nominal max damping is the vendor's
    # figure for what the device dissipates stably (converted N s/mm -> N s/m).

    @property
    def fault(self) -> Optional[DeviceFault]:
        return self._fault

    @property
    def handle(self) -> Optional[int]:
        """The HHD, or None when closed."""
        return self._handle

    # --- helpers ---
    def _check(self, what: str, *, cleanup: bool = False) -> None:
        errors = self.lib.drain_errors()
        if errors:
            fault = DeviceFault(f'{what} failed', errors)
            if cleanup:
                self._shutdown()
            raise fault

    def _get_double(self, pname: int, count: int = 1) -> np.ndarray:
        buf = (ctypes.c_double * count)()
        self.lib.hdGetDoublev(pname, buf)
        return np.array(buf[:], dtype=float)

    # --- life cycle ---
    def start(self) -> None:
        """Open the device, read its nominal data, calibrate, enable forces, start the scheduler.

        Raises:
            DeviceFault: With the HD error names, if any step fails (the
                device is left closed).
        """
        if self._handle is not None:
            return
        self.lib = HDLibrary(self.library_path)
        lib = self.lib
        lib.drain_errors()  # leftovers from an earlier user of the library
        self._fault = None
        name = self.device_name.encode() if self.device_name else None
        handle = lib.hdInitDevice(name)
        errors = lib.drain_errors()
        if handle == HD.INVALID_HANDLE or errors:
            raise DeviceFault(
                f'hdInitDevice({self.device_name or "HD_DEFAULT_DEVICE"}) failed', errors
            )
        self._handle = int(handle)
        lib.hdMakeCurrentDevice(self._handle)
        self._check('hdMakeCurrentDevice', cleanup=True)

        model = lib.hdGetString(HD.DEVICE_MODEL_TYPE)
        max_force = float(self._get_double(HD.NOMINAL_MAX_FORCE)[0])
        max_cont = float(self._get_double(HD.NOMINAL_MAX_CONTINUOUS_FORCE)[0])
        damping = float(self._get_double(HD.NOMINAL_MAX_DAMPING)[0]) * 1e3  # N s/mm -> N s/m
        stiffness = float(self._get_double(HD.NOMINAL_MAX_STIFFNESS)[0]) * 1e3  # N/mm -> N/m
        ws = self._get_double(HD.MAX_WORKSPACE_DIMENSIONS, 6) * 1e-3  # mm -> m
        self._check('reading the nominal device data', cleanup=True)
        if not (math.isfinite(max_cont) and max_cont > 0.0 and math.isfinite(max_force)):
            self._shutdown()
            raise DeviceFault(
                f'device reports an unusable HD_NOMINAL_MAX_CONTINUOUS_FORCE ({max_cont} N)'
            )
        corners = device_to_ros(np.array([ws[:3], ws[3:]]))
        self._nominal = NominalData(
            model_name=model.decode(errors='replace') if model else 'unknown OpenHaptics device',
            max_force_n=max_force,
            max_continuous_force_n=max_cont,
            damping_ns_per_m=damping,
            max_stiffness_n_per_m=stiffness if stiffness > 0.0 else None,
            workspace=WorkspaceBox(corners.min(axis=0), corners.max(axis=0)),
        )

        status = lib.hdCheckCalibration()
        if status == HD.CALIBRATION_NEEDS_UPDATE:
            styles = ctypes.c_int(0)
            lib.hdGetIntegerv(HD.CALIBRATION_STYLE, ctypes.byref(styles))
            style = HD.CALIBRATION_AUTO
            for candidate in (
                HD.CALIBRATION_AUTO,
                HD.CALIBRATION_INKWELL,
                HD.CALIBRATION_ENCODER_RESET,
            ):
                if styles.value & candidate:
                    style = candidate
                    break
            lib.hdUpdateCalibration(style)
            self.calibration_updated = True
            self._check('hdUpdateCalibration', cleanup=True)
            status = lib.hdCheckCalibration()
        if status == HD.CALIBRATION_NEEDS_MANUAL_INPUT:
            self._shutdown()
            raise DeviceFault(
                'calibration needs manual input: put the stylus in the inkwell '
                '(or run the vendor calibration tool) and start again'
            )
        if status != HD.CALIBRATION_OK:
            self._shutdown()
            raise DeviceFault(
                f'calibration status 0x{status:04X} after update; expected HD_CALIBRATION_OK'
            )

        lib.hdEnable(HD.FORCE_OUTPUT)
        lib.hdEnable(HD.MAX_FORCE_CLAMPING)  # the device's own guard, behind ours
        self._check('hdEnable(HD_FORCE_OUTPUT)', cleanup=True)
        lib.hdStartScheduler()
        self._scheduler_started = True
        self._check('hdStartScheduler', cleanup=True)

    def stop(self) -> None:
        """Zero the force, unschedule, stop the scheduler, disable the device (idempotent)."""
        if self._handle is None:
            return
        self._shutdown()

    def _shutdown(self) -> None:
        lib = self.lib
        try:
            if self._servo_handle is not None:
                self.unschedule_servo()
            if self._scheduler_started:
                try:
                    self._run_sync(self._zero_force_frame)
                except DeviceFault:
                    pass
                lib.hdStopScheduler()
                self._scheduler_started = False
            lib.hdSetDoublev(HD.CURRENT_FORCE, self._zero_force)
            lib.hdDisable(HD.FORCE_OUTPUT)
            lib.hdDisableDevice(self._handle)
        finally:
            lib.drain_errors()
            self._handle = None

    # --- synchronous access (outside the servo callback) ---
    def _sync_trampoline(self, _data) -> int:
        try:
            self._sync_fn()
        except BaseException as exc:  # noqa: BLE001 - never let an exception cross into C
            self._sync_exc = exc
        return HD.CALLBACK_DONE

    def _run_sync(self, fn: Callable[[], None]) -> None:
        self._sync_fn = fn
        self._sync_exc = None
        self.lib.hdScheduleSynchronous(self._sync_cb, None, HD.DEFAULT_SCHEDULER_PRIORITY)
        self._sync_fn = None
        if self._sync_exc is not None:
            exc, self._sync_exc = self._sync_exc, None
            raise exc

    def _zero_force_frame(self) -> None:
        lib = self.lib
        lib.hdBeginFrame(self._handle)
        lib.hdSetDoublev(HD.CURRENT_FORCE, self._zero_force)
        lib.hdEndFrame(self._handle)

    def _read_state(self) -> DeviceSample:
        """Read the stylus (call inside a frame)."""
        lib = self.lib
        lib.hdGetDoublev(HD.CURRENT_POSITION, self._pos)
        lib.hdGetDoublev(HD.CURRENT_VELOCITY, self._vel)
        lib.hdGetDoublev(HD.CURRENT_TRANSFORM, self._xf)
        lib.hdGetIntegerv(HD.CURRENT_BUTTONS, ctypes.byref(self._buttons))
        # Column-major: R(i, j) = T[4 j + i], i.e. the transpose of the row-major reshape.
        r_dev = self._xf_np.reshape(4, 4)[:3, :3].T
        return DeviceSample(
            position=device_to_ros(self._pos_np) * 1e-3,
            velocity=device_to_ros(self._vel_np) * 1e-3,
            rotation=rotation_device_to_ros(r_dev),
            buttons=int(self._buttons.value),
            timestamp=float(lib.hdGetSchedulerTimeStamp()),
            user_force=None,
        )

    def _fail(self, what: str, errors) -> DeviceFault:
        """Latch a fault and zero the force (we are in the scheduler thread or a sync call)."""
        fault = DeviceFault(what, errors)
        if self._fault is None:
            self._fault = fault
        lib = self.lib
        lib.hdBeginFrame(self._handle)
        lib.hdSetDoublev(HD.CURRENT_FORCE, self._zero_force)
        lib.hdEndFrame(self._handle)
        lib.drain_errors()
        return fault

    def read(self) -> DeviceSample:
        """Read the stylus through a synchronous scheduler call (not for the servo path)."""
        self._require_open()
        if self._fault is not None:
            raise self._fault
        result = []

        def body():
            self.lib.hdBeginFrame(self._handle)
            sample = self._read_state()
            self.lib.hdEndFrame(self._handle)
            errors = self.lib.drain_errors()
            if errors:
                raise self._fail('reading the device', errors)
            result.append(sample)

        self._run_sync(body)
        if not result:
            raise DeviceFault('synchronous read did not run (is the scheduler running?)')
        return result[0]

    def write_force(self, force) -> None:
        """Set a force [N], shape (3,), haptic_base, through a synchronous scheduler call."""
        self._require_open()
        f = np.asarray(force, dtype=float).reshape(-1)
        if f.shape != (3,):
            raise ValueError(f'force must have shape (3,), got {np.shape(force)}')
        if self._fault is not None:
            raise self._fault

        def body():
            self._force_np[:] = ros_to_device(f)
            self.lib.hdBeginFrame(self._handle)
            self.lib.hdSetDoublev(HD.CURRENT_FORCE, self._force)
            self.lib.hdEndFrame(self._handle)
            errors = self.lib.drain_errors()
            if errors:
                raise self._fail('setting the force', errors)

        self._run_sync(body)

    def _require_open(self) -> None:
        if self._handle is None:
            raise RuntimeError('OpenHapticsDevice is not started; call start() first')

    # --- the servo callback ---
    def schedule_servo(self, tick: ServoTick) -> None:
        """Run ``tick`` in the HD servo thread every scheduler tick (see module doc)."""
        self._require_open()
        if self._servo_handle is not None:
            raise RuntimeError('a servo tick is already scheduled')
        self._servo_tick = tick
        self._servo_stop.clear()
        self._servo_cb = HDSchedulerCallback(self._servo_callback)
        handle = self.lib.hdScheduleAsynchronous(self._servo_cb, None, self.servo_priority)
        errors = self.lib.drain_errors()
        if errors or handle == 0:
            self._servo_cb = None
            raise DeviceFault('hdScheduleAsynchronous failed', errors)
        self._servo_handle = int(handle)

    def _servo_callback(self, _data) -> int:
        lib = self.lib
        h = self._handle
        try:
            if self._servo_stop.is_set() or self._fault is not None:
                self._zero_force_frame()
                return HD.CALLBACK_DONE
            lib.hdBeginFrame(h)
            sample = self._read_state()
            errors = lib.drain_errors()
            if errors:
                # Fault seen before any force is set this tick: end the frame at zero force.
                lib.hdSetDoublev(HD.CURRENT_FORCE, self._zero_force)
                lib.hdEndFrame(h)
                lib.drain_errors()
                self._fault = self._fault or DeviceFault('device fault in the servo loop', errors)
                return HD.CALLBACK_DONE
            try:
                force = self._servo_tick(sample)
                self._force_np[:] = ros_to_device(force)
            except BaseException as exc:  # noqa: BLE001 - the tick must not kill the HD thread
                lib.hdSetDoublev(HD.CURRENT_FORCE, self._zero_force)
                lib.hdEndFrame(h)
                lib.drain_errors()
                self._fault = self._fault or DeviceFault(f'servo tick raised {exc!r}')
                return HD.CALLBACK_DONE
            lib.hdSetDoublev(HD.CURRENT_FORCE, self._force)
            lib.hdEndFrame(h)
            errors = lib.drain_errors()
            if errors:
                self._fail('device fault in the servo loop', errors)
                return HD.CALLBACK_DONE
            return HD.CALLBACK_CONTINUE
        except BaseException as exc:  # noqa: BLE001
            try:
                self._fail(f'servo callback raised {exc!r}', [])
            except BaseException:  # noqa: BLE001
                pass
            return HD.CALLBACK_DONE

    def unschedule_servo(self) -> None:
        """Stop the servo callback (it zeroes the force on its way out) and wait for it."""
        handle = self._servo_handle
        if handle is None:
            return
        self._servo_stop.set()
        deadline = time.monotonic() + 0.5
        while time.monotonic() < deadline:
            if not self.lib.hdWaitForCompletion(handle, HD.WAIT_CHECK_STATUS):
                break
            time.sleep(0.002)
        self.lib.hdUnschedule(handle)
        self.lib.drain_errors()  # hdUnschedule of a finished callback may complain; harmless
        self._servo_handle = None
        self._servo_tick = None
        # The callback object may be freed only now that C no longer calls it.
        self._servo_cb = None
