"""One servo tick as a pure computation: settings, clamped gains, coupling, safety.

:class:`ServoCore` turns a device sample and the latest simulator inputs into the
force to write, with no clocks, threads or I/O: the virtual coupling
``F = k (x_proxy - x_device) - b v`` (gains clamped to the passivity bound by
:func:`~haptic_bridge.coupling.clamp_coupling`), plus an optional feed-forward of
the simulator's feedback force, through :class:`~haptic_bridge.safety.ForceSafety`.
:class:`ServoConfig` is what a bridge sets; its live part travels to a running
loop as the settings block of :mod:`haptic_bridge.shared`.
"""

from __future__ import annotations

import dataclasses
from typing import Optional

import numpy as np

from deformable_haptics_common.validation import check_int, check_real
from haptic_bridge.coupling import CouplingGains, clamp_coupling
from haptic_bridge.device import DeviceSample, HapticDevice
from haptic_bridge.local_model import LocalContactModel
from haptic_bridge.safety import ForceSafety, SafetyConfig
from haptic_bridge.shared import SettingSlot

__all__ = ['ServoConfig', 'ServoCore']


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
        max_injected_power_w: Most net energy per second the device may inject [W]
            (:mod:`haptic_bridge.passivity`).
        max_force_reversals_hz: Most force reversals per second.
        passivity_controller: The time-domain passivity controller: each contact's net
            injected energy stays at or below zero, however late the replies
            (:mod:`haptic_bridge.passivity`); on by default. Not a live setting.
        realtime_priority: SCHED_FIFO priority for the servo thread (1..99), 0 = leave it.
        force_record_path: Mock only: write the recorded forces here as CSV at stop.
        local_model: Render the simulator's local contact model every tick when its
            replies carry one (:mod:`haptic_bridge.local_model`); False: the reply's
            proxy as it comes (a staircase at the simulator's rate).
        local_model_blend_s: Time constant of the blend to each new reply [s].
    """

    stiffness_n_per_m: float = 200.0
    damping_ns_per_m: float = 0.5
    feedforward_gain: float = 0.0
    input_timeout_s: float = 0.05
    ramp_time_s: float = 0.2
    slew_rate_n_per_s: float = 200.0
    max_force_n: Optional[float] = None
    passivity_margin: float = 0.9
    max_injected_power_w: float = 0.05
    max_force_reversals_hz: float = 20.0
    passivity_controller: bool = True
    realtime_priority: int = 0
    force_record_path: str = ''
    local_model: bool = True
    local_model_blend_s: float = 0.01

    def __post_init__(self) -> None:
        for name, lo, hi in (
            ('stiffness_n_per_m', 0.0, 1e5),
            ('damping_ns_per_m', -1e3, 1e3),
            ('feedforward_gain', 0.0, 1.0),
            ('local_model_blend_s', 1e-4, 1.0),
        ):
            object.__setattr__(self, name, check_real(name, getattr(self, name), lo=lo, hi=hi))
        if self.max_force_n is not None:
            v = check_real('max_force_n', self.max_force_n, lo=0.0, hi=1e3)
            object.__setattr__(self, 'max_force_n', v if v > 0.0 else None)
        object.__setattr__(
            self,
            'realtime_priority',
            check_int('realtime_priority', self.realtime_priority, lo=0, hi=99),
        )
        # Validate the safety ranges now, with a placeholder clamp.
        SafetyConfig(
            max_force_n=1.0,
            input_timeout_s=self.input_timeout_s,
            ramp_time_s=self.ramp_time_s,
            slew_rate_n_per_s=self.slew_rate_n_per_s,
            max_injected_power_w=self.max_injected_power_w,
            max_force_reversals_hz=self.max_force_reversals_hz,
            passivity_controller=self.passivity_controller,
        )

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
        v[SettingSlot.MAX_INJECTED_POWER] = self.max_injected_power_w
        v[SettingSlot.MAX_FORCE_REVERSALS] = self.max_force_reversals_hz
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
            self,
            stiffness_n_per_m=float(values[S.STIFFNESS]),
            damping_ns_per_m=float(values[S.DAMPING]),
            feedforward_gain=float(values[S.FEEDFORWARD_GAIN]),
            passivity_margin=float(values[S.PASSIVITY_MARGIN]),
            max_force_n=float(values[S.MAX_FORCE]),
            input_timeout_s=float(values[S.INPUT_TIMEOUT]),
            ramp_time_s=float(values[S.RAMP_TIME]),
            slew_rate_n_per_s=float(values[S.SLEW_RATE]),
            max_injected_power_w=float(values[S.MAX_INJECTED_POWER]),
            max_force_reversals_hz=float(values[S.MAX_FORCE_REVERSALS]),
        )


class ServoCore:
    """One servo tick, pure: no clocks, threads or I/O.

    Args:
        config: Servo settings.
        max_continuous_force_n: Device nominal continuous force [N].
        device_damping_ns_per_m: Device damping [N s/m] for the passivity bound.
        period_s: Servo period [s].
        max_stiffness_n_per_m: Device nominal max stiffness [N/m] or None.
    """

    def __init__(
        self,
        config: ServoConfig,
        *,
        max_continuous_force_n: float,
        device_damping_ns_per_m: float,
        period_s: float = 1e-3,
        max_stiffness_n_per_m: Optional[float] = None,
    ):
        self.period_s = float(period_s)
        self._device = dict(
            max_continuous_force_n=float(max_continuous_force_n),
            device_damping_ns_per_m=device_damping_ns_per_m,
            period_s=self.period_s,
            max_stiffness_n_per_m=max_stiffness_n_per_m,
        )
        self.config = config
        self.gains, safety_config = self.resolve(config, **self._device)
        self.safety = ForceSafety(safety_config)
        self._k = self.gains.stiffness_n_per_m
        self._b = self.gains.damping_ns_per_m
        self._ff = config.feedforward_gain
        self.local = LocalContactModel(config.local_model_blend_s) if config.local_model else None

    @staticmethod
    def resolve(
        config: ServoConfig,
        *,
        max_continuous_force_n: float,
        device_damping_ns_per_m: float,
        period_s: float,
        max_stiffness_n_per_m: Optional[float],
    ) -> tuple[CouplingGains, SafetyConfig]:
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
            stiffness_n_per_m=config.stiffness_n_per_m,
            damping_ns_per_m=config.damping_ns_per_m,
            device_damping_ns_per_m=device_damping_ns_per_m,
            period_s=period_s,
            margin=config.passivity_margin,
            max_stiffness_n_per_m=max_stiffness_n_per_m,
        )
        clamp = float(max_continuous_force_n)
        if config.max_force_n is not None:
            clamp = min(clamp, config.max_force_n)
        safety = SafetyConfig(
            max_force_n=clamp,
            input_timeout_s=config.input_timeout_s,
            ramp_time_s=config.ramp_time_s,
            slew_rate_n_per_s=config.slew_rate_n_per_s,
            period_s=period_s,
            max_injected_power_w=config.max_injected_power_w,
            max_force_reversals_hz=config.max_force_reversals_hz,
            passivity_controller=config.passivity_controller,
        )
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
        return cls(
            config,
            max_continuous_force_n=device.nominal_max_continuous_force_n,
            device_damping_ns_per_m=device.device_damping_ns_per_m,
            period_s=device.servo_period_s,
            max_stiffness_n_per_m=device.nominal_max_stiffness_n_per_m,
        )

    @property
    def force_clamp_n(self) -> float:
        """The safety clamp in use [N]."""
        return self.safety.config.max_force_n

    @property
    def stiffness_n_per_m(self) -> float:
        """Coupling stiffness rendered [N/m] (after the passivity clamp)."""
        return self._k

    @property
    def damping_ns_per_m(self) -> float:
        """Coupling damping rendered [N s/m] (after the passivity clamp)."""
        return self._b

    def step(
        self,
        sample: DeviceSample,
        *,
        now: float,
        proxy: Optional[np.ndarray] = None,
        feedback: Optional[np.ndarray] = None,
    ) -> np.ndarray:
        """Compute the safe force for one tick.

        Args:
            sample: The device reading.
            now: Current time [s] (same clock as the input receipt times).
            proxy: ``(x, y, z [m], receipt time [s][, free space][, contact model])``,
                shape (4,), (5,) or the proxy block (:class:`~haptic_bridge.shared.ProxySlot`),
                or None if none has arrived. A free-space flag > 0.5 means the
                simulator reports no contact: the spring term is left out (so the
                stylus does not drag the delayed proxy through free space); staleness
                still counts. With a contact model (and ``config.local_model``) the
                proxy is the model's at this tick's position (:mod:`haptic_bridge.local_model`).
            feedback: ``(fx, fy, fz [N], receipt time [s])``, shape (4,), or None.

        Returns:
            Force [N], shape (3,), to write to the device.
        """
        # Inputs that are required: the proxy always; the feedback only when fed forward.
        free = True     # no coupling spring this tick (the passivity controller's reset)
        if proxy is None:
            last_input = None
            spring = np.zeros(3)
        else:
            last_input = float(proxy[3])
            if self.local is not None and LocalContactModel.has_model(proxy):
                point, free = self.local.update(proxy, sample.position, now, self._k)
                spring = np.zeros(3) if free else self._k * (point - sample.position)
            elif proxy.shape[0] > 4 and proxy[4] > 0.5:
                spring = np.zeros(3)
            else:
                free = False
                spring = self._k * (proxy[:3] - sample.position)
        cmd = spring - self._b * sample.velocity
        if self._ff > 0.0:
            if feedback is None:
                last_input = None
            else:
                cmd = cmd + self._ff * feedback[:3]
                if feedback[0] or feedback[1] or feedback[2]:
                    free = False
                if last_input is not None:
                    last_input = min(last_input, float(feedback[3]))
        return self.safety.filter(cmd, now, last_input, position=sample.position, free=free)
