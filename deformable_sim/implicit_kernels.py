"""Compiled kernels of the implicit (backward-Euler) solve (numba). Nothing here allocates.

One backward-Euler step of size h solves M (v - v0) = h f(q0 + h v, v) by
Newton on the velocity; each Newton system

    (M + h D + h^2 K) dv = h f - M (v - v0)

is solved by conjugate gradients. K is the positive semi-definite spring
Hessian: every spring contributes the symmetric block t I + (a - t) n n^T
(:func:`spring_blocks`), nodes a symmetric 3x3 diagonal block
(:func:`diagonal_blocks`), the volume term the rank-one h^2 kappa g g^T, and each
point contact of the control h^2 (w w^T) (x) (k_t I + (k_n - k_t) n n^T) on its
triangle's nodes, rank one in the nodes (:func:`contacts_diagonal_add`,
:func:`contacts_times`), with the k_n and k_t of the contacts that count
(:func:`~deformable_sim.kernels.contacts_activate`: those that press at the step's start,
and each one a Newton iterate brings into the tool from then on).
:class:`NewtonWork` bundles the work arrays of one step (allocated once per
model). Every kernel works on the rows ``nodes[:count]`` of (N, 3) arrays;
rows that are not listed are neither read nor written unless a docstring
says so. The Newton loop itself runs in Python, one named launch per term
(:class:`~deformable_sim.integrators.ImplicitEuler`); the PCG loop is compiled
here. The row-list vector operations and the smoothing sweeps also serve the
prefactored preconditioner (:mod:`deformable_sim.prefactored`). Bundles are
passed as plain tuples (see :mod:`deformable_sim.kernels`).

The fused step's preconditioner is block Jacobi on the 3x3 node blocks, with two
optional parts that keep it symmetric positive definite: strongly coupled node pairs
solved as 6x6 blocks (:class:`PairWork`) and a coarse correction on groups of nodes
(:class:`CoarseWork`, two-level).

Each formula (a spring's block, the 3x3 symmetric inverse, a node's force, ...) is
written once, as a small compiled helper that takes scalars or single arrays and
returns a tuple; LLVM inlines it. A bundle (a namedtuple of arrays) is never passed to
a helper: that costs a reference count per array per call (measured 18 -> 300 us for
one node pass on the liver). The node and spring forces come from
:mod:`deformable_sim.kernels`. numba's cache keys a kernel on its own file only, so
the default cache folder is named by a hash of every source file
(:mod:`deformable_sim._numba_cache`); a ``NUMBA_CACHE_DIR`` of your own must be cleared
after changing a kernels.py helper.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numba as nb
import numpy as np

from .kernels import (JIT_FAST, SPRING_BLOCK, Inputs, NodeArrays, SpringArrays, VolumeTerm,
                      contacts_activate, input_forces_add, input_power, node_force,
                      spring_force_scale, volume_forces_add)

__all__ = ['NewtonWork', 'newton_work', 'predicted_position', 'momentum_row', 'spring_block',
           'block_entries', 'block_times', 'sym_add', 'sym_set_isotropic', 'sym_times',
           'sym_invert', 'residual_precondition_row', 'attachments_diagonal_add',
           'contacts_diagonal_add', 'contacts_times', 'copy_rows',
           'predict_positions',
           'momentum_residual', 'dot', 'residual', 'restart_from_zero', 'cg_update',
           'cg_direction', 'apply_correction', 'advance_positions', 'block_jacobi',
           'spring_blocks', 'diagonal_blocks', 'sym_matvec', 'sym_pcg', 'rank_one_correct',
           'jacobi_smooth', 'zero_listed', 'difference', 'add_into', 'spring_rows',
           'gather_rows', 'scatter_rows', 'renumber_listed', 'WARM_CORRECTION',
           'WARM_VELOCITY_CHANGE', 'backward_euler_step', 'CoarseWork', 'coarse_work',
           'no_coarse', 'coordinate_groups', 'coarse_assemble', 'coarse_solve', 'PairWork',
           'pair_work', 'no_pairs', 'strong_pairs', 'pairs_factor', 'pairs_precondition',
           'cholesky_lower']


#: backward_euler_step's first-solve starts (its ``warm_mode``).
WARM_CORRECTION = 0
WARM_VELOCITY_CHANGE = 1


class NewtonWork(NamedTuple):
    """Work arrays of one backward-Euler step, each (N, 3) float64 unless noted.

    Attributes:
        f: forces [N]. v0: start velocity. qk: end positions of the iterate (rows of
        nodes that do not move hold their positions). rhs: Newton right-hand side.
        dv: velocity correction (kept as the next step's warm start). r, z, p, ap:
        PCG vectors. spring_blocks: (S, 5) per-spring (n, t, a - t).
        diag, dinv: (N, 6) symmetric diagonal blocks and their inverses
        (xx, yy, zz, xy, xz, yz). scratch: (5, SPRING_BLOCK) spring-loop buffer.
        base: (N,) the isotropic part of each diagonal block (the diagonal without the
        springs' blocks), read by the compiled step's Laplacian-form product.
        spring_forces: (S, 3) each spring's pull on its first node [N] (the build's
        first spring pass; :func:`_newton_system`).
    """

    f: np.ndarray
    v0: np.ndarray
    qk: np.ndarray
    rhs: np.ndarray
    dv: np.ndarray
    r: np.ndarray
    z: np.ndarray
    p: np.ndarray
    ap: np.ndarray
    spring_blocks: np.ndarray
    diag: np.ndarray
    dinv: np.ndarray
    scratch: np.ndarray
    base: np.ndarray
    spring_forces: np.ndarray

    def row_vectors(self) -> tuple:
        """The (N, 3) arrays: rows of nodes outside the integrated set must stay zero."""
        return (self.f, self.v0, self.qk, self.rhs, self.dv, self.r, self.z, self.p, self.ap)


def newton_work(particle_count: int, spring_count: int) -> NewtonWork:
    """Zeroed work arrays for N = particle_count nodes and S = spring_count springs."""
    vec = [np.zeros((particle_count, 3)) for _ in range(9)]
    return NewtonWork(*vec, np.zeros((spring_count, 5)), np.zeros((particle_count, 6)),
                      np.zeros((particle_count, 6)), np.zeros((5, SPRING_BLOCK)),
                      np.zeros(particle_count), np.zeros((spring_count, 3)))


class CoarseWork(NamedTuple):
    """The two-level preconditioner's coarse level (:func:`coarse_assemble`): G groups of
    nodes, each group's common translation one coarse unknown (3 per group).

    Attributes:
        label: (N,) int64 group of each node, -1 for a node in no group (a fixed one);
            (0,) for no coarse level (block Jacobi alone).
        matrix: (3G, 3G) the Galerkin matrix P^T A P of the Newton system, then (after
            :func:`coarse_assemble`) its lower Cholesky factor; row 3 a + c is group a, axis c.
        rhs, sol: (3G,) the restricted residual P^T r and the coarse solution (entry
            3 a + c: group a, axis c).
        state: (1,) float64: 1 while the factor is valid, 0 after a failed factorization
            (the solve then adds nothing: block Jacobi alone).
        cross: (X,) int64 the springs whose two nodes are not in one group (the others
            add nothing to P^T A P).
    """

    label: np.ndarray
    matrix: np.ndarray
    rhs: np.ndarray
    sol: np.ndarray
    state: np.ndarray
    cross: np.ndarray


def coarse_work(label: np.ndarray, group_count: int, si: np.ndarray,
                sj: np.ndarray) -> CoarseWork:
    """Zeroed coarse work for nodes labelled 0..group_count-1 (-1: no group) and the
    springs (si, sj) of the step (S,).
    """
    g = int(group_count)
    label = np.ascontiguousarray(label, dtype=np.int64)
    cross = np.flatnonzero(label[si] != label[sj]) if g else np.zeros(0, dtype=np.int64)
    return CoarseWork(label, np.zeros((3 * g, 3 * g)), np.zeros(3 * g), np.zeros(3 * g),
                      np.zeros(1), np.ascontiguousarray(cross, dtype=np.int64))


def no_coarse() -> CoarseWork:
    """The empty coarse level: the PCG's preconditioner is block Jacobi alone."""
    none = np.zeros(0, dtype=np.int64)
    return coarse_work(none, 0, none, none)


class PairWork(NamedTuple):
    """Strongly coupled node pairs whose 6x6 block the preconditioner solves together
    (:func:`pairs_factor`, :func:`pairs_precondition`).

    Attributes:
        spring: (P,) int64 the spring joining each pair (its nodes si[s], sj[s]; no node in
            two pairs, both free); (0,) for none.
        factor: (P, 6, 6) the lower Cholesky factor of each pair's block [[D_i, -B_s],
            [-B_s, D_j]] (D: the diagonal blocks, B_s: the spring's; :func:`cholesky_lower`);
            a pair whose block does not factor keeps its two node blocks (a NaN first
            entry).
    """

    spring: np.ndarray
    factor: np.ndarray


def pair_work(spring: np.ndarray) -> PairWork:
    """Pair work for the pairs joined by the springs ``spring`` (P,)."""
    spring = np.ascontiguousarray(spring, dtype=np.int64)
    return PairWork(spring, np.zeros((spring.shape[0], 6, 6)))


def no_pairs() -> PairWork:
    """No pairs: the node blocks alone."""
    return pair_work(np.zeros(0, dtype=np.int64))


def strong_pairs(si: np.ndarray, sj: np.ndarray, stiffness: np.ndarray, mass: np.ndarray,
                 inner_stiffness: np.ndarray, free: np.ndarray, h: float, alpha: float,
                 beta: float, threshold: float) -> np.ndarray:
    """(P,) int64 springs that pair their two nodes for the preconditioner at step h [s].

    A spring's strength is its axial block's trace over the geometric mean of its nodes'
    diagonal traces at rest, (h beta + h^2) k_s / sqrt(D_i D_j) with D_i = m_i (1 + h
    alpha) + (h beta + h^2) (K_i + the k of the springs at i): in [0, 1), and near 1 the
    two nodes move as one, where block Jacobi converges slowly. Greedy by strength: the
    strongest springs above ``threshold`` whose two nodes are free and in no pair yet.
    """
    si = np.asarray(si, dtype=np.int64)
    sj = np.asarray(sj, dtype=np.int64)
    n = mass.shape[0]
    coef = h * beta + h * h
    k = np.asarray(stiffness, dtype=np.float64)
    diag = mass * (1.0 + h * alpha) + coef * inner_stiffness
    diag = diag + coef * (np.bincount(si, k, minlength=n) + np.bincount(sj, k, minlength=n))
    strength = coef * k / np.sqrt(diag[si] * diag[sj])
    taken = np.ones(n, dtype=bool)
    taken[np.asarray(free, dtype=np.int64)] = False
    out = []
    for s in np.argsort(-strength, kind='stable'):
        if strength[s] <= threshold:
            break
        i, j = si[s], sj[s]
        if taken[i] or taken[j]:
            continue
        taken[i] = taken[j] = True
        out.append(int(s))
    return np.asarray(sorted(out), dtype=np.int64)


def coordinate_groups(positions: np.ndarray, nodes: np.ndarray, group_count: int,
                      particle_count: int) -> np.ndarray:
    """(N,) int64 group labels: the listed nodes split by recursive coordinate bisection of
    their positions (each cut across the widest extent, at the median) into
    ``group_count`` groups of nearly equal size; nodes not listed get -1.

    Deterministic (a stable sort per cut). group_count must be in [1, len(nodes)].
    """
    nodes = np.asarray(nodes, dtype=np.int64)
    g = int(group_count)
    if not 1 <= g <= nodes.shape[0]:
        raise ValueError(f'coarse groups must be between 1 and the {nodes.shape[0]} free '
                         f'nodes, got {group_count}')
    label = np.full(int(particle_count), -1, dtype=np.int64)
    pts = np.asarray(positions, dtype=np.float64)
    stack = [(nodes, 0, g)]
    while stack:
        idx, first, k = stack.pop()
        if k == 1:
            label[idx] = first
            continue
        x = pts[idx]
        axis = int(np.argmax(np.ptp(x, axis=0)))
        srt = idx[np.argsort(x[:, axis], kind='stable')]
        left = k // 2
        cut = int(round(srt.shape[0] * left / k))
        stack.append((srt[:cut], first, left))
        stack.append((srt[cut:], first + left, k - left))
    return label


# --- one formula each: the per-row and per-spring pieces every kernel below shares ----
# Small compiled functions returning tuples; LLVM inlines them into each caller (measured:
# the step's time is unchanged), so the launches ImplicitEuler runs one by one and the
# fused step compute each piece with the same code.

@nb.njit(**JIT_FAST)
def predicted_position(q, qd, i, h):
    """q[i] + h qd[i] [m]: a backward-Euler end position. Returns (x0, x1, x2)."""
    return q[i, 0] + h * qd[i, 0], q[i, 1] + h * qd[i, 1], q[i, 2] + h * qd[i, 2]


@nb.njit(**JIT_FAST)
def momentum_row(f, qd, v0, i, m, h):
    """h f[i] - m (qd[i] - v0[i]) [N s]: row i of the momentum residual. Returns a 3-tuple."""
    return (h * f[i, 0] - m * (qd[i, 0] - v0[i, 0]), h * f[i, 1] - m * (qd[i, 1] - v0[i, 1]),
            h * f[i, 2] - m * (qd[i, 2] - v0[i, 2]))


@nb.njit(**JIT_FAST)
def spring_block(dx, dy, dz, inv, k, trans, stiff_coef, h2):
    """Spring block (n, t, a - t) of M + h D + h^2 K: the block is t I + (a - t) n n^T.

    d = (dx, dy, dz) = x_j - x_i [m], inv = 1 / |d|, k: stiffness [N/m], trans = 1 - l0 / l,
    stiff_coef = h beta + h^2 [s^2]: a = stiff_coef k (axial: stiffness and damping),
    t = h^2 k max(0, trans) (transverse geometric stiffness, clamped at 0 under
    compression so the matrix stays positive definite). Returns (n0, n1, n2, t, a - t).
    """
    if trans < 0.0:
        trans = 0.0
    tt = h2 * k * trans
    return dx * inv, dy * inv, dz * inv, tt, stiff_coef * k - tt


@nb.njit(**JIT_FAST)
def block_entries(n0, n1, n2, tt, c):
    """The symmetric block tt I + c n n^T as (xx, yy, zz, xy, xz, yz)."""
    return (tt + c * n0 * n0, tt + c * n1 * n1, tt + c * n2 * n2, c * n0 * n1, c * n0 * n2,
            c * n1 * n2)


@nb.njit(**JIT_FAST)
def block_times(n0, n1, n2, tt, c, x0, x1, x2):
    """(tt I + c n n^T) x: a spring block times a 3-vector. Returns a 3-tuple."""
    cn = c * (n0 * x0 + n1 * x1 + n2 * x2)
    return tt * x0 + cn * n0, tt * x1 + cn * n1, tt * x2 + cn * n2


@nb.njit(**JIT_FAST)
def sym_add(a, i, b):
    """a[i] += b for a (N, 6) symmetric block array and b = (xx, yy, zz, xy, xz, yz)."""
    a[i, 0] += b[0]
    a[i, 1] += b[1]
    a[i, 2] += b[2]
    a[i, 3] += b[3]
    a[i, 4] += b[4]
    a[i, 5] += b[5]


@nb.njit(**JIT_FAST)
def sym_set_isotropic(a, i, d):
    """a[i] <- d I for a (N, 6) symmetric block array."""
    a[i, 0] = d
    a[i, 1] = d
    a[i, 2] = d
    a[i, 3] = 0.0
    a[i, 4] = 0.0
    a[i, 5] = 0.0


@nb.njit(**JIT_FAST)
def sym_times(a, i, x0, x1, x2):
    """a[i] x for a (N, 6) symmetric block array (xx, yy, zz, xy, xz, yz). Returns a 3-tuple."""
    return (a[i, 0] * x0 + a[i, 3] * x1 + a[i, 4] * x2, a[i, 3] * x0 + a[i, 1] * x1 + a[i, 5] * x2,
            a[i, 4] * x0 + a[i, 5] * x1 + a[i, 2] * x2)


@nb.njit(**JIT_FAST)
def sym_invert(a, i, out):
    """out[i] <- a[i]^-1 for (N, 6) symmetric block arrays (cofactors over the determinant)."""
    a00 = a[i, 0]
    a11 = a[i, 1]
    a22 = a[i, 2]
    a01 = a[i, 3]
    a02 = a[i, 4]
    a12 = a[i, 5]
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    inv = 1.0 / (a00 * c00 + a01 * c01 + a02 * c02)
    out[i, 0] = c00 * inv
    out[i, 1] = (a00 * a22 - a02 * a02) * inv
    out[i, 2] = (a00 * a11 - a01 * a01) * inv
    out[i, 3] = c01 * inv
    out[i, 4] = c02 * inv
    out[i, 5] = (a01 * a02 - a00 * a12) * inv


@nb.njit(**JIT_FAST)
def residual_precondition_row(i, r0, r1, r2, dinv, r, z):
    """r[i] <- (r0, r1, r2) and z[i] <- dinv[i] r[i] (block Jacobi); returns
    (r_i . r_i, r_i . z_i), the row's terms of |r|^2 and r . z.
    """
    r[i, 0] = r0
    r[i, 1] = r1
    r[i, 2] = r2
    z0, z1, z2 = sym_times(dinv, i, r0, r1, r2)
    z[i, 0] = z0
    z[i, 1] = z1
    z[i, 2] = z2
    return r0 * r0 + r1 * r1 + r2 * r2, r0 * z0 + r1 * z1 + r2 * z2


@nb.njit(**JIT_FAST)
def attachments_diagonal_add(attach_nodes, attach_stiffness, h2, diag, base):
    """diag[i] += h^2 k I and base[i] += h^2 k for each attachment spring (k [N/m])."""
    for a in range(attach_nodes.shape[0]):
        i = attach_nodes[a]
        d = h2 * attach_stiffness[a]
        base[i] += d
        diag[i, 0] += d
        diag[i, 1] += d
        diag[i, 2] += d


@nb.njit(**JIT_FAST)
def contacts_diagonal_add(cn, cw, cnorm, ck, ckt, h2, diag):
    """diag[i] += h^2 w_k^2 (k_t I + (k_n - k_t) n n^T) for each point contact c and each of
    its nodes i = cn[c, k] (cn, cw, cnorm, ck, ckt: the contacts' nodes, weights, normals,
    k_n and k_t).
    """
    for c in range(cn.shape[0]):
        n0 = cnorm[c, 0]
        n1 = cnorm[c, 1]
        n2 = cnorm[c, 2]
        for k in range(3):
            s = h2 * cw[c, k] * cw[c, k]
            t = s * ckt[c]
            a = s * (ck[c] - ckt[c])
            sym_add(diag, cn[c, k], (t + a * n0 * n0, t + a * n1 * n1, t + a * n2 * n2,
                                     a * n0 * n1, a * n0 * n2, a * n1 * n2))


@nb.njit(**JIT_FAST)
def contacts_times(cn, cw, cnorm, ck, ckt, h2, x, y, off_diagonal):
    """y += h^2 sum_c (w w^T) (x) (k_t I + (k_n - k_t) n n^T) x over the point contacts
    (off_diagonal: without each node's own block, which :func:`contacts_diagonal_add` put
    in the diagonal). Returns x . (the added product) (0 with off_diagonal).
    """
    xax = 0.0
    for c in range(cn.shape[0]):
        n0 = cnorm[c, 0]
        n1 = cnorm[c, 1]
        n2 = cnorm[c, 2]
        s0 = 0.0
        s1 = 0.0
        s2 = 0.0
        for k in range(3):
            i = cn[c, k]
            w = cw[c, k]
            s0 += w * x[i, 0]
            s1 += w * x[i, 1]
            s2 += w * x[i, 2]
        t = h2 * ckt[c]
        a = h2 * (ck[c] - ckt[c])
        for k in range(3):
            i = cn[c, k]
            w = cw[c, k]
            u0 = s0
            u1 = s1
            u2 = s2
            if off_diagonal:
                u0 -= w * x[i, 0]
                u1 -= w * x[i, 1]
                u2 -= w * x[i, 2]
            an = a * (n0 * u0 + n1 * u1 + n2 * u2)
            y[i, 0] += w * (t * u0 + an * n0)
            y[i, 1] += w * (t * u1 + an * n1)
            y[i, 2] += w * (t * u2 + an * n2)
        sn = n0 * s0 + n1 * s1 + n2 * s2
        xax += t * (s0 * s0 + s1 * s1 + s2 * s2) + a * sn * sn
    return 0.0 if off_diagonal else xax


# --- row-list vector operations --------------------------------------------------------

@nb.njit(**JIT_FAST)
def copy_rows(nodes, count, src, dst):
    """dst[i] <- src[i] for the listed rows."""
    for t in range(count):
        i = nodes[t]
        dst[i, 0] = src[i, 0]
        dst[i, 1] = src[i, 1]
        dst[i, 2] = src[i, 2]


@nb.njit(**JIT_FAST)
def predict_positions(nodes, count, q, qd, h, qk):
    """qk <- q + h qd [m]: the backward-Euler end positions for the velocity iterate qd."""
    for t in range(count):
        i = nodes[t]
        x0, x1, x2 = predicted_position(q, qd, i, h)
        qk[i, 0] = x0
        qk[i, 1] = x1
        qk[i, 2] = x2


@nb.njit(**JIT_FAST)
def momentum_residual(nodes, count, f, qd, v0, mass, h, rhs):
    """rhs <- h f - M (qd - v0) [N s]: the backward-Euler momentum residual."""
    for t in range(count):
        i = nodes[t]
        r0, r1, r2 = momentum_row(f, qd, v0, i, mass[i], h)
        rhs[i, 0] = r0
        rhs[i, 1] = r1
        rhs[i, 2] = r2


@nb.njit(**JIT_FAST)
def dot(nodes, count, a, b):
    """sum of a[i] . b[i] over the listed rows."""
    s = 0.0
    for t in range(count):
        i = nodes[t]
        s += a[i, 0] * b[i, 0] + a[i, 1] * b[i, 1] + a[i, 2] * b[i, 2]
    return s


@nb.njit(**JIT_FAST)
def residual(nodes, count, b, ax, r):
    """r <- b - ax; returns |r|."""
    rr = 0.0
    for t in range(count):
        i = nodes[t]
        for c in range(3):
            v = b[i, c] - ax[i, c]
            r[i, c] = v
            rr += v * v
    return math.sqrt(rr)


@nb.njit(**JIT_FAST)
def restart_from_zero(nodes, count, b, x, r):
    """x <- 0, r <- b (a warm start that is worse than zero is dropped)."""
    for t in range(count):
        i = nodes[t]
        for c in range(3):
            x[i, c] = 0.0
            r[i, c] = b[i, c]


@nb.njit(**JIT_FAST)
def cg_update(nodes, count, alpha, p, ap, x, r):
    """x += alpha p; r -= alpha ap; returns |r|."""
    rr = 0.0
    for t in range(count):
        i = nodes[t]
        for c in range(3):
            x[i, c] += alpha * p[i, c]
            v = r[i, c] - alpha * ap[i, c]
            r[i, c] = v
            rr += v * v
    return math.sqrt(rr)


@nb.njit(**JIT_FAST)
def cg_direction(nodes, count, z, beta, p):
    """p <- z + beta p."""
    for t in range(count):
        i = nodes[t]
        p[i, 0] = z[i, 0] + beta * p[i, 0]
        p[i, 1] = z[i, 1] + beta * p[i, 1]
        p[i, 2] = z[i, 2] + beta * p[i, 2]


@nb.njit(**JIT_FAST)
def apply_correction(nodes, count, dv, qd):
    """qd += dv; returns (max |dv|, max |qd|) over the components [m/s]."""
    dv_max = 0.0
    v_max = 0.0
    for t in range(count):
        i = nodes[t]
        for c in range(3):
            d = dv[i, c]
            v = qd[i, c] + d
            qd[i, c] = v
            if abs(d) > dv_max:
                dv_max = abs(d)
            if abs(v) > v_max:
                v_max = abs(v)
    return dv_max, v_max


@nb.njit(**JIT_FAST)
def advance_positions(nodes, count, qd, h, q):
    """q += h qd [m]."""
    for t in range(count):
        i = nodes[t]
        q[i, 0] += h * qd[i, 0]
        q[i, 1] += h * qd[i, 1]
        q[i, 2] += h * qd[i, 2]


@nb.njit(**JIT_FAST)
def block_jacobi(nodes, count, dinv, r, z):
    """z <- D^-1 r: the block-Jacobi preconditioner (dinv: (N, 6) inverse blocks)."""
    for t in range(count):
        i = nodes[t]
        z0, z1, z2 = sym_times(dinv, i, r[i, 0], r[i, 1], r[i, 2])
        z[i, 0] = z0
        z[i, 1] = z1
        z[i, 2] = z2


@nb.njit(**JIT_FAST)
def gather_rows(order, src, dst):
    """dst[k] <- src[order[k]] for k < len(order): (N, 3) rows into another node order."""
    for k in range(order.shape[0]):
        i = order[k]
        dst[k, 0] = src[i, 0]
        dst[k, 1] = src[i, 1]
        dst[k, 2] = src[i, 2]


@nb.njit(**JIT_FAST)
def scatter_rows(order, src, dst):
    """dst[order[k]] <- src[k] for k < len(order): the inverse of :func:`gather_rows`."""
    for k in range(order.shape[0]):
        i = order[k]
        dst[i, 0] = src[k, 0]
        dst[i, 1] = src[k, 1]
        dst[i, 2] = src[k, 2]


@nb.njit(**JIT_FAST)
def renumber_listed(new_index, rows, src, out_rows, dst):
    """out_rows[t] <- new_index[rows[t]]; when src has rows also dst[out_rows[t]] <- src[rows[t]]
    (listed (N, 3) rows of src moved to their new node numbers in dst).
    """
    for t in range(rows.shape[0]):
        i = rows[t]
        k = new_index[i]
        out_rows[t] = k
        if src.shape[0] > 0:
            dst[k, 0] = src[i, 0]
            dst[k, 1] = src[i, 1]
            dst[k, 2] = src[i, 2]


# --- the backward-Euler matrix ---------------------------------------------------------

@nb.njit(**JIT_FAST)
def spring_blocks(q, springs, spring_count, beta, h, sb):
    """sb[s] <- (n, t, a - t): spring s's Hessian block of M + h D + h^2 K is t I + (a-t) n n^T
    (:func:`spring_block`).
    """
    springs = SpringArrays(*springs)
    si = springs.si
    sj = springs.sj
    h2 = h * h
    stiff_coef = h * beta + h2
    for s in range(spring_count):
        i = si[s]
        j = sj[s]
        dx = q[j, 0] - q[i, 0]
        dy = q[j, 1] - q[i, 1]
        dz = q[j, 2] - q[i, 2]
        inv = 1.0 / math.sqrt(dx * dx + dy * dy + dz * dz)
        n0, n1, n2, tt, c = spring_block(dx, dy, dz, inv, springs.stiffness[s],
                                         1.0 - springs.rest_length[s] * inv, stiff_coef, h2)
        sb[s, 0] = n0
        sb[s, 1] = n1
        sb[s, 2] = n2
        sb[s, 3] = tt
        sb[s, 4] = c


@nb.njit(**JIT_FAST)
def diagonal_blocks(nodes, node_count, springs, spring_count, body, inputs, h, work):
    """work.diag[i] <- symmetric 3x3 diagonal block of the listed rows (xx, yy, zz, xy, xz,
    yz); work.dinv[i] <- its inverse (the block-Jacobi preconditioner); work.base[i] <- its
    isotropic part (the diagonal without the springs' and the point contacts' blocks).
    Reads work.spring_blocks (:func:`spring_blocks`) and the step's Inputs' attachments
    and contacts.
    """
    inp = Inputs(*inputs)
    springs = SpringArrays(*springs)
    body = NodeArrays(*body)
    work = NewtonWork(*work)
    diag = work.diag
    base = work.base
    sb = work.spring_blocks
    h2 = h * h
    mass_coef = 1.0 + h * body.mass_damping
    stiff_coef = h * body.stiffness_damping + h2
    for t in range(node_count):
        i = nodes[t]
        d = body.mass[i] * mass_coef + stiff_coef * body.inner_stiffness[i]
        base[i] = d
        sym_set_isotropic(diag, i, d)
    attachments_diagonal_add(inp.attach_nodes, inp.attach_stiffness, h2, diag, base)
    contacts_diagonal_add(inp.contact_nodes, inp.contact_weight, inp.contact_normal,
                          inp.contact_active_stiffness, inp.contact_active_tangential_stiffness,
                          h2, diag)
    for s in range(spring_count):
        b = block_entries(sb[s, 0], sb[s, 1], sb[s, 2], sb[s, 3], sb[s, 4])
        sym_add(diag, springs.si[s], b)
        sym_add(diag, springs.sj[s], b)
    for t in range(node_count):
        sym_invert(diag, nodes[t], work.dinv)


@nb.njit(**JIT_FAST)
def sym_matvec(nodes, node_count, springs, spring_count, work, gvol, kh2, cn, cw, cnorm, ck,
               ckt, h2, x, y):
    """y <- A x on the listed rows. Rows of x that are not listed must be zero.

    A is read from work.diag and work.spring_blocks; kh2 > 0 adds the rank-one volume
    term h^2 kappa g g^T (g = gvol = dV/dx); cn, cw, cnorm, ck, ckt (the point contacts'
    nodes, weights, normals, k_n, k_t) the contacts' off-diagonal blocks.
    """
    springs = SpringArrays(*springs)
    work = NewtonWork(*work)
    diag = work.diag
    sb = work.spring_blocks
    si = springs.si
    sj = springs.sj
    for t in range(node_count):
        i = nodes[t]
        y0, y1, y2 = sym_times(diag, i, x[i, 0], x[i, 1], x[i, 2])
        y[i, 0] = y0
        y[i, 1] = y1
        y[i, 2] = y2
    for s in range(spring_count):
        i = si[s]
        j = sj[s]
        n0 = sb[s, 0]
        n1 = sb[s, 1]
        n2 = sb[s, 2]
        tt = sb[s, 3]
        c = sb[s, 4]
        # Off-diagonal blocks are -B_s: y_i -= B x_j, y_j -= B x_i.
        u0, u1, u2 = block_times(n0, n1, n2, tt, c, x[j, 0], x[j, 1], x[j, 2])
        y[i, 0] -= u0
        y[i, 1] -= u1
        y[i, 2] -= u2
        u0, u1, u2 = block_times(n0, n1, n2, tt, c, x[i, 0], x[i, 1], x[i, 2])
        y[j, 0] -= u0
        y[j, 1] -= u1
        y[j, 2] -= u2
    if cn.shape[0]:
        contacts_times(cn, cw, cnorm, ck, ckt, h2, x, y, True)
    if kh2 > 0.0:
        gx = kh2 * dot(nodes, node_count, gvol, x)
        for t in range(node_count):
            i = nodes[t]
            y[i, 0] += gx * gvol[i, 0]
            y[i, 1] += gx * gvol[i, 1]
            y[i, 2] += gx * gvol[i, 2]


@nb.njit(**JIT_FAST)
def sym_pcg(nodes, count, springs, spring_count, work, gvol, kh2, cn, cw, cnorm, ck, ckt, h2,
            tol, max_iter):
    """Block-Jacobi PCG for A work.dv = work.rhs on the listed rows (dv: the warm start;
    A: :func:`sym_matvec`'s).

    Returns (iterations, relative residual |b - A x| / |b|).
    """
    work = NewtonWork(*work)
    b = work.rhs
    x = work.dv
    r = work.r
    z = work.z
    p = work.p
    ap = work.ap
    bnorm = math.sqrt(dot(nodes, count, b, b))
    if bnorm == 0.0 or not math.isfinite(bnorm):
        restart_from_zero(nodes, count, b, x, r)
        return 0, 0.0 if bnorm == 0.0 else bnorm
    sym_matvec(nodes, count, springs, spring_count, work, gvol, kh2, cn, cw, cnorm, ck, ckt,
               h2, x, ap)
    rnorm = residual(nodes, count, b, ap, r)
    if not rnorm < bnorm:
        # The warm start is worse than zero (or non-finite): start from zero.
        restart_from_zero(nodes, count, b, x, r)
        rnorm = bnorm
    if rnorm <= tol * bnorm:
        return 0, rnorm / bnorm
    block_jacobi(nodes, count, work.dinv, r, z)
    copy_rows(nodes, count, z, p)
    rz = dot(nodes, count, r, z)
    it = 0
    while it < max_iter:
        it += 1
        sym_matvec(nodes, count, springs, spring_count, work, gvol, kh2, cn, cw, cnorm, ck,
                   ckt, h2, p, ap)
        pap = dot(nodes, count, p, ap)
        if not (pap > 0.0 and math.isfinite(pap)):
            break
        rnorm = cg_update(nodes, count, rz / pap, p, ap, x, r)
        if rnorm <= tol * bnorm:
            break
        block_jacobi(nodes, count, work.dinv, r, z)
        rz_new = dot(nodes, count, r, z)
        cg_direction(nodes, count, z, rz_new / rz, p)
        rz = rz_new
    return it, rnorm / bnorm


# --- the prefactored preconditioner's sweeps -----------------------------------------

@nb.njit(**JIT_FAST)
def rank_one_correct(nodes, count, w, g, coef, z):
    """z <- z - coef (g . z) w: the Sherman-Morrison term of a rank-one update."""
    s = coef * dot(nodes, count, g, z)
    for t in range(count):
        i = nodes[t]
        z[i, 0] -= s * w[i, 0]
        z[i, 1] -= s * w[i, 1]
        z[i, 2] -= s * w[i, 2]


@nb.njit(**JIT_FAST)
def jacobi_smooth(nodes, count, dinv, omega, r, ax, z):
    """z += omega D^-1 (r - ax): one damped block-Jacobi sweep (dinv: (N, 6) inverse blocks)."""
    for t in range(count):
        i = nodes[t]
        d0, d1, d2 = sym_times(dinv, i, r[i, 0] - ax[i, 0], r[i, 1] - ax[i, 1],
                               r[i, 2] - ax[i, 2])
        z[i, 0] += omega * d0
        z[i, 1] += omega * d1
        z[i, 2] += omega * d2


@nb.njit(**JIT_FAST)
def zero_listed(nodes, count, a):
    """a[i] <- 0 for the listed rows."""
    for t in range(count):
        i = nodes[t]
        a[i, 0] = 0.0
        a[i, 1] = 0.0
        a[i, 2] = 0.0


@nb.njit(**JIT_FAST)
def difference(nodes, count, a, b, out):
    """out <- a - b on the listed rows."""
    for t in range(count):
        i = nodes[t]
        out[i, 0] = a[i, 0] - b[i, 0]
        out[i, 1] = a[i, 1] - b[i, 1]
        out[i, 2] = a[i, 2] - b[i, 2]


@nb.njit(**JIT_FAST)
def add_into(nodes, count, a, z):
    """z += a on the listed rows."""
    for t in range(count):
        i = nodes[t]
        z[i, 0] += a[i, 0]
        z[i, 1] += a[i, 1]
        z[i, 2] += a[i, 2]


# --- the two-level preconditioner's coarse level ---------------------------------------
# z = D^-1 r + P Ac^-1 P^T r, P: each group's nodes share one translation. Block Jacobi
# removes the local error and leaves the smooth one, which the few PCG iterations of a
# haptic step budget cannot: on the 2,194-node liver, 7 block-Jacobi iterations leave
# 28 % of a Newton system's solution error, 7 with 16 groups 16 %, 3 with 16 groups 31 %
# (scipy prototype, out of the repository). P^T r and the coarse correction ride in the
# PCG's existing node passes; the coarse matrix is assembled and factored once per
# Newton system (3G x 3G, dense).

@nb.njit(**JIT_FAST)
def _coarse_add_block(m, a, b, x00, x11, x22, x01, x02, x12):
    """The lower triangle of m (3G x 3G) += the symmetric 3x3 block (x00, x11, x22, x01,
    x02, x12) at groups (a, b) and, by symmetry, (b, a): the coarse factorization and
    solve read the lower triangle only.
    """
    if a < b:
        a, b = b, a
    ra = 3 * a
    rb = 3 * b
    if a == b:
        m[ra, ra] += x00
        m[ra + 1, ra + 1] += x11
        m[ra + 2, ra + 2] += x22
        m[ra + 1, ra] += x01
        m[ra + 2, ra] += x02
        m[ra + 2, ra + 1] += x12
        return
    m[ra, rb] += x00
    m[ra + 1, rb + 1] += x11
    m[ra + 2, rb + 2] += x22
    m[ra, rb + 1] += x01
    m[ra + 1, rb] += x01
    m[ra, rb + 2] += x02
    m[ra + 2, rb] += x02
    m[ra + 1, rb + 2] += x12
    m[ra + 2, rb + 1] += x12


@nb.njit(**JIT_FAST)
def coarse_assemble(nodes, count, springs, spring_count, work, gvol, kh2, cn, cw, cnorm, ck,
                    ckt, h2, coarse):
    """coarse.matrix <- the lower Cholesky factor of P^T A P for the Newton system that
    :func:`_newton_system` built (A: :func:`_matvec_direction`'s product: the isotropic
    diagonal, one block per spring, the point contacts' terms and the volume term).

    Springs inside a group add nothing (their Laplacian vanishes on a translation), so
    only coarse.cross is read; a spring to a node in no group adds its block to its
    group's diagonal only. ``spring_count`` must be the springs coarse.cross indexes. Sets
    coarse.state[0] to 1, or to 0 when a pivot is not positive and finite (the coarse
    correction is then skipped for this system). Does nothing without groups.
    """
    c = CoarseWork(*coarse)
    g = c.rhs.shape[0] // 3
    if g == 0:
        return
    springs = SpringArrays(*springs)
    w = NewtonWork(*work)
    m = c.matrix
    lab = c.label
    base = w.base
    sb = w.spring_blocks
    m[:, :] = 0.0
    gsum = c.sol                             # scratch: each group's isotropic diagonal
    gsum[:] = 0.0
    for t in range(count):
        i = nodes[t]
        gsum[lab[i]] += base[i]
    for a in range(g):
        d = gsum[a]
        _coarse_add_block(m, a, a, d, d, d, 0.0, 0.0, 0.0)
    for t in range(c.cross.shape[0]):
        s = c.cross[t]
        a = lab[springs.si[s]]
        b = lab[springs.sj[s]]
        x00, x11, x22, x01, x02, x12 = block_entries(sb[s, 0], sb[s, 1], sb[s, 2], sb[s, 3],
                                                     sb[s, 4])
        if a >= 0:
            _coarse_add_block(m, a, a, x00, x11, x22, x01, x02, x12)
        if b >= 0:
            _coarse_add_block(m, b, b, x00, x11, x22, x01, x02, x12)
        if a >= 0 and b >= 0:
            _coarse_add_block(m, a, b, -x00, -x11, -x22, -x01, -x02, -x12)
    for q in range(cn.shape[0]):
        n0 = cnorm[q, 0]
        n1 = cnorm[q, 1]
        n2 = cnorm[q, 2]
        t_ = h2 * ckt[q]
        an = h2 * (ck[q] - ckt[q])
        if t_ == 0.0 and an == 0.0:
            continue
        # Node pair (k1, k2) adds w1 w2 C at groups (a1, a2) and at (a2, a1): one block
        # call for both, or 2 w1 w2 C on the diagonal when both nodes are in one group.
        for k1 in range(3):
            a = lab[cn[q, k1]]
            if a < 0:
                continue
            for k2 in range(k1, 3):
                b = lab[cn[q, k2]]
                if b < 0:
                    continue
                ww = cw[q, k1] * cw[q, k2] * (2.0 if k2 != k1 and a == b else 1.0)
                _coarse_add_block(m, a, b, ww * (t_ + an * n0 * n0), ww * (t_ + an * n1 * n1),
                                  ww * (t_ + an * n2 * n2), ww * an * n0 * n1,
                                  ww * an * n0 * n2, ww * an * n1 * n2)
    if kh2 > 0.0:
        gc = c.sol
        gc[:] = 0.0
        for t in range(count):
            i = nodes[t]
            a = 3 * lab[i]
            gc[a] += gvol[i, 0]
            gc[a + 1] += gvol[i, 1]
            gc[a + 2] += gvol[i, 2]
        for r in range(3 * g):
            for q in range(r + 1):
                m[r, q] += kh2 * gc[r] * gc[q]
    c.state[0] = 1.0 if cholesky_lower(m, m.shape[0]) else 0.0


@nb.njit(**JIT_FAST)
def cholesky_lower(m, n):
    """m[:n, :n] <- its lower Cholesky factor in place (the upper triangle is left as it
    was). Returns False at a pivot that is not positive and finite. (Indexed, not sliced:
    a slice's unknown strides keep the dot products from vectorising, 3.7x slower at 192.)
    """
    for j in range(n):
        d = m[j, j]
        for k in range(j):
            d -= m[j, k] * m[j, k]
        if not (d > 0.0 and math.isfinite(d)):
            return False
        d = math.sqrt(d)
        m[j, j] = d
        inv = 1.0 / d
        for i in range(j + 1, n):
            v = m[i, j]
            for k in range(j):
                v -= m[i, k] * m[j, k]
            m[i, j] = v * inv
    return True


@nb.njit(**JIT_FAST)
def coarse_solve(coarse):
    """coarse.sol <- Ac^-1 coarse.rhs (the factor :func:`coarse_assemble` left); returns
    rhs . sol, the coarse term of r . z (0 without a valid factor: sol is then 0).
    """
    c = CoarseWork(*coarse)
    n = c.rhs.shape[0]
    sol = c.sol
    if n == 0:
        return 0.0
    if c.state[0] == 0.0:
        sol[:] = 0.0
        return 0.0
    m = c.matrix
    b = c.rhs
    for i in range(n):                       # L y = b
        v = b[i]
        for k in range(i):
            v -= m[i, k] * sol[k]
        sol[i] = v / m[i, i]
    for i in range(n - 1, -1, -1):           # L^T x = y
        v = sol[i]
        for k in range(i + 1, n):
            v -= m[k, i] * sol[k]
        sol[i] = v / m[i, i]
    rs = 0.0
    for i in range(n):
        rs += b[i] * sol[i]
    return rs


# --- strongly coupled node pairs ---------------------------------------------------------
# On the 2,194-node liver at dt 1 ms, 13 springs of strength above 0.5 (354 above 0.3)
# hold block Jacobi back: solving each such pair's 6x6 block together takes PCG to a
# relative residual of 1e-3 in 32 (28) iterations instead of 52 (scipy prototype, out of
# the repository). The pairs' blocks are factored once per Newton system; each PCG
# iteration solves them after the node pass, on their 2P rows alone.

@nb.njit(**JIT_FAST)
def pairs_factor(springs, work, pairs):
    """pairs.factor[p] <- the lower Cholesky factor of pair p's 6x6 block
    [[diag_i, -B_s], [-B_s, diag_j]] of the Newton system :func:`_newton_system` built (a
    principal block of A without the point contacts' couplings between nodes); a NaN
    first entry where it does not factor (that pair then keeps its node blocks).
    """
    springs = SpringArrays(*springs)
    w = NewtonWork(*work)
    pw = PairWork(*pairs)
    diag = w.diag
    sb = w.spring_blocks
    for q in range(pw.spring.shape[0]):
        s = pw.spring[q]
        i = springs.si[s]
        j = springs.sj[s]
        f = pw.factor[q]
        b = block_entries(sb[s, 0], sb[s, 1], sb[s, 2], sb[s, 3], sb[s, 4])
        # the lower triangle; rows 0-2: node i, 3-5: node j (xx, yy, zz, xy, xz, yz)
        for o, d in ((0, diag[i]), (3, diag[j])):
            f[o, o] = d[0]
            f[o + 1, o] = d[3]
            f[o + 1, o + 1] = d[1]
            f[o + 2, o] = d[4]
            f[o + 2, o + 1] = d[5]
            f[o + 2, o + 2] = d[2]
        f[3, 0] = -b[0]
        f[3, 1] = -b[3]
        f[3, 2] = -b[4]
        f[4, 0] = -b[3]
        f[4, 1] = -b[1]
        f[4, 2] = -b[5]
        f[5, 0] = -b[4]
        f[5, 1] = -b[5]
        f[5, 2] = -b[2]
        if not cholesky_lower(f, 6):
            f[0, 0] = math.nan


@nb.njit(**JIT_FAST)
def pairs_precondition(springs, pairs, r, z):
    """z[i], z[j] <- the pair block's solution for (r[i], r[j]) for each pair (where the
    node pass wrote block Jacobi's); returns the change of r . z.
    """
    springs = SpringArrays(*springs)
    pw = PairWork(*pairs)
    drz = 0.0
    for q in range(pw.spring.shape[0]):
        f = pw.factor[q]
        if not math.isfinite(f[0, 0]):
            continue
        s = pw.spring[q]
        i = springs.si[s]
        j = springs.sj[s]
        b0 = r[i, 0]
        b1 = r[i, 1]
        b2 = r[i, 2]
        b3 = r[j, 0]
        b4 = r[j, 1]
        b5 = r[j, 2]
        drz -= (b0 * z[i, 0] + b1 * z[i, 1] + b2 * z[i, 2] + b3 * z[j, 0] + b4 * z[j, 1]
                + b5 * z[j, 2])
        y0 = b0 / f[0, 0]                                  # L y = b
        y1 = (b1 - f[1, 0] * y0) / f[1, 1]
        y2 = (b2 - f[2, 0] * y0 - f[2, 1] * y1) / f[2, 2]
        y3 = (b3 - f[3, 0] * y0 - f[3, 1] * y1 - f[3, 2] * y2) / f[3, 3]
        y4 = (b4 - f[4, 0] * y0 - f[4, 1] * y1 - f[4, 2] * y2 - f[4, 3] * y3) / f[4, 4]
        y5 = (b5 - f[5, 0] * y0 - f[5, 1] * y1 - f[5, 2] * y2 - f[5, 3] * y3
              - f[5, 4] * y4) / f[5, 5]
        x5 = y5 / f[5, 5]                                  # L^T x = y
        x4 = (y4 - f[5, 4] * x5) / f[4, 4]
        x3 = (y3 - f[4, 3] * x4 - f[5, 3] * x5) / f[3, 3]
        x2 = (y2 - f[3, 2] * x3 - f[4, 2] * x4 - f[5, 2] * x5) / f[2, 2]
        x1 = (y1 - f[2, 1] * x2 - f[3, 1] * x3 - f[4, 1] * x4 - f[5, 1] * x5) / f[1, 1]
        x0 = (y0 - f[1, 0] * x1 - f[2, 0] * x2 - f[3, 0] * x3 - f[4, 0] * x4
              - f[5, 0] * x5) / f[0, 0]
        z[i, 0] = x0
        z[i, 1] = x1
        z[i, 2] = x2
        z[j, 0] = x3
        z[j, 1] = x4
        z[j, 2] = x5
        drz += b0 * x0 + b1 * x1 + b2 * x2 + b3 * x3 + b4 * x4 + b5 * x5
    return drz


# --- the whole backward-Euler step in one call ---------------------------------------
# Measured on the 2,194-node liver (2 GHz Xeon): a loop over listed rows that only
# reduces (a dot product) is vectorised by LLVM with AVX-512 gathers, which this machine
# runs slowly (45 us for one dot product against 13 us unvectorised), so the step
# accumulates its reductions inside passes that also store (not vectorised); and every
# spring-row update is a load, an add and a store, so the step writes each spring's
# contribution as few times as it can: one spring pass per Newton iteration builds
# forces, spring blocks and diagonal blocks, and each PCG iteration's product applies
# one block per spring (the Laplacian form below) instead of two.

def spring_rows(si: np.ndarray, particle_count: int) -> np.ndarray:
    """(N + 1,) int64 row pointer of springs sorted by their first node si: the springs of
    node i are [rows[i], rows[i + 1]). ValueError if si is not sorted.
    """
    si = np.asarray(si, dtype=np.int64)
    if si.shape[0] > 1 and np.any(np.diff(si) < 0):
        raise ValueError('spring_rows needs springs sorted by their first node (si); sort '
                         'them as kernels.spring_arrays does')
    return np.searchsorted(si, np.arange(particle_count + 1), side='left').astype(np.int64)


@nb.njit(**JIT_FAST)
def _spring_terms(qk, qd, i, j, rest_length, k, beta, stiff_coef, h2):
    """Spring (i, j)'s pull on node i [N] and its block (n, t, a - t) at (qk, qd).

    Returns (fx, fy, fz, n0, n1, n2, t, a - t) (:func:`spring_force_scale`,
    :func:`spring_block`); node j gets -(fx, fy, fz).
    """
    dx = qk[j, 0] - qk[i, 0]
    dy = qk[j, 1] - qk[i, 1]
    dz = qk[j, 2] - qk[i, 2]
    inv = 1.0 / math.sqrt(dx * dx + dy * dy + dz * dz)
    rel = (qd[j, 0] - qd[i, 0]) * dx + (qd[j, 1] - qd[i, 1]) * dy + (qd[j, 2] - qd[i, 2]) * dz
    trans = 1.0 - rest_length * inv
    mag = spring_force_scale(k, trans, rel, inv, beta)
    n0, n1, n2, tt, c = spring_block(dx, dy, dz, inv, k, trans, stiff_coef, h2)
    return mag * dx, mag * dy, mag * dz, n0, n1, n2, tt, c


@nb.njit(**JIT_FAST)
def _spring_store(sb, s, n0, n1, n2, tt, c):
    """sb[s] <- (n0, n1, n2, tt, c)."""
    sb[s, 0] = n0
    sb[s, 1] = n1
    sb[s, 2] = n2
    sb[s, 3] = tt
    sb[s, 4] = c


@nb.njit(**JIT_FAST)
def _newton_system(q, qd, nodes, count, springs, spring_count, body, inputs, volume, work, h,
                   rows):
    """One Newton iteration's system at the iterate qd, in two node passes and one spring pass.

    rows: (N + 1,) int64 :func:`spring_rows` of the springs (all ``spring_count`` of them),
    or empty: one flat loop over the springs (any order). The two agree to rounding.

    Writes work.qk = q + h qd, work.f (the total force [N] at (qk, qd)), work.spring_blocks,
    work.diag and work.dinv (:func:`spring_blocks`, :func:`diagonal_blocks`), work.base
    (the isotropic part m (1 + h alpha) + (h beta + h^2) K_i + h^2 k_attach of each
    diagonal block, which the Laplacian-form product reads; the point contacts' blocks are
    in diag, not in base) and work.rhs = h f - M (qd - v0)
    (:func:`momentum_residual`). Returns |rhs|.
    """
    springs = SpringArrays(*springs)
    body = NodeArrays(*body)
    inp = Inputs(*inputs)
    w = NewtonWork(*work)
    qk = w.qk
    f = w.f
    diag = w.diag
    base = w.base
    sb = w.spring_blocks
    beta = body.stiffness_damping
    h2 = h * h
    mass_coef = 1.0 + h * body.mass_damping
    stiff_coef = h * beta + h2
    gx = body.gravity[0]
    gy = body.gravity[1]
    gz = body.gravity[2]
    for t in range(count):
        i = nodes[t]
        x0, x1, x2 = predicted_position(q, qd, i, h)
        qk[i, 0] = x0
        qk[i, 1] = x1
        qk[i, 2] = x2
        fx, fy, fz = node_force(x0, x1, x2, i, qd, body.anchor, body.inner_stiffness,
                                body.damping)
        m = body.mass[i]
        if body.use_gravity:
            fx += m * gx
            fy += m * gy
            fz += m * gz
        f[i, 0] = fx
        f[i, 1] = fy
        f[i, 2] = fz
        d = m * mass_coef + stiff_coef * body.inner_stiffness[i]
        base[i] = d
        sym_set_isotropic(diag, i, d)
    attachments_diagonal_add(inp.attach_nodes, inp.attach_stiffness, h2, diag, base)
    contacts_activate(qk, inp.contact_nodes, inp.contact_weight, inp.contact_normal,
                      inp.contact_stiffness, inp.contact_tangential_stiffness,
                      inp.contact_target, inp.contact_active_stiffness,
                      inp.contact_active_tangential_stiffness, False)
    contacts_diagonal_add(inp.contact_nodes, inp.contact_weight, inp.contact_normal,
                          inp.contact_active_stiffness, inp.contact_active_tangential_stiffness,
                          h2, diag)
    si = springs.si
    sj = springs.sj
    rl = springs.rest_length
    ks = springs.stiffness
    if rows.shape[0] == 0:
        for s in range(spring_count):
            i = si[s]
            j = sj[s]
            fx, fy, fz, n0, n1, n2, tt, c = _spring_terms(qk, qd, i, j, rl[s], ks[s], beta,
                                                          stiff_coef, h2)
            f[i, 0] += fx
            f[i, 1] += fy
            f[i, 2] += fz
            f[j, 0] -= fx
            f[j, 1] -= fy
            f[j, 2] -= fz
            _spring_store(sb, s, n0, n1, n2, tt, c)
            b = block_entries(n0, n1, n2, tt, c)
            sym_add(diag, i, b)
            sym_add(diag, j, b)
    else:
        # Two passes: each spring's pull and block into fs and sb (no node written), then
        # the springs grouped by si add them up: node i's sums stay in registers over its
        # row (one load and store of f[i] and diag[i] per row instead of per spring).
        fs = w.spring_forces
        for s in range(spring_count):
            gx_, gy_, gz_, n0, n1, n2, tt, c = _spring_terms(qk, qd, si[s], sj[s], rl[s],
                                                             ks[s], beta, stiff_coef, h2)
            fs[s, 0] = gx_
            fs[s, 1] = gy_
            fs[s, 2] = gz_
            _spring_store(sb, s, n0, n1, n2, tt, c)
        for i in range(rows.shape[0] - 1):
            if rows[i + 1] == rows[i]:
                continue
            fx = 0.0
            fy = 0.0
            fz = 0.0
            b0 = 0.0
            b1 = 0.0
            b2 = 0.0
            b3 = 0.0
            b4 = 0.0
            b5 = 0.0
            for s in range(rows[i], rows[i + 1]):
                j = sj[s]
                gx_ = fs[s, 0]
                gy_ = fs[s, 1]
                gz_ = fs[s, 2]
                fx += gx_
                fy += gy_
                fz += gz_
                f[j, 0] -= gx_
                f[j, 1] -= gy_
                f[j, 2] -= gz_
                b = block_entries(sb[s, 0], sb[s, 1], sb[s, 2], sb[s, 3], sb[s, 4])
                b0 += b[0]
                b1 += b[1]
                b2 += b[2]
                b3 += b[3]
                b4 += b[4]
                b5 += b[5]
                sym_add(diag, j, b)
            f[i, 0] += fx
            f[i, 1] += fy
            f[i, 2] += fz
            sym_add(diag, i, (b0, b1, b2, b3, b4, b5))
    input_forces_add(qk, f, inputs)
    if VolumeTerm(*volume).stiffness > 0.0:
        volume_forces_add(qk, f, volume)       # the O(F) volume pass only with a bulk term
    return _residual_and_inverse(nodes, count, qd, body.mass, h, w)


@nb.njit(**JIT_FAST)
def _residual_and_inverse(nodes, count, qd, mass, h, w):
    """w.rhs <- h f - M (qd - v0) and w.dinv <- inverse diagonal blocks; returns |rhs|."""
    f = w.f
    v0 = w.v0
    rhs = w.rhs
    diag = w.diag
    dinv = w.dinv
    bb = 0.0
    for t in range(count):
        i = nodes[t]
        r0, r1, r2 = momentum_row(f, qd, v0, i, mass[i], h)
        rhs[i, 0] = r0
        rhs[i, 1] = r1
        rhs[i, 2] = r2
        bb += r0 * r0 + r1 * r1 + r2 * r2
        sym_invert(diag, i, dinv)
    return math.sqrt(bb)


#: The empty coarse level's label and solution (a kernel's "no coarse correction").
_NO_LABEL = np.zeros(0, dtype=np.int64)
_NO_SOL = np.zeros(0)


@nb.njit(**JIT_FAST)
def _matvec_direction(nodes, count, springs, spring_count, work, gvol, kh2, cn, cw, cnorm, ck,
                      ckt, h2, z, beta, p, y):
    """p <- z + beta p, then y <- A p in the Laplacian form; returns p . A p
    (:func:`_matvec_two_level` without a coarse correction).
    """
    return _matvec_two_level(nodes, count, springs, spring_count, work, gvol, kh2, cn, cw,
                             cnorm, ck, ckt, h2, z, beta, p, y, _NO_LABEL, _NO_SOL)


@nb.njit(**JIT_FAST)
def _matvec_two_level(nodes, count, springs, spring_count, work, gvol, kh2, cn, cw, cnorm, ck,
                      ckt, h2, z, beta, p, y, label, sol):
    """p <- z + P sol + beta p, then y <- A p in the Laplacian form; returns p . A p.

    label, sol: the coarse level's node groups and solution (:class:`CoarseWork`), so z +
    P sol is the two-level preconditioned residual; empty: p <- z + beta p.

    (A p)_i = base_i p_i + sum over springs s at i of B_s (p_i - p_j) + h^2 kappa g_i (g . p)
    + the point contacts' rank-one terms (:func:`contacts_times`): the same product as
    :func:`sym_matvec` (whose diagonal block is base_i I plus the blocks B_s of the springs
    at i and the contacts' own blocks) with one block per spring. p . A p is summed in the
    passes (no separate dot product). Rows of p that are not listed must be zero.
    """
    springs = SpringArrays(*springs)
    w = NewtonWork(*work)
    base = w.base
    sb = w.spring_blocks
    si = springs.si
    sj = springs.sj
    gp = 0.0
    pap = 0.0
    coarse = label.shape[0] > 0
    for t in range(count):
        i = nodes[t]
        x0 = z[i, 0] + beta * p[i, 0]
        x1 = z[i, 1] + beta * p[i, 1]
        x2 = z[i, 2] + beta * p[i, 2]
        if coarse:
            a = label[i]
            if a >= 0:
                x0 += sol[3 * a]
                x1 += sol[3 * a + 1]
                x2 += sol[3 * a + 2]
        p[i, 0] = x0
        p[i, 1] = x1
        p[i, 2] = x2
        d = base[i]
        y[i, 0] = d * x0
        y[i, 1] = d * x1
        y[i, 2] = d * x2
        pap += d * (x0 * x0 + x1 * x1 + x2 * x2)
        if kh2 > 0.0:
            gp += gvol[i, 0] * x0 + gvol[i, 1] * x1 + gvol[i, 2] * x2
    for s in range(spring_count):
        i = si[s]
        j = sj[s]
        d0 = p[i, 0] - p[j, 0]
        d1 = p[i, 1] - p[j, 1]
        d2 = p[i, 2] - p[j, 2]
        u0, u1, u2 = block_times(sb[s, 0], sb[s, 1], sb[s, 2], sb[s, 3], sb[s, 4], d0, d1, d2)
        y[i, 0] += u0
        y[i, 1] += u1
        y[i, 2] += u2
        y[j, 0] -= u0
        y[j, 1] -= u1
        y[j, 2] -= u2
        pap += d0 * u0 + d1 * u1 + d2 * u2
    if cn.shape[0]:
        pap += contacts_times(cn, cw, cnorm, ck, ckt, h2, p, y, False)
    if kh2 > 0.0:
        gx = kh2 * gp
        for t in range(count):
            i = nodes[t]
            y[i, 0] += gx * gvol[i, 0]
            y[i, 1] += gx * gvol[i, 1]
            y[i, 2] += gx * gvol[i, 2]
        pap += gx * gp
    return pap


@nb.njit(**JIT_FAST)
def _restrict_row(label, i, r0, r1, r2, crhs):
    """crhs[label[i]] += (r0, r1, r2) (P^T r, one row) when node i is in a group."""
    a = label[i]
    if a >= 0:
        crhs[3 * a] += r0
        crhs[3 * a + 1] += r1
        crhs[3 * a + 2] += r2


@nb.njit(**JIT_FAST)
def _update_precondition(nodes, count, alpha, p, ap, x, r, dinv, z, coarse, springs, pairs):
    """x += alpha p; r -= alpha ap; z <- D^-1 r (block Jacobi) and, with a coarse level,
    its solution for P^T r (:func:`coarse_solve`; the product adds P sol to z); returns
    (|r|, r . z) with r . z the two-level preconditioner's.
    """
    c = CoarseWork(*coarse)
    label = c.label
    crhs = c.rhs
    two_level = label.shape[0] > 0
    if two_level:
        crhs[:] = 0.0
    rr = 0.0
    rz = 0.0
    for t in range(count):
        i = nodes[t]
        x[i, 0] += alpha * p[i, 0]
        x[i, 1] += alpha * p[i, 1]
        x[i, 2] += alpha * p[i, 2]
        r0 = r[i, 0] - alpha * ap[i, 0]
        r1 = r[i, 1] - alpha * ap[i, 1]
        r2 = r[i, 2] - alpha * ap[i, 2]
        ri, zi = residual_precondition_row(i, r0, r1, r2, dinv, r, z)
        rr += ri
        rz += zi
        if two_level:
            _restrict_row(label, i, r0, r1, r2, crhs)
    rz += pairs_precondition(springs, pairs, r, z)
    if two_level:
        rz += coarse_solve(coarse)
    return math.sqrt(rr), rz


@nb.njit(**JIT_FAST)
def _start(nodes, count, w, from_zero, coarse, springs, pairs):
    """r <- b - A x (x = w.dv, A x in w.ap; from_zero: x <- 0, r <- b), z <- D^-1 r (and
    the coarse solution, as :func:`_update_precondition`), p <- 0; returns (|r|, r . z).
    """
    c = CoarseWork(*coarse)
    label = c.label
    crhs = c.rhs
    two_level = label.shape[0] > 0
    if two_level:
        crhs[:] = 0.0
    b = w.rhs
    x = w.dv
    r = w.r
    z = w.z
    p = w.p
    ap = w.ap
    dinv = w.dinv
    rr = 0.0
    rz = 0.0
    for t in range(count):
        i = nodes[t]
        if from_zero:
            x[i, 0] = 0.0
            x[i, 1] = 0.0
            x[i, 2] = 0.0
            r0 = b[i, 0]
            r1 = b[i, 1]
            r2 = b[i, 2]
        else:
            r0 = b[i, 0] - ap[i, 0]
            r1 = b[i, 1] - ap[i, 1]
            r2 = b[i, 2] - ap[i, 2]
        p[i, 0] = 0.0
        p[i, 1] = 0.0
        p[i, 2] = 0.0
        ri, zi = residual_precondition_row(i, r0, r1, r2, dinv, r, z)
        rr += ri
        rz += zi
        if two_level:
            _restrict_row(label, i, r0, r1, r2, crhs)
    rz += pairs_precondition(springs, pairs, r, z)
    if two_level:
        rz += coarse_solve(coarse)
    return math.sqrt(rr), rz


@nb.njit(**JIT_FAST)
def fused_pcg(nodes, count, springs, spring_count, work, gvol, kh2, cn, cw, cnorm, ck, ckt, h2,
              tol, max_iter, ref_norm, bnorm, warm, coarse, pairs):
    """:func:`sym_pcg` (the same iterates, to rounding) on the system
    :func:`_newton_system` built: two node passes and one spring pass per iteration.
    With a coarse level (:class:`CoarseWork` with groups, factored by
    :func:`coarse_assemble`) the preconditioner is two-level: block Jacobi plus the
    coarse correction P Ac^-1 P^T (symmetric positive definite, so still PCG).

    Args:
        bnorm: |b| (returned by _newton_system).
        warm: start from work.dv (dropped when it is worse than zero); False: from zero.
        ref_norm: the solve stops at |b - A x| <= tol max(|b|, ref_norm): 0 is sym_pcg's
            relative test; a later Newton iteration passes the first one's |b|, so a small
            correction is solved to the step's accuracy, not to its own.

    Returns (iterations, |b - A x| / max(|b|, ref_norm)).
    """
    w = NewtonWork(*work)
    if bnorm == 0.0 or not math.isfinite(bnorm):
        restart_from_zero(nodes, count, w.rhs, w.dv, w.r)
        return 0, 0.0 if bnorm == 0.0 else bnorm
    scale = max(bnorm, ref_norm)
    if warm:
        # A x into ap (p <- x on the way; _start zeroes p again).
        _matvec_direction(nodes, count, springs, spring_count, work, gvol, kh2, cn, cw, cnorm,
                          ck, ckt, h2, w.dv, 0.0, w.p, w.ap)
        rnorm, rz = _start(nodes, count, w, False, coarse, springs, pairs)
        if not rnorm < bnorm:
            # The warm start is worse than zero (or non-finite): start from zero.
            rnorm, rz = _start(nodes, count, w, True, coarse, springs, pairs)
    else:
        rnorm, rz = _start(nodes, count, w, True, coarse, springs, pairs)
    c = CoarseWork(*coarse)
    if rnorm <= tol * scale:
        return 0, rnorm / scale
    beta = 0.0
    it = 0
    while it < max_iter:
        it += 1
        pap = _matvec_two_level(nodes, count, springs, spring_count, work, gvol, kh2, cn, cw,
                                cnorm, ck, ckt, h2, w.z, beta, w.p, w.ap, c.label, c.sol)
        if not (pap > 0.0 and math.isfinite(pap)):
            break
        rnorm, rz_new = _update_precondition(nodes, count, rz / pap, w.p, w.ap, w.dv, w.r,
                                             w.dinv, w.z, coarse, springs, pairs)
        if rnorm <= tol * scale:
            break
        beta = rz_new / rz
        rz = rz_new
    return it, rnorm / scale


@nb.njit(**JIT_FAST)
def backward_euler_step(q, qd, nodes, count, springs, spring_count, body, inputs, volume, work,
                        h, newton_iterations, tol, max_iter, step_relative, stats, rows,
                        warm_mode, precond):
    """One backward-Euler step of h [s] in place on (q, qd): ImplicitEuler's Newton loop,
    block-Jacobi PCG, all in one call (no Python between the terms).

    Args:
        q, qd: positions [m] and velocities [m/s] at the start, (N, 3); overwritten.
        nodes, count: the integrated rows. springs, spring_count: the springs.
        body, inputs, volume, work: the bundles (plain tuples) of the model, the step's
            control, the volume term and :class:`NewtonWork`.
        newton_iterations: Newton iterations at most (later ones stop once the
            velocity correction is below 1e-4 of the largest velocity).
        tol, max_iter: PCG relative residual and iteration cap per Newton iteration.
        step_relative: later Newton iterations' solves stop at tol times the first
            one's right-hand side norm (the step's residual) instead of their own
            (False: ImplicitEuler's test).
        stats: (5,) float64 out: Newton iterations, PCG iterations, last relative
            residual, capped solves, input work [J].
        rows: :func:`spring_rows` of the springs, or empty (:func:`_newton_system`).
        warm_mode: the first Newton solve's start: WARM_CORRECTION (work.dv as the last
            step left it: its last Newton correction) or WARM_VELOCITY_CHANGE (the last
            step's whole velocity change qd - work.v0, when qd is that step's end
            velocity); either is dropped when it is worse than zero.
        precond: (coarse, pairs): a :class:`CoarseWork` (its groups make the PCG
            two-level; its matrix is assembled and factored after each Newton system) or
            :func:`no_coarse`'s, and a :class:`PairWork` (node pairs whose blocks the
            preconditioner solves together, factored after each Newton system) or
            :func:`no_pairs`'s. (One argument for both: numba's dispatcher allocates
            about 400 bytes per call of a function with 20 or more arguments, measured.)
    """
    coarse = precond[0]
    pairs = precond[1]
    w = NewtonWork(*work)
    vt = VolumeTerm(*volume)
    inp = Inputs(*inputs)
    kh2 = h * h * vt.stiffness
    # The contacts that count: those that press at the start; the builds add the others
    # as the iterates bring them in.
    contacts_activate(q, inp.contact_nodes, inp.contact_weight, inp.contact_normal,
                      inp.contact_stiffness, inp.contact_tangential_stiffness,
                      inp.contact_target, inp.contact_active_stiffness,
                      inp.contact_active_tangential_stiffness, True)
    if warm_mode == WARM_VELOCITY_CHANGE:
        difference(nodes, count, qd, w.v0, w.dv)
    copy_rows(nodes, count, qd, w.v0)
    w.qk[:, :] = q
    total_it = 0
    capped = 0
    res = 0.0
    done = 0
    first_norm = 0.0
    for k in range(newton_iterations):
        bnorm = _newton_system(q, qd, nodes, count, springs, spring_count, body, inputs, volume,
                               work, h, rows)
        if k == 0 and step_relative:
            first_norm = bnorm
        pairs_factor(springs, work, pairs)
        coarse_assemble(nodes, count, springs, spring_count, work, vt.gradient, kh2,
                        inp.contact_nodes, inp.contact_weight, inp.contact_normal,
                        inp.contact_active_stiffness, inp.contact_active_tangential_stiffness,
                        h * h, coarse)
        it, res = fused_pcg(nodes, count, springs, spring_count, work, vt.gradient, kh2,
                            inp.contact_nodes, inp.contact_weight, inp.contact_normal,
                            inp.contact_active_stiffness,
                            inp.contact_active_tangential_stiffness, h * h,
                            tol, max_iter,
                            first_norm if k > 0 else 0.0, bnorm, k == 0, coarse, pairs)
        total_it += it
        if it >= max_iter and res > tol:
            capped += 1
        dv_max, v_max = apply_correction(nodes, count, w.dv, qd)
        done = k + 1
        if k > 0 and dv_max <= 1e-4 * v_max:
            break
    advance_positions(nodes, count, qd, h, q)
    stats[0] = done
    stats[1] = total_it
    stats[2] = res
    stats[3] = capped
    stats[4] = h * input_power(q, qd, inputs)
