"""Integrators: objects with ``step(model, state_in, state_out, dt, control=None)``.

* :class:`SemiImplicitEuler` - symplectic Euler, explicit; substeps
  automatically so the step never exceeds the model's stable explicit step
  (``substeps='auto'``), so it is stable by construction at any dt.
* :class:`ImplicitEuler` - backward Euler with Newton iterations on a
  positive semi-definite spring Hessian, solved by block-Jacobi CG in a
  compiled kernel; unconditionally stable, for stiff tissue-like moduli.

Both are compiled (numba), allocate their work arrays once per model and
nothing per step, and skip the gravity and external-force terms when a scene
has none. ``state_in`` and ``state_out`` may be the same object.

An integrator caches per model (bound on first use): sorted copies of the
spring arrays, per-node damping, work arrays. After changing a model's arrays
in place, call :meth:`Integrator.invalidate`.
"""
from __future__ import annotations

from dataclasses import dataclass
import enum
import math
import numbers
import warnings

import numba as nb
import numpy as np

from . import kernels
from .model import Control, Model, State

__all__ = ['Integrator', 'SemiImplicitEuler', 'ImplicitEuler', 'StepStats', 'make_integrator',
           'INTEGRATORS', 'KernelVariant', 'sorted_springs', 'SubstepCapExceeded',
           'default_integrator',
           'SolverCapWarning']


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


class KernelVariant(enum.Enum):
    """Which compiled kernels an integrator runs.

    FAST: sorted springs, blocked vectorised spring loop, symmetric spring blocks in
    the implicit solve (the default). REFERENCE: the first kernels (one spring at a time,
    block-CSR matrix), kept as the step benchmark's baseline.
    """

    FAST = 'fast'
    REFERENCE = 'reference'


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


def _check_dt(dt) -> float:
    if isinstance(dt, bool) or not isinstance(dt, numbers.Real) or not math.isfinite(dt) \
            or dt <= 0:
        raise ValueError(f'dt must be a finite positive number of seconds, got {dt!r}')
    return float(dt)


def sorted_springs(model: Model):
    """The model's springs sorted by (i, j) as kernel arrays.

    Returns si, sj (S,) uint32, rest_length (S,), stiffness (S,), order (S,) int64 (the
    model's spring index of each sorted slot).
    """
    sp = model.spring_indices
    order = np.lexsort((sp[:, 1], sp[:, 0])).astype(np.int64)
    idx_type = np.uint32 if model.particle_count < 2 ** 32 else np.uint64
    return (np.ascontiguousarray(sp[order, 0], dtype=idx_type),
            np.ascontiguousarray(sp[order, 1], dtype=idx_type),
            np.ascontiguousarray(model.spring_rest_length[order], dtype=np.float64),
            np.ascontiguousarray(model.spring_stiffness[order], dtype=np.float64), order)


class Integrator:
    """Base: shared bookkeeping (external-force view, gravity flag, state copy)."""

    name = 'base'

    def __init__(self, *, kernel: KernelVariant | str = KernelVariant.FAST):
        self.stats = StepStats()
        self.kernel = KernelVariant(kernel)
        self._model = None
        self._no_ext_f = None
        self._no_ext_idx = np.zeros(0, dtype=np.int64)
        self._no_att_target = np.zeros((0, 3))
        self._no_att_k = np.zeros(0)

    def _prepare(self, model: Model) -> None:
        """Allocate per-model work arrays (once per model)."""
        n = model.particle_count
        self._no_ext_f = np.zeros((n, 3))
        self._f = np.zeros((n, 3))
        self._use_gravity = model.has_gravity
        self._si, self._sj, self._rest, self._ks, self._spring_order = sorted_springs(model)
        self._spring_count = int(self._si.shape[0])
        self._damp_node = model.mass_damping_per_s * model.particle_mass \
            + model.stiffness_damping_s * model.inner_stiffness
        free = np.flatnonzero(~model.particle_fixed)
        self._nodes = np.ascontiguousarray(free, dtype=self._si.dtype)
        self._node_count = int(free.shape[0])
        self._fixed_idx = np.flatnonzero(model.particle_fixed).astype(np.int64)
        self._scratch = np.zeros((5, kernels.SPRING_BLOCK))
        self._gvol = np.zeros((n, 3))
        if model.volume_stiffness > 0 and self.kernel is KernelVariant.REFERENCE:
            raise ValueError('the volume-preservation term (bulk_modulus_pa > 0) needs the '
                             'fast kernels (kernel=KernelVariant.FAST)')

    def _bind(self, model: Model) -> None:
        if self._model is not model:
            self._prepare(model)
            self._model = model

    def invalidate(self) -> None:
        """Drop the per-model cache (call after changing a model's arrays in place)."""
        self._model = None

    def _external(self, model: Model, control: Control | None):
        if control is None or control.empty:
            return self._no_ext_f, self._no_ext_idx, False
        if control.particle_f.shape != (model.particle_count, 3):
            raise ValueError(f'control.particle_f must have shape ({model.particle_count}, 3), '
                             f'got {control.particle_f.shape}')
        if control.active is None:
            return control.particle_f, self._no_ext_idx, True
        return control.particle_f, control.active, False

    def _attachments(self, control: Control | None):
        if control is None or control.attach_nodes.shape[0] == 0:
            return self._no_ext_idx, self._no_att_target, self._no_att_k
        return control.attach_nodes, control.attach_target, control.attach_stiffness

    def _copy_in(self, state_in: State, state_out: State) -> None:
        if state_out is not state_in:
            np.copyto(state_out.particle_q, state_in.particle_q)
            np.copyto(state_out.particle_qd, state_in.particle_qd)
        if self._fixed_idx.shape[0]:
            kernels_zero_rows(state_out.particle_qd, self._fixed_idx)

    def step(self, model: Model, state_in: State, state_out: State, dt: float,
             control: Control | None = None) -> StepStats:
        raise NotImplementedError


def kernels_zero_rows(a: np.ndarray, rows: np.ndarray) -> None:
    """a[rows] = 0 without a temporary."""
    _zero_rows(a, rows)


@nb.njit(cache=True, nogil=True)
def _zero_rows(a, rows):
    for k in range(rows.shape[0]):
        for c in range(a.shape[1]):
            a[rows[k], c] = 0.0


@nb.njit(cache=True, nogil=True)
def _max_attachment_rate(att_nodes, att_k, inv_mass):
    """max k_a / m_i over attachment springs [1/s^2]."""
    w = 0.0
    for a in range(att_nodes.shape[0]):
        v = att_k[a] * inv_mass[att_nodes[a]]
        if v > w:
            w = v
    return w


class SemiImplicitEuler(Integrator):
    """Symplectic (semi-implicit) Euler: v += h f/m; x += h v.

    Args:
        substeps: substeps per ``step`` call, or 'auto' (default): the fewest
            substeps whose size stays under ``safety`` times the model's stable
            explicit step (:meth:`Model.stable_dt_explicit`), attachment springs
            included.
        safety: fraction of the stable step used by 'auto'.
        kernel: compiled kernel variant (benchmark knob).
        max_substeps: cap on the substeps of one ``step`` (a bound on the work per
            step); a step that needs more raises :class:`SubstepCapExceeded`
            before doing anything. None: no cap (references, offline runs). A
            real mesh with tiny triangles needed 169,026 substeps per 10 ms.
    """

    name = 'semi_implicit_euler'

    #: Default cap on substeps per step: a bound, not a budget (10,000 substeps of the
    #: 2,194-node liver take a fraction of a second); stiff generated bodies at dt = 30 ms
    #: need up to about 5,000, the liver at 10 ms about 1e5.
    MAX_SUBSTEPS = 10_000

    def __init__(self, *, substeps: int | str = 'auto', safety: float = 0.9,
                 kernel: KernelVariant | str = KernelVariant.FAST,
                 max_substeps: int | None = MAX_SUBSTEPS):
        super().__init__(kernel=kernel)
        if max_substeps is not None and (isinstance(max_substeps, bool) or not isinstance(
                max_substeps, numbers.Integral) or max_substeps < 1):
            raise ValueError(f'max_substeps must be a positive integer or None, got '
                             f'{max_substeps!r}')
        if max_substeps is not None and substeps != 'auto' and substeps > max_substeps:
            raise ValueError(f'substeps={substeps} is above max_substeps={max_substeps}')
        self.max_substeps = None if max_substeps is None else int(max_substeps)
        if substeps != 'auto' and (isinstance(substeps, bool)
                                   or not isinstance(substeps, numbers.Integral) or substeps < 1):
            raise ValueError(f"substeps must be a positive integer or 'auto', got {substeps!r}")
        if isinstance(safety, bool) or not isinstance(safety, numbers.Real) \
                or not (0 < safety <= 1):
            raise ValueError(f'safety must be in (0, 1], got {safety!r}')
        self.substeps = substeps
        self.safety = float(safety)
        self._stable_dt = None

    def _prepare(self, model: Model) -> None:
        super()._prepare(model)
        self._stable_dt = model.stable_dt_explicit()

    def substeps_for(self, model: Model, dt: float, control: Control | None = None) -> int:
        """Substeps one ``step(dt)`` takes on ``model`` (attachment springs included)."""
        self._bind(model)
        if self.substeps != 'auto':
            return int(self.substeps)
        stable = self._stable_dt
        if control is not None and control.attach_nodes.shape[0]:
            w_model = 2.0 / stable if math.isfinite(stable) else 0.0
            w_att2 = _max_attachment_rate(control.attach_nodes, control.attach_stiffness,
                                          model.particle_inv_mass)
            stable = 2.0 / math.sqrt(w_model * w_model + w_att2) if w_att2 > 0 else stable
        return max(1, int(math.ceil(dt / (self.safety * stable))))

    def step(self, model, state_in, state_out, dt, control=None) -> StepStats:
        dt = _check_dt(dt)
        self._bind(model)
        n_sub = self.substeps_for(model, dt, control)
        if self.max_substeps is not None and n_sub > self.max_substeps:
            raise SubstepCapExceeded(n_sub, self.max_substeps, self._stable_dt, dt)
        ext_f, ext_idx, ext_all = self._external(model, control)
        att_nodes, att_target, att_k = self._attachments(control)
        self._copy_in(state_in, state_out)
        if self.kernel is KernelVariant.REFERENCE:
            work = kernels.symplectic_euler(
                state_out.particle_q, state_out.particle_qd, self._f, model.particle_inv_mass,
                model.particle_mass, model.inner_anchor, model.inner_stiffness,
                model.spring_indices, model.spring_rest_length, model.spring_stiffness,
                model.mass_damping_per_s, model.stiffness_damping_s, model.gravity,
                self._use_gravity, ext_f, ext_idx, ext_all, att_nodes, att_target, att_k,
                dt / n_sub, n_sub)
        else:
            work = kernels.symplectic_euler_fast(
                state_out.particle_q, state_out.particle_qd, self._f, self._nodes,
                self._node_count, model.particle_inv_mass, self._damp_node, model.inner_anchor,
                model.inner_stiffness, model.particle_mass, model.gravity, self._use_gravity,
                self._si, self._sj, self._rest, self._ks, self._spring_count,
                model.stiffness_damping_s, ext_f, ext_idx, ext_all, att_nodes, att_target, att_k,
                model.tri_indices, model.volume_stiffness, model.rest_volume, self._gvol,
                dt / n_sub, n_sub, self._scratch)
        state_out.time = state_in.time + dt
        state_out.step_count = state_in.step_count + 1
        self.stats.substeps = n_sub
        self.stats.external_work_j = work
        return self.stats


def block_sparsity(particle_count: int, springs: np.ndarray):
    """Block-CSR pattern of the node adjacency (with diagonal) and spring slots.

    Returns row_ptr (N+1,), cols (nnz,), diag_pos (N,), pos_ij (S,), pos_ji (S,).
    """
    n = particle_count
    i, j = springs[:, 0], springs[:, 1]
    rows = np.concatenate([np.arange(n), i, j])
    cols = np.concatenate([np.arange(n), j, i])
    order = np.lexsort((cols, rows))
    rows_s, cols_s = rows[order], cols[order]
    row_ptr = np.zeros(n + 1, dtype=np.int64)
    np.add.at(row_ptr, rows_s + 1, 1)
    row_ptr = np.cumsum(row_ptr)
    slot = np.empty_like(order)
    slot[order] = np.arange(order.shape[0])
    diag_pos = slot[:n]
    pos_ij = slot[n:n + springs.shape[0]]
    pos_ji = slot[n + springs.shape[0]:]
    return (row_ptr, np.ascontiguousarray(cols_s, dtype=np.int64), diag_pos.astype(np.int64),
            pos_ij.astype(np.int64), pos_ji.astype(np.int64))


class ImplicitEuler(Integrator):
    """Backward Euler with Newton iterations and a sparse PCG solve.

    Args:
        newton_iterations: Newton iterations per step (1 = the classic
            linearised backward Euler of Baraff and Witkin).
        cg_tolerance: relative residual at which CG stops.
        cg_max_iterations: CG iteration cap per Newton iteration. A step whose
            last solve stops there above ``cg_tolerance`` is reported in
            ``StepStats.cg_capped`` and ``capped_steps`` and warned about
            (:class:`SolverCapWarning`, once per bound model).
        kernel: compiled kernel variant (benchmark knob).
    """

    name = 'implicit_euler'

    def __init__(self, *, newton_iterations: int = 1, cg_tolerance: float = 1e-6,
                 cg_max_iterations: int = 200, kernel: KernelVariant | str = KernelVariant.FAST):
        super().__init__(kernel=kernel)
        if isinstance(newton_iterations, bool) or not isinstance(newton_iterations,
                                                                 numbers.Integral) \
                or newton_iterations < 1:
            raise ValueError(f'newton_iterations must be an integer >= 1, got {newton_iterations!r}')
        if isinstance(cg_tolerance, bool) or not isinstance(cg_tolerance, numbers.Real) \
                or not (0 < cg_tolerance < 1):
            raise ValueError(f'cg_tolerance must be in (0, 1), got {cg_tolerance!r}')
        if isinstance(cg_max_iterations, bool) or not isinstance(cg_max_iterations,
                                                                 numbers.Integral) \
                or cg_max_iterations < 1:
            raise ValueError(f'cg_max_iterations must be an integer >= 1, got {cg_max_iterations!r}')
        self.newton_iterations = int(newton_iterations)
        self.cg_tolerance = float(cg_tolerance)
        self.cg_max_iterations = int(cg_max_iterations)
        self._stats = np.zeros(3)
        self.capped_steps = 0
        self._warned_cap = False

    def _prepare(self, model: Model) -> None:
        super()._prepare(model)
        self.capped_steps = 0
        self._warned_cap = False
        n = model.particle_count
        if self.kernel is KernelVariant.REFERENCE:
            (self._row_ptr, self._cols, self._diag_pos, self._pos_ij,
             self._pos_ji) = block_sparsity(n, model.spring_indices)
            self._data = np.zeros((self._cols.shape[0], 3, 3))
            self._dinv = np.zeros((n, 3, 3))
        else:
            self._sb = np.zeros((self._spring_count, 5))
            self._diag = np.zeros((n, 6))
            self._dinv = np.zeros((n, 6))
            self._qk = np.zeros((n, 3))
        # Rows of fixed nodes stay zero in every work vector (the kernels rely on it).
        self._vecs = [np.zeros((n, 3)) for _ in range(8)]

    #: Newton iterations at least taken when the model has a volume term: its
    #: Gauss-Newton linearisation (the indefinite second derivative of V is left
    #: out) overshoots by up to 15x on a large dent with one iteration (measured: a
    #: 100 N point press on the tissue ball, 1563 % transient volume change with 1
    #: iteration, 18 % with 6). Converged iterations stop early.
    VOLUME_TERM_NEWTON = 6

    def _newton_for(self, model: Model) -> int:
        if model.volume_stiffness > 0:
            return max(self.newton_iterations, self.VOLUME_TERM_NEWTON)
        return self.newton_iterations

    def step(self, model, state_in, state_out, dt, control=None) -> StepStats:
        dt = _check_dt(dt)
        self._bind(model)
        ext_f, ext_idx, ext_all = self._external(model, control)
        att_nodes, att_target, att_k = self._attachments(control)
        self._copy_in(state_in, state_out)
        v0, qk, rhs, dv, r, z, p, ap = self._vecs
        if self.kernel is KernelVariant.REFERENCE:
            work = kernels.backward_euler(
                state_out.particle_q, state_out.particle_qd, self._f, model.particle_mass,
                model.particle_inv_mass, model.particle_fixed, model.inner_anchor,
                model.inner_stiffness, model.spring_indices, model.spring_rest_length,
                model.spring_stiffness, model.mass_damping_per_s, model.stiffness_damping_s,
                model.gravity, self._use_gravity, ext_f, ext_idx, ext_all,
                att_nodes, att_target, att_k, dt,
                self.newton_iterations, self.cg_tolerance, self.cg_max_iterations,
                self._row_ptr, self._cols, self._diag_pos, self._pos_ij, self._pos_ji,
                self._data, self._dinv, v0, qk, rhs, dv, r, z, p, ap, self._stats)
        else:
            # Unlisted (fixed) nodes are read by the springs at their current position.
            np.copyto(qk, state_out.particle_q)
            work = kernels.backward_euler_fast(
                state_out.particle_q, state_out.particle_qd, self._f, self._nodes,
                self._node_count, model.particle_mass, self._damp_node, model.inner_anchor,
                model.inner_stiffness, model.mass_damping_per_s, model.stiffness_damping_s,
                model.gravity, self._use_gravity, self._si, self._sj, self._rest, self._ks,
                self._spring_count, ext_f, ext_idx, ext_all, att_nodes, att_target, att_k,
                model.tri_indices, model.volume_stiffness, model.rest_volume, self._gvol, dt,
                self._newton_for(model), self.cg_tolerance, self.cg_max_iterations, self._sb,
                self._diag, self._dinv, v0, qk, rhs, dv, r, z, p, ap, self._scratch,
                self._stats)
        state_out.time = state_in.time + dt
        state_out.step_count = state_in.step_count + 1
        self.stats.substeps = 1
        self.stats.newton_iterations = int(self._stats[0])
        self.stats.cg_iterations = int(self._stats[1])
        self.stats.cg_residual = float(self._stats[2])
        # The kernel reports the last solve's residual: above tolerance it hit the cap.
        self.stats.cg_capped = int(self.stats.cg_residual > self.cg_tolerance)
        self.stats.external_work_j = work
        if self.stats.cg_capped:
            self.capped_steps += 1
            if not self._warned_cap:
                self._warned_cap = True
                warnings.warn(f'{self.name}: CG stopped at cg_max_iterations='
                              f'{self.cg_max_iterations} with relative residual '
                              f'{self.stats.cg_residual:.3g} > cg_tolerance {self.cg_tolerance:g} '
                              '(counted in StepStats.cg_capped and capped_steps; warned once '
                              'per model)', SolverCapWarning, stacklevel=2)
        return self.stats


INTEGRATORS = {
    'semi_implicit_euler': SemiImplicitEuler,
    'implicit_euler': ImplicitEuler,
}


def make_integrator(name: str, model: Model | None = None, **options) -> Integrator:
    """Integrator by name ('semi_implicit_euler', 'implicit_euler',
    'prefactored_implicit_euler') with keyword options, for ``model``."""
    if name == 'prefactored_implicit_euler':
        from .prefactored import PrefactoredImplicitEuler   # imports this module
        return PrefactoredImplicitEuler(**options)
    try:
        cls = INTEGRATORS[name]
    except KeyError:
        raise ValueError(f'integrator must be one of '
                         f'{sorted(INTEGRATORS) + ["prefactored_implicit_euler"]}, '
                         f'got {name!r}') from None
    return cls(**options)


def default_integrator() -> Integrator:
    """The library's default: PrefactoredImplicitEuler (tolerance 1e-4), or ImplicitEuler
    (tolerance 1e-4) where cholespy is not installed.

    Implicit, so a real mesh with tiny triangles never needs the explicit
    integrator's 1e5 substeps; the work per step is bounded by the Newton and
    PCG iteration caps.
    """
    try:
        import cholespy  # noqa: F401
    except ImportError:
        return ImplicitEuler(cg_tolerance=1e-4)
    from .prefactored import PrefactoredImplicitEuler
    return PrefactoredImplicitEuler(tolerance=1e-4)
