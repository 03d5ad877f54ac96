"""A stepped simulation with blow-up detection and recovery.

:class:`Simulation` owns a Model, an integrator, two ping-pong States and a
Control. After every step a :class:`StabilityMonitor` checks that the state
is finite and that the mechanical energy balance holds (for a passive,
damped body the energy H = kinetic + elastic + gravity - external work can
only fall; growth beyond a band means the integration is unstable). On a
violation the step is rolled back and retried with more substeps, then with
the implicit integrator; if that fails too, :class:`SimulationDiverged`
is raised naming the step and the cause. Nothing non-finite is ever left in
the published state.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import math
import time

import numpy as np

from . import kernels
from .integrators import ImplicitEuler, Integrator, SemiImplicitEuler, StepStats
from .model import Control, Model, State

__all__ = ['SimulationDiverged', 'StabilityMonitor', 'Simulation', 'Health']


class SimulationDiverged(RuntimeError):
    """The integration blew up and could not be recovered.

    Attributes:
        step: index of the step that failed.
        cause: 'non-finite state', 'energy growth' or 'runaway displacement'.
    """

    def __init__(self, step: int, cause: str, detail: str = ''):
        self.step = step
        self.cause = cause
        super().__init__(f'simulation diverged at step {step}: {cause}'
                         + (f' ({detail})' if detail else '')
                         + '; reduce dt, lower the moduli or use the implicit integrator.')


class StabilityMonitor:
    """Checks each step for non-finite values, energy growth and runaway motion.

    Args:
        model: the body.
        energy_band: allowed growth of H above its starting value, as a
            fraction of the largest energy scale seen so far.
        displacement_limit: allowed |x - X| as a multiple of the body's size.
    """

    def __init__(self, model: Model, *, energy_band: float = 0.5,
                 displacement_limit: float = 20.0):
        self.model = model
        self.energy_band = float(energy_band)
        size = float(np.linalg.norm(np.ptp(model.particle_rest_q, axis=0)))
        self.displacement_limit = displacement_limit * size
        # Energies below this are round-off: the energy of every inner spring stretched
        # by a micrometre per metre of body size.
        self.energy_floor = 0.5 * float(np.sum(model.inner_stiffness)
                                        + np.sum(model.spring_stiffness)) * (1e-6 * size) ** 2
        self._e = np.zeros(4)
        self.reset()

    def reset(self) -> None:
        """Forget the energy history (after refinement or a state reset)."""
        self.h_start = None
        self.scale = 0.0
        self.external_work = 0.0
        self.last = {'kinetic': 0.0, 'surface': 0.0, 'inner': 0.0, 'gravity': 0.0, 'total': 0.0}

    def energy(self, state: State) -> bool:
        """Evaluate the energies of ``state`` into ``self.last``; False if non-finite."""
        m = self.model
        ok = kernels.energies(state.particle_q, state.particle_qd, m.particle_mass,
                              m.inner_anchor, m.particle_rest_q, m.inner_stiffness,
                              m.spring_indices, m.spring_rest_length, m.spring_stiffness,
                              m.gravity, self._e)
        ke, pe_s, pe_in, pe_g = self._e
        self.last = {'kinetic': ke, 'surface': pe_s, 'inner': pe_in, 'gravity': pe_g,
                     'total': ke + pe_s + pe_in + pe_g}
        return bool(ok)

    def check(self, state: State, step_work_j: float) -> str | None:
        """Return the cause of instability after a step, or None when healthy."""
        if not self.energy(state):
            return 'non-finite state'
        if self.h_start is None:
            self.h_start = self.last['total'] - step_work_j
        work = self.external_work + step_work_j
        if not math.isfinite(work):
            return 'non-finite state'
        h = self.last['total'] - work
        scale_now = max(self.last['kinetic'] + self.last['surface'] + self.last['inner'],
                        abs(self.last['gravity']), abs(work))
        scale = max(self.scale, self.energy_floor)
        if h - self.h_start > self.energy_band * scale and scale_now > 2.0 * scale:
            return 'energy growth'
        disp = np.abs(state.particle_q - self.model.inner_anchor).max()
        if disp > self.displacement_limit:
            return 'runaway displacement'
        self.scale = max(self.scale, scale_now)
        self.external_work = work
        return None


@dataclass
class Health:
    """What the simulation reports to diagnostics."""

    steps: int = 0
    recoveries: int = 0
    last_recovery: str = ''
    integrator: str = ''
    substeps: int = 1
    cg_iterations: int = 0
    step_time_s: float = 0.0
    energy: dict = field(default_factory=dict)


class Simulation:
    """Model + integrator + ping-pong states + control, with recovery.

    Args:
        model: the body.
        integrator: any Integrator; default SemiImplicitEuler(substeps='auto').
        monitor: check every step (on) or not (off; a benchmark knob).
        max_recoveries_per_step: retries (doubling substeps, then implicit).
    """

    def __init__(self, model: Model, integrator: Integrator | None = None, *,
                 monitor: bool = True, max_recoveries_per_step: int = 3):
        self.model = model
        self.integrator = integrator or SemiImplicitEuler()
        self.state = model.state()
        self._next = model.state()
        self._backup = model.state()
        self.control = model.control()
        self.monitor = StabilityMonitor(model) if monitor else None
        self.max_recoveries_per_step = int(max_recoveries_per_step)
        self.health = Health(integrator=self.integrator.name)
        self._fallback: Integrator | None = None

    def reset(self) -> None:
        """Back to rest, external forces cleared."""
        self.state = self.model.state()
        self._next = self.model.state()
        self.control.clear()
        if self.monitor:
            self.monitor.reset()

    def volume(self) -> float:
        """Current eq. 4 volume [m^3]."""
        return self.model.volume(self.state.particle_q)

    def volume_variation_pct(self) -> float:
        """(V - V_rest) / V_rest in percent."""
        return 100.0 * (self.volume() / self.model.rest_volume - 1.0)

    def step(self, dt: float) -> StepStats:
        """Advance by dt [s]; recovers from instability or raises SimulationDiverged."""
        t0 = time.perf_counter()
        stats = self.integrator.step(self.model, self.state, self._next, dt, self.control)
        cause = self.monitor.check(self._next, stats.external_work_j) if self.monitor else None
        if cause is not None:
            stats = self._recover(dt, cause)
        else:
            self.state, self._next = self._next, self.state
        self.health.steps += 1
        self.health.substeps = stats.substeps
        self.health.cg_iterations = stats.cg_iterations
        self.health.step_time_s = time.perf_counter() - t0
        if self.monitor:
            self.health.energy = self.monitor.last
        return stats

    def _recover(self, dt: float, cause: str) -> StepStats:
        """Roll back and retry the step with smaller substeps, then implicitly."""
        step_index = self.state.step_count
        attempts = []
        base = self.integrator
        n_sub = base.substeps_for(self.model, dt, self.control) if isinstance(base, SemiImplicitEuler) else 1
        for k in range(self.max_recoveries_per_step):
            if isinstance(base, SemiImplicitEuler) and k < self.max_recoveries_per_step - 1:
                retry: Integrator = SemiImplicitEuler(substeps=n_sub * 4 ** (k + 1))
            else:
                if self._fallback is None:
                    self._fallback = ImplicitEuler(newton_iterations=2)
                retry = self._fallback
            stats = retry.step(self.model, self.state, self._next, dt, self.control)
            again = self.monitor.check(self._next, stats.external_work_j)
            attempts.append(f'{retry.name}x{stats.substeps}: {again or "ok"}')
            if again is None:
                self.state, self._next = self._next, self.state
                self.health.recoveries += 1
                self.health.last_recovery = (f'step {step_index}: {cause}, recovered with '
                                             f'{retry.name} ({stats.substeps} substeps)')
                return stats
        raise SimulationDiverged(step_index, cause, '; '.join(attempts))
