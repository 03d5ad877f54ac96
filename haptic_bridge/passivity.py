"""A bound on what the coupling may do to the hand, whoever sends the proxy.

The coupling renders whatever proxy arrives, so anyone who can publish one could
shake the stylus. :class:`InjectionLimiter` bounds that in the servo loop, in the
spirit of the time-domain passivity observer and controller of Hannaford and Ryu
(IEEE T-RO 18(1), 2002):

* **Observer.** The device holds each written force for one period, so the work it
  did on the hand over that period is exactly ``F_prev . (x_now - x_prev)`` [J]
  (energy the hand pushed into the coupling counts negative, as it does in the
  passivity observer). The limiter keeps three sums of these works: the net energy
  injected since construction (:attr:`InjectionLimiter.injected_energy_j`, the
  observer's figure), over the last :data:`INJECTION_WINDOW_S` (the windowed bound),
  and since the contact began (:attr:`InjectionLimiter.contact_energy_j`, the
  cumulative balance of the time-domain passivity controller).
* **Passivity controller** (``passivity_controller``, on by default). The coupling
  and the tissue behind it are passive when, from the start of a contact, the device
  has never given the hand more energy than the hand gave it: ``E(n) = sum F . dx <=
  0``. A delayed or jittered reply breaks that (a spring pressed with late forces
  pushes back harder than it was pushed). Before a force is written, its work over
  the next period is predicted from the last displacement; if ``E(n)`` plus that
  prediction would be positive, the force component along the motion is reduced
  (an added damping, Hannaford and Ryu's passivity controller) so that it is not:
  the device then injects no net energy over a contact (up to one period's
  prediction error per limited tick), whatever the delay. Credit and debt are not
  symmetric, so the policy cannot be exploited: on a tick with no coupling spring
  (free space, :meth:`InjectionLimiter.limit` ``free=True``) nothing is stored in the
  coupling, so the credit is forgotten (``E := max(E, 0)``: energy the hand put in
  and the environment dissipated can never be handed back later), while a debt (a
  prediction error, an injection while the controller was off) is carried on and
  must be absorbed first. Within one long contact the credit is what the hand put in
  and the coupling and tissue dissipated; the windowed bound below caps how fast it
  can be handed back. The prediction assumes the device moves smoothly (as a
  hand-held stylus does at 1 kHz); a position that jumps after a still tick is not
  predicted and its work is booked as a debt.
* **Windowed bound.** Whether or not the controller runs, if the last window's
  energy plus the prediction would exceed ``max_power_w * INJECTION_WINDOW_S``, the
  force along the motion is reduced the same way: the net energy the device injects
  in any window of that length stays under the bound (up to one period's prediction
  error), and within one long contact the controller's credit cannot be spent faster
  than ``max_power_w``. A spring the hand pressed into gives its energy back
  unhindered by either.
* **Reversals.** A force above :data:`REVERSAL_THRESHOLD_FRACTION` of the clamp that
  points against the last such force is a reversal; at most ``max_reversals_hz *
  INJECTION_WINDOW_S`` are let through per window; a further one has its component
  against the previous direction removed (the force may fall to zero, not flip).

Every stage only ever shortens the force, never lengthens it or turns it towards
the motion, so the clamp and the passivity of the rest of the loop hold as before.
"""

from __future__ import annotations

import collections
import math
from typing import Optional

import numpy as np

__all__ = [
    'INJECTION_WINDOW_S',
    'MAX_FORCE_REVERSALS_RANGE_HZ',
    'MAX_INJECTED_POWER_RANGE_W',
    'REVERSAL_THRESHOLD_FRACTION',
    'InjectionLimiter',
]

INJECTION_WINDOW_S = 1.0
"""Window of the injected-energy and reversal bounds [s]."""

REVERSAL_THRESHOLD_FRACTION = 0.1
"""A force counts for reversals above this fraction of the force clamp (noise near zero
does not)."""

MAX_INJECTED_POWER_RANGE_W = (0.001, 1.0)
"""Fixed range of the injected-power bound [W] (a 0.88 N device at 0.5 m/s: 0.44 W)."""

MAX_FORCE_REVERSALS_RANGE_HZ = (0.5, 50.0)
"""Fixed range of the reversal bound [1/s]."""


class InjectionLimiter:
    """Passivity controller, injected-energy and force-reversal bounds of one device port.

    Pure and per tick: no clocks or threads; a tick allocates only the working copy of
    the force, the one it returns and, on a limited tick, the shortened one (3-vectors).

    Args:
        max_power_w: Most net energy per second the device may inject into the hand [W].
        max_reversals_hz: Most force reversals per second.
        passivity_controller: Keep the contact's cumulative energy balance at or below
            zero (the time-domain passivity controller); False: only the windowed
            bound and the reversal bound act.

    Attributes:
        energy_limited_ticks: Ticks the windowed bound shortened the force.
        passivity_limited_ticks: Ticks the passivity controller (alone) shortened it.
        passivity_removed_j: Predicted work the two energy stages removed [J].
        credit_forgotten_j: Credit the controller forgot in free space [J].
        reversal_blocked_ticks, reversal_count: Reversals blocked and let through.
    """

    def __init__(self, *, max_power_w: float, max_reversals_hz: float,
                 passivity_controller: bool = True):
        self.max_power_w = float(max_power_w)
        self.max_reversals_hz = float(max_reversals_hz)
        self.passivity_controller = bool(passivity_controller)
        self._works: collections.deque = collections.deque()  # (time [s], work [J])
        self._window_energy_j = 0.0
        self._contact_energy_j = 0.0
        self._injected_energy_j = 0.0
        self._reversal_times: collections.deque = collections.deque()
        self._last_position = np.zeros(3)
        self._has_position = False
        self._step = np.zeros(3)
        self._last_force = np.zeros(3)
        self._reference: Optional[np.ndarray] = None  # unit direction of the last force
        self.energy_limited_ticks = 0
        self.passivity_limited_ticks = 0
        self.passivity_removed_j = 0.0
        self.credit_forgotten_j = 0.0
        self.reversal_blocked_ticks = 0
        self.reversal_count = 0

    def configure(self, *, max_power_w: float, max_reversals_hz: float,
                  passivity_controller: Optional[bool] = None) -> None:
        """New bounds at run time [W], [1/s]; the observed sums are kept.

        ``passivity_controller`` None keeps the controller as it is.
        """
        self.max_power_w = float(max_power_w)
        self.max_reversals_hz = float(max_reversals_hz)
        if passivity_controller is not None:
            self.passivity_controller = bool(passivity_controller)

    @property
    def window_energy_j(self) -> float:
        """Net energy the device injected over the last window [J] (negative: absorbed)."""
        return self._window_energy_j

    @property
    def contact_energy_j(self) -> float:
        """The passivity controller's balance: net energy injected since the contact began [J].

        Negative: the credit the hand gave the coupling; positive: a debt.
        """
        return self._contact_energy_j

    @property
    def injected_energy_j(self) -> float:
        """Net energy the device injected into the hand since construction [J].

        The observer's figure; negative: the hand did more work on the device.
        """
        return self._injected_energy_j

    def limit(
        self, force: np.ndarray, now: float, *, position: Optional[np.ndarray], clamp_n: float,
        free: bool = False,
    ) -> np.ndarray:
        """The force to write instead of ``force`` [N], shape (3,) (never longer).

        Args:
            force: The force the earlier stages chose [N], shape (3,); not modified.
            now: Tick time [s], monotonic.
            position: Device position this tick [m], shape (3,), or None when unknown
                (the energy stages then observe nothing; reversals still count).
            clamp_n: Force clamp [N] (sets the reversal threshold).
            free: No coupling spring this tick (free space): nothing is stored in the
                coupling, so the passivity controller forgets its credit (never a debt).

        Returns:
            The bounded force [N], shape (3,), a new array.
        """
        out = np.array(force, dtype=float)
        horizon = now - INJECTION_WINDOW_S
        works = self._works
        while works and works[0][0] <= horizon:
            self._window_energy_j -= works.popleft()[1]
        if not works:
            self._window_energy_j = 0.0  # no rounding drift over hours
        out = self._bound_reversals(out, now, horizon, clamp_n)
        if position is not None:
            out = self._bound_energy(out, now, position, free)
        self._last_force = out
        return out.copy()

    def _bound_reversals(self, out, now, horizon, clamp_n) -> np.ndarray:
        magnitude = math.hypot(out[0], out[1], out[2])
        if magnitude <= REVERSAL_THRESHOLD_FRACTION * clamp_n:
            return out
        ref = self._reference
        if ref is not None and float(out @ ref) < 0.0:
            times = self._reversal_times
            while times and times[0] <= horizon:
                times.popleft()
            if len(times) + 1 > self.max_reversals_hz * INJECTION_WINDOW_S:
                self.reversal_blocked_ticks += 1
                return out - float(out @ ref) * ref
            times.append(now)
            self.reversal_count += 1
        self._reference = out / magnitude
        return out

    def _bound_energy(self, out, now, position, free) -> np.ndarray:
        last = self._last_position
        step = self._step
        had_position = self._has_position
        np.subtract(position, last, out=step)
        last[:] = position
        self._has_position = True
        if not had_position:
            return out
        work = float(self._last_force @ step)  # exact for a force held over the period
        self._works.append((now, work))
        self._window_energy_j += work
        self._injected_energy_j += work
        balance = self._contact_energy_j + work
        if free and balance < 0.0:
            self.credit_forgotten_j -= balance
            balance = 0.0
        self._contact_energy_j = balance
        step_sq = float(step @ step)
        if step_sq <= 0.0:
            return out
        predicted = float(out @ step)  # the next period moves like the last one
        window_allowance = max(0.0, self.max_power_w * INJECTION_WINDOW_S
                               - self._window_energy_j)
        allowance = window_allowance
        if self.passivity_controller:
            allowance = min(allowance, max(0.0, -balance))
        if predicted > allowance:
            if predicted > window_allowance:
                self.energy_limited_ticks += 1
            else:
                self.passivity_limited_ticks += 1
            self.passivity_removed_j += predicted - allowance
            out = out - ((predicted - allowance) / step_sq) * step
        return out
