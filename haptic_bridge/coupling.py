"""Virtual coupling to the simulator's proxy, kept inside the passivity bound.

The servo loop renders ``F = k (x_proxy - x_device) - b v``. A sampled-data
spring-damper is passive (Colgate and Schenkel) when the device's own damping
``b_dev`` satisfies ``b_dev > k T / 2 + |b|`` for servo period ``T``. The
requested gains are clamped to a fraction ``margin`` of that budget so the
inequality holds strictly, and to the vendor's nominal maximum stiffness when
the device reports one. :class:`~haptic_bridge.replies.ReplyMatcher` says when there is
no contact to render (the spring term is then left out) and which replies are not this
bridge's at all; the force itself is computed each tick by
:meth:`haptic_bridge.servo_core.ServoCore.step`.
"""

from __future__ import annotations

import dataclasses
from typing import Optional

from deformable_haptics_common.validation import check_real

__all__ = ['CouplingGains', 'clamp_coupling']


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


def clamp_coupling(
    *,
    stiffness_n_per_m: float,
    damping_ns_per_m: float,
    device_damping_ns_per_m: float,
    period_s: float,
    margin: float = 0.9,
    max_stiffness_n_per_m: Optional[float] = None,
) -> CouplingGains:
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
    k = check_real('stiffness_n_per_m', stiffness_n_per_m, lo=0.0)
    b = check_real('damping_ns_per_m', damping_ns_per_m)
    b_dev = check_real('device_damping_ns_per_m', device_damping_ns_per_m, lo=0.0)
    period = check_real('period_s', period_s, lo=0.0, lo_open=True)
    m = check_real('margin', margin, lo=0.0, hi=1.0, lo_open=True, hi_open=True)
    reasons = []
    k_out, b_out = k, b
    if max_stiffness_n_per_m is not None:
        k_max = check_real('max_stiffness_n_per_m', max_stiffness_n_per_m, lo=0.0, lo_open=True)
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
            f'k and b scaled by {scale:.4g}'
        )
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
