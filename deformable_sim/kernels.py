"""Compiled per-step kernels (numba). Nothing here allocates.

Arrays follow the Model/State names: q, qd (N, 3) positions [m] and
velocities [m/s]; springs (S, 2) node pairs with rest length [m] and
stiffness [N/m]; inner springs: anchor (N, 3), stiffness (N,).
Terms that are zero for a scene are skipped by flags, not evaluated.
"""
from __future__ import annotations

import math

import numba as nb
import numpy as np

_JIT = dict(cache=True, nogil=True, fastmath=False, error_model='numpy')


@nb.njit(**_JIT)
def accumulate_forces(q, qd, f, mass, anchor, k_in, springs, rest_len, k_s,
                      alpha, beta, gravity, use_gravity, ext_f, ext_active, ext_all,
                      att_nodes, att_target, att_k):
    """f <- total force [N] on every node (overwrites f, shape (N, 3)).

    att_*: attachment springs (zero rest length, node -> moving target) used for
    tool contact; (K,) nodes, (K, 3) targets [m], (K,) stiffness [N/m].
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
    if ext_all:
        for i in range(n):
            f[i, 0] += ext_f[i, 0]
            f[i, 1] += ext_f[i, 1]
            f[i, 2] += ext_f[i, 2]
    else:
        for a in range(ext_active.shape[0]):
            i = ext_active[a]
            f[i, 0] += ext_f[i, 0]
            f[i, 1] += ext_f[i, 1]
            f[i, 2] += ext_f[i, 2]
    for a in range(att_nodes.shape[0]):
        i = att_nodes[a]
        k = att_k[a]
        f[i, 0] += k * (att_target[a, 0] - q[i, 0])
        f[i, 1] += k * (att_target[a, 1] - q[i, 1])
        f[i, 2] += k * (att_target[a, 2] - q[i, 2])


@nb.njit(**_JIT)
def attachment_power(q, qd, att_nodes, att_target, att_k):
    """Power [W] the attachment springs deliver at state (q, qd)."""
    p = 0.0
    for a in range(att_nodes.shape[0]):
        i = att_nodes[a]
        k = att_k[a]
        p += k * ((att_target[a, 0] - q[i, 0]) * qd[i, 0] + (att_target[a, 1] - q[i, 1]) * qd[i, 1]
                  + (att_target[a, 2] - q[i, 2]) * qd[i, 2])
    return p


@nb.njit(**_JIT)
def external_power(qd, ext_f, ext_active, ext_all):
    """Power [W] delivered by external forces at velocities qd."""
    p = 0.0
    if ext_all:
        for i in range(qd.shape[0]):
            p += ext_f[i, 0] * qd[i, 0] + ext_f[i, 1] * qd[i, 1] + ext_f[i, 2] * qd[i, 2]
    else:
        for a in range(ext_active.shape[0]):
            i = ext_active[a]
            p += ext_f[i, 0] * qd[i, 0] + ext_f[i, 1] * qd[i, 1] + ext_f[i, 2] * qd[i, 2]
    return p


@nb.njit(**_JIT)
def symplectic_euler(q, qd, f, inv_mass, mass, anchor, k_in, springs, rest_len, k_s,
                     alpha, beta, gravity, use_gravity, ext_f, ext_active, ext_all,
                     att_nodes, att_target, att_k, h, substeps):
    """``substeps`` semi-implicit Euler steps of size h [s] in place; returns external work [J]."""
    work = 0.0
    n = q.shape[0]
    for _ in range(substeps):
        accumulate_forces(q, qd, f, mass, anchor, k_in, springs, rest_len, k_s,
                          alpha, beta, gravity, use_gravity, ext_f, ext_active, ext_all,
                          att_nodes, att_target, att_k)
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
        work += h * (external_power(qd, ext_f, ext_active, ext_all)
                     + attachment_power(q, qd, att_nodes, att_target, att_k))
    return work


@nb.njit(**_JIT)
def energies(q, qd, mass, anchor, rest_q, k_in, springs, rest_len, k_s, gravity, out):
    """out[:] = (kinetic, surface, inner, gravity) energy [J]; returns True if all finite."""
    ke = 0.0
    pe_in = 0.0
    pe_g = 0.0
    for i in range(q.shape[0]):
        m = mass[i]
        ke += 0.5 * m * (qd[i, 0] * qd[i, 0] + qd[i, 1] * qd[i, 1] + qd[i, 2] * qd[i, 2])
        dx = q[i, 0] - anchor[i, 0]
        dy = q[i, 1] - anchor[i, 1]
        dz = q[i, 2] - anchor[i, 2]
        pe_in += 0.5 * k_in[i] * (dx * dx + dy * dy + dz * dz)
        pe_g -= m * ((q[i, 0] - rest_q[i, 0]) * gravity[0] + (q[i, 1] - rest_q[i, 1]) * gravity[1]
                     + (q[i, 2] - rest_q[i, 2]) * gravity[2])
    pe_s = 0.0
    for s in range(springs.shape[0]):
        i = springs[s, 0]
        j = springs[s, 1]
        dx = q[j, 0] - q[i, 0]
        dy = q[j, 1] - q[i, 1]
        dz = q[j, 2] - q[i, 2]
        st = math.sqrt(dx * dx + dy * dy + dz * dz) - rest_len[s]
        pe_s += 0.5 * k_s[s] * st * st
    out[0] = ke
    out[1] = pe_s
    out[2] = pe_in
    out[3] = pe_g
    return math.isfinite(ke) and math.isfinite(pe_s) and math.isfinite(pe_in) \
        and math.isfinite(pe_g)


# --- implicit (backward Euler, Newton, block-CSR PCG) -------------------------------------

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
                   alpha, beta, gravity, use_gravity, ext_f, ext_active, ext_all,
                   att_nodes, att_target, att_k, h,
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
                          alpha, beta, gravity, use_gravity, ext_f, ext_active, ext_all,
                          att_nodes, att_target, att_k)
        for i in range(n):
            if fixed[i]:
                for c in range(3):
                    rhs[i, c] = 0.0
            else:
                for c in range(3):
                    rhs[i, c] = h * f[i, c] - mass[i] * (qd[i, c] - v0[i, c])
        assemble_system(qk, qd, mass, k_in, springs, rest_len, k_s, alpha, beta, h,
                        diag_pos, pos_ij, pos_ji, data, att_nodes, att_k)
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
    return h * (external_power(qd, ext_f, ext_active, ext_all)
                + attachment_power(q, qd, att_nodes, att_target, att_k))


# --- fast kernels: sorted spring arrays, node lists, symmetric spring blocks ---------------
#
# The kernels below are what the integrators run. They differ from the reference kernels
# above in three ways that the step benchmark measures:
#  * the spring loop is split into short blocks: a gather loop, a loop LLVM vectorises
#    (the square root and division, 8 springs per AVX-512 instruction), and a scatter
#    loop; the reference loop runs the square root and the division one spring at a time;
#  * springs come pre-sorted by (i, j) with unsigned indices (no negative-index wrap
#    checks), so the node rows they touch are close in memory;
#  * they visit only the nodes in ``nodes[:node_count]`` and the springs passed in, so
#    the same kernels serve full integration and the active-region integrator.
# fastmath allows reassociation and contraction but not "no NaN / no inf": blow-up
# detection relies on non-finite values propagating.

_FAST = dict(cache=True, nogil=True, error_model='numpy', boundscheck=False,
             fastmath={'nsz', 'arcp', 'contract', 'afn', 'reassoc'})
SPRING_BLOCK = 64   # springs per gather / vector / scatter block (scratch is (5, 64))


@nb.njit(**_FAST)
def node_forces_init(q, qd, f, nodes, node_count, damp_node, anchor, k_in, mass, gravity,
                     use_gravity):
    """f[i] <- inner-spring, nodal-damping and gravity force [N] for the listed nodes."""
    gx = gravity[0]
    gy = gravity[1]
    gz = gravity[2]
    for t in range(node_count):
        i = nodes[t]
        k = k_in[i]
        c = damp_node[i]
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


@nb.njit(**_FAST)
def spring_forces_add(q, qd, f, si, sj, rest_len, k_s, spring_count, beta, scratch):
    """f += surface-spring forces (elastic + beta k_e axial damping) of springs [0, count)."""
    damp = beta != 0.0
    for b0 in range(0, spring_count, SPRING_BLOCK):
        m = min(SPRING_BLOCK, spring_count - b0)
        for t in range(m):
            i = si[b0 + t]
            j = sj[b0 + t]
            dx = q[j, 0] - q[i, 0]
            dy = q[j, 1] - q[i, 1]
            dz = q[j, 2] - q[i, 2]
            scratch[0, t] = dx
            scratch[1, t] = dy
            scratch[2, t] = dz
            if damp:
                scratch[3, t] = ((qd[j, 0] - qd[i, 0]) * dx + (qd[j, 1] - qd[i, 1]) * dy
                                 + (qd[j, 2] - qd[i, 2]) * dz)
            else:
                scratch[3, t] = 0.0
        for t in range(m):
            s = b0 + t
            dx = scratch[0, t]
            dy = scratch[1, t]
            dz = scratch[2, t]
            inv = 1.0 / math.sqrt(dx * dx + dy * dy + dz * dz)
            k = k_s[s]
            # (elastic k (l - l0) + damping beta k (dv . n)) / l, applied to the unnormalised d.
            scratch[4, t] = k * (1.0 - rest_len[s] * inv) + beta * k * scratch[3, t] * inv * inv
        for t in range(m):
            i = si[b0 + t]
            j = sj[b0 + t]
            mag = scratch[4, t]
            gx = mag * scratch[0, t]
            gy = mag * scratch[1, t]
            gz = mag * scratch[2, t]
            f[i, 0] += gx
            f[i, 1] += gy
            f[i, 2] += gz
            f[j, 0] -= gx
            f[j, 1] -= gy
            f[j, 2] -= gz


@nb.njit(**_FAST)
def input_forces_add(q, f, ext_f, ext_active, ext_all, att_nodes, att_target, att_k):
    """f += external nodal forces and attachment-spring forces [N]."""
    if ext_all:
        for i in range(f.shape[0]):
            f[i, 0] += ext_f[i, 0]
            f[i, 1] += ext_f[i, 1]
            f[i, 2] += ext_f[i, 2]
    else:
        for a in range(ext_active.shape[0]):
            i = ext_active[a]
            f[i, 0] += ext_f[i, 0]
            f[i, 1] += ext_f[i, 1]
            f[i, 2] += ext_f[i, 2]
    for a in range(att_nodes.shape[0]):
        i = att_nodes[a]
        k = att_k[a]
        f[i, 0] += k * (att_target[a, 0] - q[i, 0])
        f[i, 1] += k * (att_target[a, 1] - q[i, 1])
        f[i, 2] += k * (att_target[a, 2] - q[i, 2])


@nb.njit(**_FAST)
def total_forces(q, qd, f, nodes, node_count, damp_node, anchor, k_in, mass, gravity,
                 use_gravity, si, sj, rest_len, k_s, spring_count, beta,
                 ext_f, ext_active, ext_all, att_nodes, att_target, att_k, scratch):
    """f <- total force [N] on the listed nodes (other rows are left undefined)."""
    node_forces_init(q, qd, f, nodes, node_count, damp_node, anchor, k_in, mass, gravity,
                     use_gravity)
    spring_forces_add(q, qd, f, si, sj, rest_len, k_s, spring_count, beta, scratch)
    input_forces_add(q, f, ext_f, ext_active, ext_all, att_nodes, att_target, att_k)


@nb.njit(**_FAST)
def input_power(q, qd, ext_f, ext_active, ext_all, att_nodes, att_target, att_k):
    """Power [W] delivered by external forces and attachment springs at (q, qd)."""
    p = 0.0
    if ext_all:
        for i in range(qd.shape[0]):
            p += ext_f[i, 0] * qd[i, 0] + ext_f[i, 1] * qd[i, 1] + ext_f[i, 2] * qd[i, 2]
    else:
        for a in range(ext_active.shape[0]):
            i = ext_active[a]
            p += ext_f[i, 0] * qd[i, 0] + ext_f[i, 1] * qd[i, 1] + ext_f[i, 2] * qd[i, 2]
    for a in range(att_nodes.shape[0]):
        i = att_nodes[a]
        k = att_k[a]
        p += k * ((att_target[a, 0] - q[i, 0]) * qd[i, 0] + (att_target[a, 1] - q[i, 1])
                  * qd[i, 1] + (att_target[a, 2] - q[i, 2]) * qd[i, 2])
    return p


@nb.njit(**_FAST)
def volume_forces_add(q, f, tri, kappa, rest_volume, gvol):
    """f += pressure force -kappa (V - V0) dV/dx_i on every node; returns V [m^3].

    gvol <- dV/dx (N, 3) [m^2] (also read by the implicit solve's rank-one term).
    The volume energy is kappa (V - V0)^2 / 2 with kappa = bulk modulus / V0.
    """
    for i in range(gvol.shape[0]):
        gvol[i, 0] = 0.0
        gvol[i, 1] = 0.0
        gvol[i, 2] = 0.0
    vol6 = 0.0
    for t in range(tri.shape[0]):
        a = tri[t, 0]
        b = tri[t, 1]
        c = tri[t, 2]
        ax, ay, az = q[a, 0], q[a, 1], q[a, 2]
        bx, by, bz = q[b, 0], q[b, 1], q[b, 2]
        cx, cy, cz = q[c, 0], q[c, 1], q[c, 2]
        # d(a . (b x c))/da = b x c, and cyclically.
        bcx = by * cz - bz * cy
        bcy = bz * cx - bx * cz
        bcz = bx * cy - by * cx
        vol6 += ax * bcx + ay * bcy + az * bcz
        gvol[a, 0] += bcx
        gvol[a, 1] += bcy
        gvol[a, 2] += bcz
        gvol[b, 0] += cy * az - cz * ay
        gvol[b, 1] += cz * ax - cx * az
        gvol[b, 2] += cx * ay - cy * ax
        gvol[c, 0] += ay * bz - az * by
        gvol[c, 1] += az * bx - ax * bz
        gvol[c, 2] += ax * by - ay * bx
    volume = vol6 / 6.0
    pressure = -kappa * (volume - rest_volume)
    for i in range(gvol.shape[0]):
        gvol[i, 0] *= 1.0 / 6.0
        gvol[i, 1] *= 1.0 / 6.0
        gvol[i, 2] *= 1.0 / 6.0
        f[i, 0] += pressure * gvol[i, 0]
        f[i, 1] += pressure * gvol[i, 1]
        f[i, 2] += pressure * gvol[i, 2]
    return volume


@nb.njit(**_FAST)
def symplectic_euler_fast(q, qd, f, nodes, node_count, inv_mass, damp_node, anchor, k_in,
                          mass, gravity, use_gravity, si, sj, rest_len, k_s, spring_count, beta,
                          ext_f, ext_active, ext_all, att_nodes, att_target, att_k,
                          tri, kappa, rest_volume, gvol, h, substeps, scratch):
    """``substeps`` semi-implicit Euler steps of size h [s] in place on the listed nodes.

    Nodes not listed (and nodes with inv_mass 0) do not move. Returns the work [J] done
    by external forces and attachment springs.
    """
    has_input = ext_all or ext_active.shape[0] > 0 or att_nodes.shape[0] > 0
    work = 0.0
    for _ in range(substeps):
        total_forces(q, qd, f, nodes, node_count, damp_node, anchor, k_in, mass, gravity,
                     use_gravity, si, sj, rest_len, k_s, spring_count, beta,
                     ext_f, ext_active, ext_all, att_nodes, att_target, att_k, scratch)
        if kappa > 0.0:
            volume_forces_add(q, f, tri, kappa, rest_volume, gvol)
        for t in range(node_count):
            i = nodes[t]
            w = h * inv_mass[i]
            if w == 0.0:
                qd[i, 0] = 0.0
                qd[i, 1] = 0.0
                qd[i, 2] = 0.0
                continue
            u = qd[i, 0] + w * f[i, 0]
            v = qd[i, 1] + w * f[i, 1]
            z = qd[i, 2] + w * f[i, 2]
            qd[i, 0] = u
            qd[i, 1] = v
            qd[i, 2] = z
            q[i, 0] += h * u
            q[i, 1] += h * v
            q[i, 2] += h * z
        if has_input:
            work += h * input_power(q, qd, ext_f, ext_active, ext_all, att_nodes, att_target,
                                    att_k)
    return work


@nb.njit(**_FAST)
def spring_blocks(q, si, sj, rest_len, k_s, spring_count, beta, h, sb):
    """sb[s] <- (n, t, a - t): spring s's Hessian block of M + h D + h^2 K is t I + (a-t) n n^T.

    a = (h beta + h^2) k (axial: stiffness and damping), t = h^2 k max(0, 1 - l0/l)
    (transverse geometric stiffness, clamped at 0 under compression so the matrix stays
    positive definite).
    """
    h2 = h * h
    for s in range(spring_count):
        i = si[s]
        j = sj[s]
        dx = q[j, 0] - q[i, 0]
        dy = q[j, 1] - q[i, 1]
        dz = q[j, 2] - q[i, 2]
        inv = 1.0 / math.sqrt(dx * dx + dy * dy + dz * dz)
        k = k_s[s]
        trans = 1.0 - rest_len[s] * inv
        if trans < 0.0:
            trans = 0.0
        a = (h * beta + h2) * k
        tt = h2 * k * trans
        sb[s, 0] = dx * inv
        sb[s, 1] = dy * inv
        sb[s, 2] = dz * inv
        sb[s, 3] = tt
        sb[s, 4] = a - tt


@nb.njit(**_FAST)
def diagonal_blocks(nodes, node_count, mass, k_in, alpha, beta, h, att_nodes, att_k,
                    si, sj, sb, spring_count, diag, dinv):
    """diag[i] <- symmetric 3x3 diagonal block of the listed rows (xx, yy, zz, xy, xz, yz);
    dinv[i] <- its inverse (the block-Jacobi preconditioner)."""
    h2 = h * h
    for t in range(node_count):
        i = nodes[t]
        d = mass[i] * (1.0 + h * alpha) + (h * beta + h2) * k_in[i]
        diag[i, 0] = d
        diag[i, 1] = d
        diag[i, 2] = d
        diag[i, 3] = 0.0
        diag[i, 4] = 0.0
        diag[i, 5] = 0.0
    for a in range(att_nodes.shape[0]):
        i = att_nodes[a]
        d = h2 * att_k[a]
        diag[i, 0] += d
        diag[i, 1] += d
        diag[i, 2] += d
    for s in range(spring_count):
        n0 = sb[s, 0]
        n1 = sb[s, 1]
        n2 = sb[s, 2]
        tt = sb[s, 3]
        c = sb[s, 4]
        b00 = tt + c * n0 * n0
        b11 = tt + c * n1 * n1
        b22 = tt + c * n2 * n2
        b01 = c * n0 * n1
        b02 = c * n0 * n2
        b12 = c * n1 * n2
        for i in (si[s], sj[s]):
            diag[i, 0] += b00
            diag[i, 1] += b11
            diag[i, 2] += b22
            diag[i, 3] += b01
            diag[i, 4] += b02
            diag[i, 5] += b12
    for t in range(node_count):
        i = nodes[t]
        a00 = diag[i, 0]
        a11 = diag[i, 1]
        a22 = diag[i, 2]
        a01 = diag[i, 3]
        a02 = diag[i, 4]
        a12 = diag[i, 5]
        c00 = a11 * a22 - a12 * a12
        c01 = a02 * a12 - a01 * a22
        c02 = a01 * a12 - a02 * a11
        inv = 1.0 / (a00 * c00 + a01 * c01 + a02 * c02)
        dinv[i, 0] = c00 * inv
        dinv[i, 1] = (a00 * a22 - a02 * a02) * inv
        dinv[i, 2] = (a00 * a11 - a01 * a01) * inv
        dinv[i, 3] = c01 * inv
        dinv[i, 4] = c02 * inv
        dinv[i, 5] = (a01 * a02 - a00 * a12) * inv


@nb.njit(**_FAST)
def sym_matvec(nodes, node_count, diag, si, sj, sb, spring_count, gvol, kh2, x, y):
    """y <- A x on the listed rows. Rows of x that are not listed must be zero.

    kh2 > 0 adds the rank-one volume term h^2 kappa g g^T (g = gvol = dV/dx).
    """
    for t in range(node_count):
        i = nodes[t]
        x0 = x[i, 0]
        x1 = x[i, 1]
        x2 = x[i, 2]
        y[i, 0] = diag[i, 0] * x0 + diag[i, 3] * x1 + diag[i, 4] * x2
        y[i, 1] = diag[i, 3] * x0 + diag[i, 1] * x1 + diag[i, 5] * x2
        y[i, 2] = diag[i, 4] * x0 + diag[i, 5] * x1 + diag[i, 2] * x2
    for s in range(spring_count):
        i = si[s]
        j = sj[s]
        n0 = sb[s, 0]
        n1 = sb[s, 1]
        n2 = sb[s, 2]
        tt = sb[s, 3]
        c = sb[s, 4]
        # Off-diagonal blocks are -B_s: y_i -= B x_j, y_j -= B x_i.
        pj = c * (n0 * x[j, 0] + n1 * x[j, 1] + n2 * x[j, 2])
        pi = c * (n0 * x[i, 0] + n1 * x[i, 1] + n2 * x[i, 2])
        y[i, 0] -= tt * x[j, 0] + pj * n0
        y[i, 1] -= tt * x[j, 1] + pj * n1
        y[i, 2] -= tt * x[j, 2] + pj * n2
        y[j, 0] -= tt * x[i, 0] + pi * n0
        y[j, 1] -= tt * x[i, 1] + pi * n1
        y[j, 2] -= tt * x[i, 2] + pi * n2
    if kh2 > 0.0:
        gx = 0.0
        for t in range(node_count):
            i = nodes[t]
            gx += gvol[i, 0] * x[i, 0] + gvol[i, 1] * x[i, 1] + gvol[i, 2] * x[i, 2]
        gx *= kh2
        for t in range(node_count):
            i = nodes[t]
            y[i, 0] += gx * gvol[i, 0]
            y[i, 1] += gx * gvol[i, 1]
            y[i, 2] += gx * gvol[i, 2]


@nb.njit(**_FAST)
def _list_dot(nodes, node_count, a, b):
    s = 0.0
    for t in range(node_count):
        i = nodes[t]
        s += a[i, 0] * b[i, 0] + a[i, 1] * b[i, 1] + a[i, 2] * b[i, 2]
    return s


@nb.njit(**_FAST)
def _list_precondition(nodes, node_count, dinv, r, z):
    for t in range(node_count):
        i = nodes[t]
        r0 = r[i, 0]
        r1 = r[i, 1]
        r2 = r[i, 2]
        z[i, 0] = dinv[i, 0] * r0 + dinv[i, 3] * r1 + dinv[i, 4] * r2
        z[i, 1] = dinv[i, 3] * r0 + dinv[i, 1] * r1 + dinv[i, 5] * r2
        z[i, 2] = dinv[i, 4] * r0 + dinv[i, 5] * r1 + dinv[i, 2] * r2


@nb.njit(**_FAST)
def sym_pcg(nodes, node_count, diag, dinv, si, sj, sb, spring_count, gvol, kh2, b, x, r, z,
            p, ap, tol, max_iter):
    """Block-Jacobi PCG on the listed rows; x holds the initial guess (warm start).

    Returns (iterations, relative residual |b - A x| / |b|).
    """
    bnorm = math.sqrt(_list_dot(nodes, node_count, b, b))
    if bnorm == 0.0 or not math.isfinite(bnorm):
        for t in range(node_count):
            i = nodes[t]
            x[i, 0] = 0.0
            x[i, 1] = 0.0
            x[i, 2] = 0.0
        return 0, 0.0 if bnorm == 0.0 else bnorm
    sym_matvec(nodes, node_count, diag, si, sj, sb, spring_count, gvol, kh2, x, ap)
    for t in range(node_count):
        i = nodes[t]
        for c in range(3):
            r[i, c] = b[i, c] - ap[i, c]
    rnorm = math.sqrt(_list_dot(nodes, node_count, r, r))
    if not rnorm < bnorm:
        # The warm start is worse than zero (or non-finite): start from zero.
        for t in range(node_count):
            i = nodes[t]
            for c in range(3):
                x[i, c] = 0.0
                r[i, c] = b[i, c]
        rnorm = bnorm
    if rnorm <= tol * bnorm:
        return 0, rnorm / bnorm
    _list_precondition(nodes, node_count, dinv, r, z)
    for t in range(node_count):
        i = nodes[t]
        for c in range(3):
            p[i, c] = z[i, c]
    rz = _list_dot(nodes, node_count, r, z)
    it = 0
    while it < max_iter:
        it += 1
        sym_matvec(nodes, node_count, diag, si, sj, sb, spring_count, gvol, kh2, p, ap)
        pap = _list_dot(nodes, node_count, p, ap)
        if not (pap > 0.0 and math.isfinite(pap)):
            break
        a = rz / pap
        rr = 0.0
        for t in range(node_count):
            i = nodes[t]
            for c in range(3):
                x[i, c] += a * p[i, c]
                rc = r[i, c] - a * ap[i, c]
                r[i, c] = rc
                rr += rc * rc
        rnorm = math.sqrt(rr)
        if rnorm <= tol * bnorm:
            break
        _list_precondition(nodes, node_count, dinv, r, z)
        rz_new = _list_dot(nodes, node_count, r, z)
        bb = rz_new / rz
        rz = rz_new
        for t in range(node_count):
            i = nodes[t]
            for c in range(3):
                p[i, c] = z[i, c] + bb * p[i, c]
    return it, rnorm / bnorm


@nb.njit(**_FAST)
def backward_euler_fast(q, qd, f, nodes, node_count, mass, damp_node, anchor, k_in, alpha,
                        beta, gravity, use_gravity, si, sj, rest_len, k_s, spring_count,
                        ext_f, ext_active, ext_all, att_nodes, att_target, att_k,
                        tri, kappa, rest_volume, gvol, h,
                        newton_iterations, cg_tol, cg_max_iter, sb, diag, dinv,
                        v0, qk, rhs, dv, r, z, p, ap, scratch, stats):
    """One backward-Euler step of size h [s] in place on the listed nodes.

    Solves M (v - v0) = h f(q0 + h v, v) by Newton; each linear system
    (M + h D + h^2 K) dv = h f - M (v - v0) by block-Jacobi PCG, the first one
    warm-started from the previous step's correction (kept in dv). Listed nodes must
    be free (inv_mass > 0); unlisted nodes do not move and their rows of dv, p, x
    must be zero. stats[:] <- (Newton iterations, total CG iterations, last residual).
    Returns the work [J] of external forces and attachment springs over the step.
    """
    for t in range(node_count):
        i = nodes[t]
        for c in range(3):
            v0[i, c] = qd[i, c]
    total_cg = 0
    res = 0.0
    it = 0
    for it in range(newton_iterations):
        for t in range(node_count):
            i = nodes[t]
            for c in range(3):
                qk[i, c] = q[i, c] + h * qd[i, c]
        total_forces(qk, qd, f, nodes, node_count, damp_node, anchor, k_in, mass, gravity,
                     use_gravity, si, sj, rest_len, k_s, spring_count, beta,
                     ext_f, ext_active, ext_all, att_nodes, att_target, att_k, scratch)
        if kappa > 0.0:
            volume_forces_add(qk, f, tri, kappa, rest_volume, gvol)
        for t in range(node_count):
            i = nodes[t]
            m = mass[i]
            for c in range(3):
                rhs[i, c] = h * f[i, c] - m * (qd[i, c] - v0[i, c])
        spring_blocks(qk, si, sj, rest_len, k_s, spring_count, beta, h, sb)
        diagonal_blocks(nodes, node_count, mass, k_in, alpha, beta, h, att_nodes, att_k,
                        si, sj, sb, spring_count, diag, dinv)
        if it > 0:
            for t in range(node_count):
                i = nodes[t]
                for c in range(3):
                    dv[i, c] = 0.0
        cg_it, res = sym_pcg(nodes, node_count, diag, dinv, si, sj, sb, spring_count, gvol,
                             h * h * kappa, rhs, dv, r, z, p, ap, cg_tol, cg_max_iter)
        total_cg += cg_it
        dv_max = 0.0
        v_max = 0.0
        for t in range(node_count):
            i = nodes[t]
            for c in range(3):
                qd[i, c] += dv[i, c]
                a = abs(dv[i, c])
                if a > dv_max:
                    dv_max = a
                a = abs(qd[i, c])
                if a > v_max:
                    v_max = a
        # Later Newton iterations stop once the velocity correction is negligible.
        if it > 0 and dv_max <= 1e-4 * v_max:
            break
    for t in range(node_count):
        i = nodes[t]
        for c in range(3):
            q[i, c] += h * qd[i, c]
    stats[0] = it + 1
    stats[1] = total_cg
    stats[2] = res
    return h * input_power(q, qd, ext_f, ext_active, ext_all, att_nodes, att_target, att_k)


@nb.njit(**_FAST)
def max_abs_displacement(q, anchor):
    """max |q - anchor| over all components [m] (NaN if any entry is NaN)."""
    m = 0.0
    for i in range(q.shape[0]):
        for c in range(3):
            d = abs(q[i, c] - anchor[i, c])
            if not d <= m:      # also catches NaN
                m = d
    return m


@nb.njit(**_FAST)
def arrays_equal(a, b):
    """Exact equality of two same-shaped float arrays (flattened), without allocating."""
    fa = a.reshape(-1)
    fb = b.reshape(-1)
    if fa.shape[0] != fb.shape[0]:
        return False
    for k in range(fa.shape[0]):
        if fa[k] != fb[k]:
            return False
    return True


@nb.njit(**_FAST)
def max_speed_and_accel(qd, f, inv_mass):
    """(max |v| [m/s], max |f|/m [m/s^2]) over the free nodes."""
    vmax = 0.0
    amax = 0.0
    for i in range(qd.shape[0]):
        w = inv_mass[i]
        if w == 0.0:
            continue
        v = math.sqrt(qd[i, 0] * qd[i, 0] + qd[i, 1] * qd[i, 1] + qd[i, 2] * qd[i, 2])
        a = w * math.sqrt(f[i, 0] * f[i, 0] + f[i, 1] * f[i, 1] + f[i, 2] * f[i, 2])
        if not v <= vmax:
            vmax = v
        if not a <= amax:
            amax = a
    return vmax, amax
