"""Compiled force kernels (numba), the explicit step and the per-step diagnostics.

Nothing here allocates. Kernels read named bundles (numba-compatible
namedtuples of arrays) instead of long positional lists:

* :class:`SpringArrays` - the surface springs, sorted by (i, j);
* :class:`NodeArrays` - per-node constants, gravity and the Rayleigh coefficients;
* :class:`Inputs` - one step's external forces and attachment springs;
* :class:`VolumeTerm` - the volume-preservation term and its gradient buffer.

Positions and velocities are (N, 3) float64 arrays q [m] and qd [m/s]. A
kernel visits the nodes ``nodes[:node_count]`` and the springs
``[0, spring_count)`` of its bundle, so the same kernels serve full
integration (all free nodes, all springs) and the active-region integrator.
Terms that are zero for a scene are skipped by flags, not evaluated.

Launches pass each bundle as a plain ``tuple(bundle)``, built once per model:
numba unboxes a plain tuple of arrays in C but a namedtuple in Python
(measured: 6 against 14 us per call for four bundles), so every kernel first
views its tuples by name (``springs = SpringArrays(*springs)``, free in
compiled code). Kernels call only kernels of their own file: numba's cache
does not notice a change in another file.

The spring loop is split into short blocks: a gather loop, a loop LLVM
vectorises (the square root and the division), and a scatter loop; springs
come pre-sorted with unsigned indices so the rows they touch are close in
memory (``benchmarks/reference_integrators.py`` keeps the first, one-spring-
at-a-time kernels as the step benchmark's baseline). fastmath allows
reassociation and contraction but not "no NaN / no inf": blow-up detection
relies on non-finite values propagating.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numba as nb
import numpy as np

__all__ = ['SpringArrays', 'NodeArrays', 'Inputs', 'VolumeTerm', 'SPRING_BLOCK', 'JIT_FAST',
           'spring_arrays', 'node_arrays', 'no_inputs', 'inputs_from_control', 'volume_term',
           'node_force', 'spring_force_scale', 'node_forces_init', 'spring_forces_add',
           'input_forces_add', 'contact_force', 'contacts_activate', 'contact_point_forces',
           'contact_forces_add',
           'total_forces',
           'input_power', 'volume_forces_add',
           'symplectic_euler', 'energies', 'max_abs_displacement', 'arrays_equal',
           'max_speed_and_accel', 'zero_rows']

#: numba options of every product kernel.
JIT_FAST = dict(cache=True, nogil=True, error_model='numpy', boundscheck=False,
                fastmath={'nsz', 'arcp', 'contract', 'afn', 'reassoc'})
SPRING_BLOCK = 64   # springs per gather / vector / scatter block (scratch is (5, 64))


class SpringArrays(NamedTuple):
    """The surface springs sorted by (i, j), as the kernels read them (S springs).

    Attributes:
        si, sj: node indices of each spring's ends, (S,) unsigned.
        rest_length: rest lengths [m], (S,).
        stiffness: stiffness k_e [N/m], (S,).
    """

    si: np.ndarray
    sj: np.ndarray
    rest_length: np.ndarray
    stiffness: np.ndarray


class NodeArrays(NamedTuple):
    """Per-node constants of a model (N nodes) and its Rayleigh coefficients.

    Attributes:
        mass: m_i [kg], (N,).
        inv_mass: 1/m_i, 0 for fixed nodes [1/kg], (N,).
        damping: alpha m_i + beta K_i [N s/m], (N,).
        anchor: inner-spring anchors [m], (N, 3).
        inner_stiffness: K_i [N/m], (N,).
        gravity: [m/s^2], (3,).
        use_gravity: whether gravity is non-zero (the term is skipped otherwise).
        mass_damping: alpha [1/s].
        stiffness_damping: beta [s].
    """

    mass: np.ndarray
    inv_mass: np.ndarray
    damping: np.ndarray
    anchor: np.ndarray
    inner_stiffness: np.ndarray
    gravity: np.ndarray
    use_gravity: bool
    mass_damping: float
    stiffness_damping: float


class Inputs(NamedTuple):
    """One step's external forces and attachment springs (a Control, as kernels read it).

    Attributes:
        force: external nodal forces [N], (N, 3).
        force_rows: rows of ``force`` to read, (K,) int64 (ignored when ``force_all``).
        force_all: read every row of ``force``.
        attach_nodes: nodes tied to targets by zero-rest-length springs, (A,) int64.
        attach_target: targets [m], (A, 3).
        attach_stiffness: stiffness [N/m], (A,).
        contact_nodes, contact_weight, contact_normal, contact_stiffness,
        contact_tangential_stiffness, contact_target, contact_hold: the point (penalty)
            contacts, (C, 3), (C, 3), (C, 3), (C,), (C,), (C, 3), (C, 3)
            (:class:`~deformable_sim.model.Control`).
        contact_active_stiffness, contact_active_tangential_stiffness: the k_n and k_t
            of the contacts that count (one-sided contact), 0 for the others,
            (C,), (C,) (written by :func:`contacts_activate`; the forces read them).
    """

    force: np.ndarray
    force_rows: np.ndarray
    force_all: bool
    attach_nodes: np.ndarray
    attach_target: np.ndarray
    attach_stiffness: np.ndarray
    contact_nodes: np.ndarray
    contact_weight: np.ndarray
    contact_normal: np.ndarray
    contact_stiffness: np.ndarray
    contact_tangential_stiffness: np.ndarray
    contact_target: np.ndarray
    contact_hold: np.ndarray
    contact_active_stiffness: np.ndarray
    contact_active_tangential_stiffness: np.ndarray


class VolumeTerm(NamedTuple):
    """The volume-preservation term kappa (V - V0)^2 / 2 (off when stiffness is 0).

    Attributes:
        tri: surface triangles, (T, 3) int64.
        stiffness: kappa = bulk modulus / V0 [Pa/m^3].
        rest_volume: V0 [m^3].
        gradient: dV/dx buffer [m^2], (N, 3), written by :func:`volume_forces_add`.
    """

    tri: np.ndarray
    stiffness: float
    rest_volume: float
    gradient: np.ndarray


def spring_arrays(model) -> tuple[SpringArrays, np.ndarray]:
    """The model's springs sorted by (i, j), and ``order`` (S,) int64: the model's
    spring index of each sorted slot.
    """
    sp = model.spring_indices
    order = np.lexsort((sp[:, 1], sp[:, 0])).astype(np.int64)
    idx_type = np.uint32 if model.particle_count < 2 ** 32 else np.uint64
    return SpringArrays(np.ascontiguousarray(sp[order, 0], dtype=idx_type),
                        np.ascontiguousarray(sp[order, 1], dtype=idx_type),
                        np.ascontiguousarray(model.spring_rest_length[order], dtype=np.float64),
                        np.ascontiguousarray(model.spring_stiffness[order], dtype=np.float64)
                        ), order


def node_arrays(model) -> NodeArrays:
    """The model's per-node constants as a :class:`NodeArrays` bundle."""
    alpha, beta = float(model.mass_damping_per_s), float(model.stiffness_damping_s)
    return NodeArrays(model.particle_mass, model.particle_inv_mass,
                      alpha * model.particle_mass + beta * model.inner_stiffness,
                      model.inner_anchor, model.inner_stiffness, model.gravity,
                      bool(model.has_gravity), alpha, beta)


def volume_term(model) -> VolumeTerm:
    """The model's volume term with a fresh (N, 3) gradient buffer."""
    return VolumeTerm(model.tri_indices, float(model.volume_stiffness),
                      float(model.rest_volume), np.zeros((model.particle_count, 3)))


def no_inputs(particle_count: int) -> tuple:
    """Inputs with no external force and no attachment, as a launch's plain tuple."""
    empty = np.zeros(0, dtype=np.int64)
    return tuple(Inputs(np.zeros((particle_count, 3)), empty, False, empty, np.zeros((0, 3)),
                        np.zeros(0), np.zeros((0, 3), dtype=np.int64), np.zeros((0, 3)),
                        np.zeros((0, 3)), np.zeros(0), np.zeros(0), np.zeros((0, 3)),
                        np.zeros((0, 3)), np.zeros(0), np.zeros(0)))


def _contacts_of(control) -> tuple:
    return (control.contact_nodes, control.contact_weight, control.contact_normal,
            control.contact_stiffness, control.contact_tangential_stiffness,
            control.contact_target, control.contact_hold, control.contact_active_stiffness,
            control.contact_active_tangential_stiffness)


def inputs_from_control(control, none: tuple) -> tuple:
    """A Control as the plain tuple of an :class:`Inputs` launch argument.

    Args:
        control: the step's Control, or None.
        none: :func:`no_inputs` of the model (returned when the control is empty).

    Raises:
        ValueError: ``control.particle_f`` does not have the model's shape.
    """
    if control is None:
        return none
    no_force = control.active is not None and control.active.shape[0] == 0
    no_contact = control.contact_nodes.shape[0] == 0
    if no_force and control.attach_nodes.shape[0] == 0 and no_contact:
        return none
    contacts = none[6:] if no_contact else _contacts_of(control)
    if no_force:
        return (none[0], none[1], False, control.attach_nodes, control.attach_target,
                control.attach_stiffness) + contacts
    if control.particle_f.shape != none[0].shape:
        raise ValueError(f'control.particle_f must have shape {none[0].shape}, '
                         f'got {control.particle_f.shape}')
    force_all = control.active is None
    return (control.particle_f, none[1] if force_all else control.active, force_all,
            control.attach_nodes, control.attach_target, control.attach_stiffness) + contacts


@nb.njit(**JIT_FAST)
def node_force(x0, x1, x2, i, qd, anchor, inner_stiffness, damping):
    """Inner-spring and nodal-damping force [N] on node i at position (x0, x1, x2) [m] and
    velocity qd[i] [m/s] (the arrays of a :class:`NodeArrays`; gravity is the caller's).
    Returns (fx, fy, fz).

    The arrays are passed one by one: a bundle passed to a called kernel costs a reference
    count per array per call (measured: node_forces_init 18 -> 300 us on the liver).
    """
    k = inner_stiffness[i]
    c = damping[i]
    return (-k * (x0 - anchor[i, 0]) - c * qd[i, 0], -k * (x1 - anchor[i, 1]) - c * qd[i, 1],
            -k * (x2 - anchor[i, 2]) - c * qd[i, 2])


@nb.njit(**JIT_FAST)
def spring_force_scale(k, trans, rel, inv, beta):
    """A spring's pull on node i over its length [N/m]: (elastic k (l - l0) + damping
    beta k (dv . n)) / l, applied to the unnormalised d = x_j - x_i.

    k: stiffness [N/m]; trans: 1 - l0 / l; rel: dv . d [m^2/s]; inv: 1 / l [1/m];
    beta: stiffness damping [s].
    """
    return k * trans + beta * k * rel * inv * inv


@nb.njit(**JIT_FAST)
def node_forces_init(q, qd, f, nodes, node_count, body):
    """f[i] <- inner-spring, nodal-damping and gravity force [N] for the listed nodes."""
    body = NodeArrays(*body)
    gx = body.gravity[0]
    gy = body.gravity[1]
    gz = body.gravity[2]
    for t in range(node_count):
        i = nodes[t]
        fx, fy, fz = node_force(q[i, 0], q[i, 1], q[i, 2], i, qd, body.anchor,
                                body.inner_stiffness, body.damping)
        if body.use_gravity:
            m = body.mass[i]
            fx += m * gx
            fy += m * gy
            fz += m * gz
        f[i, 0] = fx
        f[i, 1] = fy
        f[i, 2] = fz


@nb.njit(**JIT_FAST)
def spring_forces_add(q, qd, f, springs, spring_count, beta, scratch):
    """f += surface-spring forces (elastic + beta k_e axial damping) of springs [0, count)."""
    springs = SpringArrays(*springs)
    si = springs.si
    sj = springs.sj
    rest_len = springs.rest_length
    k_s = springs.stiffness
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
            scratch[4, t] = spring_force_scale(k_s[s], 1.0 - rest_len[s] * inv, scratch[3, t],
                                               inv, beta)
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


@nb.njit(**JIT_FAST)
def input_forces_add(q, f, inputs):
    """f += external nodal forces and attachment-spring forces [N]."""
    inputs = Inputs(*inputs)
    ext_f = inputs.force
    if inputs.force_all:
        for i in range(f.shape[0]):
            f[i, 0] += ext_f[i, 0]
            f[i, 1] += ext_f[i, 1]
            f[i, 2] += ext_f[i, 2]
    else:
        for a in range(inputs.force_rows.shape[0]):
            i = inputs.force_rows[a]
            f[i, 0] += ext_f[i, 0]
            f[i, 1] += ext_f[i, 1]
            f[i, 2] += ext_f[i, 2]
    target = inputs.attach_target
    for a in range(inputs.attach_nodes.shape[0]):
        i = inputs.attach_nodes[a]
        k = inputs.attach_stiffness[a]
        f[i, 0] += k * (target[a, 0] - q[i, 0])
        f[i, 1] += k * (target[a, 1] - q[i, 1])
        f[i, 2] += k * (target[a, 2] - q[i, 2])
    contact_forces_add(q, f, inputs.contact_nodes, inputs.contact_weight, inputs.contact_normal,
                       inputs.contact_active_stiffness,
                       inputs.contact_active_tangential_stiffness,
                       inputs.contact_target, inputs.contact_hold)


@nb.njit(**JIT_FAST)
def contact_gap(q, c, nodes, weight, target):
    """t - x_c of point contact c at positions q [m]: its target less its contact point
    sum_k w_k q[nodes[c, k]]. Returns (g0, g1, g2).
    """
    g0 = target[c, 0]
    g1 = target[c, 1]
    g2 = target[c, 2]
    for k in range(3):
        i = nodes[c, k]
        w = weight[c, k]
        g0 -= w * q[i, 0]
        g1 -= w * q[i, 1]
        g2 -= w * q[i, 2]
    return g0, g1, g2


@nb.njit(**JIT_FAST)
def contact_force(q, c, nodes, weight, normal, k_n, k_t, target, hold):
    """Point contact c's force on its contact point [N]: hold + k_t (t - x_c)
    + (k_n - k_t) n n . (t - x_c) (:class:`~deformable_sim.model.Control`; the integrators
    pass the k_n, k_t of the contacts that count, :func:`contacts_activate`).
    Returns (fx, fy, fz).
    """
    g0, g1, g2 = contact_gap(q, c, nodes, weight, target)
    n0 = normal[c, 0]
    n1 = normal[c, 1]
    n2 = normal[c, 2]
    kt = k_t[c]
    a = (k_n[c] - kt) * (n0 * g0 + n1 * g1 + n2 * g2)
    return (hold[c, 0] + kt * g0 + a * n0, hold[c, 1] + kt * g1 + a * n1,
            hold[c, 2] + kt * g2 + a * n2)


@nb.njit(**JIT_FAST)
def contacts_activate(q, cn, cw, cnorm, ck, ckt, ct, ak, akt, reset):
    """The point contacts that count (one-sided contact): ak[c], akt[c] <- k_n, k_t of
    contact c where it presses at positions q [m] (n . (t - x_c) < 0); where it does not,
    0 with ``reset`` (a step's or an explicit substep's start), unchanged without (a
    Newton iterate: within an implicit step the set only grows, so Newton cannot flip a
    contact on and off). cn, cw, cnorm, ck, ckt, ct: the contacts' nodes, weights,
    normals, k_n, k_t and targets.
    """
    for c in range(cn.shape[0]):
        g0, g1, g2 = contact_gap(q, c, cn, cw, ct)
        if cnorm[c, 0] * g0 + cnorm[c, 1] * g1 + cnorm[c, 2] * g2 < 0.0:
            ak[c] = ck[c]
            akt[c] = ckt[c]
        elif reset:
            ak[c] = 0.0
            akt[c] = 0.0


@nb.njit(**JIT_FAST)
def contact_point_forces(q, nodes, weight, normal, k_n, k_t, target, hold, out):
    """out[c] <- point contact c's force on its contact point [N], (C, 3)."""
    for c in range(nodes.shape[0]):
        out[c, 0], out[c, 1], out[c, 2] = contact_force(q, c, nodes, weight, normal, k_n, k_t,
                                                        target, hold)


@nb.njit(**JIT_FAST)
def contact_forces_add(q, f, nodes, weight, normal, k_n, k_t, target, hold):
    """f += the point contacts' forces [N], each spread over its triangle by its weights."""
    for c in range(nodes.shape[0]):
        fx, fy, fz = contact_force(q, c, nodes, weight, normal, k_n, k_t, target, hold)
        for k in range(3):
            i = nodes[c, k]
            w = weight[c, k]
            f[i, 0] += w * fx
            f[i, 1] += w * fy
            f[i, 2] += w * fz


@nb.njit(**JIT_FAST)
def total_forces(q, qd, f, nodes, node_count, springs, spring_count, body, inputs, scratch):
    """f <- total force [N] on the listed nodes (other rows are left undefined)."""
    body = NodeArrays(*body)
    node_forces_init(q, qd, f, nodes, node_count, body)
    spring_forces_add(q, qd, f, springs, spring_count, body.stiffness_damping, scratch)
    input_forces_add(q, f, inputs)


@nb.njit(**JIT_FAST)
def input_power(q, qd, inputs):
    """Power [W] delivered by external forces and attachment springs at (q, qd)."""
    inputs = Inputs(*inputs)
    p = 0.0
    ext_f = inputs.force
    if inputs.force_all:
        for i in range(qd.shape[0]):
            p += ext_f[i, 0] * qd[i, 0] + ext_f[i, 1] * qd[i, 1] + ext_f[i, 2] * qd[i, 2]
    else:
        for a in range(inputs.force_rows.shape[0]):
            i = inputs.force_rows[a]
            p += ext_f[i, 0] * qd[i, 0] + ext_f[i, 1] * qd[i, 1] + ext_f[i, 2] * qd[i, 2]
    target = inputs.attach_target
    for a in range(inputs.attach_nodes.shape[0]):
        i = inputs.attach_nodes[a]
        k = inputs.attach_stiffness[a]
        p += k * ((target[a, 0] - q[i, 0]) * qd[i, 0] + (target[a, 1] - q[i, 1]) * qd[i, 1]
                  + (target[a, 2] - q[i, 2]) * qd[i, 2])
    cn = inputs.contact_nodes
    cw = inputs.contact_weight
    for c in range(cn.shape[0]):
        fx, fy, fz = contact_force(q, c, cn, cw, inputs.contact_normal,
                                   inputs.contact_active_stiffness,
                                   inputs.contact_active_tangential_stiffness,
                                   inputs.contact_target,
                                   inputs.contact_hold)
        for k in range(3):
            i = cn[c, k]
            p += cw[c, k] * (fx * qd[i, 0] + fy * qd[i, 1] + fz * qd[i, 2])
    return p


@nb.njit(**JIT_FAST)
def volume_forces_add(q, f, volume):
    """f += pressure force -kappa (V - V0) dV/dx_i on every node; returns V [m^3].

    volume.gradient <- dV/dx (N, 3) [m^2] (also read by the implicit solve's
    rank-one term). The energy is kappa (V - V0)^2 / 2, kappa = bulk modulus / V0.
    """
    volume = VolumeTerm(*volume)
    gvol = volume.gradient
    tri = volume.tri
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
    v = vol6 / 6.0
    pressure = -volume.stiffness * (v - volume.rest_volume)
    for i in range(gvol.shape[0]):
        gvol[i, 0] *= 1.0 / 6.0
        gvol[i, 1] *= 1.0 / 6.0
        gvol[i, 2] *= 1.0 / 6.0
        f[i, 0] += pressure * gvol[i, 0]
        f[i, 1] += pressure * gvol[i, 1]
        f[i, 2] += pressure * gvol[i, 2]
    return v


@nb.njit(**JIT_FAST)
def symplectic_euler(q, qd, f, nodes, node_count, springs, spring_count, body, inputs, volume,
                     h, substeps, scratch):
    """``substeps`` semi-implicit Euler steps of size h [s] in place on the listed nodes.

    Nodes not listed (and nodes with inv_mass 0) do not move. Returns the work [J] done
    by external forces and attachment springs.
    """
    body = NodeArrays(*body)
    inputs = Inputs(*inputs)
    volume = VolumeTerm(*volume)
    has_input = inputs.force_all or inputs.force_rows.shape[0] > 0 \
        or inputs.attach_nodes.shape[0] > 0 or inputs.contact_nodes.shape[0] > 0
    inv_mass = body.inv_mass
    work = 0.0
    for _ in range(substeps):
        # One-sided contacts: each substep counts those that press at its start.
        contacts_activate(q, inputs.contact_nodes, inputs.contact_weight, inputs.contact_normal,
                          inputs.contact_stiffness, inputs.contact_tangential_stiffness,
                          inputs.contact_target, inputs.contact_active_stiffness,
                          inputs.contact_active_tangential_stiffness, True)
        total_forces(q, qd, f, nodes, node_count, springs, spring_count, body, inputs, scratch)
        if volume.stiffness > 0.0:
            volume_forces_add(q, f, volume)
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
            work += h * input_power(q, qd, inputs)
    return work


@nb.njit(**JIT_FAST)
def energies(q, qd, rest_q, body, springs, out):
    """out[:] = (kinetic, surface, inner, gravity) energy [J]; returns True if all finite."""
    body = NodeArrays(*body)
    springs = SpringArrays(*springs)
    ke = 0.0
    pe_in = 0.0
    pe_g = 0.0
    gravity = body.gravity
    anchor = body.anchor
    for i in range(q.shape[0]):
        m = body.mass[i]
        ke += 0.5 * m * (qd[i, 0] * qd[i, 0] + qd[i, 1] * qd[i, 1] + qd[i, 2] * qd[i, 2])
        dx = q[i, 0] - anchor[i, 0]
        dy = q[i, 1] - anchor[i, 1]
        dz = q[i, 2] - anchor[i, 2]
        pe_in += 0.5 * body.inner_stiffness[i] * (dx * dx + dy * dy + dz * dz)
        pe_g -= m * ((q[i, 0] - rest_q[i, 0]) * gravity[0] + (q[i, 1] - rest_q[i, 1]) * gravity[1]
                     + (q[i, 2] - rest_q[i, 2]) * gravity[2])
    pe_s = 0.0
    for s in range(springs.si.shape[0]):
        i = springs.si[s]
        j = springs.sj[s]
        dx = q[j, 0] - q[i, 0]
        dy = q[j, 1] - q[i, 1]
        dz = q[j, 2] - q[i, 2]
        st = math.sqrt(dx * dx + dy * dy + dz * dz) - springs.rest_length[s]
        pe_s += 0.5 * springs.stiffness[s] * st * st
    out[0] = ke
    out[1] = pe_s
    out[2] = pe_in
    out[3] = pe_g
    return math.isfinite(ke) and math.isfinite(pe_s) and math.isfinite(pe_in) \
        and math.isfinite(pe_g)


@nb.njit(**JIT_FAST)
def max_abs_displacement(q, anchor):
    """max |q - anchor| over all components [m] (NaN if any entry is NaN)."""
    m = 0.0
    for i in range(q.shape[0]):
        for c in range(3):
            d = abs(q[i, c] - anchor[i, c])
            if not d <= m:      # also catches NaN
                m = d
    return m


@nb.njit(**JIT_FAST)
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


@nb.njit(**JIT_FAST)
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


@nb.njit(**JIT_FAST)
def zero_rows(rows, a):
    """a[rows] <- 0 for an (N, 3) array (fixed nodes: no velocity, identity rows)."""
    for k in range(rows.shape[0]):
        a[rows[k], 0] = 0.0
        a[rows[k], 1] = 0.0
        a[rows[k], 2] = 0.0
