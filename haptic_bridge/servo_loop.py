"""The servo loop: a device, a :class:`~haptic_bridge.servo_core.ServoCore` and the exchange.

:meth:`ServoLoop.tick` is one full tick (tests call it with an injected clock):
read the device, take the latest inputs and live settings from the
:class:`~haptic_bridge.shared.ServoShared` exchange, run the core, write the
force, publish the sample and status (:class:`ServoOutput`) and record the tick
interval in the ring. :meth:`ServoLoop.run` is the real-time loop: its own
deadline timer for polled devices (the mock), the device scheduler's callback for
scheduler-driven devices (OpenHaptics). Where the loop runs (this process or its
own) is :mod:`haptic_bridge.servo_runners`' business.
"""

from __future__ import annotations

import math
import os
import time
from typing import Callable, Optional

import numpy as np

from haptic_bridge.device import DeviceFault, DeviceSample, HapticDevice
from haptic_bridge.servo_core import ServoConfig, ServoCore
from haptic_bridge.shared import (
    FEEDBACK_SLOTS,
    PROXY_SLOTS,
    OutputSlot,
    ServoOutput,
    ServoShared,
    ServoState,
    SettingSlot,
)

__all__ = [
    'GAP_THRESHOLD_S',
    'ServoLoop',
    'ServoOutput',
    'interval_stats',
    'set_realtime_priority',
]

GAP_THRESHOLD_S = 5e-3
"""A tick interval longer than this counts as a gap [s]."""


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
        return {
            'count': 0,
            'median_ms': math.nan,
            'p99_ms': math.nan,
            'max_ms': math.nan,
            'missed_ticks': 0,
            'gaps_over_5ms': 0,
        }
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

    def __init__(
        self,
        device: HapticDevice,
        config: ServoConfig,
        shared: ServoShared,
        *,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ):
        self.device = device
        self.config = config
        self.shared = shared
        self._clock = clock
        self._sleep = sleep
        self.core: Optional[ServoCore] = None
        self._proxy = np.full(PROXY_SLOTS, np.nan)
        self._feedback = np.full(FEEDBACK_SLOTS, np.nan)
        self._settings = np.zeros(SettingSlot.COUNT)
        self._settings_version = 0
        self._has_proxy = False
        self._has_feedback = False
        self._out = np.zeros(OutputSlot.COUNT)
        self._out[OutputSlot.USER_FORCE : OutputSlot.USER_FORCE + 3] = np.nan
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
        self._inputs_cut_at: Optional[float] = None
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
            'passivity_controller': self.core.safety.limiter.passivity_controller,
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

    def cut_inputs(self) -> None:
        """Treat the inputs as gone from now on (the bridge died): the force ramps out.

        The safety layer then fades the force to zero over ``ramp_time_s`` of real time,
        as for a stale simulator; :meth:`ramped_out` says when it is done.
        """
        if self._inputs_cut_at is None:
            self._inputs_cut_at = self._clock()

    def ramped_out(self) -> bool:
        """After :meth:`cut_inputs`: the force is zero (or the ramp time, plus margin, is over)."""
        if self._inputs_cut_at is None:
            return False
        if self.core is None or self.core.safety.gain <= 0.0 or self._fault is not None:
            return True
        limit = self.core.safety.config.ramp_time_s + 0.1
        return self._clock() - self._inputs_cut_at > limit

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
        cut = self._inputs_cut_at is not None
        proxy = self._proxy if self._has_proxy and not cut else None
        feedback = self._feedback if self._has_feedback and not cut else None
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
            return  # a write in progress: take it next tick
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
        self._out[OutputSlot.FORCE : OutputSlot.FORCE + 3] = 0.0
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
        o[S.POS : S.POS + 3] = sample.position
        o[S.VEL : S.VEL + 3] = sample.velocity
        o[S.ROT : S.ROT + 9] = np.ravel(sample.rotation)
        o[S.BUTTONS] = sample.buttons
        o[S.DEVICE_TIME] = sample.timestamp
        if sample.user_force is not None:
            o[S.USER_FORCE : S.USER_FORCE + 3] = sample.user_force
        o[S.FORCE : S.FORCE + 3] = force
        o[S.TICK_TIME] = now
        o[S.TICK_COUNT] = self._ticks
        o[S.MISSED] = self._missed
        o[S.GAPS_5MS] = self._gaps
        o[S.MAX_INTERVAL] = self._max_interval
        core = self.core
        st = core.safety
        o[S.STALE] = st.stale
        o[S.CLAMP] = st.clamp_active
        o[S.SLEW] = st.slew_active
        o[S.GAIN] = st.gain
        o[S.FAULTED] = st.faulted or self._fault is not None
        o[S.PEAK_FORCE] = st.peak_force_n
        o[S.CLAMP_COUNT], o[S.STALE_COUNT], o[S.NONFINITE_COUNT] = st.counts
        o[S.STIFFNESS] = core.stiffness_n_per_m
        o[S.DAMPING] = core.damping_ns_per_m
        o[S.FORCE_CLAMP] = core.force_clamp_n
        o[S.SETTINGS_VERSION] = self._settings_version
        limiter = st.limiter
        o[S.INJECTED_ENERGY] = limiter.window_energy_j
        o[S.ENERGY_LIMITED_COUNT] = limiter.energy_limited_ticks
        o[S.REVERSAL_BLOCKED_COUNT] = limiter.reversal_blocked_ticks
        o[S.TOTAL_INJECTED_ENERGY] = limiter.injected_energy_j
        o[S.CONTACT_ENERGY] = limiter.contact_energy_j
        o[S.CREDIT_FORGOTTEN] = limiter.credit_forgotten_j
        o[S.PASSIVITY_REMOVED] = limiter.passivity_removed_j
        o[S.PASSIVITY_LIMITED_COUNT] = limiter.passivity_limited_ticks
        o[S.PASSIVITY_CONTROLLER] = limiter.passivity_controller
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
        """Counts, rates, interval statistics, peak force, the passivity observer's and
        controller's figures (energies [J]) and fault (JSON-friendly).
        """
        intervals, work, _ = self.shared.recent_ticks()
        stats = interval_stats(intervals, period_s=self.core.period_s if self.core else 1e-3)
        duration = (self._last_tick - self._first_tick) if self._ticks > 1 else 0.0
        st = self.core.safety.status() if self.core else None
        fault = self.fault
        w = work[np.isfinite(work)]
        limiter = self.core.safety.limiter if self.core else None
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
            'energy_limited_ticks': limiter.energy_limited_ticks if limiter else 0,
            'reversal_blocked_ticks': limiter.reversal_blocked_ticks if limiter else 0,
            # The time-domain passivity observer and controller (haptic_bridge.passivity).
            'passivity_controller': limiter.passivity_controller if limiter else False,
            'injected_energy_j': limiter.injected_energy_j if limiter else 0.0,
            'contact_energy_j': limiter.contact_energy_j if limiter else 0.0,
            'credit_forgotten_j': limiter.credit_forgotten_j if limiter else 0.0,
            'passivity_removed_j': limiter.passivity_removed_j if limiter else 0.0,
            'passivity_limited_ticks': limiter.passivity_limited_ticks if limiter else 0,
            'fault': str(fault) if fault else '',
            'fault_names': list(fault.error_names) if fault else [],
        }
