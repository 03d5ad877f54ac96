"""A stepped simulation with blow-up detection, recovery and sleeping.

:class:`Simulation` owns a Model, an integrator, two ping-pong States and a
Control. After every step a :class:`StabilityMonitor` checks that the state
is finite, that the mechanical energy balance holds (for a passive, damped
body the energy H = kinetic + elastic + gravity - external work can only
fall; growth beyond a band means the integration is unstable) and that no
node ran away. On a violation the step is rolled back and retried: with 4x
and 16x the explicit substeps, then with backward Euler (2 Newton
iterations), then with backward Euler on 4 and 16 sub-steps of dt. After
``switch_after`` consecutive recovered steps the simulation switches to the
integrator that recovered them (reported in :class:`Health`). A semi-implicit
step whose substeps would exceed the integrator's ``max_substeps`` (attachment
springs of a stiff contact on a light node can raise them at run time) is taken
by backward Euler instead, and counted (``Health.substep_cap_hits``): no step
does more than the cap's work. If every retry
fails, :class:`SimulationDiverged` is raised naming the step and the cause;
the published state is the last good one, so nothing non-finite is ever
published.

Sleeping: when the body is at rest (every free node slower than
``SleepPolicy.speed_m_s`` and the residual force would change no velocity by
more than that in one step) for ``SleepPolicy.after_steps`` steps, the
simulation sleeps: ``step`` only advances the clock. It wakes when the
control (external forces, attachment springs) or the state is changed from
outside, or on :meth:`Simulation.wake`.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import enum
import math
import time

import numba as nb
import numpy as np

from deformable_haptics_common.validation import check_int, check_real

from . import kernels
from .integrators import (ImplicitEuler, Integrator, SemiImplicitEuler, StepStats,
                          SubstepCapExceeded, default_integrator)
from .model import Control, Model, State
from .volume import volume_kernel

__all__ = ['SimulationDiverged', 'DivergenceCause', 'StabilityMonitor', 'Simulation', 'Health',
           'SleepPolicy']


class DivergenceCause(enum.StrEnum):
    """Why a step failed the stability check (``str(cause)`` is the value)."""

    NON_FINITE_STATE = 'non-finite state'
    ENERGY_GROWTH = 'energy growth'
    RUNAWAY_DISPLACEMENT = 'runaway displacement'


class SimulationDiverged(RuntimeError):
    """The integration blew up and could not be recovered.

    Attributes:
        step: index of the step that failed.
        cause: a DivergenceCause.
        attempts: what each retry did and how it ended.
    """

    def __init__(self, step: int, cause: DivergenceCause | str, detail: str = ''):
        self.step = step
        self.cause = DivergenceCause(cause)
        self.attempts = detail
        super().__init__(f'simulation diverged at step {step}: {self.cause}'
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
        self._springs = tuple(kernels.spring_arrays(model)[0])
        self._body = tuple(kernels.node_arrays(model))
        self.energy_band = float(energy_band)
        size = float(np.linalg.norm(np.ptp(model.particle_rest_q, axis=0)))
        self.displacement_limit = displacement_limit * size
        # Energies below this are round-off: the energy of every inner spring stretched
        # by a micrometre per metre of body size.
        self.energy_floor = 0.5 * float(np.sum(model.inner_stiffness)
                                        + np.sum(model.spring_stiffness)) * (1e-6 * size) ** 2
        self._e = np.zeros(4)
        self.last = {'kinetic': 0.0, 'surface': 0.0, 'inner': 0.0, 'gravity': 0.0, 'total': 0.0}
        self.reset()

    def reset(self) -> None:
        """Forget the energy history (after refinement or a state reset)."""
        self.h_start = None
        self.scale = 0.0
        self.external_work = 0.0
        for key in self.last:
            self.last[key] = 0.0

    def energy(self, state: State) -> bool:
        """Evaluate the energies of ``state`` into ``self.last``; False if non-finite."""
        m = self.model
        ok = kernels.energies(state.particle_q, state.particle_qd, m.particle_rest_q,
                              self._body, self._springs, self._e)
        ke, pe_s, pe_in, pe_g = self._e
        if m.volume_stiffness > 0.0:
            dv = volume_kernel(state.particle_q, m.tri_indices) - m.rest_volume
            pe_in += 0.5 * m.volume_stiffness * dv * dv     # the volume term counts as inner
        last = self.last          # updated in place: the hot path allocates nothing
        last['kinetic'] = ke
        last['surface'] = pe_s
        last['inner'] = pe_in
        last['gravity'] = pe_g
        last['total'] = ke + pe_s + pe_in + pe_g
        return bool(ok)

    def check(self, state: State, step_work_j: float) -> DivergenceCause | None:
        """Return the cause of instability after a step, or None when healthy.

        Only a healthy step is committed to the energy history, so a rejected
        step can be retried against the same reference.
        """
        if not self.energy(state):
            return DivergenceCause.NON_FINITE_STATE
        if not math.isfinite(step_work_j):
            return DivergenceCause.NON_FINITE_STATE
        last = self.last
        h_start = last['total'] - step_work_j if self.h_start is None else self.h_start
        work = self.external_work + step_work_j
        h = last['total'] - work
        scale_now = max(last['kinetic'] + last['surface'] + last['inner'],
                        abs(last['gravity']), abs(work))
        scale = max(self.scale, self.energy_floor)
        if h - h_start > self.energy_band * scale and scale_now > 2.0 * scale:
            return DivergenceCause.ENERGY_GROWTH
        disp = kernels.max_abs_displacement(state.particle_q, self.model.inner_anchor)
        if not disp <= self.displacement_limit:
            return DivergenceCause.RUNAWAY_DISPLACEMENT if math.isfinite(disp) \
                else DivergenceCause.NON_FINITE_STATE
        self.h_start = h_start
        self.scale = max(self.scale, scale_now)
        self.external_work = work
        return None


@dataclass(frozen=True)
class SleepPolicy:
    """When a body at rest stops being integrated.

    Attributes:
        speed_m_s: every free node slower than this [m/s], and the residual
            force changes no velocity by more than this in one step.
        after_steps: consecutive resting steps before sleeping.
    """

    speed_m_s: float = 1e-7
    after_steps: int = 20

    def __post_init__(self):
        check_real('speed_m_s', self.speed_m_s, lo=0.0, lo_open=True)
        check_int('after_steps', self.after_steps, lo=1)


@dataclass
class Health:
    """What the simulation reports to diagnostics.

    Attributes:
        steps: step calls so far.
        recoveries: steps that failed a check and were recovered by a retry.
        recovery_causes: recoveries per DivergenceCause.
        last_recovery: text of the last recovery ('step k: cause, recovered with ...').
        switched_integrator: text of the last switch of the main integrator ('' if none).
        integrator: name of the integrator now in use.
        substeps, cg_iterations, cg_residual: of the last integrated step.
        capped_solves: integrated steps whose linear solve stopped at its
            iteration cap above tolerance (see StepStats.cg_capped).
        substep_cap_hits: explicit steps that would have needed more substeps than
            ``max_substeps`` and were taken by backward Euler instead;
            ``last_substep_cap``: the text of the last one.
        step_time_s: wall time of the last step call [s].
        sleeping: whether the body sleeps now; slept_steps: steps skipped asleep.
        energy: the monitor's last energies [J].
    """

    steps: int = 0
    recoveries: int = 0
    recovery_causes: dict = field(default_factory=dict)
    last_recovery: str = ''
    switched_integrator: str = ''
    integrator: str = ''
    substeps: int = 1
    cg_iterations: int = 0
    cg_residual: float = 0.0
    capped_solves: int = 0
    substep_cap_hits: int = 0
    last_substep_cap: str = ''
    step_time_s: float = 0.0
    sleeping: bool = False
    slept_steps: int = 0
    energy: dict = field(default_factory=dict)


@nb.njit(cache=True, nogil=True)
def _rows_equal(a, rows, snap):
    """a[rows] == snap exactly (snap shape (len(rows), 3))."""
    for k in range(rows.shape[0]):
        i = rows[k]
        for c in range(a.shape[1]):
            if a[i, c] != snap[k, c]:
                return False
    return True


@nb.njit(cache=True, nogil=True)
def _copy_rows(a, rows, snap):
    for k in range(rows.shape[0]):
        i = rows[k]
        for c in range(a.shape[1]):
            snap[k, c] = a[i, c]


class _ControlSnapshot:
    """A copy of a Control, compared without allocating (allocates only on change)."""

    def __init__(self, n: int):
        self.mode = 'empty'
        self.active = np.zeros(0, dtype=np.int64)
        self.rows = np.zeros((0, 3))
        self.full = np.zeros((n, 3))
        self.att_nodes = np.zeros(0, dtype=np.int64)
        self.att_target = np.zeros((0, 3))
        self.att_k = np.zeros(0)

    def take(self, c: Control) -> None:
        if c.active is None:
            self.mode = 'all'
            np.copyto(self.full, c.particle_f)
        elif c.active.shape[0] == 0:
            self.mode = 'empty'
        else:
            self.mode = 'rows'
            self.active = c.active.copy()
            self.rows = np.ascontiguousarray(c.particle_f[c.active])
        self.att_nodes = c.attach_nodes.copy()
        self.att_target = c.attach_target.copy()
        self.att_k = c.attach_stiffness.copy()

    def same(self, c: Control) -> bool:
        if c.active is None:
            if self.mode != 'all' or not kernels.arrays_equal(c.particle_f, self.full):
                return False
        elif c.active.shape[0] == 0:
            if self.mode != 'empty':
                return False
        else:
            if self.mode != 'rows' or c.active.shape != self.active.shape \
                    or not np.array_equal(c.active, self.active) \
                    or not _rows_equal(c.particle_f, c.active, self.rows):
                return False
        if c.contact_nodes.shape[0] or c.attach_nodes.shape != self.att_nodes.shape:
            return False            # point contacts are set anew every step
        if c.attach_nodes.shape[0] == 0:
            return True
        return (np.array_equal(c.attach_nodes, self.att_nodes)
                and kernels.arrays_equal(c.attach_target, self.att_target)
                and kernels.arrays_equal(c.attach_stiffness, self.att_k))


class Simulation:
    """Model + integrator + ping-pong states + control, with recovery and sleeping.

    Args:
        model: the body.
        integrator: an Integrator bound to ``model``; default
            :func:`default_integrator` (implicit, prefactored: a real mesh with tiny
            triangles would need 1e5 explicit substeps per step).
        monitor: check every step (on) or not (off; a benchmark knob: without
            the monitor nothing stops a non-finite state).
        max_recoveries_per_step: retries per failed step (see the module
            docstring for their order); 0 raises at the first failure.
        switch_after: consecutive recovered steps after which the integrator
            that recovered them becomes the main one (0: never switch).
        sleep: a SleepPolicy, or None to integrate every step.
    """

    def __init__(self, model: Model, integrator: Integrator | None = None, *,
                 monitor: bool = True, max_recoveries_per_step: int = 5,
                 switch_after: int = 3, sleep: SleepPolicy | None = SleepPolicy()):
        if not isinstance(model, Model):
            raise TypeError(f'model must be a Model, got {type(model).__name__}')
        if integrator is not None and not isinstance(integrator, Integrator):
            raise TypeError(f'integrator must be an Integrator, got {type(integrator).__name__}')
        if integrator is not None and integrator.model is not model:
            raise ValueError('integrator is bound to another model: build it for this one '
                             '(integrator.with_model(model) or make_integrator(kind, model))')
        check_int('max_recoveries_per_step', max_recoveries_per_step, lo=0)
        check_int('switch_after', switch_after, lo=0)
        if sleep is not None and not isinstance(sleep, SleepPolicy):
            raise TypeError(f'sleep must be a SleepPolicy or None, got {type(sleep).__name__}')
        self.model = model
        self.integrator = integrator or default_integrator(model)
        self.state = model.state()
        self._next = model.state()
        self.control = model.control()
        self.monitor = StabilityMonitor(model) if monitor else None
        self.max_recoveries_per_step = int(max_recoveries_per_step)
        self.switch_after = int(switch_after)
        self.sleep_policy = sleep
        self.health = Health(integrator=self.integrator.name)
        self._retry_cache: dict = {}
        self._consecutive_recoveries = 0
        self._last_recovered_with: Integrator | None = None
        # Sleep bookkeeping (buffers allocated once).
        self._rest_steps = 0
        self._asleep = False
        self._snap_control = _ControlSnapshot(model.particle_count)
        self._snap_q = np.zeros_like(model.particle_rest_q)
        self._snap_qd = np.zeros_like(model.particle_rest_q)
        self._rest_f = np.zeros_like(model.particle_rest_q)
        self._springs = self.integrator.full_set.springs
        self._body = tuple(self.integrator.nodes)
        self._volume = tuple(kernels.volume_term(model))
        self._no_inputs = kernels.no_inputs(model.particle_count)
        self._all_nodes = np.arange(model.particle_count, dtype=self.integrator.springs.si.dtype)
        self._scratch = np.zeros((5, kernels.SPRING_BLOCK))
        self._stats_asleep = StepStats(substeps=0)

    # --- public helpers ----------------------------------------------------------------
    def with_model(self, model: Model, state: State | None = None) -> 'Simulation':
        """This simulation's settings on another model (after a refinement or a new material).

        The integrator keeps its kind and settings; monitor, recovery and sleep
        settings carry over. ``state`` (same particle count as ``model``) is copied in;
        without it the body starts at the model's rest.
        """
        sim = Simulation(model, self.integrator.with_model(model),
                         monitor=self.monitor is not None,
                         max_recoveries_per_step=self.max_recoveries_per_step,
                         switch_after=self.switch_after, sleep=self.sleep_policy)
        if state is not None:
            sim.state.assign(state)
        return sim

    def set_integrator_options(self, **options) -> None:
        """Live integrator settings, e.g. ``newton_iterations``, ``cg_tolerance``.

        Applied to the running integrator (also when recovery switched to another
        one), validated as at construction; a setting the running integrator does
        not have is ignored.
        """
        known = self.integrator.options()
        self.integrator.set_options(**{k: v for k, v in options.items() if k in known})

    def reset(self) -> None:
        """Back to rest, external forces and attachments cleared, awake."""
        self.state = self.model.state()
        self._next = self.model.state()
        self.control.clear()
        self.control.clear_attachments()
        if self.monitor:
            self.monitor.reset()
        self.wake()

    def wake(self) -> None:
        """Integrate again from the next step on."""
        self._asleep = False
        self._rest_steps = 0
        self.health.sleeping = False

    @property
    def sleeping(self) -> bool:
        """Whether the body sleeps (``step`` only advances the clock)."""
        return self._asleep

    def volume(self) -> float:
        """Current eq. 4 volume [m^3]."""
        return self.model.volume(self.state.particle_q)

    def volume_variation_pct(self) -> float:
        """(V - V_rest) / V_rest in percent."""
        return 100.0 * (self.volume() / self.model.rest_volume - 1.0)

    # --- stepping ----------------------------------------------------------------------
    def step(self, dt: float) -> StepStats:
        """Advance by dt [s]; recovers from instability or raises SimulationDiverged."""
        t0 = time.perf_counter()
        if self._asleep:
            if self._still_asleep():
                self.state.time += dt
                self.state.step_count += 1
                self.health.steps += 1
                self.health.slept_steps += 1
                self.health.step_time_s = time.perf_counter() - t0
                return self._stats_asleep
            if self.monitor is not None and not (
                    kernels.arrays_equal(self.state.particle_q, self._snap_q)
                    and kernels.arrays_equal(self.state.particle_qd, self._snap_qd)):
                # The state was replaced from outside: its energy is a new reference.
                self.monitor.reset()
            self.wake()
        try:
            stats = self.integrator.step(self.state, self._next, dt, self.control)
        except SubstepCapExceeded as exc:   # raised before the explicit step did anything
            stats = self._step_over_cap(dt, exc)
        cause = self.monitor.check(self._next, stats.external_work_j) if self.monitor else None
        if cause is not None:
            stats = self._recover(dt, cause)
        else:
            self._consecutive_recoveries = 0
            self.state, self._next = self._next, self.state
        self.health.steps += 1
        self.health.substeps = stats.substeps
        self.health.cg_iterations = stats.cg_iterations
        self.health.cg_residual = stats.cg_residual
        if stats.cg_capped:
            self.health.capped_solves += 1
        if self.monitor:
            self.health.energy = self.monitor.last
        if self.sleep_policy is not None:
            self._maybe_sleep(dt)
        self.health.step_time_s = time.perf_counter() - t0
        return stats

    def _still_asleep(self) -> bool:
        s = self.state
        return (self._snap_control.same(self.control)
                and kernels.arrays_equal(s.particle_q, self._snap_q)
                and kernels.arrays_equal(s.particle_qd, self._snap_qd))

    def _maybe_sleep(self, dt: float) -> None:
        policy = self.sleep_policy
        q, qd, m = self.state.particle_q, self.state.particle_qd, self.model
        vmax, _ = kernels.max_speed_and_accel(qd, self._rest_f, m.particle_inv_mass)  # speeds only
        if not vmax < policy.speed_m_s:
            self._rest_steps = 0
            return
        # Slow everywhere: check the residual force too (one force evaluation).
        inputs = kernels.inputs_from_control(self.control, self._no_inputs)
        kernels.total_forces(q, qd, self._rest_f, self._all_nodes, m.particle_count,
                             self._springs, self._springs[0].shape[0], self._body, inputs,
                             self._scratch)
        if m.volume_stiffness > 0.0:
            kernels.volume_forces_add(q, self._rest_f, self._volume)
        _, amax = kernels.max_speed_and_accel(qd, self._rest_f, m.particle_inv_mass)
        if not amax * dt < policy.speed_m_s:
            self._rest_steps = 0
            return
        self._rest_steps += 1
        if self._rest_steps >= policy.after_steps:
            self._asleep = True
            self.health.sleeping = True
            self._snap_control.take(self.control)
            np.copyto(self._snap_q, q)
            np.copyto(self._snap_qd, qd)

    def _step_over_cap(self, dt: float, exc: SubstepCapExceeded) -> StepStats:
        """This step by backward Euler: the explicit one would need more than its cap."""
        key = ('over_cap',)
        if key not in self._retry_cache:
            self._retry_cache[key] = ImplicitEuler(self.model, newton_iterations=2,
                                                   cg_tolerance=1e-4)
        fallback = self._retry_cache[key]
        self.health.substep_cap_hits += 1
        self.health.last_substep_cap = (
            f'step {self.state.step_count}: {exc.needed} substeps needed, above '
            f'max_substeps = {exc.cap}: taken by {fallback.name}')
        return fallback.step(self.state, self._next, dt, self.control)

    # --- recovery ----------------------------------------------------------------------
    def _retry_plan(self, dt: float) -> list[tuple[Integrator, int]]:
        """(integrator, sub-steps of dt) for each retry, in order."""
        base = self.integrator
        plan: list[tuple[Integrator, int]] = []
        if isinstance(base, SemiImplicitEuler):
            n_sub = base.substeps_for(dt, self.control)
            for factor in (4, 16):
                if base.max_substeps is not None and n_sub * factor > base.max_substeps:
                    break           # over the work bound: go straight to backward Euler
                key = ('explicit', n_sub * factor)
                if key not in self._retry_cache:
                    self._retry_cache[key] = SemiImplicitEuler(
                        self.model, substeps=n_sub * factor, max_substeps=base.max_substeps)
                plan.append((self._retry_cache[key], 1))
        for splits, newton in ((1, 2), (4, 3), (16, 3)):
            key = ('implicit', newton)
            if key not in self._retry_cache:
                self._retry_cache[key] = ImplicitEuler(self.model, newton_iterations=newton,
                                                       cg_tolerance=1e-8, cg_max_iterations=500)
            plan.append((self._retry_cache[key], splits))
        return plan

    def _recover(self, dt: float, cause: DivergenceCause) -> StepStats:
        """Roll back and retry the step (more substeps, then implicit, then split)."""
        step_index = self.state.step_count
        attempts = []
        plan = self._retry_plan(dt)[:self.max_recoveries_per_step]
        for retry, splits in plan:
            stats, again = self._attempt(retry, dt, splits)
            attempts.append(f'{retry.name} x{stats.substeps} on {splits} sub-steps: '
                            f'{again or "ok"}')
            if again is None:
                self.state, self._next = self._next, self.state
                self.health.recoveries += 1
                self.health.recovery_causes[cause] = self.health.recovery_causes.get(cause, 0) + 1
                self.health.last_recovery = (f'step {step_index}: {cause}, recovered with '
                                             f'{retry.name} ({stats.substeps} substeps, '
                                             f'{splits} sub-steps of dt)')
                self._note_recovery(retry, splits)
                return stats
        raise SimulationDiverged(step_index, cause, '; '.join(attempts))

    def _attempt(self, retry: Integrator, dt: float, splits: int):
        """Integrate state -> _next with ``splits`` sub-steps; monitor each sub-step."""
        h = dt / splits
        src = self.state
        stats = None
        saved = (self.monitor.h_start, self.monitor.scale, self.monitor.external_work)
        for k in range(splits):
            stats = retry.step(src, self._next, h, self.control)
            again = self.monitor.check(self._next, stats.external_work_j)
            if again is not None:
                self.monitor.h_start, self.monitor.scale, self.monitor.external_work = saved
                return stats, again
            src = self._next
        self._next.step_count = self.state.step_count + 1
        return stats, None

    def _note_recovery(self, retry: Integrator, splits: int) -> None:
        if retry is self._last_recovered_with:
            self._consecutive_recoveries += 1
        else:
            self._consecutive_recoveries = 1
            self._last_recovered_with = retry
        if self.switch_after and self._consecutive_recoveries >= self.switch_after \
                and splits == 1 and retry is not self.integrator:
            old = self.integrator.name
            self.integrator = retry
            self.health.integrator = retry.name
            self.health.switched_integrator = (f'step {self.state.step_count}: switched from '
                                               f'{old} to {retry.name} after '
                                               f'{self._consecutive_recoveries} recovered steps')
            self._consecutive_recoveries = 0
