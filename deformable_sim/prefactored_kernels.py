"""Compiled vector kernels of :mod:`deformable_sim.prefactored` (numba). Nothing here allocates.

Every kernel works on the rows listed in ``nodes[:count]`` (the free nodes) of
(N, 3) float64 arrays; rows that are not listed are neither read nor written
unless a docstring says so. Forces, spring Hessian blocks and the matrix-vector
product are the ones of :mod:`deformable_sim.kernels` (shared with
:class:`~deformable_sim.integrators.ImplicitEuler`), so both integrators solve
the same backward-Euler equations.
"""
from __future__ import annotations

import math

import numba as nb

_FAST = dict(cache=True, nogil=True, error_model='numpy', boundscheck=False,
             fastmath={'nsz', 'arcp', 'contract', 'afn', 'reassoc'})


@nb.njit(**_FAST)
def copy_rows(nodes, count, src, dst):
    """dst[i] <- src[i] for the listed rows."""
    for t in range(count):
        i = nodes[t]
        dst[i, 0] = src[i, 0]
        dst[i, 1] = src[i, 1]
        dst[i, 2] = src[i, 2]


@nb.njit(**_FAST)
def predict_positions(nodes, count, q, qd, h, qk):
    """qk <- q + h qd [m]: the backward-Euler end positions for the velocity iterate qd."""
    for t in range(count):
        i = nodes[t]
        qk[i, 0] = q[i, 0] + h * qd[i, 0]
        qk[i, 1] = q[i, 1] + h * qd[i, 1]
        qk[i, 2] = q[i, 2] + h * qd[i, 2]


@nb.njit(**_FAST)
def momentum_residual(nodes, count, f, qd, v0, mass, h, rhs):
    """rhs <- h f - M (qd - v0) [N s]: the backward-Euler momentum residual."""
    for t in range(count):
        i = nodes[t]
        m = mass[i]
        rhs[i, 0] = h * f[i, 0] - m * (qd[i, 0] - v0[i, 0])
        rhs[i, 1] = h * f[i, 1] - m * (qd[i, 1] - v0[i, 1])
        rhs[i, 2] = h * f[i, 2] - m * (qd[i, 2] - v0[i, 2])


@nb.njit(**_FAST)
def dot(nodes, count, a, b):
    """sum of a[i] . b[i] over the listed rows."""
    s = 0.0
    for t in range(count):
        i = nodes[t]
        s += a[i, 0] * b[i, 0] + a[i, 1] * b[i, 1] + a[i, 2] * b[i, 2]
    return s


@nb.njit(**_FAST)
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


@nb.njit(**_FAST)
def restart_from_zero(nodes, count, b, x, r):
    """x <- 0, r <- b (a warm start that is worse than zero is dropped)."""
    for t in range(count):
        i = nodes[t]
        for c in range(3):
            x[i, c] = 0.0
            r[i, c] = b[i, c]


@nb.njit(**_FAST)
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


@nb.njit(**_FAST)
def cg_direction(nodes, count, z, beta, p):
    """p <- z + beta p."""
    for t in range(count):
        i = nodes[t]
        p[i, 0] = z[i, 0] + beta * p[i, 0]
        p[i, 1] = z[i, 1] + beta * p[i, 1]
        p[i, 2] = z[i, 2] + beta * p[i, 2]


@nb.njit(**_FAST)
def rank_one_correct(nodes, count, w, g, coef, z):
    """z <- z - coef (g . z) w: the Sherman-Morrison term of a rank-one update."""
    s = coef * dot(nodes, count, g, z)
    for t in range(count):
        i = nodes[t]
        z[i, 0] -= s * w[i, 0]
        z[i, 1] -= s * w[i, 1]
        z[i, 2] -= s * w[i, 2]


@nb.njit(**_FAST)
def zero_rows(rows, a):
    """a[rows] <- 0 (fixed nodes: the factor's identity rows)."""
    for k in range(rows.shape[0]):
        a[rows[k], 0] = 0.0
        a[rows[k], 1] = 0.0
        a[rows[k], 2] = 0.0


@nb.njit(**_FAST)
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


@nb.njit(**_FAST)
def advance_positions(nodes, count, qd, h, q):
    """q += h qd [m]."""
    for t in range(count):
        i = nodes[t]
        q[i, 0] += h * qd[i, 0]
        q[i, 1] += h * qd[i, 1]
        q[i, 2] += h * qd[i, 2]


@nb.njit(**_FAST)
def jacobi_smooth(nodes, count, dinv, omega, r, ax, z):
    """z += omega D^-1 (r - ax): one damped block-Jacobi sweep (dinv: (N, 6) inverse blocks)."""
    for t in range(count):
        i = nodes[t]
        r0 = r[i, 0] - ax[i, 0]
        r1 = r[i, 1] - ax[i, 1]
        r2 = r[i, 2] - ax[i, 2]
        z[i, 0] += omega * (dinv[i, 0] * r0 + dinv[i, 3] * r1 + dinv[i, 4] * r2)
        z[i, 1] += omega * (dinv[i, 3] * r0 + dinv[i, 1] * r1 + dinv[i, 5] * r2)
        z[i, 2] += omega * (dinv[i, 4] * r0 + dinv[i, 5] * r1 + dinv[i, 2] * r2)


@nb.njit(**_FAST)
def zero_listed(nodes, count, a):
    """a[i] <- 0 for the listed rows."""
    for t in range(count):
        i = nodes[t]
        a[i, 0] = 0.0
        a[i, 1] = 0.0
        a[i, 2] = 0.0


@nb.njit(**_FAST)
def difference(nodes, count, a, b, out):
    """out <- a - b on the listed rows."""
    for t in range(count):
        i = nodes[t]
        out[i, 0] = a[i, 0] - b[i, 0]
        out[i, 1] = a[i, 1] - b[i, 1]
        out[i, 2] = a[i, 2] - b[i, 2]


@nb.njit(**_FAST)
def add_into(nodes, count, a, z):
    """z += a on the listed rows."""
    for t in range(count):
        i = nodes[t]
        z[i, 0] += a[i, 0]
        z[i, 1] += a[i, 1]
        z[i, 2] += a[i, 2]
