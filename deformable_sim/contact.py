"""Tool contact: a sphere tool with a god-object proxy on the deforming surface.

The device drives a *device point* d (the tool centre as the user holds it).
The *proxy* p is a sphere of radius r that may not sink into the surface:
each update finds p minimising

    1/2 k_c |p - d|^2 + sum_t 1/2 k_p pen_t(p)^2,   pen_t = max(0, r - dist(p, triangle t))

(k_c: virtual coupling between device and proxy, k_p: contact penalty), by
conservative advancement while the proxy is clear of the surface (it moves
at most its clearance, so it never tunnels through a triangle) and damped
Newton steps once it touches. The history (starting from the last proxy)
is what makes it a god-object: a device pushed deep inside keeps the proxy
on the side it entered from.

The body feels the contact through attachment springs (Control.attach_*):
every vertex of a touched triangle gets a zero-rest-length spring of
stiffness k_p b (b: barycentric weight of the closest point) towards its
position pushed out of the proxy. The integrators treat these implicitly,
so a stiff contact is stable at the simulator's dt. The reaction force on
the tool, which the haptic device renders, is k_c (p - d): equal and
opposite to the force the proxy puts on the surface.
"""
from __future__ import annotations

from dataclasses import dataclass
import math

import numba as nb
import numpy as np

from deformable_haptics_common.validation import check_real, check_vector

from .model import Control, Model

__all__ = ['ToolContact', 'ContactResult']


@nb.njit(cache=True, nogil=True)
def _closest_point(p, a, b, c, out):
    """Closest point on triangle abc to p (Ericson, Real-Time Collision Detection 5.1.5).

    Writes the barycentric weights (wa, wb, wc) to out[0:3].
    """
    abx, aby, abz = b[0] - a[0], b[1] - a[1], b[2] - a[2]
    acx, acy, acz = c[0] - a[0], c[1] - a[1], c[2] - a[2]
    apx, apy, apz = p[0] - a[0], p[1] - a[1], p[2] - a[2]
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    if d1 <= 0.0 and d2 <= 0.0:
        out[0], out[1], out[2] = 1.0, 0.0, 0.0
        return
    bpx, bpy, bpz = p[0] - b[0], p[1] - b[1], p[2] - b[2]
    d3 = abx * bpx + aby * bpy + abz * bpz
    d4 = acx * bpx + acy * bpy + acz * bpz
    if d3 >= 0.0 and d4 <= d3:
        out[0], out[1], out[2] = 0.0, 1.0, 0.0
        return
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        v = d1 / (d1 - d3)
        out[0], out[1], out[2] = 1.0 - v, v, 0.0
        return
    cpx, cpy, cpz = p[0] - c[0], p[1] - c[1], p[2] - c[2]
    d5 = abx * cpx + aby * cpy + abz * cpz
    d6 = acx * cpx + acy * cpy + acz * cpz
    if d6 >= 0.0 and d5 <= d6:
        out[0], out[1], out[2] = 0.0, 0.0, 1.0
        return
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        w = d2 / (d2 - d6)
        out[0], out[1], out[2] = 1.0 - w, 0.0, w
        return
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        out[0], out[1], out[2] = 0.0, 1.0 - w, w
        return
    denom = 1.0 / (va + vb + vc)
    v = vb * denom
    w = vc * denom
    out[0], out[1], out[2] = 1.0 - v - w, v, w


@nb.njit(cache=True, nogil=True)
def _contacts(q, tri, p, radius, reach, hit_tri, hit_pen, hit_normal, hit_bary):
    """Triangles within ``radius`` of p; returns (count, clearance = min distance - radius).

    ``reach``: triangles whose first vertex is farther than this from p are
    skipped (a bound: longest edge + radius + margin).
    """
    count = 0
    best = np.inf
    bary = np.zeros(3)
    reach2 = reach * reach
    for t in range(tri.shape[0]):
        a = q[tri[t, 0]]
        dx, dy, dz = p[0] - a[0], p[1] - a[1], p[2] - a[2]
        if dx * dx + dy * dy + dz * dz > reach2:
            continue
        b = q[tri[t, 1]]
        c = q[tri[t, 2]]
        _closest_point(p, a, b, c, bary)
        cx = bary[0] * a[0] + bary[1] * b[0] + bary[2] * c[0]
        cy = bary[0] * a[1] + bary[1] * b[1] + bary[2] * c[1]
        cz = bary[0] * a[2] + bary[1] * b[2] + bary[2] * c[2]
        ux, uy, uz = p[0] - cx, p[1] - cy, p[2] - cz
        dist = math.sqrt(ux * ux + uy * uy + uz * uz)
        e1x, e1y, e1z = b[0] - a[0], b[1] - a[1], b[2] - a[2]
        e2x, e2y, e2z = c[0] - a[0], c[1] - a[1], c[2] - a[2]
        fx = e1y * e2z - e1z * e2y
        fy = e1z * e2x - e1x * e2z
        fz = e1x * e2y - e1y * e2x
        ln = math.sqrt(fx * fx + fy * fy + fz * fz)
        fx, fy, fz = fx / ln, fy / ln, fz / ln
        # Behind a face whose interior is closest: inside the body, push out along the
        # outward face normal. (At edges and vertices the side is ambiguous: unsigned.)
        interior = bary[0] > 1e-9 and bary[1] > 1e-9 and bary[2] > 1e-9
        behind = interior and (ux * fx + uy * fy + uz * fz) < 0.0
        signed = -dist if behind else dist
        if signed < best:
            best = signed
        if (behind or dist < radius) and count < hit_tri.shape[0]:
            if behind or dist <= 1e-12 * radius:
                nx, ny, nz = fx, fy, fz
            else:
                nx, ny, nz = ux / dist, uy / dist, uz / dist
            pen = radius - signed
            hit_tri[count] = t
            hit_pen[count] = pen
            hit_normal[count, 0] = nx
            hit_normal[count, 1] = ny
            hit_normal[count, 2] = nz
            hit_bary[count, 0] = bary[0]
            hit_bary[count, 1] = bary[1]
            hit_bary[count, 2] = bary[2]
            count += 1
    return count, best - radius


@dataclass
class ContactResult:
    """One contact update.

    Attributes:
        proxy: god-object centre [m], (3,).
        force_n: reaction force on the tool [N], (3,) = k_c (proxy - device).
        in_contact: whether the proxy touches the surface.
        depth_m: |proxy - device| [m], how far the device is inside the proxy.
        triangles: indices of touched triangles.
        nearest_node: surface node nearest the device point.
    """

    proxy: np.ndarray
    force_n: np.ndarray
    in_contact: bool
    depth_m: float
    triangles: np.ndarray
    nearest_node: int


class ToolContact:
    """Sphere tool with a god-object proxy (see module docstring).

    Args:
        model: the body (its triangles).
        radius_m: tool sphere radius [m].
        contact_stiffness_n_per_m: penalty k_p per touched triangle [N/m].
        coupling_stiffness_n_per_m: device-proxy coupling k_c [N/m]: the stiffness
            the haptic bridge renders at 1 kHz (it owns the coupling and announces
            it; see :meth:`set_coupling_stiffness`).
        max_iterations: proxy solver iterations per update.
        max_contacts: cap on touched triangles per update.
    """

    def __init__(self, model: Model, *, radius_m: float = 0.005,
                 contact_stiffness_n_per_m: float = 2000.0,
                 coupling_stiffness_n_per_m: float = 200.0, max_iterations: int = 30,
                 max_contacts: int = 256):
        radius_m = check_real('radius_m', radius_m, lo=0.0, lo_open=True)
        contact_stiffness_n_per_m = check_real('contact_stiffness_n_per_m',
                                               contact_stiffness_n_per_m, lo=0.0, lo_open=True)
        coupling_stiffness_n_per_m = check_real('coupling_stiffness_n_per_m',
                                                coupling_stiffness_n_per_m, lo=0.0, lo_open=True)
        self.model = model
        self.radius = float(radius_m)
        self.k_contact = float(contact_stiffness_n_per_m)
        self.k_coupling = float(coupling_stiffness_n_per_m)
        self.max_iterations = int(max_iterations)
        self.proxy: np.ndarray | None = None
        self.friction = None
        """A :class:`~deformable_sim.friction.CoulombFriction`, or None: frictionless."""
        self._hit_tri = np.zeros(max_contacts, dtype=np.int64)
        self._hit_pen = np.zeros(max_contacts)
        self._hit_normal = np.zeros((max_contacts, 3))
        self._hit_bary = np.zeros((max_contacts, 3))
        edges = model.spring_rest_length
        self._reach_base = 2.0 * float(edges.max())

    def reset(self) -> None:
        """Forget the proxy history (next update starts at the device point)."""
        self.proxy = None
        if self.friction is not None:
            self.friction.reset()

    def set_coupling_stiffness(self, stiffness_n_per_m: float) -> None:
        """Use k_c = ``stiffness_n_per_m`` [N/m] (> 0) from the next update on."""
        self.k_coupling = check_real('coupling_stiffness_n_per_m', stiffness_n_per_m, lo=0.0,
                                     lo_open=True)

    def _query(self, q, p):
        reach = self._reach_base + self.radius + 1e-9
        return _contacts(q, self.model.tri_indices, p, self.radius, reach, self._hit_tri,
                         self._hit_pen, self._hit_normal, self._hit_bary)

    def _solve_proxy(self, q: np.ndarray, device: np.ndarray) -> tuple[np.ndarray, int]:
        p = device.copy() if self.proxy is None else self.proxy.copy()
        count = 0
        for _ in range(self.max_iterations):
            count, clearance = self._query(q, p)
            to_device = device - p
            dist = float(np.linalg.norm(to_device))
            if count == 0:
                if dist < 1e-12:
                    break
                # Conservative advancement: moving by the clearance cannot penetrate.
                reach = max(clearance, 0.0) if np.isfinite(clearance) else dist
                step = min(dist, reach if reach > 1e-6 * self.radius else 0.25 * self.radius)
                p = p + to_device * (step / dist)
                if step >= dist:
                    count, _ = self._query(q, p)
                    if count == 0:
                        break
                continue
            pen = self._hit_pen[:count]
            normal = self._hit_normal[:count]
            grad = -self.k_coupling * to_device - self.k_contact * (pen[:, None] * normal).sum(0)
            hess = self.k_coupling * np.eye(3) + self.k_contact * normal.T @ normal
            step = -np.linalg.solve(hess, grad)
            size = float(np.linalg.norm(step))
            limit = 0.5 * self.radius
            if size > limit:
                step *= limit / size
            p = p + step
            if size < 1e-6 * self.radius:
                break
        count, _ = self._query(q, p)
        return p, count

    def update(self, device_point, q: np.ndarray, control: Control) -> ContactResult:
        """Move the proxy towards the device point and set the contact springs.

        Args:
            device_point: tool centre as the device holds it, scene frame [m], (3,).
            q: current body positions [m], (N, 3).
            control: receives the attachment springs (replaced every update).

        Returns:
            The contact result (proxy, reaction force, ...).
        """
        d = check_vector('device_point', device_point, (3,))
        previous = self.proxy
        p, count = self._solve_proxy(q, d)
        if self.friction is not None and count and previous is not None:
            held = self.friction.constrain(p, previous, d, self.k_coupling)   # friction.py
            held_count, _ = self._query(q, held)
            if held_count:     # a held proxy that left the surface slips to the free one
                p, count = held, held_count
            else:
                self.friction.sticking = False
        self.proxy = p
        nearest = int(np.argmin(np.sum((q - d) ** 2, axis=1)))
        if count == 0:
            control.clear_attachments()
            return ContactResult(p.copy(), np.zeros(3), False, float(np.linalg.norm(p - d)),
                                 np.zeros(0, dtype=np.int64), nearest)
        tri = self.model.tri_indices[self._hit_tri[:count]]              # (C, 3)
        weight = self.k_contact * self._hit_bary[:count]                 # (C, 3)
        push = -(self._hit_pen[:count, None] * self._hit_normal[:count])  # (C, 3) into the body
        nodes = tri.reshape(-1)
        k_all = weight.reshape(-1)
        disp_all = np.repeat(push, 3, axis=0) * k_all[:, None]
        uniq, inv = np.unique(nodes, return_inverse=True)
        k_node = np.bincount(inv, weights=k_all)
        disp = np.stack([np.bincount(inv, weights=disp_all[:, c]) for c in range(3)], axis=1)
        keep = k_node > 0
        uniq, k_node, disp = uniq[keep], k_node[keep], disp[keep]
        targets = q[uniq] + disp / k_node[:, None]
        control.set_attachments(uniq, targets, k_node)
        force = self.k_coupling * (p - d)
        return ContactResult(p.copy(), force, True, float(np.linalg.norm(p - d)),
                             self._hit_tri[:count].copy(), nearest)
