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
and warned about (:class:`SolverCapWarning`, once per integrator).

Not the default (:func:`~deformable_sim.integrators.default_integrator` is
:class:`~deformable_sim.integrators.CompiledImplicitEuler`): one cholespy solve
(3 right-hand sides) costs 0.2 ms minimum on the 2,194-node liver and 22 ms on
the 40,962-node icosphere (measured 2026-12-16, this machine), more than a
dozen of the compiled integrator's fused PCG iterations on the liver and above
the 10 ms budget of a 100 Hz step on the icosphere; interleaved on one liver
state (press and gravity, dt = 1 ms, load 13 on 2 cores), this integrator took
15.8 ms CPU per step (median; tolerance 1e-4, 1.08 % off the converged step)
against the compiled one's 6.5 ms (with at most 10 PCG iterations per Newton
iteration, 0.63 % off).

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

import enum
import math
import time

import numpy as np
import scipy.sparse as sp

from deformable_haptics_common.validation import check_choice, check_int, check_real

from . import implicit_kernels as ik
from .integrators import (ActiveSet, ImplicitEuler, Integrator, IntegratorKind,
                          SolverCapWarning, check_dt)
from .kernels import zero_rows
from .model import Model

__all__ = ['PrefactoredImplicitEuler', 'ConstantPartFactor', 'FactorKind', 'SolverCapWarning',
           'constant_part_matrix']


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
                         kind: FactorKind | str = FactorKind.ISOTROPIC,
                         attachments: tuple | None = None) -> sp.csc_matrix:
    """The constant part P of the backward-Euler matrix (module docstring), CSC.

    Args:
        model: the body.
        dt: step h [s].
        kind: REST_HESSIAN (3N x 3N, node-major: row 3 i + c is node i, axis c)
            or ISOTROPIC (N x N).
        attachments: (nodes (A,), stiffness [N/m] (A,)) of attachment springs to
            include (h^2 k on their diagonal), or None (the integrator's factor: the
            attachments of a step are left to the PCG, so contact never refactors).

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
    if attachments is not None:
        att_nodes, att_k = (np.asarray(x).reshape(-1) for x in attachments)
        node_diag = node_diag + h * h * np.bincount(att_nodes.astype(np.int64), weights=att_k,
                                                    minlength=n)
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
        attachments: attachment springs to include (see :func:`constant_part_matrix`).

    Attributes:
        dt: the step it was factored for [s].
        kind: the FactorKind.
        factor_time_s: wall time of assembly and factorization [s].
        nnz: non-zeros of P (both triangles).
    """

    def __init__(self, model: Model, dt: float, kind: FactorKind | str = FactorKind.ISOTROPIC,
                 attachments: tuple | None = None):
        try:
            import cholespy
        except ImportError as exc:     # a soft dependency: raise only when used
            raise ImportError('PrefactoredImplicitEuler needs cholespy (pip install '
                              'cholespy)') from exc
        t0 = time.perf_counter()
        self.kind = FactorKind(kind)
        mat = constant_part_matrix(model, dt, self.kind, attachments)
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


class PrefactoredImplicitEuler(ImplicitEuler):
    """Backward Euler, Newton iterations, PCG preconditioned by a prefactored Cholesky.

    The Newton iteration is ImplicitEuler's (the same launches); only the linear
    solve differs.

    Args:
        model: the body.
        dt: step [s] to factor for now (None: on the first step, or call
            :meth:`prepare`).
        newton_iterations: Newton iterations per step (1: linearised backward
            Euler, as ImplicitEuler's default).
        tolerance: relative residual |b - A x| / |b| at which PCG stops.
        max_iterations: PCG iterations per Newton iteration at most.
        factor_kind: which constant matrix is factored (FactorKind).

    A step with another dt factors again first; call :meth:`prepare` ahead to
    keep that out of a real-time loop.
    """

    kind = IntegratorKind.PREFACTORED_IMPLICIT_EULER
    point_contacts = False
    _TOLERANCE_OPTION = 'tolerance'
    _CAP_OPTION = 'max_iterations'

    #: Weight omega of the block-Jacobi sweeps around the factor solve. Measured
    #: on the liver (gravity, 0.5 N point press, h = 1 ms, tolerance 1e-3), PCG
    #: iterations per step: 0.3: 8-15, 0.5: 5-13, 0.7: 5-12, 1.0: 5-11; without
    #: the sweeps 32 on average and up to the cap of 50 (rest Hessian factor: 49,
    #: with sweeps 14-26). omega < 1 keeps the sweep convergent.
    SMOOTHING_WEIGHT = 0.7

    def __init__(self, model: Model, dt: float | None = None, *, newton_iterations: int = 1,
                 tolerance: float = 1e-4, max_iterations: int = 50,
                 factor_kind: FactorKind | str = FactorKind.ISOTROPIC):
        self.factor: ConstantPartFactor | None = None
        Integrator.__init__(self, model)      # ImplicitEuler's options are named differently
        self._configure(newton_iterations=newton_iterations, tolerance=tolerance,
                        max_iterations=max_iterations, factor_kind=factor_kind)
        self._allocate_newton()
        n = model.particle_count
        # Preconditioner work vectors: t, y, ax; gfree: dV/dx on free rows; wvol: P^-1 gfree.
        self._t, self._y, self._ax, self._gfree, self._wvol = (np.zeros((n, 3))
                                                               for _ in range(5))
        if dt is not None:
            self.prepare(dt)

    def _configure(self, *, newton_iterations, tolerance, max_iterations,
                   factor_kind=None) -> None:
        self.newton_iterations = check_int('newton_iterations', newton_iterations, lo=1)
        self.tolerance = check_real('tolerance', tolerance, lo=0.0, hi=1.0, lo_open=True,
                                    hi_open=True)
        self.max_iterations = check_int('max_iterations', max_iterations, lo=1)
        if factor_kind is not None:
            kind = check_choice('factor_kind', factor_kind, FactorKind)
            if self.factor is not None and kind is not self.factor_kind:
                self.factor = None
            self.factor_kind = kind

    def options(self) -> dict:
        return dict(newton_iterations=self.newton_iterations, tolerance=self.tolerance,
                    max_iterations=self.max_iterations, factor_kind=self.factor_kind)

    @property
    def _tolerance(self) -> float:
        return self.tolerance

    @property
    def _cap(self) -> int:
        return self.max_iterations

    def prepare(self, dt: float) -> 'ConstantPartFactor':
        """Factor P for ``dt`` [s] now (start-up, after refinement), unless already done.

        Returns:
            The factor (its ``factor_time_s`` says what it cost).
        """
        dt = check_dt(dt)
        if self.factor is None or self.factor.dt != dt:
            self.factor = ConstantPartFactor(self.model, dt, self.factor_kind)
        return self.factor

    def with_model(self, model: Model) -> 'PrefactoredImplicitEuler':
        """The same settings bound to ``model``, factored for this one's dt if it has one."""
        other = super().with_model(model)
        if self.factor is not None:
            other.prepare(self.factor.dt)
        return other

    def _before_step(self, h: float) -> None:
        self.prepare(h)

    # --- launch wrappers of the preconditioner ---------------------------------------
    def _volume_preconditioner(self, a: ActiveSet, kh2) -> float:
        """wvol <- P^-1 g; returns the Sherman-Morrison coefficient of P + kh2 g g^T."""
        ik.copy_rows(a.nodes, a.node_count, self._volume_gradient, self._gfree)
        self._factor_solve(0.0, a, self._gfree, self._wvol)
        return kh2 / (1.0 + kh2 * ik.dot(a.nodes, a.node_count, self._gfree, self._wvol))

    def _factor_solve(self, coef, a: ActiveSet, r, z) -> None:
        """z <- (P + kh2 g g^T)^-1 r (the factor, Sherman-Morrison for the volume term)."""
        self.factor.solve(r, z)
        if self._fixed_idx.shape[0]:
            zero_rows(self._fixed_idx, z)
        if coef != 0.0:
            ik.rank_one_correct(a.nodes, a.node_count, self._wvol, self._gfree, coef, z)

    def _precondition(self, a: ActiveSet, kh2, coef, r, z) -> None:
        """z <- M^-1 r: block-Jacobi pre-smoothing, factor solve, block-Jacobi post-smoothing.

        The symmetric two-level form keeps M symmetric positive definite, so
        PCG applies; the smoothing sweeps (on the current Hessian's diagonal
        blocks) take the local part that P misses (spring directions,
        geometric stiffness, attachments), the factor the global coupling.
        """
        nodes, count, omega, dinv = a.nodes, a.node_count, self.SMOOTHING_WEIGHT, self.work.dinv
        ik.zero_listed(nodes, count, z)
        ik.zero_listed(nodes, count, self._ax)
        ik.jacobi_smooth(nodes, count, dinv, omega, r, self._ax, z)
        self._matvec(a, kh2, z, self._ax)
        ik.difference(nodes, count, r, self._ax, self._t)
        self._factor_solve(coef, a, self._t, self._y)
        ik.add_into(nodes, count, self._y, z)
        self._matvec(a, kh2, z, self._ax)
        ik.jacobi_smooth(nodes, count, dinv, omega, r, self._ax, z)

    def _linear_solve(self, a: ActiveSet, kh2: float) -> tuple[int, float]:
        """Solve A dv = rhs (warm start in dv); returns (iterations, relative residual)."""
        w = self.work
        nodes, count = a.nodes, a.node_count
        coef = self._volume_preconditioner(a, kh2) if kh2 > 0.0 else 0.0
        bnorm = math.sqrt(ik.dot(nodes, count, w.rhs, w.rhs))
        if bnorm == 0.0 or not math.isfinite(bnorm):
            ik.restart_from_zero(nodes, count, w.rhs, w.dv, w.r)
            return 0, 0.0 if bnorm == 0.0 else bnorm
        self._matvec(a, kh2, w.dv, w.ap)
        rnorm = ik.residual(nodes, count, w.rhs, w.ap, w.r)
        if not rnorm < bnorm:
            ik.restart_from_zero(nodes, count, w.rhs, w.dv, w.r)
            rnorm = bnorm
        goal = self.tolerance * bnorm
        if rnorm <= goal:
            return 0, rnorm / bnorm
        self._precondition(a, kh2, coef, w.r, w.z)
        ik.copy_rows(nodes, count, w.z, w.p)
        rz = ik.dot(nodes, count, w.r, w.z)
        it = 0
        while it < self.max_iterations:
            it += 1
            self._matvec(a, kh2, w.p, w.ap)
            pap = ik.dot(nodes, count, w.p, w.ap)
            if not (pap > 0.0 and math.isfinite(pap)):
                break
            rnorm = ik.cg_update(nodes, count, rz / pap, w.p, w.ap, w.dv, w.r)
            if rnorm <= goal:
                break
            self._precondition(a, kh2, coef, w.r, w.z)
            rz_new = ik.dot(nodes, count, w.r, w.z)
            ik.cg_direction(nodes, count, w.z, rz_new / rz, w.p)
            rz = rz_new
        return it, rnorm / bnorm
