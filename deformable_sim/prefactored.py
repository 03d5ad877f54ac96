"""Backward Euler whose linear solves are preconditioned by a prefactored sparse Cholesky.

:class:`PrefactoredImplicitEuler` solves the same equations as
:class:`~deformable_sim.integrators.ImplicitEuler` (backward Euler, Newton on
the velocity, forces, Rayleigh damping, attachment springs and the rank-one
volume term all implicit; its converged result is ImplicitEuler's), but each
Newton system (M + h D + h^2 K) dv = h f - M (v - v0) is solved by conjugate
gradients preconditioned with a sparse Cholesky factor of the constant part

    P = diag(m_i (1 + h alpha) + (h beta + h^2) K_i) + (h beta + h^2) L_k,

an N x N matrix (L_k: the graph Laplacian of the surface springs weighted by
k_e; fixed nodes get identity rows), applied to the x, y and z columns at
once. The preconditioner is P between two damped block-Jacobi sweeps on the
current Hessian's diagonal blocks (a symmetric two-level form): the sweeps
take what P gets wrong locally (spring directions, geometric stiffness, the
contact's attachment rows), P the global coupling. P is factored once per
(model, dt), at construction or in
:meth:`PrefactoredImplicitEuler.prepare` (call it after ``refine_model``, at
start-up, or from a worker thread; a step whose (model, dt) has no factor
factors first). What P leaves out is small or low rank and is left to the
outer PCG and the sweeps, with no refactoring: the transverse (geometric
and direction) part of the spring Hessian, the attachment springs of the
tool contact (a few diagonal rows, in the sweeps' blocks), and the volume
term h^2 kappa g g^T, which the factor solve takes exactly by a
Sherman-Morrison update (one extra solve per Newton iteration). cholespy
holds the GIL while it factors (measured: a 1.9 s main-thread gap for a
2.9 s factorization in a worker thread), so factoring in a thread does not
keep a Python loop running: factor at start-up or right after refinement.

Work per step is bounded: ``newton_iterations`` (at least
``VOLUME_TERM_NEWTON`` with a volume term, stopping early once converged)
times at most ``max_iterations`` PCG iterations. A linear solve that stops at
the cap without reaching ``tolerance`` is counted in ``StepStats.cg_capped``
and warned about (:class:`SolverCapWarning`, once per bound model).

Library choice (measured on this machine, 2 cores shared, load average 9,
so absolute numbers are pessimistic; same run, same matrix P at h = 1 ms,
tissue material): ``cholespy`` 2.2.0 (PyPI wheel, no system dependency)
factors the 2,194-node liver in 30 ms and solves 3 right-hand sides in
0.38 ms median (0.35 ms min); the 40,962-node icosphere in 1.9 s and 28 ms
median (18 ms min). scipy's SuperLU on the same matrices: 31 ms / 1.6 ms and
4.0 s / 104 ms. The 3N x 3N rest Hessian (anisotropic spring blocks, exact at
rest) costs 3.5x (liver) to 14x (icosphere) the factor time and 5-8x the solve
time of the N x N P for at most a few PCG iterations saved, so P is N x N.
scikit-sparse (CHOLMOD) would need ``libsuitesparse-dev`` from apt; qdldl was
measured 3.6x slower than cholespy by a colleague. Hence cholespy.
"""
from __future__ import annotations

from dataclasses import dataclass
import enum
import math
import numbers
import time
import warnings

import numpy as np
import scipy.sparse as sp

from . import kernels
from . import prefactored_kernels as pk
from .integrators import Integrator, SolverCapWarning, StepStats, _check_dt
from .model import Control, Model, State

__all__ = ['PrefactoredImplicitEuler', 'ConstantPartFactor', 'FactorKind', 'SolverCapWarning',
           'constant_part_matrix']


def _check_int(name: str, value, lo: int) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < lo:
        raise ValueError(f'{name} must be an integer >= {lo}, got {value!r}')
    return int(value)


class FactorKind(enum.Enum):
    """Which constant matrix is factored.

    ISOTROPIC (default): the N x N matrix with (h beta + h^2) k_e I spring
    blocks (the Projective Dynamics matrix of Liu et al. 2013), applied to x,
    y, z at once. It adds a transverse stiffness that a membrane does not
    have; the block-Jacobi sweeps of the preconditioner make up for it.
    REST_HESSIAN: the exact backward-Euler matrix at rest, 3N x 3N, spring
    blocks (h beta + h^2) k_e n n^T along the rest directions n: 3.5-14x the
    factor time and 5-8x the solve time, and on real meshes with tiny
    triangles not fewer iterations (the spring directions and the geometric
    stiffness change there within a millimetre).
    """

    REST_HESSIAN = 'rest_hessian'
    ISOTROPIC = 'isotropic'


def constant_part_matrix(model: Model, dt: float,
                         kind: FactorKind | str = FactorKind.ISOTROPIC) -> sp.csc_matrix:
    """The constant part P of the backward-Euler matrix (module docstring), CSC.

    Args:
        model: the body.
        dt: step h [s].
        kind: REST_HESSIAN (3N x 3N, node-major: row 3 i + c is node i, axis c)
            or ISOTROPIC (N x N).

    Returns:
        P [kg], symmetric positive definite; rows and columns of fixed nodes
        are identity rows (springs to them only add to the free end's diagonal).
    """
    kind = FactorKind(kind)
    n = model.particle_count
    h = float(dt)
    beta = model.stiffness_damping_s
    fixed = model.particle_fixed
    node_diag = model.particle_mass * (1.0 + h * model.mass_damping_per_s) \
        + (h * beta + h * h) * model.inner_stiffness
    a = (h * beta + h * h) * model.spring_stiffness
    i, j = model.spring_indices[:, 0], model.spring_indices[:, 1]
    both_free = ~(fixed[i] | fixed[j])
    if kind is FactorKind.ISOTROPIC:
        diag = node_diag + np.bincount(i, weights=a, minlength=n) \
            + np.bincount(j, weights=a, minlength=n)
        diag[fixed] = 1.0
        ii, jj, aa = i[both_free], j[both_free], -a[both_free]
        rows = np.concatenate([np.arange(n), ii, jj])
        cols = np.concatenate([np.arange(n), jj, ii])
        vals = np.concatenate([diag, aa, aa])
        size = n
    else:
        x = model.particle_rest_q
        d = x[j] - x[i]
        d /= np.linalg.norm(d, axis=1)[:, None]
        blocks = a[:, None, None] * d[:, :, None] * d[:, None, :]          # (S, 3, 3)
        c3 = np.arange(3)
        r_off = 3 * i[:, None, None] + c3[None, :, None]                     # (S, 3, 1)
        c_off = 3 * j[:, None, None] + c3[None, None, :]                     # (S, 1, 3)
        r_ii = 3 * i[:, None, None] + c3[None, :, None]
        c_ii = 3 * i[:, None, None] + c3[None, None, :]
        r_jj = 3 * j[:, None, None] + c3[None, :, None]
        c_jj = 3 * j[:, None, None] + c3[None, None, :]
        shape = blocks.shape
        keep_i = ~fixed[i]
        keep_j = ~fixed[j]
        parts = [
            (np.broadcast_to(r_off, shape)[both_free], np.broadcast_to(c_off, shape)[both_free],
             -blocks[both_free]),
            (np.broadcast_to(c_off.transpose(0, 2, 1), shape)[both_free],
             np.broadcast_to(r_off.transpose(0, 2, 1), shape)[both_free], -blocks[both_free]),
            (np.broadcast_to(r_ii, shape)[keep_i], np.broadcast_to(c_ii, shape)[keep_i],
             blocks[keep_i]),
            (np.broadcast_to(r_jj, shape)[keep_j], np.broadcast_to(c_jj, shape)[keep_j],
             blocks[keep_j]),
        ]
        diag = np.repeat(np.where(fixed, 1.0, node_diag), 3)
        rows = np.concatenate([np.arange(3 * n)] + [p[0].ravel() for p in parts])
        cols = np.concatenate([np.arange(3 * n)] + [p[1].ravel() for p in parts])
        vals = np.concatenate([diag] + [p[2].ravel() for p in parts])
        size = 3 * n
    mat = sp.coo_matrix((vals, (rows, cols)), shape=(size, size)).tocsc()
    mat.sum_duplicates()
    mat.sort_indices()
    return mat


class ConstantPartFactor:
    """Sparse Cholesky factor of P (:func:`constant_part_matrix`) for one (model, dt).

    Args:
        model: the body.
        dt: step h [s].
        kind: which P (see FactorKind).

    Attributes:
        dt: the step it was factored for [s].
        kind: the FactorKind.
        factor_time_s: wall time of assembly and factorization [s].
        nnz: non-zeros of P (both triangles).
    """

    def __init__(self, model: Model, dt: float, kind: FactorKind | str = FactorKind.ISOTROPIC):
        try:
            import cholespy
        except ImportError as exc:     # a soft dependency: raise only when used
            raise ImportError('PrefactoredImplicitEuler needs cholespy (pip install '
                              'cholespy)') from exc
        t0 = time.perf_counter()
        self.kind = FactorKind(kind)
        mat = constant_part_matrix(model, dt, self.kind)
        self.model = model
        self.dt = float(dt)
        self.nnz = int(mat.nnz)
        self._solver = cholespy.CholeskySolverD(
            mat.shape[0], np.ascontiguousarray(mat.indptr, dtype=np.int32),
            np.ascontiguousarray(mat.indices, dtype=np.int32),
            np.ascontiguousarray(mat.data, dtype=np.float64), cholespy.MatrixType.CSC)
        self.factor_time_s = time.perf_counter() - t0

    def solve(self, b: np.ndarray, x: np.ndarray) -> None:
        """x <- P^-1 b; b, x: (N, 3) C-contiguous float64 (x is overwritten).

        REST_HESSIAN solves the flat 3N vector (a view, no copy); ISOTROPIC the
        three columns.
        """
        if self.kind is FactorKind.REST_HESSIAN:
            self._solver.solve(b.reshape(-1), x.reshape(-1))
        else:
            self._solver.solve(b, x)


@dataclass
class SpringArrays:
    """The model's surface springs sorted by (i, j), as the kernels read them.

    Attributes (S springs): si, sj: node indices (S,); rest_length [m] (S,);
    stiffness [N/m] (S,); count: S.
    """

    si: np.ndarray
    sj: np.ndarray
    rest_length: np.ndarray
    stiffness: np.ndarray
    count: int


@dataclass
class NodeArrays:
    """Per-node constants of the free nodes.

    Attributes (N nodes): nodes: free node indices (F,); count: F; fixed: fixed
    node indices; damping: alpha m_i + beta K_i [N s/m] (N,).
    """

    nodes: np.ndarray
    count: int
    fixed: np.ndarray
    damping: np.ndarray


@dataclass
class NewtonBuffers:
    """Work arrays of one step, allocated once per model; each (N, 3) unless noted.

    v0: start velocity; qk: end positions of the iterate; t, y, ax:
    preconditioner work vectors; f: forces; rhs: Newton
    right-hand side; dv: velocity correction (kept as the next step's warm
    start); r, z, p, ap: PCG vectors; gvol: dV/dx; gfree: dV/dx on free rows;
    wvol: P^-1 gfree; spring_blocks (S, 5) and diag, dinv (N, 6): Hessian
    blocks; scratch (5, SPRING_BLOCK).
    """

    v0: np.ndarray
    qk: np.ndarray
    t: np.ndarray
    y: np.ndarray
    ax: np.ndarray
    f: np.ndarray
    rhs: np.ndarray
    dv: np.ndarray
    r: np.ndarray
    z: np.ndarray
    p: np.ndarray
    ap: np.ndarray
    gvol: np.ndarray
    gfree: np.ndarray
    wvol: np.ndarray
    spring_blocks: np.ndarray
    diag: np.ndarray
    dinv: np.ndarray
    scratch: np.ndarray

    @classmethod
    def allocate(cls, n: int, spring_count: int) -> 'NewtonBuffers':
        vec = [np.zeros((n, 3)) for _ in range(15)]
        return cls(*vec, spring_blocks=np.zeros((spring_count, 5)), diag=np.zeros((n, 6)),
                   dinv=np.zeros((n, 6)), scratch=np.zeros((5, kernels.SPRING_BLOCK)))


class PrefactoredImplicitEuler(Integrator):
    """Backward Euler, Newton iterations, PCG preconditioned by a prefactored Cholesky.

    Args:
        model: bind (and factor for ``dt``) now; None binds on the first step.
        dt: step [s] to factor for at construction (with ``model``).
        newton_iterations: Newton iterations per step (1: linearised backward
            Euler, as ImplicitEuler's default).
        tolerance: relative residual |b - A x| / |b| at which PCG stops.
        max_iterations: PCG iterations per Newton iteration at most.

    ``step(model, state_in, state_out, dt, control)`` as every integrator
    (``state_in`` may be ``state_out``). A step with another model or dt
    factors again first; call :meth:`prepare` ahead to keep that out of a
    real-time loop.
    """

    name = 'prefactored_implicit_euler'

    #: As ImplicitEuler.VOLUME_TERM_NEWTON: the volume term's Gauss-Newton
    #: linearisation needs a few iterations on a large dent; converged steps stop early.
    VOLUME_TERM_NEWTON = 6

    #: Weight omega of the block-Jacobi sweeps around the factor solve. Measured
    #: on the liver (gravity, 0.5 N point press, h = 1 ms, tolerance 1e-3), PCG
    #: iterations per step: 0.3: 8-15, 0.5: 5-13, 0.7: 5-12, 1.0: 5-11; without
    #: the sweeps 32 on average and up to the cap of 50 (rest Hessian factor: 49,
    #: with sweeps 14-26). omega < 1 keeps the sweep convergent.
    SMOOTHING_WEIGHT = 0.7

    def __init__(self, model: Model | None = None, dt: float | None = None, *,
                 newton_iterations: int = 1, tolerance: float = 1e-4,
                 max_iterations: int = 50,
                 factor_kind: FactorKind | str = FactorKind.ISOTROPIC):
        super().__init__()
        self.factor_kind = FactorKind(factor_kind)
        self.newton_iterations = _check_int('newton_iterations', newton_iterations, 1)
        if isinstance(tolerance, bool) or not isinstance(tolerance, numbers.Real) \
                or not (0 < tolerance < 1):
            raise ValueError(f'tolerance must be in (0, 1), got {tolerance!r}')
        self.tolerance = float(tolerance)
        self.max_iterations = _check_int('max_iterations', max_iterations, 1)
        self.factor: ConstantPartFactor | None = None
        self.capped_solves = 0
        self._warned_cap = False
        if model is not None:
            if dt is None:
                raise ValueError('dt is needed to factor at construction (or pass neither)')
            self.prepare(model, dt)

    # --- binding -------------------------------------------------------------------
    def _prepare(self, model: Model) -> None:
        super()._prepare(model)
        self.springs = SpringArrays(self._si, self._sj, self._rest, self._ks,
                                    self._spring_count)
        self.node_arrays = NodeArrays(self._nodes, self._node_count, self._fixed_idx,
                                      self._damp_node)
        self.buffers = NewtonBuffers.allocate(model.particle_count, self._spring_count)
        self.capped_solves = 0
        self._warned_cap = False

    def prepare(self, model: Model, dt: float) -> ConstantPartFactor:
        """Bind ``model`` and factor P for ``dt`` [s] now (start-up, after refinement).

        Returns:
            The factor (its ``factor_time_s`` says what it cost).
        """
        dt = _check_dt(dt)
        self._bind(model)
        if self.factor is None or self.factor.model is not model or self.factor.dt != dt:
            self.factor = ConstantPartFactor(model, dt, self.factor_kind)
        return self.factor

    def invalidate(self) -> None:
        super().invalidate()
        self.factor = None

    # --- launch wrappers: each one term of the step ---------------------------------
    def _predict(self, q, qd, h):
        pk.predict_positions(self._nodes, self._node_count, q, qd, h, self.buffers.qk)

    def _elastic_damping_gravity_forces(self, qd, model):
        b = self.buffers
        kernels.node_forces_init(b.qk, qd, b.f, self._nodes, self._node_count, self._damp_node,
                                 model.inner_anchor, model.inner_stiffness, model.particle_mass,
                                 model.gravity, self._use_gravity)
        kernels.spring_forces_add(b.qk, qd, b.f, self._si, self._sj, self._rest, self._ks,
                                  self._spring_count, model.stiffness_damping_s, b.scratch)

    def _input_forces(self, ext, att):
        b = self.buffers
        kernels.input_forces_add(b.qk, b.f, *ext, *att)

    def _volume_forces(self, model):
        b = self.buffers
        kernels.volume_forces_add(b.qk, b.f, model.tri_indices, model.volume_stiffness,
                                  model.rest_volume, b.gvol)

    def _residual(self, qd, model, h):
        b = self.buffers
        pk.momentum_residual(self._nodes, self._node_count, b.f, qd, b.v0, model.particle_mass,
                             h, b.rhs)

    def _hessian_blocks(self, model, h, att):
        b = self.buffers
        kernels.spring_blocks(b.qk, self._si, self._sj, self._rest, self._ks,
                              self._spring_count, model.stiffness_damping_s, h,
                              b.spring_blocks)
        kernels.diagonal_blocks(self._nodes, self._node_count, model.particle_mass,
                                model.inner_stiffness, model.mass_damping_per_s,
                                model.stiffness_damping_s, h, att[0], att[2], self._si,
                                self._sj, b.spring_blocks, self._spring_count, b.diag, b.dinv)

    def _matvec(self, kh2, x, y):
        b = self.buffers
        kernels.sym_matvec(self._nodes, self._node_count, b.diag, self._si, self._sj,
                           b.spring_blocks, self._spring_count, b.gvol, kh2, x, y)

    def _volume_preconditioner(self, kh2) -> float:
        """wvol <- P^-1 g; returns the Sherman-Morrison coefficient of P + kh2 g g^T."""
        b = self.buffers
        pk.copy_rows(self._nodes, self._node_count, b.gvol, b.gfree)
        self.factor.solve(b.gfree, b.wvol)
        if self._fixed_idx.shape[0]:
            pk.zero_rows(self._fixed_idx, b.wvol)
        return kh2 / (1.0 + kh2 * pk.dot(self._nodes, self._node_count, b.gfree, b.wvol))

    def _factor_solve(self, coef, r, z):
        """z <- (P + kh2 g g^T)^-1 r (the factor, Sherman-Morrison for the volume term)."""
        self.factor.solve(r, z)
        if self._fixed_idx.shape[0]:
            pk.zero_rows(self._fixed_idx, z)
        if coef != 0.0:
            pk.rank_one_correct(self._nodes, self._node_count, self.buffers.wvol,
                                self.buffers.gfree, coef, z)

    def _precondition(self, kh2, coef, r, z):
        """z <- M^-1 r: block-Jacobi pre-smoothing, factor solve, block-Jacobi post-smoothing.

        The symmetric two-level form keeps M symmetric positive definite, so
        PCG applies; the smoothing sweeps (on the current Hessian's diagonal
        blocks) take the local part that P misses (spring directions,
        geometric stiffness, attachments), the factor the global coupling.
        """
        b = self.buffers
        nodes, count, omega = self._nodes, self._node_count, self.SMOOTHING_WEIGHT
        pk.zero_listed(nodes, count, z)
        pk.zero_listed(nodes, count, b.ax)
        pk.jacobi_smooth(nodes, count, b.dinv, omega, r, b.ax, z)
        self._matvec(kh2, z, b.ax)
        pk.difference(nodes, count, r, b.ax, b.t)
        self._factor_solve(coef, b.t, b.y)
        pk.add_into(nodes, count, b.y, z)
        self._matvec(kh2, z, b.ax)
        pk.jacobi_smooth(nodes, count, b.dinv, omega, r, b.ax, z)

    def _pcg(self, kh2: float, coef: float) -> tuple[int, float]:
        """Solve A dv = rhs (warm start in dv); returns (iterations, relative residual)."""
        b = self.buffers
        nodes, count = self._nodes, self._node_count
        bnorm = math.sqrt(pk.dot(nodes, count, b.rhs, b.rhs))
        if bnorm == 0.0 or not math.isfinite(bnorm):
            pk.restart_from_zero(nodes, count, b.rhs, b.dv, b.r)
            return 0, 0.0 if bnorm == 0.0 else bnorm
        self._matvec(kh2, b.dv, b.ap)
        rnorm = pk.residual(nodes, count, b.rhs, b.ap, b.r)
        if not rnorm < bnorm:
            pk.restart_from_zero(nodes, count, b.rhs, b.dv, b.r)
            rnorm = bnorm
        goal = self.tolerance * bnorm
        if rnorm <= goal:
            return 0, rnorm / bnorm
        self._precondition(kh2, coef, b.r, b.z)
        pk.copy_rows(nodes, count, b.z, b.p)
        rz = pk.dot(nodes, count, b.r, b.z)
        it = 0
        while it < self.max_iterations:
            it += 1
            self._matvec(kh2, b.p, b.ap)
            pap = pk.dot(nodes, count, b.p, b.ap)
            if not (pap > 0.0 and math.isfinite(pap)):
                break
            rnorm = pk.cg_update(nodes, count, rz / pap, b.p, b.ap, b.dv, b.r)
            if rnorm <= goal:
                break
            self._precondition(kh2, coef, b.r, b.z)
            rz_new = pk.dot(nodes, count, b.r, b.z)
            pk.cg_direction(nodes, count, b.z, rz_new / rz, b.p)
            rz = rz_new
        return it, rnorm / bnorm

    # --- the step ---------------------------------------------------------------------
    def step(self, model: Model, state_in: State, state_out: State, dt: float,
             control: Control | None = None) -> StepStats:
        """One backward-Euler step of dt [s] from state_in into state_out."""
        dt = _check_dt(dt)
        self.prepare(model, dt)
        ext = self._external(model, control)
        att = self._attachments(control)
        self._copy_in(state_in, state_out)
        q, qd, b = state_out.particle_q, state_out.particle_qd, self.buffers
        nodes, count = self._nodes, self._node_count
        h = dt
        kappa = model.volume_stiffness
        kh2 = h * h * kappa
        newton = max(self.newton_iterations, self.VOLUME_TERM_NEWTON) if kappa > 0 \
            else self.newton_iterations
        pk.copy_rows(nodes, count, qd, b.v0)
        # Fixed nodes are read by the springs at their current position.
        np.copyto(b.qk, q)
        total_it, capped, res, done = 0, 0, 0.0, 0
        for k in range(newton):
            self._predict(q, qd, h)
            self._elastic_damping_gravity_forces(qd, model)
            self._input_forces(ext, att)
            coef = 0.0
            if kappa > 0.0:
                self._volume_forces(model)
                coef = self._volume_preconditioner(kh2)
            self._residual(qd, model, h)
            self._hessian_blocks(model, h, att)
            if k > 0:
                pk.restart_from_zero(nodes, count, b.rhs, b.dv, b.r)
            it, res = self._pcg(kh2, coef)
            total_it += it
            if it >= self.max_iterations and res > self.tolerance:
                capped += 1
            dv_max, v_max = pk.apply_correction(nodes, count, b.dv, qd)
            done = k + 1
            if k > 0 and dv_max <= 1e-4 * v_max:
                break
        pk.advance_positions(nodes, count, qd, h, q)
        state_out.time = state_in.time + dt
        state_out.step_count = state_in.step_count + 1
        stats = self.stats
        stats.substeps = 1
        stats.newton_iterations = done
        stats.cg_iterations = total_it
        stats.cg_residual = res
        stats.cg_capped = capped
        stats.external_work_j = h * kernels.input_power(q, qd, *ext, *att)
        if capped:
            self._report_cap(capped, res)
        return stats

    def _report_cap(self, capped: int, res: float) -> None:
        self.capped_solves += capped
        if not self._warned_cap:
            self._warned_cap = True
            warnings.warn(f'{self.name}: PCG stopped at max_iterations={self.max_iterations} '
                          f'with relative residual {res:.3g} > tolerance {self.tolerance:g} '
                          '(counted in StepStats.cg_capped and capped_solves; warned once per '
                          'model): raise max_iterations or the tolerance, or lower dt',
                          SolverCapWarning, stacklevel=3)
