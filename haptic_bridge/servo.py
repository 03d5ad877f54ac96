"""The 1 kHz servo loop: device -> virtual coupling (+ feed-forward) -> safety -> device.

Layers, from pure to threaded:

* :class:`ServoCore` - one tick as a pure function of (sample, inputs, now);
  owns the clamped coupling gains and the :class:`~haptic_bridge.safety.ForceSafety`.
* :class:`ServoLoop` - a device, a core and a :class:`~haptic_bridge.shared.ServoShared`
  exchange; :meth:`ServoLoop.tick` is one full tick (tests call it with an
  injected clock), :meth:`ServoLoop.run` is the real-time loop: its own
  deadline timer for polled devices (the mock), the device scheduler's
  callback for scheduler-driven devices (OpenHaptics).
* Runners with one interface, :class:`ServoRunner`: :class:`ServoProcess`
  (the loop in its own OS process, no DDS there; the default, because a
  Python thread next to DDS work misses ticks, see benchmarks/servo_loop.py)
  and :class:`ServoThread` (same process; for tests and comparison).
"""
from __future__ import annotations

import abc
import dataclasses
import gc
import math
import multiprocessing
import numbers
import os
import signal
import threading
import time
import traceback
from typing import Any, Callable, Optional

import numpy as np

from haptic_bridge.coupling import CouplingGains, clamp_coupling
from haptic_bridge.device import DeviceFault, DeviceSample, HapticDevice
from haptic_bridge.factory import DeviceSpec, open_device
from haptic_bridge.safety import ForceSafety, SafetyConfig
from haptic_bridge.shared import PROXY_SLOTS, OutputSlot, ServoShared, ServoState, SettingSlot

__all__ = [
    'ServoConfig',
    'ServoCore',
    'ServoLoop',
    'ServoOutput',
    'ServoProcess',
    'ServoRunner',
    'ServoThread',
    'interval_stats',
]

GAP_THRESHOLD_S = 5e-3


def _real(name, value, lo, hi) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f'{name} must be a real number, got {type(value).__name__}')
    v = float(value)
    if not (math.isfinite(v) and lo <= v <= hi):
        raise ValueError(f'{name} must be in [{lo}, {hi}], got {value}')
    return v


@dataclasses.dataclass(frozen=True)
class ServoConfig:
    """Servo-loop settings (the safety ranges are enforced by SafetyConfig).

    Attributes:
        stiffness_n_per_m: Requested coupling stiffness k [N/m], >= 0.
        damping_ns_per_m: Requested coupling damping b [N s/m].
        feedforward_gain: Fraction of the simulator's feedback force added, [0, 1].
        input_timeout_s: Input age that counts as stale [s].
        ramp_time_s: Ramp-in / ramp-out time [s].
        slew_rate_n_per_s: Force slew limit [N/s].
        max_force_n: Extra force clamp [N]; the clamp is
            ``min(max_force_n, device nominal continuous force)``; None or 0:
            the device's value.
        passivity_margin: Fraction of the device damping the coupling may use, (0, 1).
        realtime_priority: SCHED_FIFO priority for the servo thread (1..99), 0 = leave it.
        force_record_path: Mock only: write the recorded forces here as CSV at stop.
    """

    stiffness_n_per_m: float = 200.0
    damping_ns_per_m: float = 0.5
    feedforward_gain: float = 0.0
    input_timeout_s: float = 0.05
    ramp_time_s: float = 0.2
    slew_rate_n_per_s: float = 200.0
    max_force_n: Optional[float] = None
    passivity_margin: float = 0.9
    realtime_priority: int = 0
    force_record_path: str = ''

    def __post_init__(self) -> None:
        object.__setattr__(self, 'stiffness_n_per_m', _real('stiffness_n_per_m', self.stiffness_n_per_m, 0.0, 1e5))
        object.__setattr__(self, 'damping_ns_per_m', _real('damping_ns_per_m', self.damping_ns_per_m, -1e3, 1e3))
        object.__setattr__(self, 'feedforward_gain', _real('feedforward_gain', self.feedforward_gain, 0.0, 1.0))
        if self.max_force_n is not None:
            v = _real('max_force_n', self.max_force_n, 0.0, 1e3)
            object.__setattr__(self, 'max_force_n', v if v > 0.0 else None)
        rp = self.realtime_priority
        if isinstance(rp, bool) or not isinstance(rp, numbers.Integral) or not 0 <= rp <= 99:
            raise ValueError(f'realtime_priority must be an integer in [0, 99], got {rp!r}')
        # Validate the safety ranges now, with a placeholder clamp.
        SafetyConfig(max_force_n=1.0, input_timeout_s=self.input_timeout_s, ramp_time_s=self.ramp_time_s,
                     slew_rate_n_per_s=self.slew_rate_n_per_s)

    def live_settings(self) -> np.ndarray:
        """The settings a running loop takes over, as the settings block's slots.

        Returns:
            Shape (SettingSlot.COUNT,), float64 (max_force_n None is 0).
        """
        v = np.zeros(SettingSlot.COUNT)
        v[SettingSlot.STIFFNESS] = self.stiffness_n_per_m
        v[SettingSlot.DAMPING] = self.damping_ns_per_m
        v[SettingSlot.FEEDFORWARD_GAIN] = self.feedforward_gain
        v[SettingSlot.PASSIVITY_MARGIN] = self.passivity_margin
        v[SettingSlot.MAX_FORCE] = self.max_force_n or 0.0
        v[SettingSlot.INPUT_TIMEOUT] = self.input_timeout_s
        v[SettingSlot.RAMP_TIME] = self.ramp_time_s
        v[SettingSlot.SLEW_RATE] = self.slew_rate_n_per_s
        return v

    def with_live_settings(self, values: np.ndarray) -> 'ServoConfig':
        """A copy with the live settings from a settings block, validated.

        Args:
            values: Shape (SettingSlot.COUNT,), as :meth:`live_settings` writes.

        Raises:
            ValueError, TypeError: A value outside its range.
        """
        S = SettingSlot
        return dataclasses.replace(
            self, stiffness_n_per_m=float(values[S.STIFFNESS]), damping_ns_per_m=float(values[S.DAMPING]),
            feedforward_gain=float(values[S.FEEDFORWARD_GAIN]),
            passivity_margin=float(values[S.PASSIVITY_MARGIN]), max_force_n=float(values[S.MAX_FORCE]),
            input_timeout_s=float(values[S.INPUT_TIMEOUT]), ramp_time_s=float(values[S.RAMP_TIME]),
            slew_rate_n_per_s=float(values[S.SLEW_RATE]))


class ServoCore:
    """One servo tick, pure: no clocks, threads or I/O.

    Args:
        config: Servo settings.
        max_continuous_force_n: Device nominal continuous force [N].
        device_damping_ns_per_m: Device damping [N s/m] for the passivity bound.
        period_s: Servo period [s].
        max_stiffness_n_per_m: Device nominal max stiffness [N/m] or None.
    """

    def __init__(self, config: ServoConfig, *, max_continuous_force_n: float,
                 device_damping_ns_per_m: float, period_s: float = 1e-3,
                 max_stiffness_n_per_m: Optional[float] = None):
        self.period_s = float(period_s)
        self._device = dict(max_continuous_force_n=float(max_continuous_force_n),
                            device_damping_ns_per_m=device_damping_ns_per_m, period_s=self.period_s,
                            max_stiffness_n_per_m=max_stiffness_n_per_m)
        self.config = config
        self.gains, safety_config = self.resolve(config, **self._device)
        self.safety = ForceSafety(safety_config)
        self._k = self.gains.stiffness_n_per_m
        self._b = self.gains.damping_ns_per_m
        self._ff = config.feedforward_gain

    @staticmethod
    def resolve(config: ServoConfig, *, max_continuous_force_n: float, device_damping_ns_per_m: float,
                period_s: float, max_stiffness_n_per_m: Optional[float]) -> tuple[CouplingGains, SafetyConfig]:
        """The gains and safety settings a core renders for ``config`` on a device (pure).

        Args:
            config: Servo settings.
            max_continuous_force_n: Device nominal continuous force [N].
            device_damping_ns_per_m: Device damping [N s/m].
            period_s: Servo period [s].
            max_stiffness_n_per_m: Device nominal max stiffness [N/m] or None.

        Returns:
            The coupling gains clamped to the passivity bound (with the reason)
            and the safety settings with the force clamp.

        Raises:
            ValueError, TypeError: A value the coupling or safety layer refuses.
        """
        gains = clamp_coupling(
            stiffness_n_per_m=config.stiffness_n_per_m, damping_ns_per_m=config.damping_ns_per_m,
            device_damping_ns_per_m=device_damping_ns_per_m, period_s=period_s,
            margin=config.passivity_margin, max_stiffness_n_per_m=max_stiffness_n_per_m)
        clamp = float(max_continuous_force_n)
        if config.max_force_n is not None:
            clamp = min(clamp, config.max_force_n)
        safety = SafetyConfig(max_force_n=clamp, input_timeout_s=config.input_timeout_s,
                              ramp_time_s=config.ramp_time_s, slew_rate_n_per_s=config.slew_rate_n_per_s,
                              period_s=period_s)
        return gains, safety

    def reconfigure(self, config: ServoConfig) -> CouplingGains:
        """Take over new settings at run time (gains, feed-forward, clamp, timeout, ramp, slew).

        The safety layer keeps its ramp gain and last output, so a change is
        felt through the slew limit, never as a step.

        Returns:
            The gains now rendered.

        Raises:
            ValueError, TypeError: A value refused; the core keeps its settings.
        """
        gains, safety_config = self.resolve(config, **self._device)
        self.safety.reconfigure(safety_config)
        self.config = config
        self.gains = gains
        self._k = gains.stiffness_n_per_m
        self._b = gains.damping_ns_per_m
        self._ff = config.feedforward_gain
        return gains

    @classmethod
    def for_device(cls, config: ServoConfig, device: HapticDevice) -> 'ServoCore':
        """Build a core from a started device's nominal data."""
        return cls(config, max_continuous_force_n=device.nominal_max_continuous_force_n,
                   device_damping_ns_per_m=device.device_damping_ns_per_m,
                   period_s=device.servo_period_s,
                   max_stiffness_n_per_m=device.nominal_max_stiffness_n_per_m)

    @property
    def force_clamp_n(self) -> float:
        """The safety clamp in use [N]."""
        return self.safety.config.max_force_n

    def step(self, sample: DeviceSample, *, now: float, proxy: Optional[np.ndarray] = None,
             feedback: Optional[np.ndarray] = None) -> np.ndarray:
        """Compute the safe force for one tick.

        Args:
            sample: The device reading.
            now: Current time [s] (same clock as the input receipt times).
            proxy: ``(x, y, z [m], receipt time [s][, free space])``, shape
                (4,) or (5,), or None if none has arrived. A free-space flag
                > 0.5 means the simulator reports no contact: the spring term
                is left out (so the stylus does not drag the delayed proxy
                through free space); staleness still counts.
            feedback: ``(fx, fy, fz [N], receipt time [s])``, shape (4,), or None.

        Returns:
            Force [N], shape (3,), to write to the device.
        """
        # Inputs that are required: the proxy always; the feedback only when fed forward.
        if proxy is None:
            last_input = None
            spring = np.zeros(3)
        else:
            last_input = float(proxy[3])
            if proxy.shape[0] > 4 and proxy[4] > 0.5:
                spring = np.zeros(3)
            else:
                spring = self._k * (proxy[:3] - sample.position)
        cmd = spring - self._b * sample.velocity
        if self._ff > 0.0:
            if feedback is None:
                last_input = None
            else:
                cmd = cmd + self._ff * feedback[:3]
                if last_input is not None:
                    last_input = min(last_input, float(feedback[3]))
        return self.safety.filter(cmd, now, last_input)


@dataclasses.dataclass(frozen=True)
class ServoOutput:
    """Latest device sample and servo status, as read from the exchange.

    Attributes:
        sample: The device sample of the latest tick.
        force: Force written that tick [N], shape (3,).
        tick_time: Monotonic time of the tick [s].
        tick_count: Ticks so far.
        missed_ticks: Periods without a tick.
        gaps_over_5ms: Tick intervals longer than 5 ms.
        max_interval_s: Longest tick interval [s].
        stale: Inputs were stale that tick.
        clamp_active: The clamp acted that tick.
        slew_active: The slew limit acted that tick.
        gain: Ramp gain.
        faulted: A device fault stopped the output.
        peak_force_n: Largest |force| so far [N].
        clamp_count: Ticks with the clamp acting.
        stale_count: Ticks with stale inputs.
        nonfinite_count: Ticks zeroed for a NaN/inf command.
        stiffness_n_per_m: Coupling stiffness rendered [N/m] (after the passivity clamp).
        damping_ns_per_m: Coupling damping rendered [N s/m].
        force_clamp_n: Force clamp in use [N].
        settings_version: Version of the live settings the loop runs with (0: start-up).
    """

    sample: DeviceSample
    force: np.ndarray
    tick_time: float
    tick_count: int
    missed_ticks: int
    gaps_over_5ms: int
    max_interval_s: float
    stale: bool
    clamp_active: bool
    slew_active: bool
    gain: float
    faulted: bool
    peak_force_n: float
    clamp_count: int
    stale_count: int
    nonfinite_count: int
    stiffness_n_per_m: float
    damping_ns_per_m: float
    force_clamp_n: float
    settings_version: int

    @classmethod
    def from_slots(cls, v: np.ndarray) -> 'ServoOutput':
        """Decode an output block snapshot, shape (OutputSlot.COUNT,)."""
        S = OutputSlot
        uf = v[S.USER_FORCE:S.USER_FORCE + 3]
        sample = DeviceSample(
            position=v[S.POS:S.POS + 3].copy(), velocity=v[S.VEL:S.VEL + 3].copy(),
            rotation=v[S.ROT:S.ROT + 9].reshape(3, 3).copy(), buttons=int(v[S.BUTTONS]),
            timestamp=float(v[S.DEVICE_TIME]),
            user_force=None if np.isnan(uf[0]) else uf.copy())
        return cls(sample=sample, force=v[S.FORCE:S.FORCE + 3].copy(), tick_time=float(v[S.TICK_TIME]),
                   tick_count=int(v[S.TICK_COUNT]), missed_ticks=int(v[S.MISSED]),
                   gaps_over_5ms=int(v[S.GAPS_5MS]), max_interval_s=float(v[S.MAX_INTERVAL]),
                   stale=bool(v[S.STALE]), clamp_active=bool(v[S.CLAMP]), slew_active=bool(v[S.SLEW]),
                   gain=float(v[S.GAIN]), faulted=bool(v[S.FAULTED]), peak_force_n=float(v[S.PEAK_FORCE]),
                   clamp_count=int(v[S.CLAMP_COUNT]), stale_count=int(v[S.STALE_COUNT]),
                   nonfinite_count=int(v[S.NONFINITE_COUNT]), stiffness_n_per_m=float(v[S.STIFFNESS]),
                   damping_ns_per_m=float(v[S.DAMPING]), force_clamp_n=float(v[S.FORCE_CLAMP]),
                   settings_version=int(v[S.SETTINGS_VERSION]))


def interval_stats(intervals_s, *, period_s: float = 1e-3) -> dict:
    """Summarise tick intervals.

    Args:
        intervals_s: Intervals between consecutive ticks [s], shape (n,).
        period_s: Nominal period [s].

    Returns:
        Dict with ``count``, ``median_ms``, ``p99_ms``, ``max_ms``,
        ``missed_ticks`` (sum of ``round(interval / period) - 1`` over late
        intervals) and ``gaps_over_5ms``; the figures are NaN for no intervals.
    """
    iv = np.asarray(intervals_s, dtype=float)
    iv = iv[np.isfinite(iv)]
    if iv.size == 0:
        return {'count': 0, 'median_ms': math.nan, 'p99_ms': math.nan, 'max_ms': math.nan,
                'missed_ticks': 0, 'gaps_over_5ms': 0}
    missed = np.maximum(0, np.rint(iv / period_s) - 1).sum()
    return {
        'count': int(iv.size),
        'median_ms': float(np.median(iv) * 1e3),
        'p99_ms': float(np.percentile(iv, 99) * 1e3),
        'max_ms': float(iv.max() * 1e3),
        'missed_ticks': int(missed),
        'gaps_over_5ms': int((iv > GAP_THRESHOLD_S).sum()),
    }


def set_realtime_priority(priority: int) -> str:
    """Put the calling thread under SCHED_FIFO at ``priority``; returns '' or why not."""
    if priority <= 0:
        return 'not requested'
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
        return ''
    except (AttributeError, OSError, PermissionError) as exc:
        return f'SCHED_FIFO {priority} refused: {exc}'


class ServoLoop:
    """A device, a servo core and the exchange, ticking at the device's period.

    Args:
        device: The device (not started; :meth:`open` starts it).
        config: Servo settings.
        shared: The exchange with the bridge.
        clock: Monotonic time source [s]; must match the clock the bridge
            stamps inputs with.
        sleep: Sleep function [s] for the polled timer.
    """

    def __init__(self, device: HapticDevice, config: ServoConfig, shared: ServoShared, *,
                 clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep):
        self.device = device
        self.config = config
        self.shared = shared
        self._clock = clock
        self._sleep = sleep
        self.core: Optional[ServoCore] = None
        self._proxy = np.full(PROXY_SLOTS, np.nan)
        self._feedback = np.full(4, np.nan)
        self._settings = np.zeros(SettingSlot.COUNT)
        self._settings_version = 0
        self._has_proxy = False
        self._has_feedback = False
        self._out = np.zeros(OutputSlot.COUNT)
        self._out[OutputSlot.USER_FORCE:OutputSlot.USER_FORCE + 3] = np.nan
        self._last_tick: Optional[float] = None
        self._first_tick: Optional[float] = None
        self._ticks = 0
        self._missed = 0
        self._gaps = 0
        self._max_interval = 0.0
        self._fault: Optional[DeviceFault] = None
        self._opened = False
        self._count_missed_from_intervals = bool(device.scheduler_driven)
        self._last_interval = math.nan
        self.realtime_note = 'not requested'

    # --- life cycle ---
    def open(self) -> dict:
        """Start the device and build the core. Raises DeviceFault if it will not open.

        Returns:
            Device and servo information (see :meth:`info`).
        """
        self.device.start()
        self._opened = True
        self.core = ServoCore.for_device(self.config, self.device)
        return self.info()

    def info(self) -> dict:
        """Device nominal data, rendered gains and clamp (JSON-friendly)."""
        d = self.device
        g = self.core.gains
        return {
            'model': d.model_name,
            'nominal_max_force_n': d.nominal_max_force_n,
            'nominal_max_continuous_force_n': d.nominal_max_continuous_force_n,
            'device_damping_ns_per_m': d.device_damping_ns_per_m,
            'nominal_max_stiffness_n_per_m': d.nominal_max_stiffness_n_per_m,
            'workspace_min_m': d.workspace.minimum.tolist(),
            'workspace_max_m': d.workspace.maximum.tolist(),
            'scheduler_driven': d.scheduler_driven,
            'servo_period_s': d.servo_period_s,
            'force_clamp_n': self.core.force_clamp_n,
            'stiffness_n_per_m': g.stiffness_n_per_m,
            'damping_ns_per_m': g.damping_ns_per_m,
            'requested_stiffness_n_per_m': g.requested_stiffness_n_per_m,
            'requested_damping_ns_per_m': g.requested_damping_ns_per_m,
            'coupling_clamped': g.clamped,
            'coupling_clamp_reason': g.reason,
            'realtime': self.realtime_note,
        }

    def close(self) -> None:
        """Zero the force and stop the device; writes the mock force record if asked."""
        if not self._opened:
            return
        self._opened = False
        try:
            if not self.device.scheduler_driven and self._fault is None:
                try:
                    self.device.write_force(np.zeros(3))
                except DeviceFault:
                    pass
        finally:
            self.device.stop()
            path = self.config.force_record_path
            if path and hasattr(self.device, 'save_recorded_forces'):
                self.device.save_recorded_forces(path)

    @property
    def fault(self) -> Optional[DeviceFault]:
        """The device fault that stopped the loop, if any."""
        return self._fault or self.device.fault

    # --- one tick ---
    def compute(self, sample: DeviceSample, now: float) -> np.ndarray:
        """Inputs from the exchange + sample -> safe force; publishes output and stats.

        This is the body of a scheduler-driven tick.
        """
        if self.shared.settings.version != self._settings_version:
            self._apply_settings()
        core = self.core
        if self.shared.proxy.read(self._proxy):
            if not self._has_proxy:
                self.device.on_first_reply()
            self._has_proxy = True
        if self.shared.feedback.read(self._feedback):
            self._has_feedback = True
        proxy = self._proxy if self._has_proxy else None
        feedback = self._feedback if self._has_feedback else None
        if self._fault is not None:
            force = np.zeros(3)
        else:
            force = core.step(sample, now=now, proxy=proxy, feedback=feedback)
        self._record_tick(now)
        self._publish(sample, force, now)
        return force

    def _apply_settings(self) -> None:
        # Read the version first: a write landing in between is applied again next tick.
        version = self.shared.settings.version
        if not self.shared.settings.read(self._settings):
            return   # a write in progress: take it next tick
        self._settings_version = version
        try:
            config = self.config.with_live_settings(self._settings)
            self.core.reconfigure(config)
        except (TypeError, ValueError):
            # The bridge validated these values the same way (ServoRunner.check_config), so
            # this is a bug; the loop keeps its last valid settings rather than stop.
            return
        self.config = config

    def tick(self) -> np.ndarray:
        """One polled tick at the clock's current time: read, compute, write.

        Returns:
            The force written [N], shape (3,).

        Raises:
            DeviceFault: The device faulted; output is stopped (zero) and the
                fault is latched.
        """
        now = self._clock()
        try:
            sample = self.device.read()
            force = self.compute(sample, now)
            self.device.write_force(force)
        except DeviceFault as exc:
            self._on_fault(exc)
            raise
        self.shared.push_tick(self._last_interval, self._clock() - now)
        return force

    def _scheduled_tick(self, sample: DeviceSample) -> np.ndarray:
        now = self._clock()
        force = self.compute(sample, now)
        self.shared.push_tick(self._last_interval, self._clock() - now)
        return force

    def _on_fault(self, exc: DeviceFault) -> None:
        if self._fault is None:
            self._fault = exc
        self.core.safety.trip(str(exc))
        if not self.device.scheduler_driven:
            try:
                self.device.write_force(np.zeros(3))
            except DeviceFault:
                pass
        self._out[OutputSlot.FORCE:OutputSlot.FORCE + 3] = 0.0
        self._out[OutputSlot.FAULTED] = 1.0
        self._out[OutputSlot.GAIN] = 0.0
        self.shared.output.write(self._out)
        self.shared.state = ServoState.FAULTED

    def _record_tick(self, now: float) -> None:
        if self._last_tick is None:
            self._first_tick = now
            self._last_interval = math.nan
        else:
            iv = now - self._last_tick
            self._last_interval = iv
            if self._count_missed_from_intervals:
                # The device's scheduler keeps its own grid: periods without a call are missed.
                late = int(round(iv / self.core.period_s)) - 1
                if late > 0:
                    self._missed += late
            if iv > GAP_THRESHOLD_S:
                self._gaps += 1
            if iv > self._max_interval:
                self._max_interval = iv
        self._last_tick = now
        self._ticks += 1

    def _publish(self, sample: DeviceSample, force: np.ndarray, now: float) -> None:
        S = OutputSlot
        o = self._out
        o[S.POS:S.POS + 3] = sample.position
        o[S.VEL:S.VEL + 3] = sample.velocity
        o[S.ROT:S.ROT + 9] = np.ravel(sample.rotation)
        o[S.BUTTONS] = sample.buttons
        o[S.DEVICE_TIME] = sample.timestamp
        if sample.user_force is not None:
            o[S.USER_FORCE:S.USER_FORCE + 3] = sample.user_force
        o[S.FORCE:S.FORCE + 3] = force
        o[S.TICK_TIME] = now
        o[S.TICK_COUNT] = self._ticks
        o[S.MISSED] = self._missed
        o[S.GAPS_5MS] = self._gaps
        o[S.MAX_INTERVAL] = self._max_interval
        st = self.core.safety
        # Read the private flags directly: status() builds an object per tick.
        o[S.STALE] = st._stale
        o[S.CLAMP] = st._clamp_active
        o[S.SLEW] = st._slew_active
        o[S.GAIN] = st._gain
        o[S.FAULTED] = st._faulted or self._fault is not None
        o[S.PEAK_FORCE] = st._peak
        o[S.CLAMP_COUNT] = st._clamp_count
        o[S.STALE_COUNT] = st._stale_count
        o[S.NONFINITE_COUNT] = st._nonfinite_count
        o[S.STIFFNESS] = self.core._k
        o[S.DAMPING] = self.core._b
        o[S.FORCE_CLAMP] = st.config.max_force_n
        o[S.SETTINGS_VERSION] = self._settings_version
        self.shared.output.write(o)

    # --- real-time loop ---
    def run(self, *, should_stop: Optional[Callable[[], bool]] = None) -> None:
        """Tick until the bridge asks to stop (or ``should_stop()``) or the device faults.

        Polled devices: sleep to absolute deadlines ``t0 + n T``; a late tick
        skips the deadlines already passed (no catch-up burst) and is counted
        as missed. Scheduler-driven devices: install the tick as the device's
        servo callback and supervise.

        Raises:
            DeviceFault: The device faulted (output already stopped).
        """
        def stop() -> bool:
            return self.shared.stop_requested or (should_stop is not None and should_stop())

        self.shared.state = ServoState.RUNNING
        if self.device.scheduler_driven:
            self.device.schedule_servo(self._scheduled_tick)
            try:
                while not stop():
                    self._sleep(0.005)
                    if self.device.fault is not None:
                        break
            finally:
                self.device.unschedule_servo()
            if self.device.fault is not None:
                self._on_fault(self.device.fault)
                raise self.device.fault
            self.shared.state = ServoState.STOPPED
            return
        period = self.core.period_s
        clock = self._clock
        next_deadline = clock() + period
        while not stop():
            remaining = next_deadline - clock()
            if remaining > 0.0:
                self._sleep(remaining)
            self.tick()
            next_deadline += period
            now = clock()
            if now > next_deadline:
                skipped = math.ceil((now - next_deadline) / period)
                self._missed += skipped
                next_deadline += skipped * period
        self.shared.state = ServoState.STOPPED

    def summary(self) -> dict:
        """Counts, rates, interval statistics, peak force and fault (JSON-friendly)."""
        intervals, work, _ = self.shared.recent_ticks()
        stats = interval_stats(intervals, period_s=self.core.period_s if self.core else 1e-3)
        duration = (self._last_tick - self._first_tick) if self._ticks > 1 else 0.0
        st = self.core.safety.status() if self.core else None
        fault = self.fault
        w = work[np.isfinite(work)]
        return {
            'ticks': self._ticks,
            'duration_s': duration,
            'mean_rate_hz': (self._ticks - 1) / duration if duration > 0 else 0.0,
            'missed_ticks': self._missed,
            'gaps_over_5ms': self._gaps,
            'max_interval_ms': self._max_interval * 1e3,
            'interval_median_ms': stats['median_ms'],
            'interval_p99_ms': stats['p99_ms'],
            'work_median_us': float(np.median(w) * 1e6) if w.size else math.nan,
            'work_max_us': float(w.max() * 1e6) if w.size else math.nan,
            'peak_force_n': st.peak_force_n if st else 0.0,
            'clamp_ticks': st.clamp_count if st else 0,
            'stale_ticks': st.stale_count if st else 0,
            'nonfinite_ticks': st.nonfinite_count if st else 0,
            'fault': str(fault) if fault else '',
            'fault_names': list(fault.error_names) if fault else [],
        }


# ---------------------------------------------------------------------------
# Runners
# ---------------------------------------------------------------------------

class ServoRunner(abc.ABC):
    """Bridge-side handle on a running servo loop (thread or process)."""

    shared: ServoShared

    def __init__(self) -> None:
        self._lock = threading.Lock()   # serialises this process's writers per block
        self._proxy_buf = np.zeros(PROXY_SLOTS)
        self._feedback_buf = np.zeros(4)
        self._out_buf = np.zeros(OutputSlot.COUNT)
        self.info: dict = {}
        self._summary: Optional[dict] = None

    @abc.abstractmethod
    def start(self, *, timeout_s: float = 15.0) -> dict:
        """Open the device and start ticking. Returns :meth:`ServoLoop.info`.

        Raises:
            DeviceFault: The device would not open (the message says why).
        """

    @abc.abstractmethod
    def stop(self, *, timeout_s: float = 5.0) -> dict:
        """Stop the loop (force zeroed, device closed). Returns the summary."""

    @abc.abstractmethod
    def poll_events(self) -> list:
        """Fault and life-cycle events since the last call (dicts with 'type')."""

    @property
    @abc.abstractmethod
    def alive(self) -> bool:
        """The loop is still running."""

    def set_proxy(self, position, receipt_time: Optional[float] = None, *, free_space: bool = False) -> None:
        """Hand the latest proxy position [m], shape (3,), to the loop.

        Args:
            position: Proxy in haptic_base [m].
            receipt_time: Monotonic time it arrived [s] (default now).
            free_space: The simulator reports no contact (the proxy is just
                the delayed tool position): render no spring.
        """
        with self._lock:
            self._proxy_buf[:3] = position
            self._proxy_buf[3] = time.monotonic() if receipt_time is None else receipt_time
            self._proxy_buf[4] = 1.0 if free_space else 0.0
            self.shared.proxy.write(self._proxy_buf)

    def set_feedback(self, force, receipt_time: Optional[float] = None) -> None:
        """Hand the latest simulator feedback force [N], shape (3,), to the loop."""
        with self._lock:
            self._feedback_buf[:3] = force
            self._feedback_buf[3] = time.monotonic() if receipt_time is None else receipt_time
            self.shared.feedback.write(self._feedback_buf)

    def check_config(self, config: ServoConfig) -> tuple[CouplingGains, SafetyConfig]:
        """Validate new live settings against the open device without applying them.

        Args:
            config: The settings (its non-live fields, e.g. realtime_priority, are ignored).

        Returns:
            The gains the loop would render (``reason`` says which bound clamped
            them) and its safety settings (``max_force_n`` is the clamp), as
            :meth:`ServoCore.resolve`.

        Raises:
            ValueError, TypeError: A value the servo core refuses.
        """
        if not isinstance(config, ServoConfig):
            raise TypeError(f'config must be a ServoConfig, got {type(config).__name__}')
        i = self.info
        return ServoCore.resolve(
            config, max_continuous_force_n=i['nominal_max_continuous_force_n'],
            device_damping_ns_per_m=i['device_damping_ns_per_m'], period_s=i['servo_period_s'],
            max_stiffness_n_per_m=i['nominal_max_stiffness_n_per_m'])

    def update_config(self, config: ServoConfig) -> int:
        """Hand new live settings to the running loop (it takes them at its next tick).

        Call :meth:`check_config` first: the loop keeps its old settings if these are refused.

        Returns:
            The settings version; ``latest().settings_version`` reaches it once applied.
        """
        with self._lock:
            self.shared.settings.write(config.live_settings())
            return self.shared.settings.version

    def latest(self) -> Optional[ServoOutput]:
        """The latest tick's sample and status, or None before the first tick."""
        if not self.shared.output.read(self._out_buf):
            return None
        return ServoOutput.from_slots(self._out_buf)

    def recent_ticks(self, count: Optional[int] = None, *, since: Optional[int] = None):
        """See :meth:`ServoShared.recent_ticks`."""
        return self.shared.recent_ticks(count, since=since)

    @property
    def summary(self) -> Optional[dict]:
        """The summary after :meth:`stop` (None before)."""
        return self._summary


class ServoThread(ServoRunner):
    """The servo loop in a thread of this process (tests, and the GIL comparison).

    Args:
        device: A device (not started) or a DeviceSpec.
        config: Servo settings.
        ring_size: Per-tick ring entries.
    """

    def __init__(self, device, config: ServoConfig, *, ring_size: int = 65536):
        super().__init__()
        self.device = open_device(device) if isinstance(device, DeviceSpec) else device
        self.config = config
        self.shared = ServoShared(ring_size=ring_size)
        self.loop = ServoLoop(self.device, config, self.shared)
        self._thread: Optional[threading.Thread] = None
        self._events: list = []
        self._events_lock = threading.Lock()

    def start(self, *, timeout_s: float = 15.0) -> dict:
        self.info = self.loop.open()
        self._priority_set = threading.Event()
        self._thread = threading.Thread(target=self._run, name='servo', daemon=True)
        self._thread.start()
        self._priority_set.wait(timeout_s)
        self.info['realtime'] = self.loop.realtime_note
        return self.info

    def _run(self) -> None:
        self.loop.realtime_note = set_realtime_priority(self.config.realtime_priority)
        self._priority_set.set()
        try:
            self.loop.run()
        except DeviceFault as exc:
            with self._events_lock:
                self._events.append({'type': 'fault', 'message': str(exc), 'names': list(exc.error_names)})
        except Exception as exc:  # noqa: BLE001 - a bug must still stop the output
            with self._events_lock:
                self._events.append({'type': 'error', 'message': f'{exc!r}\n{traceback.format_exc()}'})
            self.loop.core.safety.trip(repr(exc))

    def poll_events(self) -> list:
        with self._events_lock:
            events, self._events = self._events, []
        return events

    @property
    def alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def stop(self, *, timeout_s: float = 5.0) -> dict:
        if self._summary is not None:
            return self._summary
        self.shared.request_stop()
        if self._thread is not None:
            self._thread.join(timeout_s)
        self.loop.close()
        self._summary = self.loop.summary()
        return self._summary


def _servo_process_main(conn, shm_name: str, ring_size: int, spec: DeviceSpec, config: ServoConfig,
                        parent_pid: int) -> None:
    """Entry point of the servo process: no DDS, no ROS, just the loop."""
    # Ctrl-C in a terminal and `ros2 launch` signal the whole process group: the loop
    # must still end through its own stop path (zero force, device closed, summary sent),
    # never by the default handlers, which end the process without running `finally`.
    signalled = [False]

    def on_signal(_signum, _frame) -> None:
        signalled[0] = True

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    shared = ServoShared(name=shm_name, ring_size=ring_size)
    loop = None
    try:
        try:
            device = open_device(spec)
            loop = ServoLoop(device, config, shared)
            info = loop.open()
        except Exception as exc:  # noqa: BLE001 - report any reason the device will not open
            shared.state = ServoState.FAILED
            names = list(exc.error_names) if isinstance(exc, DeviceFault) else []
            conn.send({'type': 'failed', 'message': f'{type(exc).__name__}: {exc}', 'names': names})
            return
        loop.realtime_note = set_realtime_priority(config.realtime_priority)
        info['realtime'] = loop.realtime_note
        info['pid'] = os.getpid()
        conn.send({'type': 'ready', 'info': info})
        # Keep collector passes short: everything allocated so far is permanent.
        gc.collect()
        gc.freeze()
        check = [0]

        def should_stop() -> bool:
            check[0] += 1
            return signalled[0] or (check[0] % 100 == 0 and os.getppid() != parent_pid)

        try:
            loop.run(should_stop=should_stop)
        except DeviceFault as exc:
            conn.send({'type': 'fault', 'message': str(exc), 'names': list(exc.error_names)})
        except Exception as exc:  # noqa: BLE001
            loop.core.safety.trip(repr(exc))
            conn.send({'type': 'error', 'message': f'{exc!r}\n{traceback.format_exc()}'})
    finally:
        try:
            if loop is not None:
                try:
                    loop.close()
                finally:
                    conn.send({'type': 'summary', 'summary': loop.summary()})
        finally:
            shared.close()
            conn.close()


class ServoProcess(ServoRunner):
    """The servo loop in its own OS process (spawned: a fresh interpreter, no DDS).

    Args:
        spec: Which device to open in the servo process.
        config: Servo settings.
        ring_size: Per-tick ring entries.
    """

    def __init__(self, spec: DeviceSpec, config: ServoConfig, *, ring_size: int = 65536):
        super().__init__()
        if not isinstance(spec, DeviceSpec):
            raise TypeError('spec must be a DeviceSpec (the device is opened in the servo process)')
        self.spec = spec
        self.config = config
        self.ring_size = ring_size
        self.shared = ServoShared(ring_size=ring_size, shared=True)
        self._ctx = multiprocessing.get_context('spawn')
        self._conn, child_conn = self._ctx.Pipe(duplex=False)
        self._child_conn = child_conn
        self._process = None
        self._events: list = []

    def start(self, *, timeout_s: float = 15.0) -> dict:
        self._process = self._ctx.Process(
            target=_servo_process_main, name='haptic_servo', daemon=True,
            args=(self._child_conn, self.shared.name, self.ring_size, self.spec, self.config, os.getpid()))
        self._process.start()
        self._child_conn.close()
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                self._kill()
                self._close_shared()
                raise DeviceFault(f'servo process did not report ready within {timeout_s} s')
            try:
                has_msg = self._conn.poll(min(left, 0.1))
                msg = self._conn.recv() if has_msg else None
            except (EOFError, OSError):
                has_msg, msg = False, None
            if msg is None:
                if not self._process.is_alive():
                    code = self._process.exitcode
                    self._close_shared()
                    raise DeviceFault(f'servo process exited (code {code}) while opening the device')
                continue
            if msg['type'] == 'ready':
                self.info = msg['info']
                return self.info
            if msg['type'] == 'failed':
                self._process.join(2.0)
                self._process = None
                self._close_shared()
                raise DeviceFault(f'device did not open: {msg["message"]}')
            self._events.append(msg)

    def _drain(self) -> None:
        try:
            while self._conn.poll():
                msg = self._conn.recv()
                if msg['type'] == 'summary':
                    self._summary = msg['summary']
                else:
                    self._events.append(msg)
        except (EOFError, OSError):
            pass

    def poll_events(self) -> list:
        self._drain()
        events, self._events = self._events, []
        return events

    @property
    def alive(self) -> bool:
        return self._process is not None and self._process.is_alive()

    def _kill(self) -> None:
        if self._process is not None and self._process.is_alive():
            self._process.terminate()
            self._process.join(2.0)

    def _close_shared(self) -> None:
        if self.shared is not None and self.shared.name is not None:
            self.shared.close()

    def stop(self, *, timeout_s: float = 5.0) -> dict:
        if self._process is None:
            return self._summary or {}
        self.shared.request_stop()
        deadline = time.monotonic() + timeout_s
        while self._summary is None and time.monotonic() < deadline:
            if self._conn.poll(0.05):
                self._drain()
            elif not self._process.is_alive():
                self._drain()
                break
        self._process.join(max(0.1, deadline - time.monotonic()))
        self._kill()
        self._process = None
        if self._summary is None:
            self._summary = {'ticks': int(self.shared.ring_count), 'fault': 'servo process gave no summary'}
        return self._summary

    def close(self) -> None:
        """Stop if running and release the shared memory."""
        if self._process is not None:
            self.stop()
        self._close_shared()

    def __del__(self):  # best effort: never leave a shared-memory block behind
        try:
            self.close()
        except Exception:
            pass
