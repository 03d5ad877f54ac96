"""Tool contact: a sphere tool with a god-object proxy on the deforming surface.

The device drives a *device point* d (the tool centre as the user holds it).
The *proxy* p is a sphere of radius r that may not sink into the surface:
each update finds p minimising

    1/2 k_c |p - d|^2 + sum_c 1/2 k_p pen_c(p)^2,   pen_c = r - |p - x_c|

(k_c: virtual coupling between device and proxy, k_p: contact penalty), where
the contacts c are the local minima x_c of the distance from p to the surface
closer than r: a triangle's interior point, or an edge or vertex that no
triangle around it comes closer than. A tip or an edge shared by many
triangles is one contact (not one per triangle), and the normal
(p - x_c) / |p - x_c| turns continuously around it, so pressing a sharp tip
neither multiplies the stiffness nor jumps. Inside or outside is decided by
the closest feature's angle-weighted pseudonormal, and only near the surface
(:func:`_contacts`): a folded patch or the far side of a thin part never
pulls the proxy through. The proxy moves by conservative advancement while it
is clear of the surface and by damped Newton steps once it touches; its
centre never moves farther than its distance to the surface, so it never
tunnels into or through a thin part. The history (starting from the last
proxy) is what makes it a god-object: a device pushed deep inside keeps the
proxy on the side it entered from.

The body feels the contact through attachment springs (Control.attach_*):
every vertex of a touched feature gets a zero-rest-length spring of stiffness
k_p b (b: barycentric weight of the contact point) towards its position pushed
out of the proxy. The integrators treat these implicitly, so a stiff contact
is stable at the simulator's dt. The reaction force on the tool, which the
haptic device renders, is k_c (p - d): equal and opposite to the force the
proxy puts on the surface. ``python -m benchmarks contact_tip`` presses tips.
"""
from __future__ import annotations

from dataclasses import dataclass
import math

import numba as nb
import numpy as np

from deformable_haptics_common.validation import check_real, check_vector

from .model import Control, Model

__all__ = ['ToolContact', 'ContactResult', 'nearest_node']


@nb.njit(cache=True, nogil=True)
def _closest_feature(p, a, b, c, out):
    """Closest point on triangle abc to p (Ericson, Real-Time Collision Detection 5.1.5).

    Writes the barycentric weights (wa, wb, wc) to out[0:3] and returns the feature
    the point lies on: 0 the interior, 1 + k vertex k, 4 + k edge k (edge k joins
    vertices k and k + 1 mod 3).
    """
    return _closest_feature_xyz(p[0], p[1], p[2], a[0], a[1], a[2], b[0], b[1], b[2],
                                c[0], c[1], c[2], out)


@nb.njit(cache=True, nogil=True, inline='always')
def _closest_feature_xyz(px, py, pz, ax, ay, az, bx, by, bz, cx, cy, cz, out):
    """:func:`_closest_feature` on coordinates: p = (px, py, pz), a, b, c likewise.

    The contact query's loop calls this one: a row view q[i] in a compiled loop costs
    a reference count each (measured: 61 against 11 us for a query of the 4,384-
    triangle liver that reaches no triangle).
    """
    abx, aby, abz = bx - ax, by - ay, bz - az
    acx, acy, acz = cx - ax, cy - ay, cz - az
    apx, apy, apz = px - ax, py - ay, pz - az
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    if d1 <= 0.0 and d2 <= 0.0:
        out[0], out[1], out[2] = 1.0, 0.0, 0.0
        return 1
    bpx, bpy, bpz = px - bx, py - by, pz - bz
    d3 = abx * bpx + aby * bpy + abz * bpz
    d4 = acx * bpx + acy * bpy + acz * bpz
    if d3 >= 0.0 and d4 <= d3:
        out[0], out[1], out[2] = 0.0, 1.0, 0.0
        return 2
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        v = d1 / (d1 - d3)
        out[0], out[1], out[2] = 1.0 - v, v, 0.0
        return 4
    cpx, cpy, cpz = px - cx, py - cy, pz - cz
    d5 = abx * cpx + aby * cpy + abz * cpz
    d6 = acx * cpx + acy * cpy + acz * cpz
    if d6 >= 0.0 and d5 <= d6:
        out[0], out[1], out[2] = 0.0, 0.0, 1.0
        return 3
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        w = d2 / (d2 - d6)
        out[0], out[1], out[2] = 1.0 - w, 0.0, w
        return 6
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        out[0], out[1], out[2] = 0.0, 1.0 - w, w
        return 5
    denom = 1.0 / (va + vb + vc)
    v = vb * denom
    w = vc * denom
    out[0], out[1], out[2] = 1.0 - v - w, v, w
    return 0


@nb.njit(cache=True, nogil=True)
def _closest_point(p, a, b, c, out):
    """Closest point on triangle abc to p: its barycentric weights in out[0:3]."""
    _closest_feature(p, a, b, c, out)


@nb.njit(cache=True, nogil=True, inline='always')
def _face_normal(q, tri, t):
    """Unit outward normal of triangle t, a tuple (zero if the triangle is degenerate)."""
    a, b, c = tri[t, 0], tri[t, 1], tri[t, 2]
    e1x, e1y, e1z = q[b, 0] - q[a, 0], q[b, 1] - q[a, 1], q[b, 2] - q[a, 2]
    e2x, e2y, e2z = q[c, 0] - q[a, 0], q[c, 1] - q[a, 1], q[c, 2] - q[a, 2]
    fx = e1y * e2z - e1z * e2y
    fy = e1z * e2x - e1x * e2z
    fz = e1x * e2y - e1y * e2x
    ln = math.sqrt(fx * fx + fy * fy + fz * fz)
    if ln == 0.0:
        return 0.0, 0.0, 0.0
    return fx / ln, fy / ln, fz / ln


@nb.njit(cache=True, nogil=True)
def _pseudonormal(q, tri, nbr, vt_ptr, vt_idx, t, feature, out):
    """Angle-weighted pseudonormal of triangle t's feature (Baerentzen and Aanaes 2005).

    The face normal for the interior, the sum of the two face normals for an edge,
    the sum of the face normals weighted by their angle at the vertex for a vertex:
    the sign of (p - c) . N at the closest point c tells inside from outside on a
    closed surface, also at edges and vertices.
    """
    if feature == 0:
        out[0], out[1], out[2] = _face_normal(q, tri, t)
        return
    if feature >= 4:
        out[0], out[1], out[2] = _face_normal(q, tri, t)
        other = nbr[t, feature - 4]
        if other >= 0:
            fx, fy, fz = _face_normal(q, tri, other)
            out[0] += fx
            out[1] += fy
            out[2] += fz
    else:
        v = tri[t, feature - 1]
        out[0], out[1], out[2] = 0.0, 0.0, 0.0
        for j in range(vt_ptr[v], vt_ptr[v + 1]):
            s = vt_idx[j]
            k = 0
            while tri[s, k] != v:
                k += 1
            i1, i2 = tri[s, (k + 1) % 3], tri[s, (k + 2) % 3]
            ux, uy, uz = q[i1, 0] - q[v, 0], q[i1, 1] - q[v, 1], q[i1, 2] - q[v, 2]
            wx, wy, wz = q[i2, 0] - q[v, 0], q[i2, 1] - q[v, 1], q[i2, 2] - q[v, 2]
            lu = math.sqrt(ux * ux + uy * uy + uz * uz)
            lw = math.sqrt(wx * wx + wy * wy + wz * wz)
            if lu == 0.0 or lw == 0.0:
                continue
            cosine = (ux * wx + uy * wy + uz * wz) / (lu * lw)
            angle = math.acos(min(1.0, max(-1.0, cosine)))
            fx, fy, fz = _face_normal(q, tri, s)
            out[0] += angle * fx
            out[1] += angle * fy
            out[2] += angle * fz
    ln = math.sqrt(out[0] * out[0] + out[1] * out[1] + out[2] * out[2])
    if ln > 0.0:
        out[0] /= ln
        out[1] /= ln
        out[2] /= ln


@nb.njit(cache=True, nogil=True, inline='always')
def _rank(feature):
    return 0 if feature == 0 else (1 if feature >= 4 else 2)


@nb.njit(cache=True, nogil=True, inline='always')
def _beats(s, t, feature_t, dist_t, tol, stamp, query, slot, cand_dist, cand_feature):
    """Whether candidate s offers a point at least as close as t's (on t's feature)."""
    if s < 0 or s == t or stamp[s] != query:
        return False
    j = slot[s]
    ds = cand_dist[j]
    if ds < dist_t - tol:
        return True
    if ds > dist_t + tol:
        return False
    rs, rt = _rank(cand_feature[j]), _rank(feature_t)
    return rs < rt or (rs == rt and s < t)


@nb.njit(cache=True, nogil=True)
def _contacts(q, tri, nbr, vt_ptr, vt_idx, scan, scan_count, p, radius, reach, inside_band,
              stamp, slot, query, cand_tri, cand_dist, cand_bary, cand_feature, hit_tri,
              hit_pen, hit_normal, hit_bary):
    """The proxy's contacts: one per local minimum of the distance to the surface.

    Returns (count, clearance = signed distance of p to the surface - radius).

    Every triangle of scan[:scan_count] (ascending; all of them, or those that can be
    within ``reach`` of p: :func:`_near_triangles`) within ``reach`` of p (a bound: its
    first vertex farther than this is skipped) gives its closest point and the feature
    that point lies on.
    The distance from p to the surface, restricted to the triangles within the
    radius, has a local minimum at a triangle's interior point, and at an edge or
    a vertex only if no triangle around that feature comes closer; each minimum
    is one contact, counted once (the triangles sharing an edge or a vertex
    report it once between them). So a tip or an edge touched by many triangles
    pushes as one contact, not once per triangle, and the contact normal
    (p - c) / |p - c| turns continuously around edges and tips.

    Inside or outside comes from the closest feature's pseudonormal, never from
    a far triangle's plane, and only within ``inside_band`` [m] of the surface: a
    proxy centre that was outside can only be inside if the surface swept across
    it, so it is near the surface; farther away a negative sign is a folded or
    inverted patch of the deformed surface, not the inside (the contact normals
    (p - c) / |p - c| do not depend on the triangles' orientation). When p is
    inside, there is one contact, at the closest point, pushing out along the
    pseudonormal by radius + distance.
    """
    bary = np.zeros(3)
    normal = np.zeros(3)
    reach2 = reach * reach
    nc = 0
    best = np.inf
    best_t, best_feature = -1, 0
    bcx, bcy, bcz = 0.0, 0.0, 0.0
    px, py, pz = p[0], p[1], p[2]
    for n in range(scan_count):
        t = scan[n]
        ia, ib, ic = tri[t, 0], tri[t, 1], tri[t, 2]
        ax, ay, az = q[ia, 0], q[ia, 1], q[ia, 2]
        dx, dy, dz = px - ax, py - ay, pz - az
        if dx * dx + dy * dy + dz * dz > reach2:
            continue
        bx, by, bz = q[ib, 0], q[ib, 1], q[ib, 2]
        cx_, cy_, cz_ = q[ic, 0], q[ic, 1], q[ic, 2]
        feature = _closest_feature_xyz(px, py, pz, ax, ay, az, bx, by, bz, cx_, cy_, cz_,
                                       bary)
        cx = bary[0] * ax + bary[1] * bx + bary[2] * cx_
        cy = bary[0] * ay + bary[1] * by + bary[2] * cy_
        cz = bary[0] * az + bary[1] * bz + bary[2] * cz_
        ux, uy, uz = px - cx, py - cy, pz - cz
        dist = math.sqrt(ux * ux + uy * uy + uz * uz)
        if dist < best:
            best, best_t, best_feature = dist, t, feature
            bcx, bcy, bcz = cx, cy, cz
            for k in range(3):
                hit_bary[0, k] = bary[k]
        if dist < radius:
            cand_tri[nc] = t
            cand_dist[nc] = dist
            cand_feature[nc] = feature
            for k in range(3):
                cand_bary[nc, k] = bary[k]
            stamp[t] = query
            slot[t] = nc
            nc += 1
    if best_t < 0:
        return 0, np.inf
    _pseudonormal(q, tri, nbr, vt_ptr, vt_idx, best_t, best_feature, normal)
    side = (p[0] - bcx) * normal[0] + (p[1] - bcy) * normal[1] + (p[2] - bcz) * normal[2]
    if side < 0.0 and best < inside_band:
        # The proxy centre is inside: one contact, out along the pseudonormal.
        hit_tri[0] = best_t
        hit_pen[0] = radius + best
        for k in range(3):
            hit_normal[0, k] = normal[k]
        return 1, -best - radius
    tol = 1e-9 * radius
    count = 0
    for i in range(nc):
        t = cand_tri[i]
        feature = cand_feature[i]
        dist = cand_dist[i]
        if feature >= 4:
            if _beats(nbr[t, feature - 4], t, feature, dist, tol, stamp, query, slot,
                      cand_dist, cand_feature):
                continue
        elif feature >= 1:
            v = tri[t, feature - 1]
            beaten = False
            for j in range(vt_ptr[v], vt_ptr[v + 1]):
                if _beats(vt_idx[j], t, feature, dist, tol, stamp, query, slot, cand_dist,
                          cand_feature):
                    beaten = True
                    break
            if beaten:
                continue
        if count >= hit_tri.shape[0]:
            break
        if dist > 1e-9 * radius:
            ia, ib, ic = tri[t, 0], tri[t, 1], tri[t, 2]
            for k in range(3):
                ck = cand_bary[i, 0] * q[ia, k] + cand_bary[i, 1] * q[ib, k] \
                    + cand_bary[i, 2] * q[ic, k]
                hit_normal[count, k] = (p[k] - ck) / dist
        else:
            _pseudonormal(q, tri, nbr, vt_ptr, vt_idx, t, feature, normal)
            for k in range(3):
                hit_normal[count, k] = normal[k]
        hit_tri[count] = t
        hit_pen[count] = radius - dist
        for k in range(3):
            hit_bary[count, k] = cand_bary[i, k]
        count += 1
    return count, best - radius


@nb.njit(cache=True, nogil=True)
def _scan_query(q, tri, nbr, vt_ptr, vt_idx, every, near, near_count, near_centre, near_reach,
                p, radius, reach, inside_band, stamp, slot, query, cand_tri, cand_dist,
                cand_bary, cand_feature, hit_tri, hit_pen, hit_normal, hit_bary):
    """:func:`_contacts` of p over near[:near_count] when every triangle p can reach is in
    it (|p - near_centre| + reach <= near_reach; near_reach < 0: no list), else over all.
    """
    scan, scan_count = every, every.size
    if near_reach >= 0.0:
        dx, dy, dz = p[0] - near_centre[0], p[1] - near_centre[1], p[2] - near_centre[2]
        if math.sqrt(dx * dx + dy * dy + dz * dz) + reach <= near_reach:
            scan, scan_count = near, near_count
    return _contacts(q, tri, nbr, vt_ptr, vt_idx, scan, scan_count, p, radius, reach,
                     inside_band, stamp, slot, query, cand_tri, cand_dist, cand_bary,
                     cand_feature, hit_tri, hit_pen, hit_normal, hit_bary)


@nb.njit(cache=True, nogil=True, inline='always')
def _proxy_newton_step(tx, ty, tz, count, hit_pen, hit_normal, k_coupling, k_contact):
    """The proxy's Newton step on E = k_c |d - p|^2 / 2 + k_p sum pen^2 / 2, d - p =
    (tx, ty, tz): -H^-1 g with g = -k_c (d - p) - k_p sum pen n and the SPD
    H = k_c I + k_p sum n n^T, by a 3 x 3 Cholesky. Returns the step (3-tuple) [m].
    """
    g0, g1, g2 = -k_coupling * tx, -k_coupling * ty, -k_coupling * tz
    a00 = a11 = a22 = k_coupling
    a01 = a02 = a12 = 0.0
    for c in range(count):
        n0, n1, n2 = hit_normal[c, 0], hit_normal[c, 1], hit_normal[c, 2]
        w = k_contact * hit_pen[c]
        g0 -= w * n0
        g1 -= w * n1
        g2 -= w * n2
        a00 += k_contact * n0 * n0
        a11 += k_contact * n1 * n1
        a22 += k_contact * n2 * n2
        a01 += k_contact * n0 * n1
        a02 += k_contact * n0 * n2
        a12 += k_contact * n1 * n2
    l00 = math.sqrt(a00)
    l10 = a01 / l00
    l20 = a02 / l00
    l11 = math.sqrt(a11 - l10 * l10)
    l21 = (a12 - l20 * l10) / l11
    l22 = math.sqrt(a22 - l20 * l20 - l21 * l21)
    y0 = -g0 / l00
    y1 = (-g1 - l10 * y0) / l11
    y2 = (-g2 - l20 * y0 - l21 * y1) / l22
    s2 = y2 / l22
    s1 = (y1 - l21 * s2) / l11
    return (y0 - l10 * s1 - l20 * s2) / l00, s1, s2


@nb.njit(cache=True, nogil=True)
def _proxy_solve(q, tri, nbr, vt_ptr, vt_idx, every, near, near_count, near_centre, near_reach,
                 device, p, radius, reach, inside_band, k_coupling, k_contact, max_iterations,
                 stamp, slot, query, cand_tri, cand_dist, cand_bary, cand_feature, hit_tri,
                 hit_pen, hit_normal, hit_bary):
    """The god-object proxy from p (3,) towards the device point (3,), in place: p ends
    at the proxy, the hit buffers hold its contacts. Returns (count, the last query id).

    Free, the centre advances conservatively (a step no longer than its clearance + r / 4
    cannot take it through the surface); touching, Newton steps on the coupling and the
    contacts' penalties, each at most r / 2 and 0.9 of the distance to the surface.
    """
    query += 1
    count, clearance = _scan_query(q, tri, nbr, vt_ptr, vt_idx, every, near, near_count,
                                   near_centre, near_reach, p, radius, reach, inside_band,
                                   stamp, slot, query, cand_tri, cand_dist, cand_bary,
                                   cand_feature, hit_tri, hit_pen, hit_normal, hit_bary)
    for _ in range(max_iterations):
        tx, ty, tz = device[0] - p[0], device[1] - p[1], device[2] - p[2]
        dist = math.sqrt(tx * tx + ty * ty + tz * tz)
        free = count == 0
        if free:
            if dist < 1e-12:
                break
            # Conservative advancement: the centre is clearance + r from the surface, so
            # a step shorter than that cannot take it through (a grazing approach that
            # only stepped by the clearance would stall short of the surface); the
            # sphere's overlap it may leave is what the Newton steps resolve.
            advance = max(clearance, 0.0) + 0.25 * radius if math.isfinite(clearance) \
                else dist
            reaches = advance >= dist
            f = min(dist, advance) / dist
            s0, s1, s2 = tx * f, ty * f, tz * f
            size = 0.0
        else:
            s0, s1, s2 = _proxy_newton_step(tx, ty, tz, count, hit_pen, hit_normal,
                                            k_coupling, k_contact)
            size = math.sqrt(s0 * s0 + s1 * s1 + s2 * s2)
            # An outside centre moves less than its distance to the surface (clearance +
            # r), so it never crosses the surface: the proxy cannot tunnel into, or
            # through, a thin part or a tip, whatever the normals say.
            limit = 0.5 * radius
            if clearance >= -radius:
                limit = min(limit, 0.9 * (clearance + radius))
            if size > limit:
                f = limit / size
                s0, s1, s2 = s0 * f, s1 * f, s2 * f
            reaches = False
        p[0] += s0
        p[1] += s1
        p[2] += s2
        query += 1
        count, clearance = _scan_query(q, tri, nbr, vt_ptr, vt_idx, every, near, near_count,
                                       near_centre, near_reach, p, radius, reach,
                                       inside_band, stamp, slot, query, cand_tri, cand_dist,
                                       cand_bary, cand_feature, hit_tri, hit_pen, hit_normal,
                                       hit_bary)
        if (free and reaches and count == 0) or (not free and size < 1e-6 * radius):
            break
    return count, query


@nb.njit(cache=True, nogil=True)
def _near_triangles(q, tri, centre, reach, out):
    """out[:count] <- the triangles (ascending) whose first vertex is within ``reach`` [m]
    of centre (3,) on positions q (N, 3); returns count. A query at p scans these instead
    of all triangles while |p - centre| + its own reach <= ``reach``: it skips a triangle
    only when the first vertex is farther than its reach, so its hits are the same.
    """
    r2 = reach * reach
    cx, cy, cz = centre[0], centre[1], centre[2]
    count = 0
    for t in range(tri.shape[0]):
        i = tri[t, 0]
        dx, dy, dz = q[i, 0] - cx, q[i, 1] - cy, q[i, 2] - cz
        if dx * dx + dy * dy + dz * dz <= r2:
            out[count] = t
            count += 1
    return count


@nb.njit(cache=True, nogil=True)
def nearest_node(q, point):
    """The index of the node of q [m] (N, 3) nearest to point [m] (3,), the first of
    equals (numpy's argmin of the squared distances), without the (N, 3) temporaries:
    0.006 against 0.094 ms on 2,194 nodes, 0.11 against 1.76 ms on 40,962 (random
    points, 2026-12-17, this machine).
    """
    px, py, pz = point[0], point[1], point[2]
    best, node = np.inf, 0
    for i in range(q.shape[0]):
        dx, dy, dz = q[i, 0] - px, q[i, 1] - py, q[i, 2] - pz
        d = dx * dx + dy * dy + dz * dz
        if d < best:
            best, node = d, i
    return node


def _adjacency(tri: np.ndarray, node_count: int):
    """Edge neighbours (F, 3) (-1: none) and the triangles around each vertex (CSR).

    ``neighbour[t, k]`` shares edge k of t (vertices k, k + 1 mod 3); ``vt_idx[vt_ptr[v]:
    vt_ptr[v + 1]]`` are the triangles that contain vertex v.
    """
    fc = tri.shape[0]
    a = tri.reshape(-1)
    b = np.roll(tri, -1, axis=1).reshape(-1)
    owner = np.repeat(np.arange(fc), 3)
    key = a * node_count + b                       # directed edge a -> b of triangle owner
    order = np.argsort(key)
    twin = np.searchsorted(key[order], b * node_count + a)   # the reverse edge b -> a
    twin = np.minimum(twin, key.size - 1)
    found = key[order][twin] == b * node_count + a
    neighbour = np.where(found, owner[order][twin], -1).reshape(fc, 3).astype(np.int64)
    vt_ptr = np.zeros(node_count + 1, dtype=np.int64)
    np.cumsum(np.bincount(a, minlength=node_count), out=vt_ptr[1:])
    vt_idx = owner[np.argsort(a, kind='stable')].astype(np.int64)
    return np.ascontiguousarray(neighbour), vt_ptr, np.ascontiguousarray(vt_idx)


@dataclass
class ContactResult:
    """One contact update.

    Attributes:
        proxy: god-object centre [m], (3,).
        force_n: reaction force on the tool [N], (3,) = k_c (proxy - device).
        in_contact: whether the proxy touches the surface.
        depth_m: |proxy - device| [m], how far the device is inside the proxy.
        triangles: the triangle of each contact (one per touched feature).
        nearest_node: surface node nearest the device point.
    """

    proxy: np.ndarray
    force_n: np.ndarray
    in_contact: bool
    depth_m: float
    triangles: np.ndarray
    nearest_node: int


def _follow_across_normal(targets, push, velocity, dt: float) -> None:
    """Move each target across its push direction by ``dt`` times the velocity across it.

    targets [m] (A, 3), changed in place; push: each node's summed push into the body
    (A, 3), whose direction is the node's contact normal; velocity [m/s] (A, 3); dt [s].
    With the target moved by the node's predicted motion across the normal, the
    spring's force on the node at the end of the step (x = q + dt v) is along the
    normal: ``k (target - x) = k (push - dt (v . u) u)``, u the unit push.
    """
    size = np.sqrt(np.einsum('ij,ij->i', push, push))
    unit = push / np.where(size > 0.0, size, 1.0)[:, None]
    across = velocity - np.einsum('ij,ij->i', velocity, unit)[:, None] * unit
    targets += dt * across


CONTACT_MARGIN_OF_RADIUS = 0.1
"""The point contacts' margin (:attr:`ToolContact.contact_margin_m`) in tool radii: 0.5 mm
for the 5 mm default tool, the surface's travel in a 300 Hz step at 0.15 m/s."""


class ToolContact:
    """Sphere tool with a god-object proxy (see module docstring).

    Args:
        model: the body (its triangles).
        radius_m: tool sphere radius [m].
        contact_stiffness_n_per_m: penalty k_p per contact (touched feature) [N/m].
        coupling_stiffness_n_per_m: device-proxy coupling k_c [N/m]: the stiffness
            the haptic bridge renders at 1 kHz (it owns the coupling and announces
            it; see :meth:`set_coupling_stiffness`).
        max_iterations: proxy solver iterations per update.
        max_contacts: cap on contacts per update.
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
        self.contact_margin_m = CONTACT_MARGIN_OF_RADIUS * self.radius
        """Point contacts (``update(..., point_contacts=True)``) are set on the surface
        within this of the tool [m], not only where it overlaps: one-sided, they push
        once the step brings them in, so a surface that rises into the tool within a step
        meets it (a contact set from overlaps alone is lost whenever the tool leaves
        faster than its depth F / k_p per step, and the body is free for that step)."""
        self.proxy: np.ndarray | None = None
        self.friction = None
        """A :class:`~deformable_sim.friction.CoulombFriction`, or None: frictionless."""
        self._hit_tri = np.zeros(max_contacts, dtype=np.int64)
        self._hit_pen = np.zeros(max_contacts)
        self._hit_normal = np.zeros((max_contacts, 3))
        self._hit_bary = np.zeros((max_contacts, 3))
        edges = model.spring_rest_length
        self._reach_base = 2.0 * float(edges.max())
        tri = model.tri_indices
        self._neighbour, self._vt_ptr, self._vt_idx = _adjacency(tri, model.particle_count)
        fc = tri.shape[0]
        self._stamp = np.full(fc, -1, dtype=np.int64)
        self._slot = np.zeros(fc, dtype=np.int64)
        self._cand_tri = np.zeros(fc, dtype=np.int64)
        self._cand_dist = np.zeros(fc)
        self._cand_bary = np.zeros((fc, 3))
        self._cand_feature = np.zeros(fc, dtype=np.int64)
        self._all = np.arange(fc, dtype=np.int64)
        self._near = np.zeros(fc, dtype=np.int64)
        self._near_count = 0
        self._near_centre = np.zeros(3)
        self._near_reach = -1.0
        """An update's queries scan self._near[:self._near_count], the triangles within
        self._near_reach of self._near_centre (:meth:`_scan_near`); -1: none, all."""
        self._queries = 0
        self._inside_band = np.inf

    def reset(self) -> None:
        """Forget the proxy history (next update starts at the device point)."""
        self.proxy = None
        if self.friction is not None:
            self.friction.reset()

    def set_coupling_stiffness(self, stiffness_n_per_m: float) -> None:
        """Use k_c = ``stiffness_n_per_m`` [N/m] (> 0) from the next update on."""
        self.k_coupling = check_real('coupling_stiffness_n_per_m', stiffness_n_per_m, lo=0.0,
                                     lo_open=True)

    def vertex_normal(self, q: np.ndarray, node: int) -> np.ndarray:
        """The surface's outward normal at ``node`` on positions q [m] (N, 3): the angle-
        weighted pseudonormal of its triangles (the one the contact query uses), (3,).
        """
        tri = self.model.tri_indices
        t = int(self._vt_idx[self._vt_ptr[node]])
        out = np.zeros(3)
        _pseudonormal(q, tri, self._neighbour, self._vt_ptr, self._vt_idx, t,
                      1 + int(np.flatnonzero(tri[t] == node)[0]), out)
        return out

    def _query(self, q, p, margin: float = 0.0):
        """(contacts, clearance [m]) of a proxy at p (3,) on positions q (N, 3); with
        ``margin`` [m], of a tool that much larger (the hits' depths include it).
        """
        radius = self.radius + margin
        self._queries += 1
        return _scan_query(q, self.model.tri_indices, self._neighbour, self._vt_ptr,
                           self._vt_idx, self._all, self._near, self._near_count,
                           self._near_centre, self._near_reach, p, radius,
                           self._reach_base + radius + 1e-9, self._inside_band, self._stamp,
                           self._slot, self._queries, self._cand_tri, self._cand_dist,
                           self._cand_bary, self._cand_feature, self._hit_tri,
                           self._hit_pen, self._hit_normal, self._hit_bary)

    def _solve_proxy(self, q: np.ndarray, device: np.ndarray) -> tuple[np.ndarray, int]:
        fresh = self.proxy is None
        p = device.copy() if fresh else self.proxy.copy()
        # A proxy that starts at the device may start inside; one that was outside
        # can only be inside within a sweep of the surface (see _contacts).
        self._inside_band = np.inf if fresh else 0.25 * self.radius
        count, self._queries = _proxy_solve(
            q, self.model.tri_indices, self._neighbour, self._vt_ptr, self._vt_idx, self._all,
            self._near, self._near_count, self._near_centre, self._near_reach, device, p,
            self.radius, self._reach_base + self.radius + 1e-9, self._inside_band,
            self.k_coupling, self.k_contact, self.max_iterations, self._stamp, self._slot,
            self._queries, self._cand_tri, self._cand_dist, self._cand_bary,
            self._cand_feature, self._hit_tri, self._hit_pen, self._hit_normal, self._hit_bary)
        return p, count

    def _set_point_contacts(self, q, device, proxy, control: Control) -> bool:
        """The update's contacts as point contacts of ``control`` (see :meth:`update`):
        every contact of the proxy within ``radius + contact_margin_m`` of the surface,
        each one-sided (it pushes once the step brings its point into the tool). Returns
        whether there is one.
        """
        margin = self.contact_margin_m
        count, _ = self._query(q, proxy, margin)
        if count == 0:
            control.clear_attachments()
            return False
        tri = self.model.tri_indices[self._hit_tri[:count]]              # (C, 3)
        bary = self._hit_bary[:count]
        normal = self._hit_normal[:count]
        depth = self._hit_pen[:count] - margin        # < 0: not touching at the start
        pen = np.maximum(depth, 0.0)
        point = np.einsum('ck,ckd->cd', bary, q[tri])
        target = point - depth[:, None] * normal   # the tool's surface point, into the body
        # The body's force at q is k_c (device - proxy); the penalty gives -k_p pen n of it.
        rest = self.k_coupling * (device - proxy) + self.k_contact * (pen @ normal)
        total = float(pen.sum())
        share = pen / total if total > 0.0 else np.full(count, 1.0 / count)
        sticking = self.friction is not None and self.friction.sticking
        control.clear_attachments()
        control.set_contacts(tri, bary, normal, self.k_contact, target,
                             share[:, None] * rest[None, :],
                             tangential_stiffness=self.k_contact if sticking else 0.0)
        # Those within the margin only count once a step brings them in.
        control.contact_active_stiffness[depth <= 0.0] = 0.0
        control.contact_active_tangential_stiffness[depth <= 0.0] = 0.0
        return True

    def update(self, device_point, q: np.ndarray, control: Control,
               qd: np.ndarray | None = None, dt: float = 0.0, *,
               point_contacts: bool = False) -> ContactResult:
        """Move the proxy towards the device point and set the contact springs.

        Args:
            device_point: tool centre as the device holds it, scene frame [m], (3,).
            q: current body positions [m], (N, 3).
            control: receives the attachment springs (replaced every update).
            qd: current body velocities [m/s], (N, 3), with ``dt`` > 0: each target
                moves across its contact normal by the node's predicted motion over the
                coming step (``dt`` times its velocity across the normal), so a node
                sliding steadily under a frictionless tool is not held back. None (or
                ``dt`` 0): targets fixed for the step, which also hold each touched node
                back across the normal, like a damper of about ``k_p b dt`` per node
                (:class:`~deformable_sim.scene.ContactSprings` compares the two).
            dt: the coming step [s] (with ``qd``).
            point_contacts: instead of springs, give the body each contact itself
                (:meth:`Control.set_contacts`): its penalty k_p pen(x) n on the touched
                triangle at the configuration the step solves for, stiff only along the
                normal (rank one, k_p b b^T (x) n n^T) while the tool slides, also
                across it (k_p b b^T (x) I: the contact point held where it is) while
                friction sticks; plus a force fixed for the step (the hold) that makes
                the body's total force at ``q`` equal the coupling's k_c (device -
                proxy): friction's force across the normal, and whatever of the proxy's
                pull the penalty does not carry.

        Returns:
            The contact result (proxy, reaction force, ...).
        """
        d = check_vector('device_point', device_point, (3,))
        self._scan_near(q, d)
        try:
            return self._update(d, q, control, qd, dt, point_contacts)
        finally:
            self._near_reach = -1.0            # q may change before the next update

    def _scan_near(self, q: np.ndarray, device: np.ndarray) -> None:
        """The update's triangles to scan (:func:`_near_triangles`): those a query can
        reach while its point stays within |device - start| + 2 radius of the proxy's
        start (the last proxy, or the device); a query farther out scans all of them.
        """
        start = device if self.proxy is None else self.proxy
        travel = float(np.linalg.norm(device - start))
        if not math.isfinite(travel):
            return                             # a non-finite proxy: the full scans say so
        reach = self._reach_base + self.radius + self.contact_margin_m + 1e-9
        self._near_centre[:] = start
        self._near_reach = reach + travel + 2.0 * self.radius
        self._near_count = _near_triangles(q, self.model.tri_indices, self._near_centre,
                                           self._near_reach, self._near)

    def _update(self, d, q, control, qd, dt, point_contacts) -> ContactResult:
        """:meth:`update` once the device point d is checked and the scan list is set."""
        previous = self.proxy
        p, count = self._solve_proxy(q, d)
        if self.friction is not None and count and previous is not None:
            held = self.friction.constrain(p, previous, d, self.k_coupling)   # friction.py
            held_count, _ = self._query(q, held)
            if held_count:     # a held proxy that left the surface slips to the free one
                p, count = held, held_count
            else:
                self.friction.sticking = False
                count, _ = self._query(q, p)       # the hit buffers for the free proxy
        self.proxy = p
        nearest = int(nearest_node(q, d))
        if point_contacts:
            # The proxy's own hits; the body's contacts include those within the margin.
            touched = self._hit_tri[:count].copy()
            self._set_point_contacts(q, d, p, control)
            force = self.k_coupling * (p - d) if count else np.zeros(3)
            return ContactResult(p.copy(), force, count > 0,
                                 float(np.linalg.norm(p - d)), touched, nearest)
        if count == 0:
            control.clear_attachments()
            return ContactResult(p.copy(), np.zeros(3), False, float(np.linalg.norm(p - d)),
                                 np.zeros(0, dtype=np.int64), nearest)
        tri = self.model.tri_indices[self._hit_tri[:count]]              # (C, 3)
        force = self.k_coupling * (p - d)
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
        if qd is not None and dt > 0.0:
            _follow_across_normal(targets, disp, qd[uniq], dt)
        control.set_attachments(uniq, targets, k_node)
        return ContactResult(p.copy(), force, True, float(np.linalg.norm(p - d)),
                             self._hit_tri[:count].copy(), nearest)
