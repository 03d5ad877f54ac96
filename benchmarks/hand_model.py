"""A hand holding the stylus: the device side of a co-simulation that can go unstable.

A prescribed-position device (:class:`benchmarks.teleop_cosim.PrescribedDevice`) moves
as scripted whatever force it feels, so a delayed loop can never oscillate with it.
:class:`HandDevice` is the device's moving mass plus the hand that holds it, driven by
the rendered force: the hand is an impedance (a spring and a damper, the grip and
arm's mechanical impedance) pulling the stylus towards a reference trajectory (the
motion the person intends), as in the human-arm models of Hogan (1985, the arm as an
impedance around an equilibrium trajectory) and the stylus-holding hand models of
Kuchenbecker, Park and Niemeyer (2003). Per axis, with the force ``F`` [N] the device
renders held over the servo period (zero-order hold, as a device does)::

    (m_device + m_hand) a = F + k_hand (x_ref - x) + b_hand (v_ref - v) - b_device v

The parameters, and why (:class:`HandParameters`):

- device moving mass 0.1 kg: a desktop device's effective mass at the tip (stylus,
  gimbal and links of a Touch-class device), rounded up;
- hand mass 0.05 kg: the fingers and the part of the hand that move with the
  stylus (Hajian and Howe 1997 measured 3.5 to 8.7 g for an index fingertip alone;
  a pen grip moves more of the hand);
- grip stiffness 300 N/m, damping 2 N s/m: a relaxed grip, inside the ranges reported
  for the hand and arm (stiffness 100 to 1000 N/m, Hogan; Mussa-Ivaldi, Hogan and Bizzi
  1985; fingertip 50 to 400 N/m and 1 to 4 N s/m, Hajian and Howe 1997). A relaxed,
  lightly damped grip (damping ratio 0.15 on the hand alone) is the hard case for a
  delayed loop: the less the hand dissipates, the more a delay's injected energy
  shows as oscillation;
- device friction 0 N s/m: the hand's damping is the only physical dissipation
  (conservative).

:class:`HandDevice` integrates these dynamics with semi-implicit Euler at
``substeps`` per servo period (0.1 ms by default: ``omega h`` about 0.01 at the stiffest
contact here), so the position it reports is the one the force actually produced.
"""
from __future__ import annotations

import dataclasses
from typing import Callable

import numpy as np

from deformable_haptics_common.validation import check_int, check_real
from haptic_bridge.device import DeviceSample

__all__ = ['HandParameters', 'HandDevice', 'press_reference']

_IDENTITY = np.eye(3)


@dataclasses.dataclass(frozen=True)
class HandParameters:
    """Mechanical parameters of the device and the hand holding it (see module docstring).

    Attributes:
        device_mass_kg: moving mass of the device at the stylus tip [kg], > 0.
        hand_mass_kg: mass of the hand moving with the stylus [kg], >= 0.
        grip_stiffness_n_per_m: the hand's stiffness about its reference [N/m], >= 0.
        grip_damping_ns_per_m: the hand's damping about its reference velocity [N s/m], >= 0.
        device_damping_ns_per_m: the device's own viscous friction [N s/m], >= 0.
    """

    device_mass_kg: float = 0.1
    hand_mass_kg: float = 0.05
    grip_stiffness_n_per_m: float = 300.0
    grip_damping_ns_per_m: float = 2.0
    device_damping_ns_per_m: float = 0.0

    def __post_init__(self):
        check_real('device_mass_kg', self.device_mass_kg, lo=0.0, lo_open=True, hi=100.0)
        check_real('hand_mass_kg', self.hand_mass_kg, lo=0.0, hi=100.0)
        check_real('grip_stiffness_n_per_m', self.grip_stiffness_n_per_m, lo=0.0, hi=1e5)
        check_real('grip_damping_ns_per_m', self.grip_damping_ns_per_m, lo=0.0, hi=1e3)
        check_real('device_damping_ns_per_m', self.device_damping_ns_per_m, lo=0.0, hi=1e3)

    @property
    def mass_kg(self) -> float:
        """Device and hand together [kg]."""
        return self.device_mass_kg + self.hand_mass_kg


Reference = Callable[[float], tuple[np.ndarray, np.ndarray]]
"""``reference(t) -> (x_ref [m] (3,), v_ref [m/s] (3,))``: the hand's intended motion."""


def press_reference(start_m, direction, *, depth_m: float, speed_m_per_s: float,
                    start_s: float = 0.2, hold_s: float = 1.0) -> Reference:
    """Press and release: still, in along ``direction`` by ``depth_m``, hold, back out.

    Args:
        start_m: where the hand starts [m], (3,).
        direction: press direction, (3,) (normalised here).
        depth_m: travel of the reference [m], > 0.
        speed_m_per_s: reference speed in and out [m/s], > 0.
        start_s: still time before moving [s].
        hold_s: hold time at the full depth [s].

    Returns:
        The reference, ``t -> (x_ref, v_ref)``; it ends at ``start_m`` after
        ``start_s + 2 depth / speed + hold_s``.
    """
    start = np.array(start_m, dtype=float).reshape(3)
    d = np.array(direction, dtype=float).reshape(3)
    norm = float(np.linalg.norm(d))
    if not np.isfinite(norm) or norm == 0.0:
        raise ValueError(f'direction must be a non-zero finite vector, got {direction!r}')
    d = d / norm
    depth = check_real('depth_m', depth_m, lo=0.0, lo_open=True, hi=1.0)
    speed = check_real('speed_m_per_s', speed_m_per_s, lo=0.0, lo_open=True, hi=10.0)
    t_in = depth / speed
    t0 = check_real('start_s', start_s, lo=0.0)
    t1 = t0 + t_in
    t2 = t1 + check_real('hold_s', hold_s, lo=0.0)
    t3 = t2 + t_in
    zero = np.zeros(3)

    def reference(t: float) -> tuple[np.ndarray, np.ndarray]:
        if t <= t0 or t >= t3:
            return start, zero
        if t < t1:
            return start + (t - t0) * speed * d, speed * d
        if t <= t2:
            return start + depth * d, zero
        return start + (t3 - t) * speed * d, -speed * d

    reference.duration_s = t3
    return reference


class HandDevice:
    """The device and the hand holding it, driven by the rendered force (a CosimDevice).

    Args:
        reference: the hand's intended motion, ``t -> (x_ref, v_ref)`` [m], [m/s].
        params: the mechanical parameters.
        substeps: integration steps per servo period, >= 1.
    """

    def __init__(self, reference: Reference, params: HandParameters | None = None, *,
                 substeps: int = 10):
        self.reference = reference
        self.params = params or HandParameters()
        self.substeps = check_int('substeps', substeps, lo=1, hi=10000)
        self.position = np.zeros(3)
        self.velocity = np.zeros(3)
        self.time_s = 0.0

    def _sample(self) -> DeviceSample:
        return DeviceSample(position=self.position.copy(), velocity=self.velocity.copy(),
                            rotation=_IDENTITY, buttons=0, timestamp=self.time_s)

    def reset(self, period_s: float) -> DeviceSample:
        """Start at the reference's first point, at rest; the first sample."""
        x_ref, v_ref = self.reference(0.0)
        self.position = np.array(x_ref, dtype=float)
        self.velocity = np.array(v_ref, dtype=float)
        self.time_s = 0.0
        return self._sample()

    def advance(self, force_n, dt: float) -> DeviceSample:
        """Hold ``force_n`` [N] (3,) for ``dt`` [s]; the next sample."""
        p = self.params
        force = np.asarray(force_n, dtype=float)
        h = dt / self.substeps
        inv_m = 1.0 / p.mass_kg
        k, b, bd = p.grip_stiffness_n_per_m, p.grip_damping_ns_per_m, p.device_damping_ns_per_m
        x, v = self.position, self.velocity
        t = self.time_s
        for _ in range(self.substeps):
            x_ref, v_ref = self.reference(t + 0.5 * h)
            a = (force + k * (x_ref - x) + b * (v_ref - v) - bd * v) * inv_m
            v = v + h * a
            x = x + h * v
            t += h
        self.position, self.velocity = x, v
        self.time_s = self.time_s + dt
        return self._sample()
