"""Integrators: bound to one model at construction, ``step(state_in, state_out, dt, control)``.

* :class:`SemiImplicitEuler` - symplectic Euler, explicit; substeps
  automatically so the step never exceeds the model's stable explicit step
  (``substeps='auto'``), so it is stable by construction at any dt.
* :class:`ImplicitEuler` - backward Euler with Newton iterations on a
  positive semi-definite spring Hessian, solved by block-Jacobi CG in a
  compiled kernel; unconditionally stable, for stiff tissue-like moduli.
* :class:`~deformable_sim.prefactored.PrefactoredImplicitEuler` - the same
  equations, CG preconditioned by a prefactored sparse Cholesky.
* :class:`CompiledImplicitEuler` - ImplicitEuler's Newton and PCG with the
  whole step in one compiled call and the PCG's vector passes fused; two
  Newton iterations of at most 50 PCG iterations by default (the library
  default: faster than both at equal settings, and at its defaults a third of
  ImplicitEuler's one-iteration error for 1.2x its time).

An integrator binds its model when it is built (newton-physics style): it
sorts the springs, gathers the per-node constants into kernel bundles and
allocates its work arrays once, so a step allocates nothing. For another
model (a refinement, a new material) build another one with
:meth:`Integrator.with_model`; :func:`make_integrator` builds one by
:class:`IntegratorKind`. ``state_in`` and ``state_out`` may be the same object.

A step integrates the nodes and springs of an :class:`ActiveSet`: all free
nodes and all springs, unless a subclass narrows it through the
:meth:`Integrator._active_set` hook (the active-region integrators of
:mod:`deformable_sim.active_region`).
"""
from __future__ import annotations

from dataclasses import dataclass
import enum
import math
import warnings

import numba as nb
import numpy as np

from deformable_haptics_common.validation import check_choice, check_int, check_real

from . import implicit_kernels as ik
from . import kernels
from .model import Control, Model, State

__all__ = ['Integrator', 'IntegratorKind', 'SemiImplicitEuler', 'ImplicitEuler', 'StepStats',
           'ActiveSet', 'make_integrator', 'default_integrator', 'SubstepCapExceeded',
           'SolverCapWarning', 'check_dt', 'explicit_substeps', 'CompiledImplicitEuler']


class IntegratorKind(enum.StrEnum):
    """The integrators :func:`make_integrator` builds (values: the ROS parameter's names)."""

    SEMI_IMPLICIT_EULER = 'semi_implicit_euler'
    IMPLICIT_EULER = 'implicit_euler'
    PREFACTORED_IMPLICIT_EULER = 'prefactored_implicit_euler'
    COMPILED_IMPLICIT_EULER = 'compiled_implicit_euler'
    COMPILED_BDF2 = 'compiled_bdf2'
    ACTIVE_REGION_SEMI_IMPLICIT_EULER = 'active_region_semi_implicit_euler'
    ACTIVE_REGION_IMPLICIT_EULER = 'active_region_implicit_euler'
    ACTIVE_REGION_COMPILED_IMPLICIT_EULER = 'active_region_compiled_implicit_euler'


class SubstepCapExceeded(RuntimeError):
    """An explicit step would need more substeps than the integrator's ``max_substeps``.

    Attributes:
        needed: substeps the stability bound asks for.
        cap: the integrator's max_substeps.
        stable_dt: the stable explicit substep [s].
    """

    def __init__(self, needed: int, cap: int, stable_dt: float, dt: float):
        self.needed = needed
        self.cap = cap
        self.stable_dt = stable_dt
        super().__init__(
            f'semi-implicit Euler would need {needed} substeps for dt = {dt:g} s (stable '
            f'substep {stable_dt:.3g} s), above max_substeps = {cap}: the model has a node '
            'with a tiny mass or a very stiff spring (Model.node_stiffness_bound / '
            'particle_mass). Use an implicit integrator (PrefactoredImplicitEuler, '
            'ImplicitEuler), or raise max_substeps (None: no cap) and accept the cost.')


class SolverCapWarning(RuntimeWarning):
    """A linear solve stopped at its iteration cap before reaching its tolerance."""


@dataclass
class StepStats:
    """What the last step did (for diagnostics).

    Attributes:
        substeps: explicit substeps taken (1 for the implicit integrators).
        newton_iterations: Newton iterations taken.
        cg_iterations: linear-solver iterations over all Newton iterations.
        cg_residual: relative residual of the last linear solve.
        cg_capped: linear solves that stopped at their iteration cap above tolerance.
        external_work_j: work of external forces and attachment springs [J].
    """

    substeps: int = 1
    newton_iterations: int = 0
    cg_iterations: int = 0
    cg_residual: float = 0.0
    cg_capped: int = 0
    external_work_j: float = 0.0


@dataclass
class ActiveSet:
    """The nodes and springs one step integrates.

    Attributes:
        nodes: node indices, (N,) unsigned; the first ``node_count`` are integrated
            (free nodes only).
        node_count: how many.
        springs: kernel bundle of springs; the first ``spring_count`` are evaluated.
        spring_count: how many.
    """

    nodes: np.ndarray
    node_count: int
    springs: tuple
    spring_count: int


def check_dt(dt) -> float:
    """dt [s] as a float, or ValueError/TypeError naming ``dt``."""
    if isinstance(dt, State):
        raise TypeError('step(state_in, state_out, dt, control=None): an integrator is bound '
                        'to its model when built, so step takes no model argument')
    return check_real('dt', dt, lo=0.0, lo_open=True)


class Integrator:
    """Base: the bound model's kernel bundles, the active-set hook, the state copy.

    Args:
        model: the body this integrator steps (fixed for its lifetime).

    Attributes:
        model: the bound Model.
        kind: the IntegratorKind; ``name`` is its value.
        springs: the sorted springs (:class:`~deformable_sim.kernels.SpringArrays`).
        nodes: the per-node constants (:class:`~deformable_sim.kernels.NodeArrays`).
        stats: the last step's StepStats (updated in place).
    """

    kind: IntegratorKind

    #: Whether this integrator takes a control's point contacts (``Control.contact_*``):
    #: their force in its residual and their stiffness in its matrix (or, explicit,
    #: in its substep bound). One that does not refuses such a control.
    point_contacts = False

    def __init__(self, model: Model):
        if not isinstance(model, Model):
            raise TypeError(f'model must be a Model, got {type(model).__name__}')
        self.model = model
        self.stats = StepStats()
        n = model.particle_count
        self.springs, self.spring_order = kernels.spring_arrays(model)
        self.nodes = kernels.node_arrays(model)
        # Launch arguments: plain tuples unbox twice as fast as namedtuples (kernels.py).
        self._body = tuple(self.nodes)
        self._volume = tuple(kernels.volume_term(model))
        self._volume_gradient = self._volume[3]
        self._no_inputs = kernels.no_inputs(n)
        # The point contacts' terms of an implicit step's product (nodes, weights,
        # normals, k_n, k_t, h^2), set at each step.
        self._contacts = self._no_inputs[6:9] + self._no_inputs[13:15] + (0.0,)
        free = np.flatnonzero(~model.particle_fixed).astype(self.springs.si.dtype)
        self.full_set = ActiveSet(np.ascontiguousarray(free), int(free.shape[0]),
                                  tuple(self.springs), int(self.springs.si.shape[0]))
        self._fixed_idx = np.flatnonzero(model.particle_fixed).astype(np.int64)
        self._f = np.zeros((n, 3))
        self._scratch = np.zeros((5, kernels.SPRING_BLOCK))

    @property
    def name(self) -> str:
        """The kind's value, e.g. 'implicit_euler' (diagnostics, health reports)."""
        return self.kind.value

    def options(self) -> dict:
        """The keyword settings this integrator was built with (for :meth:`with_model`)."""
        raise NotImplementedError

    def set_options(self, **options) -> None:
        """Change settings (validated as at construction); unknown names raise TypeError."""
        unknown = set(options) - set(self.options())
        if unknown:
            raise TypeError(f'{self.name} has no option(s) {sorted(unknown)}')
        self._configure(**{**self.options(), **options})

    def _configure(self, **options) -> None:
        raise NotImplementedError

    def with_model(self, model: Model) -> 'Integrator':
        """An integrator of the same kind and settings, bound to ``model``."""
        return type(self)(model, **self.options())

    def row_vectors(self) -> tuple:
        """(N, 3) work arrays whose rows of nodes outside the active set must stay zero."""
        return (self._f,)

    def _active_set(self, state: State, inputs: tuple) -> ActiveSet:
        """Hook: the nodes and springs to integrate from ``state`` (all free ones here)."""
        return self.full_set

    def _inputs(self, control: Control | None) -> tuple:
        if (control is not None and control.contact_nodes.shape[0]
                and not self.point_contacts):
            raise ValueError(
                f'{self.name} does not take point contacts (Control.contact_*): use '
                f'{", ".join(sorted(k.value for k in POINT_CONTACT_KINDS))}, or contact '
                "springs 'isotropic' (Scene contact_springs)")
        return kernels.inputs_from_control(control, self._no_inputs)

    def _copy_in(self, state_in: State, state_out: State) -> None:
        if state_out is not state_in:
            np.copyto(state_out.particle_q, state_in.particle_q)
            np.copyto(state_out.particle_qd, state_in.particle_qd)
        if self._fixed_idx.shape[0]:
            kernels.zero_rows(self._fixed_idx, state_out.particle_qd)

    def step(self, state_in: State, state_out: State, dt: float,
             control: Control | None = None) -> StepStats:
        """Advance ``state_in`` by dt [s] into ``state_out`` under ``control``."""
        raise NotImplementedError


def explicit_substeps(dt: float, stable_dt: float, safety: float) -> int:
    """Fewest substeps of ``dt`` [s] whose size stays under ``safety`` x ``stable_dt`` [s].

    At least 1; ``stable_dt`` may be inf (a body without springs). The count is exact
    however large (a Python int), so a cap compares it before any work is done.
    """
    return max(1, int(math.ceil(dt / (safety * stable_dt))))


@nb.njit(cache=True, nogil=True)
def _max_attachment_rate(att_nodes, att_k, inv_mass):
    """max k_a / m_i over attachment springs [1/s^2]."""
    w = 0.0
    for a in range(att_nodes.shape[0]):
        v = att_k[a] * inv_mass[att_nodes[a]]
        if v > w:
            w = v
    return w


@nb.njit(cache=True, nogil=True)
def _max_contact_rate(nodes, weight, stiffness, inv_mass):
    """A bound on the point contacts' k / m [1/s^2]: max over contacts c and their nodes i
    of k_c w_i (sum_j w_j) / m_i (Gershgorin on the rank-one block row; k_c the larger of
    k_n and k_t).
    """
    w = 0.0
    for c in range(nodes.shape[0]):
        total = abs(weight[c, 0]) + abs(weight[c, 1]) + abs(weight[c, 2])
        for k in range(3):
            v = stiffness[c] * abs(weight[c, k]) * total * inv_mass[nodes[c, k]]
            if v > w:
                w = v
    return w


class SemiImplicitEuler(Integrator):
    """Symplectic (semi-implicit) Euler: v += h f/m; x += h v.

    Args:
        model: the body.
        substeps: substeps per ``step`` call, or 'auto' (default): the fewest
            substeps whose size stays under ``safety`` times the model's stable
            explicit step (:meth:`Model.stable_dt_explicit`), attachment springs
            included.
        safety: fraction of the stable step used by 'auto'.
        max_substeps: cap on the substeps of one ``step`` (a bound on the work per
            step); a step that needs more raises :class:`SubstepCapExceeded`
            before doing anything. None: no cap (references, offline runs). A
            real mesh with tiny triangles needed 169,026 substeps per 10 ms.
    """

    kind = IntegratorKind.SEMI_IMPLICIT_EULER
    point_contacts = True

    #: Default cap on substeps per step: a bound, not a budget (10,000 substeps of the
    #: 2,194-node liver take a fraction of a second); stiff generated bodies at dt = 30 ms
    #: need up to about 5,000, the liver at 10 ms about 1e5.
    MAX_SUBSTEPS = 10_000

    def __init__(self, model: Model, *, substeps: int | str = 'auto', safety: float = 0.9,
                 max_substeps: int | None = MAX_SUBSTEPS):
        super().__init__(model)
        self._configure(substeps=substeps, safety=safety, max_substeps=max_substeps)
        self._stable_dt = model.stable_dt_explicit()

    def _configure(self, *, substeps, safety, max_substeps) -> None:
        if max_substeps is not None:
            max_substeps = check_int('max_substeps', max_substeps, lo=1)
        if substeps != 'auto':
            substeps = check_int('substeps', substeps, lo=1)
            if max_substeps is not None and substeps > max_substeps:
                raise ValueError(f'substeps={substeps} is above max_substeps={max_substeps}')
        self.safety = check_real('safety', safety, lo=0.0, hi=1.0, lo_open=True)
        self.substeps = substeps
        self.max_substeps = max_substeps

    def options(self) -> dict:
        return dict(substeps=self.substeps, safety=self.safety, max_substeps=self.max_substeps)

    def substeps_for(self, dt: float, control: Control | None = None) -> int:
        """Substeps one ``step(dt)`` takes (attachment springs included)."""
        if self.substeps != 'auto':
            return int(self.substeps)
        stable = self._stable_dt
        if control is not None and (control.attach_nodes.shape[0]
                                    or control.contact_nodes.shape[0]):
            w_model = 2.0 / stable if math.isfinite(stable) else 0.0
            inv_mass = self.model.particle_inv_mass
            w_att2 = _max_attachment_rate(control.attach_nodes, control.attach_stiffness,
                                          inv_mass) \
                + _max_contact_rate(control.contact_nodes, control.contact_weight,
                                    np.maximum(control.contact_stiffness,
                                               control.contact_tangential_stiffness), inv_mass)
            stable = 2.0 / math.sqrt(w_model * w_model + w_att2) if w_att2 > 0 else stable
        return explicit_substeps(dt, stable, self.safety)

    @property
    def stable_dt(self) -> float:
        """The bound model's stable explicit step [s] (attachment springs not included)."""
        return self._stable_dt

    def step(self, state_in, state_out, dt, control=None) -> StepStats:
        dt = check_dt(dt)
        n_sub = self.substeps_for(dt, control)
        if self.max_substeps is not None and n_sub > self.max_substeps:
            raise SubstepCapExceeded(n_sub, self.max_substeps, self._stable_dt, dt)
        inputs = self._inputs(control)
        self._copy_in(state_in, state_out)
        active = self._active_set(state_out, inputs)
        work = kernels.symplectic_euler(
            state_out.particle_q, state_out.particle_qd, self._f, active.nodes,
            active.node_count, active.springs, active.spring_count, self._body, inputs,
            self._volume, dt / n_sub, n_sub, self._scratch)
        state_out.time = state_in.time + dt
        state_out.step_count = state_in.step_count + 1
        self.stats.substeps = n_sub
        self.stats.external_work_j = work
        return self.stats


class ImplicitEuler(Integrator):
    """Backward Euler with Newton iterations and a sparse PCG solve.

    Each Newton iteration is a list of named launches (predict, forces, residual,
    Hessian blocks, linear solve, correction); the PCG loop is one compiled call.

    Args:
        model: the body.
        newton_iterations: Newton iterations per step (1 = the classic
            linearised backward Euler of Baraff and Witkin).
        cg_tolerance: relative residual at which CG stops.
        cg_max_iterations: CG iteration cap per Newton iteration. A solve that
            stops there above ``cg_tolerance`` is reported in
            ``StepStats.cg_capped``, ``capped_solves`` and ``capped_steps`` and
            warned about (:class:`SolverCapWarning`, once per integrator).
    """

    kind = IntegratorKind.IMPLICIT_EULER
    point_contacts = True

    #: Newton iterations at least taken when the model has a volume term: its
    #: Gauss-Newton linearisation (the indefinite second derivative of V is left
    #: out) overshoots by up to 15x on a large dent with one iteration (measured: a
    #: 100 N point press on the tissue ball, 1563 % transient volume change with 1
    #: iteration, 18 % with 6). Converged iterations stop early.
    VOLUME_TERM_NEWTON = 6

    #: Names of the linear solve's tolerance and cap options (for the cap warning).
    _TOLERANCE_OPTION = 'cg_tolerance'
    _CAP_OPTION = 'cg_max_iterations'

    def __init__(self, model: Model, *, newton_iterations: int = 1, cg_tolerance: float = 1e-6,
                 cg_max_iterations: int = 200):
        super().__init__(model)
        self._configure(newton_iterations=newton_iterations, cg_tolerance=cg_tolerance,
                        cg_max_iterations=cg_max_iterations)
        self._allocate_newton()

    def _allocate_newton(self) -> None:
        self.work = ik.newton_work(self.model.particle_count, self.full_set.spring_count)
        self._work = tuple(self.work)
        self.capped_steps = 0
        self.capped_solves = 0
        self._warned_cap = False

    def _configure(self, *, newton_iterations, cg_tolerance, cg_max_iterations) -> None:
        self.newton_iterations = check_int('newton_iterations', newton_iterations, lo=1)
        self.cg_tolerance = check_real('cg_tolerance', cg_tolerance, lo=0.0, hi=1.0,
                                       lo_open=True, hi_open=True)
        self.cg_max_iterations = check_int('cg_max_iterations', cg_max_iterations, lo=1)

    def options(self) -> dict:
        return dict(newton_iterations=self.newton_iterations, cg_tolerance=self.cg_tolerance,
                    cg_max_iterations=self.cg_max_iterations)

    @property
    def _tolerance(self) -> float:
        return self.cg_tolerance

    @property
    def _cap(self) -> int:
        return self.cg_max_iterations

    def row_vectors(self) -> tuple:
        return self.work.row_vectors()

    def _newton_count(self) -> int:
        if self.model.volume_stiffness > 0:
            return max(self.newton_iterations, self.VOLUME_TERM_NEWTON)
        return self.newton_iterations

    # --- launch wrappers: each one term of a Newton iteration --------------------------
    def _predict_positions(self, a: ActiveSet, q, qd, h) -> None:
        ik.predict_positions(a.nodes, a.node_count, q, qd, h, self.work.qk)

    def _elastic_damping_gravity_forces(self, a: ActiveSet, qd) -> None:
        w = self.work
        kernels.node_forces_init(w.qk, qd, w.f, a.nodes, a.node_count, self._body)
        kernels.spring_forces_add(w.qk, qd, w.f, a.springs, a.spring_count,
                                  self.nodes.stiffness_damping, w.scratch)

    def _input_forces(self, inputs) -> None:
        kernels.input_forces_add(self.work.qk, self.work.f, inputs)

    def _volume_forces(self) -> None:
        kernels.volume_forces_add(self.work.qk, self.work.f, self._volume)

    def _momentum_residual(self, a: ActiveSet, qd, h) -> None:
        w = self.work
        ik.momentum_residual(a.nodes, a.node_count, w.f, qd, w.v0, self.nodes.mass, h, w.rhs)

    def _hessian_blocks(self, a: ActiveSet, h, inputs) -> None:
        w = self.work
        ik.spring_blocks(w.qk, a.springs, a.spring_count, self.nodes.stiffness_damping, h,
                         w.spring_blocks)
        ik.diagonal_blocks(a.nodes, a.node_count, a.springs, a.spring_count, self._body,
                           inputs, h, self._work)

    def _matvec(self, a: ActiveSet, kh2, x, y) -> None:
        ik.sym_matvec(a.nodes, a.node_count, a.springs, a.spring_count, self._work,
                      self._volume_gradient, kh2, *self._contacts, x, y)

    def _linear_solve(self, a: ActiveSet, kh2: float) -> tuple[int, float]:
        """work.dv <- A^-1 work.rhs (warm start in dv); returns (iterations, residual)."""
        return ik.sym_pcg(a.nodes, a.node_count, a.springs, a.spring_count, self._work,
                          self._volume_gradient, kh2, *self._contacts, self.cg_tolerance,
                          self.cg_max_iterations)

    # --- the step ----------------------------------------------------------------------
    def step(self, state_in, state_out, dt, control=None) -> StepStats:
        """One backward-Euler step of dt [s] from state_in into state_out."""
        h = check_dt(dt)
        self._before_step(h)
        inputs = self._inputs(control)
        self._copy_in(state_in, state_out)
        a = self._active_set(state_out, inputs)
        q, qd, w = state_out.particle_q, state_out.particle_qd, self.work
        kh2 = h * h * self.model.volume_stiffness
        # The point contacts' terms of the product (nodes, weights, normals, and the k_n,
        # k_t of those that press, set at each Newton build; h^2).
        self._contacts = inputs[6:9] + inputs[13:15] + (h * h,)
        # The contacts that count: those that press at the start (each Newton build adds
        # those its iterate brings in). No launch when there is none.
        counted = inputs[6:12] + inputs[13:15] if inputs[6].shape[0] else None
        if counted is not None:
            kernels.contacts_activate(q, *counted, True)
        ik.copy_rows(a.nodes, a.node_count, qd, w.v0)
        np.copyto(w.qk, q)      # nodes that do not move are read at their positions
        total_it, capped, res, done = 0, 0, 0.0, 0
        for k in range(self._newton_count()):
            self._predict_positions(a, q, qd, h)
            if counted is not None:      # contacts this iterate brings in count from here
                kernels.contacts_activate(w.qk, *counted, False)
            self._elastic_damping_gravity_forces(a, qd)
            self._input_forces(inputs)
            if kh2 > 0.0:
                self._volume_forces()
            self._momentum_residual(a, qd, h)
            self._hessian_blocks(a, h, inputs)
            if k > 0:
                ik.restart_from_zero(a.nodes, a.node_count, w.rhs, w.dv, w.r)
            it, res = self._linear_solve(a, kh2)
            total_it += it
            if it >= self._cap and res > self._tolerance:
                capped += 1
            dv_max, v_max = ik.apply_correction(a.nodes, a.node_count, w.dv, qd)
            done = k + 1
            # Later Newton iterations stop once the velocity correction is negligible.
            if k > 0 and dv_max <= 1e-4 * v_max:
                break
        ik.advance_positions(a.nodes, a.node_count, qd, h, q)
        state_out.time = state_in.time + dt
        state_out.step_count = state_in.step_count + 1
        stats = self.stats
        stats.substeps = 1
        stats.newton_iterations = done
        stats.cg_iterations = total_it
        stats.cg_residual = res
        stats.cg_capped = capped
        stats.external_work_j = h * kernels.input_power(q, qd, inputs)
        if capped:
            self._report_cap(capped, res)
        return stats

    def _before_step(self, h: float) -> None:
        """Hook run before a step of h [s] (the prefactored integrator factors here)."""

    def _report_cap(self, capped: int, res: float) -> None:
        self.capped_solves += capped
        self.capped_steps += 1
        if not self._warned_cap:
            self._warned_cap = True
            warnings.warn(f'{self.name}: the linear solve stopped at {self._CAP_OPTION}='
                          f'{self._cap} with relative residual {res:.3g} > '
                          f'{self._TOLERANCE_OPTION} {self._tolerance:g} (counted in '
                          'StepStats.cg_capped, capped_solves and capped_steps; warned once '
                          f'per integrator): raise {self._CAP_OPTION} or the tolerance, or '
                          'lower dt', SolverCapWarning, stacklevel=3)


class CompiledImplicitEuler(ImplicitEuler):
    """ImplicitEuler's backward Euler in one compiled call per step.

    The equations, the Newton iteration and the block-Jacobi PCG are
    ImplicitEuler's (with the same settings the two agree to rounding); the
    whole step runs in :func:`~deformable_sim.implicit_kernels.backward_euler_step`
    (no Python between the terms): one spring pass per Newton iteration builds the
    forces, the spring blocks and the diagonal blocks, and each PCG iteration makes
    one pass over the springs (one block per spring, the Laplacian form of the
    product) and two over the nodes. The defaults bound the
    work per step (2 Newton iterations of at most 50 PCG iterations), and the second
    Newton iteration's solve stops at the step's accuracy (``step_relative``). One
    Newton iteration (linearised backward Euler) stays 1.08 % off the converged step
    on the 2,194-node liver at dt = 1 ms (0.5 N press and gravity, 150 steps, scheme
    C); two are 0.33 % off. A tighter budget is cheaper but breaks what the schemes
    promise: with at most 10 PCG iterations the liver's volume under gravity varies
    by 0.016 % (scheme A) and 0.041 % (C_rigid) instead of 1e-4 %, and the step is
    1.5 % off with A (benchmarks real_meshes). The liver's Newton iterates do not
    converge (measured from the state after 5 steps with exact solves: iterations 4 to
    11 alternate between two velocities 0.09 m/s apart, of 0.9 m/s, at light nodes among
    compressed springs, whose negative transverse stiffness the Hessian here clamps to 0;
    3 and 6 such iterations are 0.37 % and 0.60 % off the 4-iteration reference);
    damped ones (step 0.7 after the first) converge from that state (residual 1.5e-3 to
    1.4e-7 in 19 iterations), and the 4-iteration reference is 0.09 % from 30 damped
    iterations per step: errors below about 0.1 % are not resolved.

    Step time on the liver (measured 2026-12-16, out/w_s20/final_time.py: 8 rounds of
    150 steps interleaved, one-minute load average 1.9-2.2 on the 2 shared cores of a
    2.0 GHz Xeon; min / median per step): 2 x 7 PCG, the cheapest budget within 1 %
    (0.99 % off), 1.97 / 2.23 ms (2.06 / 2.33 ms before the build's row loop), with
    ``warm_start='velocity_change'`` 1.81 / 2.22 ms (0.97 % off); 2 x 8 (0.93 %)
    2.23 / 2.43 ms (before: 2.41 / 2.55); the default 2 x 50 (0.33 %) 1.73 / 6.42 ms,
    with ``warm_start='velocity_change'`` 1.76 / 5.47 ms (44 PCG iterations per step
    instead of 52, same error). A 2 x 7 step is about 0.05 ms of call and copies, 2
    builds of 0.27 ms and 14 PCG iterations of 0.095 ms (0.07 ms the product, 0.022
    ms the node pass).

    Args:
        model: the body.
        newton_iterations: Newton iterations per step at most (more with a volume
            term, ``VOLUME_TERM_NEWTON``; later ones stop once converged).
        cg_tolerance: relative residual at which a PCG solve stops.
        cg_max_iterations: PCG iterations per Newton iteration at most; a solve
            that stops there is counted (``StepStats.cg_capped``) but not warned
            about: the cap is this integrator's budget, not a failure.
        step_relative: a later Newton iteration's PCG stops at ``cg_tolerance``
            times the first iteration's residual (the step's), not its own, so a
            small correction costs few iterations (False: ImplicitEuler's test,
            with which the two agree to rounding).
        warm_start: the first Newton solve's start: 'correction' (the last step's last
            Newton correction, as ImplicitEuler) or 'velocity_change' (the last step's
            whole velocity change, a prediction of this one's when the state passed in
            is the last step's output); a start worse than zero is dropped. Measured
            2026-12-16 on the liver (setting above, load 3-4 on 2 shared cores): at 2
            Newton x 8 PCG the step is 0.73 % off instead of 0.93 %, and 2 x 7 is 0.97 %
            off (14 PCG iterations per step instead of 16; benchmarks/real_meshes).
            Not the default: on the 642-node irregular sphere with a bulk modulus of
            20 kPa the default budget is 0.017 % off with it against 0.0095 % without.
        node_order: the node numbering the step runs in: 'rcm' (reverse Cuthill-McKee
            on the spring graph, so a spring's two nodes are near in memory), 'model',
            or 'auto' (rcm from ``RCM_MIN_NODES`` nodes); results agree to rounding,
            and states, controls and the other attributes keep the model's numbering.
            Measured 2026-12-16 (2 x 8, load 3-4): the 12,602-node armadillo steps in
            14.2 / 15.6 ms (min / median) instead of 16.5 / 18.7 ms, the 40,962-node
            icosphere in 58.6 / 76.9 instead of 59.5 / 82.9 ms; the 2,194-node liver's
            arrays fit the L2 cache, its kernels do not get faster, and moving the
            state and control in and out adds 0.03 / 0.05 ms a step.
        coarse_groups: 0 (default): block-Jacobi PCG. G in [1, ``MAX_COARSE_GROUPS``]: a
            two-level preconditioner, block Jacobi plus a coarse correction on G groups
            of free nodes (recursive coordinate bisection of the rest positions), each
            group's common translation one coarse unknown; the 3G x 3G Galerkin matrix
            P^T A P is assembled from each Newton system and factored (dense Cholesky,
            about 40 us for G = 16 on the liver). It removes the smooth error that a few
            block-Jacobi iterations leave. Measured 2026-12-17 on the 2,194-node liver
            (dt 1 ms, press and gravity, 150 steps, ``warm_start='velocity_change'``,
            AMD EPYC, load about 1; min / median per step, error against the converged
            step): 2 x 7 without groups 1.28 / 1.50 ms, 0.97 % off; 2 x 5 with 16 groups
            1.33 / 1.41 ms, 0.68 % off; 2 x 4 with 16 groups 1.21 / 1.26 ms, 1.17 %. On
            the 12,602-node armadillo at 1/300 s (60 steps): 2 x 8 without groups
            8.75 / 8.93 ms, 1.96 %; with 64 groups 10.8 / 11.2 ms, 0.98 %; 2 x 20 without
            16.5 / 17.1 ms, 0.60 %. (Measured before the pairs below.) With the pairs
            (``benchmarks real_meshes --mesh liver-smooth --scheme C``, 2026-12-17):
            ``newton_iterations=1, cg_max_iterations=10, coarse_groups=8,
            warm_start='velocity_change'`` steps the liver at 1 ms in 0.86 / 0.89 ms,
            0.91 % off: the issue's target (under 1 ms within 1 %), with a thin margin,
            since an exactly solved single Newton iteration is 1.09 % off and the
            truncated solve's error partly cancels that. Not the default: the cheaper
            budget it allows is measured on these meshes only.
        pair_threshold: springs whose strength at rest (their axial block over the
            geometric mean of their nodes' diagonals, in [0, 1); :func:`~deformable_sim.
            implicit_kernels.strong_pairs`) is above this pair their two nodes, greedily,
            and the preconditioner solves each pair's 6x6 block instead of two 3x3 ones
            (found at the first step's dt, again when dt leaves ``PAIR_RESTEP`` of it;
            0: none). Where a short spring joins two light
            nodes block Jacobi stalls on it: on the 2,194-node liver at dt 1 ms, 58 % of
            the PCG residual sat on one such node after 11 iterations. Measured
            2026-12-17 (press, default budget, 60 steps, mean PCG iterations per step and
            median step time): the liver at 1 ms 56.6 -> 39.7 iterations, 3.91 ->
            2.93 ms (13 pairs at the default 0.5; 95 pairs at 0.4: 37.6, 2.91 ms); at
            1/300 s 56.5 -> 39.5, 3.58 -> 2.72 ms; the coarse 139-node liver 17.0 ->
            13.3; the armadillo (184 pairs, capped at 2 x 50 either way), the irregular
            642-node sphere and a 10,242-node icosphere (no pairs) unchanged.
    """

    kind = IntegratorKind.COMPILED_IMPLICIT_EULER
    point_contacts = True

    #: ``warm_start`` values and the kernel's codes.
    WARM_STARTS = {'correction': ik.WARM_CORRECTION,
                   'velocity_change': ik.WARM_VELOCITY_CHANGE}

    #: ``node_order`` values.
    NODE_ORDERS = ('auto', 'rcm', 'model')

    #: node_order='auto' renumbers (RCM) models with at least this many nodes.
    RCM_MIN_NODES = 4096

    #: ``coarse_groups`` at most: the coarse matrix is dense, 3G x 3G, factored per Newton
    #: iteration (G = 64: 192 x 192, about 1.2 M multiply-adds).
    MAX_COARSE_GROUPS = 64

    def _configure(self, *, newton_iterations, cg_tolerance, cg_max_iterations,
                   step_relative=None, warm_start=None, node_order=None,
                   coarse_groups=None, pair_threshold=None) -> None:
        super()._configure(newton_iterations=newton_iterations, cg_tolerance=cg_tolerance,
                           cg_max_iterations=cg_max_iterations)
        if coarse_groups is not None and coarse_groups != getattr(self, 'coarse_groups', None):
            self.coarse_groups = check_int('coarse_groups', coarse_groups, lo=0,
                                           hi=self.MAX_COARSE_GROUPS)
            if hasattr(self, '_step_stats'):          # after __init__: regroup now
                self._build_coarse()
        if pair_threshold is not None and pair_threshold != getattr(self, 'pair_threshold',
                                                                    None):
            self.pair_threshold = check_real('pair_threshold', pair_threshold, lo=0.0, hi=1.0)
            if hasattr(self, '_step_stats'):          # after __init__: paired at the next step
                self._set_pairs(None, self._no_pairs)
        if step_relative is not None:
            self.step_relative = bool(step_relative)
        if warm_start is not None:
            self._set_warm_start(warm_start)
        if node_order is not None and node_order != getattr(self, 'node_order', None):
            if node_order not in self.NODE_ORDERS:
                raise ValueError(f'node_order must be one of {list(self.NODE_ORDERS)}, got '
                                 f'{node_order!r}')
            self.node_order = node_order
            if hasattr(self, '_step_stats'):          # after __init__: renumber now
                self._renumber()

    def _set_warm_start(self, warm_start) -> None:
        if warm_start not in self.WARM_STARTS:
            raise ValueError(f'warm_start must be one of {sorted(self.WARM_STARTS)}, got '
                             f'{warm_start!r}')
        self.warm_start = warm_start
        self._warm_mode = self.WARM_STARTS[warm_start]

    def options(self) -> dict:
        return {**super().options(), 'step_relative': self.step_relative,
                'warm_start': self.warm_start, 'node_order': self.node_order,
                'coarse_groups': self.coarse_groups, 'pair_threshold': self.pair_threshold}

    def __init__(self, model: Model, *, newton_iterations: int = 2, cg_tolerance: float = 1e-3,
                 cg_max_iterations: int = 50, step_relative: bool = True,
                 warm_start: str = 'correction', node_order: str = 'auto',
                 coarse_groups: int = 0, pair_threshold: float = 0.5):
        self.step_relative = bool(step_relative)
        self._set_warm_start(warm_start)
        super().__init__(model, newton_iterations=newton_iterations, cg_tolerance=cg_tolerance,
                         cg_max_iterations=cg_max_iterations)
        self._configure(newton_iterations=newton_iterations, cg_tolerance=cg_tolerance,
                        cg_max_iterations=cg_max_iterations, node_order=node_order,
                        coarse_groups=coarse_groups, pair_threshold=pair_threshold)
        self._warned_cap = True      # the cap is the budget (see the class docstring)
        # The full set's springs grouped by first node (the build's row loop); a narrower
        # active set (a subclass's) takes the flat loop.
        self._spring_rows = ik.spring_rows(self.springs.si, model.particle_count)
        self._no_rows = np.zeros(0, dtype=np.int64)
        self._step_stats = np.zeros(5)
        self._renumber()

    def _renumber(self) -> None:
        """The step's own node numbering (``node_order``): the model's, or reverse
        Cuthill-McKee on the spring graph, with every per-node array, the springs (sorted
        again), the triangles and the work arrays in that order. The full set's steps run
        there (the state and the control are moved in and out: 4 (N, 3) copies).
        """
        model = self.model
        n = model.particle_count
        rcm = self.node_order == 'rcm' or (self.node_order == 'auto'
                                           and n >= self.RCM_MIN_NODES)
        if not rcm or n < 2:
            self._order = None
            self._build_coarse()
            return
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import reverse_cuthill_mckee
        sp = np.asarray(model.spring_indices, dtype=np.int64)
        graph = coo_matrix((np.ones(sp.shape[0]), (sp[:, 0], sp[:, 1])), shape=(n, n)).tocsr()
        order = np.asarray(reverse_cuthill_mckee(graph + graph.T, symmetric_mode=True),
                           dtype=np.int64)
        new_index = np.empty(n, dtype=np.int64)
        new_index[order] = np.arange(n)
        si, sj = new_index[self.springs.si], new_index[self.springs.sj]
        lo, hi = np.minimum(si, sj), np.maximum(si, sj)
        srt = np.lexsort((hi, lo))
        idx_type = self.springs.si.dtype
        springs = kernels.SpringArrays(np.ascontiguousarray(lo[srt], dtype=idx_type),
                                       np.ascontiguousarray(hi[srt], dtype=idx_type),
                                       np.ascontiguousarray(self.springs.rest_length[srt]),
                                       np.ascontiguousarray(self.springs.stiffness[srt]))
        b = self.nodes
        body = kernels.NodeArrays(*(np.ascontiguousarray(x[order]) for x in (
            b.mass, b.inv_mass, b.damping, b.anchor, b.inner_stiffness)), b.gravity,
            b.use_gravity, b.mass_damping, b.stiffness_damping)
        v = kernels.VolumeTerm(*self._volume)
        volume = (np.ascontiguousarray(new_index[v.tri]), v.stiffness, v.rest_volume,
                  np.zeros((n, 3)))
        free = np.sort(new_index[self.full_set.nodes[:self.full_set.node_count]])
        self._order = order
        self._new_index = new_index
        self._r_set = ActiveSet(np.ascontiguousarray(free, dtype=idx_type), int(free.shape[0]),
                                tuple(springs), int(springs.si.shape[0]))
        self._r_body = tuple(body)
        self._r_volume = volume
        self._r_work = tuple(ik.newton_work(n, int(springs.si.shape[0])))
        self._r_rows = ik.spring_rows(springs.si, n)
        self._r_q = np.zeros((n, 3))
        self._r_qd = np.zeros((n, 3))
        self._r_force = np.zeros((n, 3))
        self._r_force_rows = np.zeros(n, dtype=np.int64)
        self._r_attach = np.zeros(0, dtype=np.int64)
        self._r_contact = np.zeros((0, 3), dtype=np.int64)
        self._r_no_force = np.zeros((0, 3))
        self._build_coarse()

    #: The pairs are found again when a step's h leaves [h_p / PAIR_RESTEP, h_p PAIR_RESTEP]
    #: around the h_p they were found at: steps timed by pose stamps vary h by up to 8x
    #: (step_clock: [0.25, 2] / rate) and must not re-pair (allocate) at every step.
    PAIR_RESTEP = 4.0

    def _step_precond(self, h: float) -> tuple:
        """(coarse, pairs) of a full-set step of h [s] (backward_euler_step's ``precond``), in
        the step's numbering (the model's, or its own RCM one). The pairs
        (``pair_threshold``) are found at the first step and again when h leaves
        ``PAIR_RESTEP`` of the h they were found at (an allocation then, not per step).
        """
        hp = self._pairs_h
        if self.pair_threshold > 0.0 and (
                hp is None or not hp / self.PAIR_RESTEP <= h <= hp * self.PAIR_RESTEP):
            a, body = ((self._r_set, kernels.NodeArrays(*self._r_body))
                       if self._order is not None else (self.full_set, self.nodes))
            sp = kernels.SpringArrays(*a.springs)
            springs = ik.strong_pairs(sp.si, sp.sj, sp.stiffness, body.mass,
                                      body.inner_stiffness, a.nodes[:a.node_count], h,
                                      body.mass_damping, body.stiffness_damping,
                                      self.pair_threshold)
            self._set_pairs(h, tuple(ik.pair_work(springs)))
        return self._precond

    def _set_pairs(self, h, pairs: tuple) -> None:
        """Keep the pairs found for step h (None: none yet) and the (coarse, pairs) bundle."""
        self._pairs_h = h
        self._pairs = pairs
        self._precond = (self._coarse, pairs)

    def _build_coarse(self) -> None:
        """The two-level preconditioner's groups (``coarse_groups``): the free nodes split by
        recursive coordinate bisection of their rest positions, in the step's numbering.
        No groups: block Jacobi alone. The pairs are found again at the next step.
        """
        self._no_coarse = tuple(ik.no_coarse())
        self._no_pairs = tuple(ik.no_pairs())
        self._no_precond = (self._no_coarse, self._no_pairs)
        groups = getattr(self, 'coarse_groups', 0)
        free = self.full_set.nodes[:self.full_set.node_count]
        self._coarse = self._no_coarse
        if groups > 0 and free.shape[0] > 0:
            groups = min(groups, int(free.shape[0]))
            label = ik.coordinate_groups(self.model.particle_rest_q, free, groups,
                                         self.model.particle_count)
            sp = self.full_set.springs
            if self._order is not None:
                label, sp = label[self._order], self._r_set.springs
            self._coarse = tuple(ik.coarse_work(label, groups, sp[0], sp[1]))
        self._set_pairs(None, self._no_pairs)

    def _renumbered_inputs(self, inputs: tuple) -> tuple:
        """The step's inputs in the step's node numbering (no allocation unless a control
        has more attachments than any before).
        """
        if inputs is self._no_inputs:
            return inputs
        force, rows, force_all, attach, target, stiffness = inputs[:6]
        contact = inputs[6]
        new_index = self._new_index
        if force_all:
            ik.gather_rows(self._order, force, self._r_force)
            r_rows = rows
        else:
            r_rows = self._r_force_rows[:rows.shape[0]]
            ik.renumber_listed(new_index, rows, force, r_rows, self._r_force)
        if self._r_attach.shape[0] < attach.shape[0]:
            self._r_attach = np.zeros(attach.shape[0], dtype=np.int64)
        r_attach = self._r_attach[:attach.shape[0]]
        ik.renumber_listed(new_index, attach, self._r_no_force, r_attach, self._r_force)
        if contact.shape[0]:
            if self._r_contact.shape[0] < contact.shape[0]:
                self._r_contact = np.zeros((contact.shape[0], 3), dtype=np.int64)
            r_contact = self._r_contact[:contact.shape[0]]
            np.take(new_index, contact, out=r_contact)
            return (self._r_force, r_rows, force_all, r_attach, target, stiffness,
                    r_contact) + inputs[7:]
        return (self._r_force, r_rows, force_all, r_attach, target, stiffness) + inputs[6:]

    def step(self, state_in, state_out, dt, control=None) -> StepStats:
        """One backward-Euler step of dt [s] from state_in into state_out."""
        h = check_dt(dt)
        inputs = self._inputs(control)
        self._copy_in(state_in, state_out)
        a = self._active_set(state_out, inputs)
        out = self._step_stats
        if a is self.full_set and self._order is not None:
            q, qd = self._r_q, self._r_qd
            ik.gather_rows(self._order, state_out.particle_q, q)
            ik.gather_rows(self._order, state_out.particle_qd, qd)
            a = self._r_set
            ik.backward_euler_step(q, qd, a.nodes, a.node_count, a.springs, a.spring_count,
                                   self._r_body, self._renumbered_inputs(inputs),
                                   self._r_volume, self._r_work, h, self._newton_count(),
                                   self.cg_tolerance, self.cg_max_iterations,
                                   self.step_relative, out, self._r_rows, self._warm_mode,
                                   self._step_precond(h))
            ik.scatter_rows(self._order, q, state_out.particle_q)
            ik.scatter_rows(self._order, qd, state_out.particle_qd)
        else:
            ik.backward_euler_step(state_out.particle_q, state_out.particle_qd, a.nodes,
                                   a.node_count, a.springs, a.spring_count, self._body,
                                   inputs, self._volume, self._work, h, self._newton_count(),
                                   self.cg_tolerance, self.cg_max_iterations,
                                   self.step_relative, out,
                                   self._spring_rows if a is self.full_set else self._no_rows,
                                   self._warm_mode,
                                   self._step_precond(h) if a is self.full_set
                                   else self._no_precond)
        state_out.time = state_in.time + dt
        state_out.step_count = state_in.step_count + 1
        stats = self.stats
        stats.substeps = 1
        stats.newton_iterations = int(out[0])
        stats.cg_iterations = int(out[1])
        stats.cg_residual = float(out[2])
        stats.cg_capped = int(out[3])
        stats.external_work_j = float(out[4])
        if stats.cg_capped:
            self._report_cap(stats.cg_capped, stats.cg_residual)
        return stats


#: The kinds that take a control's point contacts (``Integrator.point_contacts``).
POINT_CONTACT_KINDS = frozenset({IntegratorKind.SEMI_IMPLICIT_EULER,
                                  IntegratorKind.IMPLICIT_EULER,
                                  IntegratorKind.COMPILED_IMPLICIT_EULER,
                                  IntegratorKind.COMPILED_BDF2,
                                  IntegratorKind.ACTIVE_REGION_COMPILED_IMPLICIT_EULER})


def make_integrator(kind: IntegratorKind | str, model: Model, **options) -> Integrator:
    """An integrator of ``kind`` (an IntegratorKind or its value) bound to ``model``.

    ``options`` are the kind's keyword arguments (e.g. ``cg_tolerance``).
    """
    kind = check_choice('integrator', kind, IntegratorKind)
    if kind is IntegratorKind.SEMI_IMPLICIT_EULER:
        return SemiImplicitEuler(model, **options)
    if kind is IntegratorKind.IMPLICIT_EULER:
        return ImplicitEuler(model, **options)
    if kind is IntegratorKind.COMPILED_IMPLICIT_EULER:
        return CompiledImplicitEuler(model, **options)
    if kind is IntegratorKind.PREFACTORED_IMPLICIT_EULER:
        from .prefactored import PrefactoredImplicitEuler   # imports this module
        return PrefactoredImplicitEuler(model, **options)
    if kind is IntegratorKind.COMPILED_BDF2:
        from .bdf2 import CompiledBDF2                      # imports this module
        return CompiledBDF2(model, **options)
    from . import active_region                                # imports this module
    if kind is IntegratorKind.ACTIVE_REGION_SEMI_IMPLICIT_EULER:
        return active_region.ActiveRegionSemiImplicitEuler(model, **options)
    if kind is IntegratorKind.ACTIVE_REGION_COMPILED_IMPLICIT_EULER:
        return active_region.ActiveRegionCompiledImplicitEuler(model, **options)
    return active_region.ActiveRegionImplicitEuler(model, **options)


def default_integrator(model: Model) -> Integrator:
    """The library's default for ``model``: :class:`CompiledImplicitEuler` with its defaults.

    Implicit, so a real mesh with tiny triangles never needs the explicit
    integrator's 1e5 substeps; the work per step is bounded by its Newton and
    PCG caps (2 x 50). Measured on the 2,194-node liver (dt = 1 ms, press and
    gravity, one state, interleaved, load 1.7 on 2 cores; min CPU per step): at
    ImplicitEuler's settings 3.5 ms against its 4.3 ms (the same iterates); at its
    defaults 5.3 ms and 0.33 % off the converged step, against ImplicitEuler's 4.3 ms
    and 1.08 % (one Newton iteration, tolerance 1e-3) and PrefactoredImplicitEuler's
    7.8 ms and 1.08 % (tolerance 1e-4): the prefactored one's Cholesky solve alone
    (cholespy, 3 right-hand sides) costs 0.2 ms on the liver and 22 ms on a
    40,962-node icosphere. Since the step builds each Newton system in one spring pass
    and applies one block per spring per PCG iteration, the default takes 7.8 ms median
    (2.6 ms min) per liver step against 11.5 (3.4) before, interleaved in one run (150
    steps, load 1.4 on 2 cores; 1 x 1 iterations: 0.86 against 1.05 ms median).
    """
    return CompiledImplicitEuler(model)
