"""Virtual coupling to the simulator's proxy, kept inside the passivity bound.

The servo loop renders ``F = k (x_proxy - x_device) - b v``. A sampled-data
spring-damper is passive (Colgate and Schenkel) when the device's own damping
``b_dev`` satisfies ``b_dev > k T / 2 + |b|`` for servo period ``T``. The
requested gains are clamped to a fraction ``margin`` of that budget so the
inequality holds strictly, and to the vendor's nominal maximum stiffness when
the device reports one.
"""
from __future__ import annotations

import dataclasses
import math
import numbers
from typing import Optional

import numpy as np

__all__ = ['CouplingGains', 'clamp_coupling', 'coupling_force']


def _real(name: str, value, *, minimum: Optional[float] = None, allow_negative: bool = True) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f'{name} must be a real number, got {type(value).__name__}')
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f'{name} must be finite, got {value}')
    if not allow_negative and v < 0.0:
        raise ValueError(f'{name} must be >= 0, got {value}')
    if minimum is not None and v <= minimum:
        raise ValueError(f'{name} must be > {minimum}, got {value}')
    return v


@dataclasses.dataclass(frozen=True)
class CouplingGains:
    """Gains actually rendered, after clamping.

    Attributes:
        stiffness_n_per_m: Rendered k [N/m].
        damping_ns_per_m: Rendered b [N s/m] (sign kept from the request).
        requested_stiffness_n_per_m: k asked for [N/m].
        requested_damping_ns_per_m: b asked for [N s/m].
        clamped: True when either gain was reduced.
        reason: Which bound acted ('' when none).
        passivity_budget_ns_per_m: ``margin * b_dev`` [N s/m], the most
            ``k T / 2 + |b|`` may be.
    """

    stiffness_n_per_m: float
    damping_ns_per_m: float
    requested_stiffness_n_per_m: float
    requested_damping_ns_per_m: float
    clamped: bool
    reason: str
    passivity_budget_ns_per_m: float


def clamp_coupling(*, stiffness_n_per_m: float, damping_ns_per_m: float,
                   device_damping_ns_per_m: float, period_s: float, margin: float = 0.9,
                   max_stiffness_n_per_m: Optional[float] = None) -> CouplingGains:
    """Clamp coupling gains so that ``k T / 2 + |b| <= margin * b_dev``.

    When the bound is exceeded both gains are scaled by the same factor (the
    ratio k/b, i.e. the coupling's time constant, is kept).

    Args:
        stiffness_n_per_m: Requested k [N/m], >= 0.
        damping_ns_per_m: Requested b [N s/m] (may be negative; |b| counts).
        device_damping_ns_per_m: Device damping b_dev [N s/m], >= 0. Zero
            means no passive coupling exists: both gains become 0.
        period_s: Servo period T [s], > 0.
        margin: Fraction of b_dev allowed, in (0, 1); below 1 so the strict
            inequality holds.
        max_stiffness_n_per_m: Vendor's nominal max stiffness [N/m], or None.

    Returns:
        The rendered gains and why they were clamped.
    """
    k = _real('stiffness_n_per_m', stiffness_n_per_m, allow_negative=False)
    b = _real('damping_ns_per_m', damping_ns_per_m)
    b_dev = _real('device_damping_ns_per_m', device_damping_ns_per_m, allow_negative=False)
    period = _real('period_s', period_s, minimum=0.0)
    m = _real('margin', margin, minimum=0.0)
    if m >= 1.0:
        raise ValueError(f'margin must be in (0, 1), got {margin}')
    reasons = []
    k_out, b_out = k, b
    if max_stiffness_n_per_m is not None:
        k_max = _real('max_stiffness_n_per_m', max_stiffness_n_per_m, minimum=0.0)
        if k_out > k_max:
            k_out = k_max
            reasons.append(f'k capped at the device nominal max stiffness {k_max:g} N/m')
    budget = m * b_dev
    need = k_out * period / 2.0 + abs(b_out)
    if need > budget:
        scale = budget / need if need > 0.0 else 0.0
        k_out *= scale
        b_out *= scale
        reasons.append(
            f'k T/2 + |b| = {need:g} N s/m exceeds {m:g} x device damping {b_dev:g} N s/m; '
            f'k and b scaled by {scale:.4g}')
    clamped = (k_out != k) or (b_out != b)
    return CouplingGains(
        stiffness_n_per_m=k_out,
        damping_ns_per_m=b_out,
        requested_stiffness_n_per_m=k,
        requested_damping_ns_per_m=b,
        clamped=clamped,
        reason='; '.join(reasons),
        passivity_budget_ns_per_m=budget,
    )


def coupling_force(gains: CouplingGains, proxy_position: np.ndarray, device_position: np.ndarray,
                   device_velocity: np.ndarray) -> np.ndarray:
    """Spring-damper force ``k (x_proxy - x_device) - b v``.

    Args:
        gains: Clamped gains.
        proxy_position: Proxy position [m], shape (3,).
        device_position: Stylus position [m], shape (3,).
        device_velocity: Stylus velocity [m/s], shape (3,).

    Returns:
        Force on the stylus [N], shape (3,).
    """
    return (gains.stiffness_n_per_m * (np.asarray(proxy_position) - np.asarray(device_position))
            - gains.damping_ns_per_m * np.asarray(device_velocity))
