"""The local contact model a reply carries: contact plane, proxy and the tissue's 3x3 stiffness.

A haptic servo loop at 1 kHz renders the contact between the simulator's replies
(multirate / intermediate representation: Adachi 1995; Mark et al. 1996; Cavusoglu and
Tendick 2000). It needs, with each reply, the contact plane (the surface point under the
proxy and the outward normal), the proxy, and how stiff the tissue is there.

The stiffness is the solver's own: over one simulator step h the body answers a force
f on its free nodes with the displacement ``A^-1 f``, where

    A = M (1/h^2 + alpha/h) + (1 + beta/h) K_inner
        + sum_springs [(1 + beta/h) k n n^T + k max(0, 1 - l0/l) (I - n n^T)]

is the backward-Euler Newton matrix (:mod:`deformable_sim.implicit_kernels`) divided by
h^2 (h = ``math.inf``: the quasi-static stiffness, springs only: what a servo loop needs
to predict the force along a slow path over a reply's age, ``Scene``
``contact_stiffness_horizon_s``), without the contact's attachment springs and without
the volume term (a rank-one
global term that barely changes a local stiffness). The contact point is the
attachment-weighted mean of the attached nodes (J: (3, 3R), weights w_i = k_i / sum k),
so its compliance is ``C = J A^-1 J^T`` and, in series with the contact penalty along
the normal, the proxy's tissue stiffness is ``K_local = (C + n n^T / k_pen)^-1``.

A is assembled on the attached nodes and the nodes within ``rings`` spring hops of them
(at most ``max_nodes``, 64 by default), the rest held still: a little stiffer than the whole body
(test/deformable_sim/test_contact_model.py compares it with the full solve), and a dense
solve of a few hundred unknowns per step instead of three more PCG solves of the body.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import math

import numba as nb
import numpy as np

from .implicit_kernels import cholesky_lower
from .kernels import JIT_FAST
from .model import Model

__all__ = ['ContactModel', 'LocalStiffness', 'build_contact_model', 'contact_model_to_device',
           'turned_stiffness']


@dataclass
class ContactModel:
    """One reply's local contact model, in the scene frame.

    Attributes:
        in_contact: the proxy touches the surface (else the rest is zeros).
        tool_position: the device point it answers [m], (3,).
        proxy: the god-object centre [m], (3,).
        contact_point: the surface point under the proxy [m], (3,).
        normal: outward unit normal of the contact plane, (3,).
        tissue_stiffness_n_per_m: K_local [N/m], (3, 3), symmetric.
        coupling_stiffness_n_per_m: k_c the proxy was solved with [N/m].
        friction_static, friction_kinetic: mu_s, mu_k.
        sticking: the proxy sticks (friction holds it).
    """

    in_contact: bool = False
    tool_position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    proxy: np.ndarray = field(default_factory=lambda: np.zeros(3))
    contact_point: np.ndarray = field(default_factory=lambda: np.zeros(3))
    normal: np.ndarray = field(default_factory=lambda: np.zeros(3))
    tissue_stiffness_n_per_m: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))
    coupling_stiffness_n_per_m: float = 0.0
    friction_static: float = 0.0
    friction_kinetic: float = 0.0
    sticking: bool = False


@nb.njit(cache=True, nogil=True)
def _region(seeds, rings, max_nodes, start, nbr, fixed, mark, out):
    """Seeds and the nodes within ``rings`` hops (breadth first, at most ``max_nodes``)
    into out[:count], fixed nodes left out; returns count. ``mark`` (N,) is all -1 on
    entry and on return.
    """
    count = 0
    for s in seeds:
        if mark[s] < 0 and count < max_nodes:
            mark[s] = 0
            out[count] = s
            count += 1
    lo = 0
    for ring in range(rings):
        hi = count
        for x in range(lo, hi):
            a = out[x]
            for e in range(start[a], start[a + 1]):
                b = nbr[e]
                if mark[b] < 0 and count < max_nodes:
                    mark[b] = ring + 1
                    out[count] = b
                    count += 1
        lo = hi
    kept = 0
    for x in range(count):
        v = out[x]
        mark[v] = -1
        if not fixed[v]:
            out[kept] = v
            kept += 1
    return kept


@nb.njit(cache=True, nogil=True)
def _assemble(q, region, count, local, start, nbr, nbr_spring, si, sj, stiffness, rest,
              mass, inner, alpha, beta, h, a):
    """a[:3c, :3c] <- the solver's matrix A on the region (module docstring), the nodes
    outside it held still; ``local`` maps a node to its region index (-1: outside).
    """
    n3 = 3 * count
    for i in range(n3):
        for j in range(n3):
            a[i, j] = 0.0
    for x in range(count):
        v = region[x]
        d = mass[v] * (1.0 / (h * h) + alpha / h) + inner[v] * (1.0 + beta / h)
        for c in range(3):
            a[3 * x + c, 3 * x + c] += d
        for e in range(start[v], start[v + 1]):
            s = nbr_spring[e]
            y = local[nbr[e]]
            dx = q[sj[s], 0] - q[si[s], 0]
            dy = q[sj[s], 1] - q[si[s], 1]
            dz = q[sj[s], 2] - q[si[s], 2]
            length = math.sqrt(dx * dx + dy * dy + dz * dz)
            n0, n1, n2 = dx / length, dy / length, dz / length
            k = stiffness[s]
            axial = (1.0 + beta / h) * k
            trans = k * max(0.0, 1.0 - rest[s] / length)
            nn = (n0, n1, n2)
            for r in range(3):
                for c in range(3):
                    b = (axial - trans) * nn[r] * nn[c]
                    if r == c:
                        b += trans
                    a[3 * x + r, 3 * x + c] += b
                    if y >= 0:
                        a[3 * x + r, 3 * y + c] -= b


@nb.njit(**JIT_FAST)
def _trailing_inverse(a, n, m, g, w):
    """g[:m, :m] <- the trailing m x m block of A^-1 for the SPD a[:n, :n] (overwritten by
    its Cholesky factor L; w[:m, :m]: scratch). Returns False when A is not positive
    definite or not finite (a non-finite entry of its lower triangle reaches a pivot).

    With A = L L^T, the trailing block of A^-1 is the inverse of the Schur complement of
    the leading block, S = L_bb L_bb^T (L_bb: L's trailing m x m block), so it is
    (L_bb^-1)^T L_bb^-1: the factor and an m x m triangular inverse, no substitution of
    the n rows (the solve of A X = E before, E the trailing identity columns, took 1.5x
    the factor's multiply-adds at n = 192, m = 48).

    Own loops rather than LAPACK: a few hundred unknowns, and no BLAS threads to wait on
    (LAPACK's OpenBLAS threads took the second core from the bridges' servo loops: with
    two busy processes beside it, the two-bridge system test failed 3 of 4 runs with them,
    2026-12-17).
    """
    if not cholesky_lower(a, n):
        return False
    o = n - m
    for i in range(m):                        # w <- L_bb^-1 a row at a time (contiguous)
        for c in range(m):
            w[i, c] = 0.0
        w[i, i] = 1.0
        for k in range(i):
            f = a[o + i, o + k]
            for c in range(k + 1):
                w[i, c] -= f * w[k, c]
        inv = 1.0 / a[o + i, o + i]
        for c in range(i + 1):
            w[i, c] *= inv
    for i in range(m):                        # g <- w^T w, one row of w at a time
        for c in range(m):
            g[i, c] = 0.0
    for k in range(m):
        for i in range(k + 1):
            f = w[k, i]
            for c in range(k + 1):
                g[i, c] += f * w[k, c]
    return True


class LocalStiffness:
    """The tissue's stiffness at a contact, from the solver's system (module docstring).

    Args:
        model: the body.
        rings: spring hops around the attached nodes that move in the local solve.
        max_nodes: most nodes in the local solve (nearest hops first): its dense
            Cholesky factor costs (3 max_nodes)^3 / 3 flops, and the attached nodes'
            rows of the inverse come from its trailing block (:func:`_trailing_inverse`):
            :meth:`blocks` with 16 attached nodes at 64 takes 0.54-0.59 ms on the liver,
            against 0.68-0.80 ms with the solve of all 192 rows before (interleaved,
            2026-12-17, this machine). A deep press touches many nodes; 160 made a
            30-40 ms step on a loaded core with the slower loops before.
        refresh: calls a solve is reused for while the attached nodes stay the same.
    """

    def __init__(self, model: Model, *, rings: int = 2, max_nodes: int = 64,
                 refresh: int = 8):
        self.model = model
        self.refresh = int(refresh)
        self._cache = None
        self._age = 0
        self.rings = int(rings)
        self.max_nodes = int(max_nodes)
        n = model.particle_count
        i, j = model.spring_indices[:, 0], model.spring_indices[:, 1]
        both = np.concatenate([i, j])
        other = np.concatenate([j, i])
        spring = np.concatenate([np.arange(i.size), np.arange(i.size)])
        order = np.argsort(both, kind='stable')
        self._nbr = np.ascontiguousarray(other[order])
        self._nbr_spring = np.ascontiguousarray(spring[order])
        self._start = np.searchsorted(both[order], np.arange(n + 1))
        self._local = np.full(n, -1, dtype=np.int64)
        self._mark = np.full(n, -1, dtype=np.int64)
        self._nodes = np.zeros(self.max_nodes, dtype=np.int64)
        self._a = np.zeros((3 * self.max_nodes, 3 * self.max_nodes))
        self._g = np.zeros((3 * self.max_nodes, 3 * self.max_nodes))
        self._w = np.zeros((3 * self.max_nodes, 3 * self.max_nodes))

    def region(self, seeds: np.ndarray) -> np.ndarray:
        """The free nodes of the local solve around ``seeds`` (R,), a copy."""
        count = _region(np.asarray(seeds, dtype=np.int64), self.rings, self.max_nodes,
                        self._start, self._nbr, self.model.particle_fixed, self._mark,
                        self._nodes)
        return self._nodes[:count].copy()

    def blocks(self, q: np.ndarray, nodes: np.ndarray, dt: float) -> np.ndarray:
        """G = the rows and columns of A^-1 at ``nodes`` [m/N], (R, 3, R, 3).

        The last result is reused while ``nodes`` and ``dt`` are the same and it is at
        most ``refresh`` calls old (the body moves little in a few steps; the solve is
        the expensive part of a contact model).

        Args:
            q: node positions [m], (N, 3).
            nodes: the attached nodes, (R,).
            dt: the simulator step h [s].
        """
        nodes = np.asarray(nodes, dtype=np.int64)
        cached = self._cache
        if (cached is not None and cached[0] == dt and self._age < self.refresh
                and np.array_equal(cached[1], nodes)):
            self._age += 1
            return cached[2]
        m = self.model
        r = nodes.size
        count = _region(nodes, self.rings, self.max_nodes, self._start, self._nbr,
                        m.particle_fixed, self._mark, self._nodes)
        g = np.zeros((r, 3, r, 3))
        if count:
            # The attached nodes last: their rows of A^-1 are the trailing block.
            region = self._nodes[:count]
            attached = np.isin(region, nodes)
            region = np.concatenate([region[~attached], region[attached]])
            local = self._local
            local[region] = np.arange(count)
            _assemble(q, region, count, local, self._start, self._nbr, self._nbr_spring,
                      m.spring_indices[:, 0], m.spring_indices[:, 1], m.spring_stiffness,
                      m.spring_rest_length, m.particle_mass, m.inner_stiffness,
                      float(m.mass_damping_per_s), float(m.stiffness_damping_s), float(dt),
                      self._a)
            rows = local[nodes]
            local[region] = -1
            n3, m3 = 3 * count, 3 * int(attached.sum())
            inverse = self._g[:m3, :m3]
            if not _trailing_inverse(self._a, n3, m3, self._g, self._w):   # non-finite fails too
                raise ValueError('the local stiffness system is not positive definite (a '
                                 'spring of zero length, or a non-finite position)')
            held = rows >= 0       # attached nodes outside the solve (fixed, or past
                                   # max_nodes) keep zero rows
            k = 3 * (rows[held] - (count - m3 // 3))
            at = (k[:, None] + np.arange(3)).reshape(-1)
            g[np.ix_(held, range(3), held, range(3))] = \
                inverse[np.ix_(at, at)].reshape(held.sum(), 3, held.sum(), 3)
        self._cache, self._age = (dt, nodes.copy(), g), 1
        return g

    def compliance(self, q: np.ndarray, nodes: np.ndarray, weights: np.ndarray,
                   dt: float) -> np.ndarray:
        """C = J A^-1 J^T [m/N], (3, 3): the contact point's compliance over one step.

        Args:
            q: node positions [m], (N, 3).
            nodes: the attached nodes, (R,).
            weights: their share of the contact force (sums to 1), (R,).
            dt: the simulator step h [s].
        """
        g = self.blocks(q, nodes, dt)
        w = np.asarray(weights, dtype=float)
        c = np.einsum('i,iajb,j->ab', w, g, w)
        return 0.5 * (c + c.T)

    def stiffness(self, q: np.ndarray, nodes: np.ndarray, node_stiffness: np.ndarray,
                  normal: np.ndarray, penalty_n_per_m: float, dt: float) -> np.ndarray:
        """K_local [N/m], (3, 3): the tissue in series with the contact penalty.

        Args:
            q: node positions [m], (N, 3).
            nodes: attached nodes, (R,); node_stiffness: their attachment k [N/m], (R,).
            normal: outward unit contact normal, (3,).
            penalty_n_per_m: the normal penalty stiffness between proxy and surface [N/m].
            dt: the simulator step h [s] (the horizon the stiffness acts over; ``math.inf``:
                quasi-static, the springs alone).
        """
        total = float(node_stiffness.sum())
        if nodes.size == 0 or total <= 0.0:
            return np.zeros((3, 3))
        c = self.compliance(q, nodes, node_stiffness / total, dt)
        if penalty_n_per_m > 0.0 and math.isfinite(penalty_n_per_m):
            c = c + np.outer(normal, normal) / penalty_n_per_m
        k = np.linalg.inv(c)
        return 0.5 * (k + k.T)


def contact_node_stiffness(control) -> tuple[np.ndarray, np.ndarray]:
    """The nodes a tool's control holds and each one's contact stiffness [N/m]: its
    attachment springs (R,), (R,), or, with point contacts instead, their nodes and
    sum_c k_c w_c,i (the springs 'isotropic' would have set) over the contacts that
    counted in the last step (one-sided contacts; all of them when none did).
    """
    if control.attach_nodes.size or control.contact_nodes.shape[0] == 0:
        return control.attach_nodes, control.attach_stiffness
    k_c = control.contact_active_stiffness
    if not np.any(k_c > 0.0):
        k_c = control.contact_stiffness
    nodes, inverse = np.unique(control.contact_nodes.reshape(-1), return_inverse=True)
    k = np.bincount(inverse, weights=(k_c[:, None] * control.contact_weight).reshape(-1))
    keep = k > 0
    return nodes[keep], k[keep]


def build_contact_model(result, device_point: np.ndarray, q: np.ndarray, control,
                        tool, estimator: LocalStiffness, dt: float) -> ContactModel:
    """The contact model of one tool update, in the scene frame.

    Args:
        result: the :class:`~deformable_sim.contact.ContactResult` of the update.
        device_point: the device point it answered [m], (3,).
        q: node positions [m], (N, 3).
        control: the control holding the contact's attachment springs.
        tool: the :class:`~deformable_sim.contact.ToolContact` (radius, penalty, k_c,
            friction).
        estimator: the body's :class:`LocalStiffness`.
        dt: the simulator step [s], the horizon of K_local (``math.inf``: quasi-static;
            :class:`~deformable_sim.scene.Scene` ``contact_stiffness_horizon_s``).
    """
    friction = tool.friction
    out = ContactModel(tool_position=np.array(device_point, float),
                       proxy=result.proxy.copy(),
                       coupling_stiffness_n_per_m=float(tool.k_coupling),
                       friction_static=friction.static if friction is not None else 0.0,
                       friction_kinetic=friction.kinetic if friction is not None else 0.0)
    nodes, k_node = contact_node_stiffness(control)
    if not result.in_contact or nodes.size == 0:
        out.proxy = out.tool_position.copy()
        return out
    pull = result.proxy - out.tool_position
    size = float(np.linalg.norm(pull))
    if size > 1e-12:
        normal = pull / size     # at the god-object's rest the coupling force is normal
    else:
        if control.attach_nodes.size:
            push = ((control.attach_target - q[nodes]) * k_node[:, None]).sum(0)
        else:
            push = control.contact_forces(q).sum(0)
        normal = -push / max(float(np.linalg.norm(push)), 1e-300)
    out.in_contact = True
    out.normal = normal
    out.contact_point = result.proxy - tool.radius * normal
    out.sticking = bool(friction is not None and friction.sticking)
    penalty = tool.k_contact * max(1, int(result.triangles.size))
    out.tissue_stiffness_n_per_m = estimator.stiffness(q, nodes, k_node, normal, penalty, dt)
    return out


def turned_stiffness(stiffness_n_per_m: np.ndarray, surface_normal: np.ndarray,
                     normal: np.ndarray) -> np.ndarray:
    """K_local for a contact plane turned from the surface normal n_s to n (unit, (3,)):
    along n the tissue's answer along n to a press along n_s, n^T K n_s / (n . n_s) (n . n_s
    taken as at least 0.5; n_s^T K n_s where that is not positive): K + (k_n - n^T K n) n n^T,
    so that across n and between n and the plane K is as it is.

    A frictionless contact does not drag the surface along itself, so the surface's
    in-plane (membrane) stiffness, tens of times its normal one on tissue, is not felt
    along a normal tilted into it, as n^T K n would have it: on the 642-node sphere's slide
    n^T K n reached 36 N/m against a 7 N/m press, and the 1 kHz local model rendered 2-3x
    the replies while the contact came in (``benchmarks transparency``).

    Args:
        stiffness_n_per_m: K [N/m], (3, 3), symmetric.
        surface_normal, normal: n_s and n, unit, (3,).

    Returns:
        The turned K [N/m], (3, 3), symmetric.
    """
    k = np.asarray(stiffness_n_per_m, dtype=np.float64)
    n_s = np.asarray(surface_normal, dtype=np.float64)
    n = np.asarray(normal, dtype=np.float64)
    k_n = float(n @ k @ n_s) / max(float(n @ n_s), 0.5)
    if not k_n > 0.0:
        k_n = float(n_s @ k @ n_s)
    return k + (k_n - float(n @ k @ n)) * np.outer(n, n)


def contact_model_to_device(model: ContactModel, transform) -> ContactModel:
    """The model in the device frame through a :class:`~deformable_sim.transform.DeviceToScene`.

    A device displacement dd moves the scene point by ``s R dd``; the scene force
    ``K s R dd`` reaches the device as ``f_s R^T K s R dd``, so
    ``K_device = f_s s R^T K R`` (and the coupling ``f_s s k_c``).
    """
    r = transform.rotation
    return ContactModel(
        in_contact=model.in_contact,
        tool_position=transform.point_to_device(model.tool_position),
        proxy=transform.point_to_device(model.proxy),
        contact_point=(transform.point_to_device(model.contact_point) if model.in_contact
                       else np.zeros(3)),
        normal=r.T @ model.normal,
        tissue_stiffness_n_per_m=(transform.force_scale * transform.scale)
        * (r.T @ model.tissue_stiffness_n_per_m @ r),
        coupling_stiffness_n_per_m=(transform.force_scale * transform.scale
                                    * model.coupling_stiffness_n_per_m),
        friction_static=model.friction_static, friction_kinetic=model.friction_kinetic,
        sticking=model.sticking)
