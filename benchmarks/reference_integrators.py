"""The first integrator kernels, kept as the step benchmark's baseline (not product code).

:class:`ReferenceSemiImplicitEuler` and :class:`ReferenceImplicitEuler` step a
model as the product's integrators do, with the first generation of kernels:
one spring at a time over the model's unsorted springs (the square root and the
division not vectorised), and a block-CSR 3x3 matrix assembled per Newton
iteration for the implicit solve. ``python -m benchmarks step`` measures the
product's kernels against these; ``test/benchmarks`` checks both agree.

External forces and attachment springs use the product's kernels
(:func:`deformable_sim.kernels.input_forces_add`, ``input_power``). These
kernels call kernels of another file, whose change numba's own cache key would
not see; they are cached all the same, because the cache folder is named by a
hash of deformable_sim's kernel sources (:mod:`deformable_sim._numba_cache`), so
a change there starts a fresh folder (a ``NUMBA_CACHE_DIR`` the user set is, as
for the product's kernels, the user's to clear). Cached, they no longer cost
10-25 s of compile in every benchmark and test run.
"""
from __future__ import annotations

import math

import numba as nb
import numpy as np

from deformable_sim import kernels
from deformable_sim.integrators import Integrator, IntegratorKind, StepStats, check_dt

__all__ = ['ReferenceSemiImplicitEuler', 'ReferenceImplicitEuler', 'block_sparsity']

_JIT = dict(cache=True, nogil=True, fastmath=False, error_model='numpy')


@nb.njit(**_JIT)
def accumulate_forces(q, qd, f, mass, anchor, k_in, springs, rest_len, k_s,
                      alpha, beta, gravity, use_gravity, inputs):
    """f <- total force [N] on every node (overwrites f, shape (N, 3)); inputs: the
    product's Inputs bundle (external forces, attachment springs), added by its kernel.
    """
    n = q.shape[0]
    gx = gravity[0]
    gy = gravity[1]
    gz = gravity[2]
    for i in range(n):
        k = k_in[i]
        c = alpha * mass[i] + beta * k
        fx = -k * (q[i, 0] - anchor[i, 0]) - c * qd[i, 0]
        fy = -k * (q[i, 1] - anchor[i, 1]) - c * qd[i, 1]
        fz = -k * (q[i, 2] - anchor[i, 2]) - c * qd[i, 2]
        if use_gravity:
            m = mass[i]
            fx += m * gx
            fy += m * gy
            fz += m * gz
        f[i, 0] = fx
        f[i, 1] = fy
        f[i, 2] = fz
    damp = beta != 0.0
    for s in range(springs.shape[0]):
        i = springs[s, 0]
        j = springs[s, 1]
        dx = q[j, 0] - q[i, 0]
        dy = q[j, 1] - q[i, 1]
        dz = q[j, 2] - q[i, 2]
        length = math.sqrt(dx * dx + dy * dy + dz * dz)
        if length < 1e-300:
            continue
        inv = 1.0 / length
        nx = dx * inv
        ny = dy * inv
        nz = dz * inv
        mag = k_s[s] * (length - rest_len[s])
        if damp:
            rel = ((qd[j, 0] - qd[i, 0]) * nx + (qd[j, 1] - qd[i, 1]) * ny
                   + (qd[j, 2] - qd[i, 2]) * nz)
            mag += beta * k_s[s] * rel
        f[i, 0] += mag * nx
        f[i, 1] += mag * ny
        f[i, 2] += mag * nz
        f[j, 0] -= mag * nx
        f[j, 1] -= mag * ny
        f[j, 2] -= mag * nz
    kernels.input_forces_add(q, f, inputs)


@nb.njit(**_JIT)
def symplectic_euler(q, qd, f, inv_mass, mass, anchor, k_in, springs, rest_len, k_s,
                     alpha, beta, gravity, use_gravity, inputs, h, substeps):
    """``substeps`` semi-implicit Euler steps of size h [s] in place; returns external work [J]."""
    work = 0.0
    n = q.shape[0]
    for _ in range(substeps):
        accumulate_forces(q, qd, f, mass, anchor, k_in, springs, rest_len, k_s,
                          alpha, beta, gravity, use_gravity, inputs)
        for i in range(n):
            w = inv_mass[i]
            if w == 0.0:
                qd[i, 0] = 0.0
                qd[i, 1] = 0.0
                qd[i, 2] = 0.0
                continue
            qd[i, 0] += h * w * f[i, 0]
            qd[i, 1] += h * w * f[i, 1]
            qd[i, 2] += h * w * f[i, 2]
            q[i, 0] += h * qd[i, 0]
            q[i, 1] += h * qd[i, 1]
            q[i, 2] += h * qd[i, 2]
        work += h * kernels.input_power(q, qd, inputs)
    return work


@nb.njit(**_JIT)
def assemble_system(q, qd, mass, k_in, springs, rest_len, k_s, alpha, beta, h,
                    diag_pos, pos_ij, pos_ji, data, att_nodes, att_k):
    """data <- blocks of J = M + h D + h^2 K (K: positive semi-definite spring Hessian).

    D = alpha M + beta (K_in + K_axial) matches the damping in accumulate_forces.
    The transverse part of each spring Hessian k (1 - l0/l)(I - n n^T) is
    clamped at zero for compressed springs so K stays positive semi-definite.
    """
    data[:] = 0.0
    h2 = h * h
    for i in range(q.shape[0]):
        d = mass[i] * (1.0 + h * alpha) + (h * beta + h2) * k_in[i]
        p = diag_pos[i]
        data[p, 0, 0] = d
        data[p, 1, 1] = d
        data[p, 2, 2] = d
    for a in range(att_nodes.shape[0]):
        p = diag_pos[att_nodes[a]]
        d = h2 * att_k[a]
        data[p, 0, 0] += d
        data[p, 1, 1] += d
        data[p, 2, 2] += d
    for s in range(springs.shape[0]):
        i = springs[s, 0]
        j = springs[s, 1]
        dx = q[j, 0] - q[i, 0]
        dy = q[j, 1] - q[i, 1]
        dz = q[j, 2] - q[i, 2]
        length = math.sqrt(dx * dx + dy * dy + dz * dz)
        if length < 1e-300:
            continue
        n0 = dx / length
        n1 = dy / length
        n2 = dz / length
        k = k_s[s]
        trans = 1.0 - rest_len[s] / length
        if trans < 0.0:
            trans = 0.0
        a = (h * beta + h2) * k          # axial coefficient
        t = h2 * k * trans               # transverse coefficient
        pi = diag_pos[i]
        pj = diag_pos[j]
        pij = pos_ij[s]
        pji = pos_ji[s]
        nv = (n0, n1, n2)
        for r in range(3):
            for c in range(3):
                nn = nv[r] * nv[c]
                b = a * nn + t * ((1.0 if r == c else 0.0) - nn)
                data[pi, r, c] += b
                data[pj, r, c] += b
                data[pij, r, c] -= b
                data[pji, r, c] -= b


@nb.njit(**_JIT)
def bsr_matvec(row_ptr, cols, data, fixed, x, y):
    """y <- A x for block-CSR A; fixed rows act as identity, fixed columns are ignored."""
    for i in range(row_ptr.shape[0] - 1):
        if fixed[i]:
            y[i, 0] = x[i, 0]
            y[i, 1] = x[i, 1]
            y[i, 2] = x[i, 2]
            continue
        s0 = 0.0
        s1 = 0.0
        s2 = 0.0
        for p in range(row_ptr[i], row_ptr[i + 1]):
            j = cols[p]
            if fixed[j]:
                continue
            x0 = x[j, 0]
            x1 = x[j, 1]
            x2 = x[j, 2]
            s0 += data[p, 0, 0] * x0 + data[p, 0, 1] * x1 + data[p, 0, 2] * x2
            s1 += data[p, 1, 0] * x0 + data[p, 1, 1] * x1 + data[p, 1, 2] * x2
            s2 += data[p, 2, 0] * x0 + data[p, 2, 1] * x1 + data[p, 2, 2] * x2
        y[i, 0] = s0
        y[i, 1] = s1
        y[i, 2] = s2


@nb.njit(**_JIT)
def invert_diagonal_blocks(diag_pos, data, fixed, dinv):
    """dinv[i] <- inverse of the 3x3 diagonal block of row i (identity for fixed rows)."""
    for i in range(diag_pos.shape[0]):
        if fixed[i]:
            for r in range(3):
                for c in range(3):
                    dinv[i, r, c] = 1.0 if r == c else 0.0
            continue
        a = data[diag_pos[i]]
        c00 = a[1, 1] * a[2, 2] - a[1, 2] * a[2, 1]
        c01 = a[0, 2] * a[2, 1] - a[0, 1] * a[2, 2]
        c02 = a[0, 1] * a[1, 2] - a[0, 2] * a[1, 1]
        det = a[0, 0] * c00 + a[1, 0] * c01 + a[2, 0] * c02
        inv = 1.0 / det
        dinv[i, 0, 0] = c00 * inv
        dinv[i, 0, 1] = c01 * inv
        dinv[i, 0, 2] = c02 * inv
        dinv[i, 1, 0] = (a[1, 2] * a[2, 0] - a[1, 0] * a[2, 2]) * inv
        dinv[i, 1, 1] = (a[0, 0] * a[2, 2] - a[0, 2] * a[2, 0]) * inv
        dinv[i, 1, 2] = (a[0, 2] * a[1, 0] - a[0, 0] * a[1, 2]) * inv
        dinv[i, 2, 0] = (a[1, 0] * a[2, 1] - a[1, 1] * a[2, 0]) * inv
        dinv[i, 2, 1] = (a[0, 1] * a[2, 0] - a[0, 0] * a[2, 1]) * inv
        dinv[i, 2, 2] = (a[0, 0] * a[1, 1] - a[0, 1] * a[1, 0]) * inv


@nb.njit(**_JIT)
def _apply_block_diag(dinv, fixed, r, z):
    for i in range(r.shape[0]):
        if fixed[i]:
            z[i, 0] = 0.0
            z[i, 1] = 0.0
            z[i, 2] = 0.0
            continue
        d = dinv[i]
        z[i, 0] = d[0, 0] * r[i, 0] + d[0, 1] * r[i, 1] + d[0, 2] * r[i, 2]
        z[i, 1] = d[1, 0] * r[i, 0] + d[1, 1] * r[i, 1] + d[1, 2] * r[i, 2]
        z[i, 2] = d[2, 0] * r[i, 0] + d[2, 1] * r[i, 1] + d[2, 2] * r[i, 2]


@nb.njit(**_JIT)
def _dot(a, b):
    s = 0.0
    for i in range(a.shape[0]):
        s += a[i, 0] * b[i, 0] + a[i, 1] * b[i, 1] + a[i, 2] * b[i, 2]
    return s


@nb.njit(**_JIT)
def pcg(row_ptr, cols, data, fixed, dinv, b, x, r, z, p, ap, tol, max_iter):
    """Block-Jacobi preconditioned CG for A x = b, x holds the initial guess.

    Returns (iterations, relative residual). Fixed rows of b must be zero.
    """
    bsr_matvec(row_ptr, cols, data, fixed, x, ap)
    for i in range(b.shape[0]):
        if fixed[i]:
            for c in range(3):
                x[i, c] = 0.0
                r[i, c] = 0.0
        else:
            for c in range(3):
                r[i, c] = b[i, c] - ap[i, c]
    bnorm = math.sqrt(_dot(b, b))
    if bnorm == 0.0:
        for i in range(x.shape[0]):
            for c in range(3):
                x[i, c] = 0.0
        return 0, 0.0
    rnorm = math.sqrt(_dot(r, r))
    if rnorm <= tol * bnorm:
        return 0, rnorm / bnorm
    _apply_block_diag(dinv, fixed, r, z)
    for i in range(r.shape[0]):
        for c in range(3):
            p[i, c] = z[i, c]
    rz = _dot(r, z)
    it = 0
    while it < max_iter:
        it += 1
        bsr_matvec(row_ptr, cols, data, fixed, p, ap)
        pap = _dot(p, ap)
        if pap <= 0.0 or not math.isfinite(pap):
            break
        alpha = rz / pap
        for i in range(x.shape[0]):
            for c in range(3):
                x[i, c] += alpha * p[i, c]
                r[i, c] -= alpha * ap[i, c]
        rnorm = math.sqrt(_dot(r, r))
        if rnorm <= tol * bnorm:
            break
        _apply_block_diag(dinv, fixed, r, z)
        rz_new = _dot(r, z)
        beta = rz_new / rz
        rz = rz_new
        for i in range(p.shape[0]):
            for c in range(3):
                p[i, c] = z[i, c] + beta * p[i, c]
    return it, rnorm / bnorm


@nb.njit(**_JIT)
def backward_euler(q, qd, f, mass, inv_mass, fixed, anchor, k_in, springs, rest_len, k_s,
                   alpha, beta, gravity, use_gravity, inputs, h,
                   newton_iterations, cg_tol, cg_max_iter,
                   row_ptr, cols, diag_pos, pos_ij, pos_ji, data, dinv,
                   v0, qk, rhs, dv, r, z, p, ap, stats):
    """One backward-Euler step of size h [s] in place (q, qd hold the start state).

    Solves M (v - v0) = h f(q0 + h v, v) by Newton; each Newton system
    (M + h D + h^2 K) dv = h f - M (v - v0) is solved by block-Jacobi PCG,
    warm-started from the previous step's first correction (kept in dv).
    stats[:] <- (newton iterations, total CG iterations, last relative residual).
    Returns the external work [J] over the step.
    """
    n = q.shape[0]
    for i in range(n):
        for c in range(3):
            v0[i, c] = qd[i, c]
    total_cg = 0
    res = 0.0
    it = 0
    for it in range(newton_iterations):
        for i in range(n):
            for c in range(3):
                qk[i, c] = q[i, c] + h * qd[i, c]
        accumulate_forces(qk, qd, f, mass, anchor, k_in, springs, rest_len, k_s,
                          alpha, beta, gravity, use_gravity, inputs)
        for i in range(n):
            if fixed[i]:
                for c in range(3):
                    rhs[i, c] = 0.0
            else:
                for c in range(3):
                    rhs[i, c] = h * f[i, c] - mass[i] * (qd[i, c] - v0[i, c])
        assemble_system(qk, qd, mass, k_in, springs, rest_len, k_s, alpha, beta, h,
                        diag_pos, pos_ij, pos_ji, data, inputs[3], inputs[5])
        invert_diagonal_blocks(diag_pos, data, fixed, dinv)
        if it > 0:
            for i in range(n):
                for c in range(3):
                    dv[i, c] = 0.0
        cg_it, res = pcg(row_ptr, cols, data, fixed, dinv, rhs, dv, r, z, p, ap,
                         cg_tol, cg_max_iter)
        total_cg += cg_it
        for i in range(n):
            if fixed[i]:
                for c in range(3):
                    qd[i, c] = 0.0
            else:
                for c in range(3):
                    qd[i, c] += dv[i, c]
    for i in range(n):
        for c in range(3):
            q[i, c] += h * qd[i, c]
    stats[0] = it + 1
    stats[1] = total_cg
    stats[2] = res
    return h * kernels.input_power(q, qd, inputs)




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


class _Reference(Integrator):
    """The product's Integrator bookkeeping (binding, inputs, state copy) over these kernels."""

    def __init__(self, model):
        super().__init__(model)
        if model.volume_stiffness > 0:
            raise ValueError('the reference kernels have no volume-preservation term '
                             '(bulk_modulus_pa > 0)')

    def _model_args(self) -> tuple:
        m = self.model
        return (m.particle_mass, m.inner_anchor, m.inner_stiffness, m.spring_indices,
                m.spring_rest_length, m.spring_stiffness, m.mass_damping_per_s,
                m.stiffness_damping_s, m.gravity, m.has_gravity)


class ReferenceSemiImplicitEuler(_Reference):
    """Symplectic Euler with the first kernels, a fixed number of substeps per step.

    Args:
        model: the body.
        substeps: substeps per ``step``.
    """

    name = 'reference_semi_implicit_euler'
    kind = IntegratorKind.SEMI_IMPLICIT_EULER

    def __init__(self, model, *, substeps: int = 1):
        super().__init__(model)
        self.substeps = int(substeps)

    def options(self) -> dict:
        return dict(substeps=self.substeps)

    def step(self, state_in, state_out, dt, control=None) -> StepStats:
        dt = check_dt(dt)
        inputs = self._inputs(control)
        self._copy_in(state_in, state_out)
        work = symplectic_euler(state_out.particle_q, state_out.particle_qd, self._f,
                                self.model.particle_inv_mass, *self._model_args(), inputs,
                                dt / self.substeps, self.substeps)
        state_out.time = state_in.time + dt
        state_out.step_count = state_in.step_count + 1
        self.stats.substeps = self.substeps
        self.stats.external_work_j = work
        return self.stats


class ReferenceImplicitEuler(_Reference):
    """Backward Euler with the first kernels (block-CSR matrix, block-Jacobi PCG).

    Args:
        model: the body.
        newton_iterations, cg_tolerance, cg_max_iterations: as ImplicitEuler's.
    """

    name = 'reference_implicit_euler'
    kind = IntegratorKind.IMPLICIT_EULER

    def __init__(self, model, *, newton_iterations: int = 1, cg_tolerance: float = 1e-6,
                 cg_max_iterations: int = 200):
        super().__init__(model)
        self.newton_iterations = int(newton_iterations)
        self.cg_tolerance = float(cg_tolerance)
        self.cg_max_iterations = int(cg_max_iterations)
        n = model.particle_count
        self._pattern = block_sparsity(n, model.spring_indices)
        self._data = np.zeros((self._pattern[1].shape[0], 3, 3))
        self._dinv = np.zeros((n, 3, 3))
        self._vecs = [np.zeros((n, 3)) for _ in range(8)]
        self._stats = np.zeros(3)

    def options(self) -> dict:
        return dict(newton_iterations=self.newton_iterations, cg_tolerance=self.cg_tolerance,
                    cg_max_iterations=self.cg_max_iterations)

    def step(self, state_in, state_out, dt, control=None) -> StepStats:
        dt = check_dt(dt)
        inputs = self._inputs(control)
        self._copy_in(state_in, state_out)
        m = self.model
        row_ptr, cols, diag_pos, pos_ij, pos_ji = self._pattern
        work = backward_euler(
            state_out.particle_q, state_out.particle_qd, self._f, m.particle_mass,
            m.particle_inv_mass, m.particle_fixed, *self._model_args()[1:], inputs, dt,
            self.newton_iterations, self.cg_tolerance, self.cg_max_iterations,
            row_ptr, cols, diag_pos, pos_ij, pos_ji, self._data, self._dinv, *self._vecs,
            self._stats)
        state_out.time = state_in.time + dt
        state_out.step_count = state_in.step_count + 1
        self.stats.substeps = 1
        self.stats.newton_iterations = int(self._stats[0])
        self.stats.cg_iterations = int(self._stats[1])
        self.stats.cg_residual = float(self._stats[2])
        self.stats.external_work_j = work
        return self.stats
