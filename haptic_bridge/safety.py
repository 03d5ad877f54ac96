"""The force safety layer: a small pure object the servo loop runs every tick.

It cannot be configured away: every stage always runs, and the configuration
only moves the stages inside fixed ranges.

Per tick, in order:

1. Fault latch: after :meth:`ForceSafety.trip` the output is zero forever.
2. Non-finite command (NaN/inf in any component): zero force that tick; the
   next ticks start again from zero (slew-limited).
3. Stale input (latest proxy/feedback older than ``input_timeout_s``, or none
   yet): the command is not trusted and ignored; the previous output fades
   with the ramp gain, which falls to 0 over ``ramp_time_s`` of real time. So
   the force is zero at most ``input_timeout_s + ramp_time_s`` after the last
   input, whatever the slew rate.
4. Fresh input: the ramp gain (in [0, 1], starting at 0) rises over
   ``ramp_time_s`` (start and resume ramp in); the command is clamped to
   ``max_force_n`` (direction kept), multiplied by the gain, and the output
   moves toward it by at most ``slew_rate_n_per_s * period_s`` per tick.
5. Passivity and injection bounds (:class:`~haptic_bridge.passivity.InjectionLimiter`),
   on every output, when the caller passes the device position: with
   ``passivity_controller`` (the default) the device injects no net energy over a
   contact, however late the replies (the time-domain passivity controller); in any
   case the net energy it injects stays under ``max_injected_power_w`` per second,
   and the force reverses at most ``max_force_reversals_hz`` times per second,
   whatever proxy stream arrives. It only ever shortens the force.

Every output is a convex combination of the previous output and a target of
magnitude at most ``gain * max_force_n``, so ``|F| <= max_force_n`` always and
``|F| <= gain * max_force_n`` while ramping in. Rises (ramp-in, slew) use at
most one servo period per tick, so a late tick never allows a bigger step;
the stale fade uses the real elapsed time, so a late tick never delays zero.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Optional

import numpy as np

from deformable_haptics_common.validation import check_real
from haptic_bridge.passivity import (
    MAX_FORCE_REVERSALS_RANGE_HZ,
    MAX_INJECTED_POWER_RANGE_W,
    InjectionLimiter,
)

__all__ = ['ForceSafety', 'SafetyConfig', 'SafetyStatus']

# Fixed ranges: the parameters may move inside these, never switch a stage off.
INPUT_TIMEOUT_RANGE_S = (0.001, 1.0)
RAMP_TIME_RANGE_S = (0.001, 10.0)
SLEW_RATE_RANGE_N_PER_S = (0.01, 1000.0)
PERIOD_RANGE_S = (1e-5, 0.1)


@dataclasses.dataclass(frozen=True)
class SafetyConfig:
    """Settings of :class:`ForceSafety`; validated on construction.

    Attributes:
        max_force_n: Force magnitude clamp [N], > 0; use the device's nominal
            continuous force (or less).
        input_timeout_s: Age of the latest proxy/feedback beyond which the
            force ramps to zero [s], in [0.001, 1.0].
        ramp_time_s: Time for the ramp gain to go 0 -> 1 or 1 -> 0 [s], in
            [0.001, 10.0].
        slew_rate_n_per_s: Largest change of the force vector [N/s], in
            [0.01, 1000.0].
        period_s: Servo period [s], in [1e-5, 0.1].
        max_injected_power_w: Most net energy per second the device may inject into
            the hand [W], in [0.001, 1.0].
        max_force_reversals_hz: Most force reversals per second, in [0.5, 50.0].
        passivity_controller: Keep each contact's net injected energy at or below zero
            (:mod:`haptic_bridge.passivity`); the windowed bound acts either way.
    """

    max_force_n: float
    input_timeout_s: float = 0.05
    ramp_time_s: float = 0.2
    slew_rate_n_per_s: float = 200.0
    period_s: float = 1e-3
    max_injected_power_w: float = 0.05
    max_force_reversals_hz: float = 20.0
    passivity_controller: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.passivity_controller, (bool, np.bool_)):
            raise TypeError('passivity_controller must be True or False, got '
                            f'{self.passivity_controller!r}')
        object.__setattr__(self, 'passivity_controller', bool(self.passivity_controller))
        ranges = {
            'input_timeout_s': INPUT_TIMEOUT_RANGE_S,
            'ramp_time_s': RAMP_TIME_RANGE_S,
            'slew_rate_n_per_s': SLEW_RATE_RANGE_N_PER_S,
            'period_s': PERIOD_RANGE_S,
            'max_injected_power_w': MAX_INJECTED_POWER_RANGE_W,
            'max_force_reversals_hz': MAX_FORCE_REVERSALS_RANGE_HZ,
        }
        object.__setattr__(
            self, 'max_force_n', check_real('max_force_n', self.max_force_n, lo=0.0, lo_open=True)
        )
        for name, (lo, hi) in ranges.items():
            object.__setattr__(self, name, check_real(name, getattr(self, name), lo=lo, hi=hi))


@dataclasses.dataclass(frozen=True)
class SafetyStatus:
    """What the safety layer did (counts since construction, flags for the last tick).

    Attributes:
        gain: Ramp gain after the last tick, in [0, 1].
        stale: The last tick saw no fresh input.
        clamp_active: The last tick's command exceeded ``max_force_n``.
        slew_active: The last tick's change was slew-limited.
        faulted: The fault latch is set.
        fault_reason: Why it tripped ('' when not faulted).
        tick_count: Ticks filtered.
        nonfinite_count: Ticks zeroed for a NaN/inf command.
        clamp_count: Ticks whose command was clamped.
        stale_count: Ticks with stale input.
        peak_force_n: Largest output magnitude so far [N].
    """

    gain: float
    stale: bool
    clamp_active: bool
    slew_active: bool
    faulted: bool
    fault_reason: str
    tick_count: int
    nonfinite_count: int
    clamp_count: int
    stale_count: int
    peak_force_n: float


class ForceSafety:
    """Tick-by-tick force filter (no threads, no clocks of its own).

    Args:
        config: The validated settings.

    Example:
        >>> safety = ForceSafety(SafetyConfig(max_force_n=0.88))
        >>> f = safety.filter(np.array([0.0, 0.0, 5.0]), now=0.0, last_input_time=0.0)
    """

    def __init__(self, config: SafetyConfig):
        if not isinstance(config, SafetyConfig):
            raise TypeError(f'config must be a SafetyConfig, got {type(config).__name__}')
        self.config = config
        self._gain = 0.0
        self._prev = np.zeros(3)  # last output [N]
        self._last_now: Optional[float] = None
        self._faulted = False
        self._fault_reason = ''
        self._stale = True
        self._clamp_active = False
        self._slew_active = False
        self._tick_count = 0
        self._nonfinite_count = 0
        self._clamp_count = 0
        self._stale_count = 0
        self._peak = 0.0
        self._zero = np.zeros(3)
        self.limiter = InjectionLimiter(
            max_power_w=config.max_injected_power_w,
            max_reversals_hz=config.max_force_reversals_hz,
            passivity_controller=config.passivity_controller,
        )

    def reconfigure(self, config: SafetyConfig) -> None:
        """Move the stages to new settings at run time, keeping the ramp gain and last output.

        A lower clamp holds from the next tick on (the final clamp of every
        output uses the current ``max_force_n``); a higher one or a faster
        slew rate is still approached through the ramp and the slew limit.
        The fault latch and the counters are kept.

        Args:
            config: The validated new settings.
        """
        if not isinstance(config, SafetyConfig):
            raise TypeError(f'config must be a SafetyConfig, got {type(config).__name__}')
        self.config = config
        self.limiter.configure(
            max_power_w=config.max_injected_power_w,
            max_reversals_hz=config.max_force_reversals_hz,
            passivity_controller=config.passivity_controller,
        )

    # --- read-only state (what the servo loop publishes every tick, without an object) ---
    @property
    def faulted(self) -> bool:
        """True once :meth:`trip` was called."""
        return self._faulted

    @property
    def gain(self) -> float:
        """Ramp gain after the last tick, in [0, 1]."""
        return self._gain

    @property
    def stale(self) -> bool:
        """The last tick saw no fresh input."""
        return self._stale

    @property
    def clamp_active(self) -> bool:
        """The last tick's command exceeded ``max_force_n``."""
        return self._clamp_active

    @property
    def slew_active(self) -> bool:
        """The last tick's change was slew-limited."""
        return self._slew_active

    @property
    def peak_force_n(self) -> float:
        """Largest output magnitude so far [N]."""
        return self._peak

    @property
    def counts(self) -> tuple[int, int, int]:
        """``(clamp_count, stale_count, nonfinite_count)``: ticks clamped, stale, NaN-zeroed."""
        return self._clamp_count, self._stale_count, self._nonfinite_count

    def trip(self, reason: str) -> None:
        """Latch zero output (device fault). There is no reset: make a new object."""
        if not self._faulted:
            self._faulted = True
            self._fault_reason = str(reason)
        self._gain = 0.0
        self._prev = np.zeros(3)

    def filter(
        self,
        force_cmd,
        now: float,
        last_input_time: Optional[float],
        *,
        position: Optional[np.ndarray] = None,
        free: bool = False,
    ) -> np.ndarray:
        """Turn a raw force command into the force to send to the device.

        Args:
            force_cmd: Requested force [N], shape (3,), haptic_base.
            now: Current time [s], monotonic (the same clock as ``last_input_time``).
            last_input_time: Time the latest proxy/feedback arrived [s], or
                None / NaN when none has arrived yet (treated as stale).
            position: Device position this tick [m], shape (3,), for the injected-energy
                bound; None: that bound observes nothing (the reversal bound still acts).
            free: The command has no coupling spring this tick (free space): the
                passivity controller forgets its credit.

        Returns:
            The safe force [N], shape (3,), a new array.
        """
        cfg = self.config
        self._tick_count += 1
        if self._last_now is None:
            dt_real = cfg.period_s
        else:
            dt_real = max(0.0, now - self._last_now)
        self._last_now = now
        # Rises never use more than one period, so late ticks cannot step.
        dt_rise = min(dt_real, cfg.period_s)

        self._clamp_active = False
        self._slew_active = False
        if self._faulted:
            self._stale = True
            return self._zero.copy()

        stale = (
            last_input_time is None
            or not math.isfinite(last_input_time)
            or (now - last_input_time) > cfg.input_timeout_s
        )
        self._stale = stale
        if stale:
            self._stale_count += 1

        cmd = np.array(force_cmd, dtype=float).reshape(-1)
        if cmd.shape != (3,):
            raise ValueError(f'force_cmd must have shape (3,), got {np.shape(force_cmd)}')
        if not np.all(np.isfinite(cmd)):
            self._nonfinite_count += 1
            self._prev = np.zeros(3)
            if stale:
                self._stale_fade(dt_real)
            self.limiter.limit(self._zero, now, position=position, clamp_n=cfg.max_force_n,
                               free=free)
            return self._zero.copy()

        if stale:
            # Inputs are not trusted: fade the last output, ignore the command.
            out = self._stale_fade(dt_real)
        else:
            self._gain = min(1.0, self._gain + dt_rise / cfg.ramp_time_s)
            magnitude = math.hypot(cmd[0], cmd[1], cmd[2])
            if magnitude > cfg.max_force_n:
                cmd *= cfg.max_force_n / magnitude
                self._clamp_active = True
                self._clamp_count += 1
            target = self._gain * cmd
            step = target - self._prev
            step_norm = math.hypot(step[0], step[1], step[2])
            step_limit = cfg.slew_rate_n_per_s * dt_rise
            if step_norm > step_limit:
                step *= step_limit / step_norm
                self._slew_active = True
            out = self._prev + step
        out = self.limiter.limit(out, now, position=position, clamp_n=cfg.max_force_n,
                                 free=free)
        out_norm = math.hypot(out[0], out[1], out[2])
        # Rounding guard: the stages above already keep |out| <= max_force_n.
        if out_norm > cfg.max_force_n:
            out *= cfg.max_force_n / out_norm
            out_norm = cfg.max_force_n
        if out_norm > self._peak:
            self._peak = out_norm
        self._prev = out
        return out.copy()

    def _stale_fade(self, dt_real: float) -> np.ndarray:
        g_old = self._gain
        g_new = max(0.0, g_old - dt_real / self.config.ramp_time_s)
        self._gain = g_new
        if g_old <= 0.0 or g_new <= 0.0:
            self._prev = np.zeros(3)
        else:
            self._prev = self._prev * (g_new / g_old)
        return self._prev

    def status(self) -> SafetyStatus:
        """Snapshot of the flags and counters."""
        return SafetyStatus(
            gain=self._gain,
            stale=self._stale,
            clamp_active=self._clamp_active,
            slew_active=self._slew_active,
            faulted=self._faulted,
            fault_reason=self._fault_reason,
            tick_count=self._tick_count,
            nonfinite_count=self._nonfinite_count,
            clamp_count=self._clamp_count,
            stale_count=self._stale_count,
            peak_force_n=self._peak,
        )
