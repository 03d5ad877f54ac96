"""A bound on what the coupling may do to the hand, whoever sends the proxy.

The coupling renders whatever proxy arrives, so anyone who can publish one could
shake the stylus. :class:`InjectionLimiter` bounds that in the servo loop, in the
spirit of the time-domain passivity observer and controller of Hannaford and Ryu
(IEEE T-RO 18(1), 2002):

* **Observer.** The device holds each written force for one period, so the work it
  did on the hand over that period is exactly ``F_prev . (x_now - x_prev)`` [J]. The
  limiter keeps these works for the last :data:`INJECTION_WINDOW_S` (energy the hand
  pushed into the coupling counts negative, as it does in the passivity observer).
* **Controller.** Before a force is written, its work over the next period is
  predicted from the last displacement. If the window's energy plus that prediction
  would exceed ``max_power_w * INJECTION_WINDOW_S``, the force component along the
  motion is reduced (an added damping, Hannaford and Ryu's passivity controller) so
  that it does not: the net energy the device injects in any window of that length
  stays under the bound (up to one period's prediction error). A spring the hand
  pressed into within the window gives its energy back unhindered.
* **Reversals.** A force above :data:`REVERSAL_THRESHOLD_FRACTION` of the clamp that
  points against the last such force is a reversal; at most ``max_reversals_hz *
  INJECTION_WINDOW_S`` are let through per window; a further one has its component
  against the previous direction removed (the force may fall to zero, not flip).

Both stages only ever shorten the force, never lengthen or turn it towards the
motion, so the clamp and the passivity of the rest of the loop hold as before.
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
    """Injected-energy and force-reversal bounds of one device port (pure, per tick).

    Args:
        max_power_w: Most net energy per second the device may inject into the hand [W].
        max_reversals_hz: Most force reversals per second.
    """

    def __init__(self, *, max_power_w: float, max_reversals_hz: float):
        self.max_power_w = float(max_power_w)
        self.max_reversals_hz = float(max_reversals_hz)
        self._works: collections.deque = collections.deque()  # (time [s], work [J])
        self._window_energy_j = 0.0
        self._reversal_times: collections.deque = collections.deque()
        self._last_position: Optional[np.ndarray] = None
        self._last_force = np.zeros(3)
        self._reference: Optional[np.ndarray] = None  # unit direction of the last force
        self.energy_limited_ticks = 0
        self.reversal_blocked_ticks = 0
        self.reversal_count = 0

    def configure(self, *, max_power_w: float, max_reversals_hz: float) -> None:
        """New bounds at run time [W], [1/s]; the observed window is kept."""
        self.max_power_w = float(max_power_w)
        self.max_reversals_hz = float(max_reversals_hz)

    @property
    def window_energy_j(self) -> float:
        """Net energy the device injected over the last window [J] (negative: absorbed)."""
        return self._window_energy_j

    def limit(
        self, force: np.ndarray, now: float, *, position: Optional[np.ndarray], clamp_n: float
    ) -> np.ndarray:
        """The force to write instead of ``force`` [N], shape (3,) (never longer).

        Args:
            force: The force the earlier stages chose [N], shape (3,); not modified.
            now: Tick time [s], monotonic.
            position: Device position this tick [m], shape (3,), or None when unknown
                (the energy stage then only observes nothing; reversals still count).
            clamp_n: Force clamp [N] (sets the reversal threshold).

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
            out = self._bound_energy(out, now, position)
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

    def _bound_energy(self, out, now, position) -> np.ndarray:
        position = np.asarray(position, dtype=float)
        last = self._last_position
        self._last_position = position.copy()
        if last is None:
            return out
        step = position - last
        work = float(self._last_force @ step)  # exact for a force held over the period
        self._works.append((now, work))
        self._window_energy_j += work
        allowance = max(0.0, self.max_power_w * INJECTION_WINDOW_S - self._window_energy_j)
        predicted = float(out @ step)  # the next period moves like the last one
        step_sq = float(step @ step)
        if predicted > allowance and step_sq > 0.0:
            self.energy_limited_ticks += 1
            out = out - ((predicted - allowance) / step_sq) * step
        return out
