"""Per-triangle centres for surfaces that are not star-shaped (beyond the paper).

Eq. 1-3 use the tetrahedron each triangle spans with one object centre c.
When the surface is not star-shaped around c (organs, scans, the cow), some
of those tetrahedra are inverted and the estimates break down. Here every
triangle t gets its own centre: cast a ray from its centroid g_t along the
inward normal to the first surface it hits, at depth h_t (the local
thickness), and put the centre at mid-thickness, c_t = g_t - n_t h_t / 2.
The tetrahedron (t, c_t) then always has positive volume A_t h_t / 6, and
on a sphere c_t is (up to the polyhedral approximation) the sphere centre,
so the paper's estimates are recovered where they apply.

Rays are cast through a bounding-volume hierarchy over the triangles (median
split, compiled): O(F log F) to build and O(log F) per ray, once at model
build. The brute-force cast it replaces was O(F^2): 22 s for 39k triangles
and 87 s for 80k here, about 15 min extrapolated to 268k; the BVH takes
seconds for 268k.
"""
from __future__ import annotations


import numba as nb
import numpy as np

__all__ = ['local_centres']


@nb.njit(cache=True, nogil=True)
def _build_bvh(box_lo, box_hi, centroid, leaf_size):
    """Median-split BVH over triangle boxes (F, 3): node boxes, children, leaf ranges, order."""
    f_count = box_lo.shape[0]
    cap = 2 * f_count + 1
    node_lo = np.empty((cap, 3))
    node_hi = np.empty((cap, 3))
    child = np.full(cap, -1, dtype=np.int64)       # left child; the right one is child + 1
    first = np.zeros(cap, dtype=np.int64)
    count = np.zeros(cap, dtype=np.int64)
    order = np.arange(f_count)
    stack_node = np.empty(cap, dtype=np.int64)
    stack_lo = np.empty(cap, dtype=np.int64)
    stack_hi = np.empty(cap, dtype=np.int64)
    stack_node[0], stack_lo[0], stack_hi[0] = 0, 0, f_count
    sp, nodes = 1, 1
    while sp > 0:
        sp -= 1
        node, s, e = stack_node[sp], stack_lo[sp], stack_hi[sp]
        for k in range(3):
            lo, hi = np.inf, -np.inf
            for i in range(s, e):
                t = order[i]
                lo = min(lo, box_lo[t, k])
                hi = max(hi, box_hi[t, k])
            node_lo[node, k], node_hi[node, k] = lo, hi
        axis, extent = 0, -1.0
        for k in range(3):
            lo, hi = np.inf, -np.inf
            for i in range(s, e):
                c = centroid[order[i], k]
                lo = min(lo, c)
                hi = max(hi, c)
            if hi - lo > extent:
                axis, extent = k, hi - lo
        if e - s <= leaf_size or extent <= 0.0:
            first[node], count[node] = s, e - s
            continue
        sub = order[s:e].copy()
        keys = np.empty(e - s)
        for i in range(e - s):
            keys[i] = centroid[sub[i], axis]
        idx = np.argsort(keys)
        for i in range(e - s):
            order[s + i] = sub[idx[i]]
        mid = (s + e) // 2
        child[node] = nodes
        stack_node[sp], stack_lo[sp], stack_hi[sp] = nodes, s, mid
        stack_node[sp + 1], stack_lo[sp + 1], stack_hi[sp + 1] = nodes + 1, mid, e
        sp += 2
        nodes += 2
    return node_lo[:nodes], node_hi[:nodes], child[:nodes], first[:nodes], count[:nodes], order


@nb.njit(cache=True, nogil=True, inline='always')
def _enter(node_lo, node_hi, node, o, inv, limit):
    """Entry distance of a ray (origin o, inverse direction inv) into a node box, or inf."""
    t0, t1 = 0.0, limit
    for k in range(3):
        if inv[k] == np.inf:                       # direction parallel to this slab
            if o[k] < node_lo[node, k] or o[k] > node_hi[node, k]:
                return np.inf
            continue
        a = (node_lo[node, k] - o[k]) * inv[k]
        b = (node_hi[node, k] - o[k]) * inv[k]
        if a > b:
            a, b = b, a
        t0 = max(t0, a)
        t1 = min(t1, b)
        if t0 > t1:
            return np.inf
    return t0


@nb.njit(cache=True, nogil=True)
def _cast(vertices, faces, origins, directions, self_index, node_lo, node_hi, child, first,
          count, order, out):
    """Distance to the first triangle each ray hits (inf: none), skipping its own triangle.

    Near child first, and a node is skipped once a hit closer than its box is known.
    """
    eps = 1e-12
    stack = np.empty(256, dtype=np.int64)
    stack_t = np.empty(256)
    o = np.empty(3)
    inv = np.empty(3)
    for r in range(origins.shape[0]):
        for k in range(3):
            o[k] = origins[r, k]
            d = directions[r, k]
            inv[k] = np.inf if abs(d) < 1e-300 else 1.0 / d
        ox, oy, oz = o[0], o[1], o[2]
        dx, dy, dz = directions[r, 0], directions[r, 1], directions[r, 2]
        best = np.inf
        sp = 0
        t_root = _enter(node_lo, node_hi, 0, o, inv, best)
        if t_root < np.inf:
            stack[0], stack_t[0] = 0, t_root
            sp = 1
        while sp > 0:
            sp -= 1
            node = stack[sp]
            if stack_t[sp] > best:
                continue
            if child[node] >= 0:
                left, right = child[node], child[node] + 1
                tl = _enter(node_lo, node_hi, left, o, inv, best)
                tr = _enter(node_lo, node_hi, right, o, inv, best)
                if tl > tr:
                    left, right, tl, tr = right, left, tr, tl
                if sp + 2 > stack.shape[0]:
                    stack = np.concatenate((stack, np.empty(stack.shape[0], dtype=np.int64)))
                    stack_t = np.concatenate((stack_t, np.empty(stack_t.shape[0])))
                if tr < np.inf:                     # the far child below the near one
                    stack[sp], stack_t[sp] = right, tr
                    sp += 1
                if tl < np.inf:
                    stack[sp], stack_t[sp] = left, tl
                    sp += 1
                continue
            for i in range(first[node], first[node] + count[node]):
                t = order[i]
                if t == self_index[r]:
                    continue
                a = vertices[faces[t, 0]]
                b = vertices[faces[t, 1]]
                c = vertices[faces[t, 2]]
                e1x, e1y, e1z = b[0] - a[0], b[1] - a[1], b[2] - a[2]
                e2x, e2y, e2z = c[0] - a[0], c[1] - a[1], c[2] - a[2]
                px = dy * e2z - dz * e2y
                py = dz * e2x - dx * e2z
                pz = dx * e2y - dy * e2x
                det = e1x * px + e1y * py + e1z * pz
                if abs(det) < eps:
                    continue
                inv_det = 1.0 / det
                sx, sy, sz = ox - a[0], oy - a[1], oz - a[2]
                u = (sx * px + sy * py + sz * pz) * inv_det
                if u < 0.0 or u > 1.0:
                    continue
                qx = sy * e1z - sz * e1y
                qy = sz * e1x - sx * e1z
                qz = sx * e1y - sy * e1x
                v = (dx * qx + dy * qy + dz * qz) * inv_det
                if v < 0.0 or u + v > 1.0:
                    continue
                dist = (e2x * qx + e2y * qy + e2z * qz) * inv_det
                if dist > 1e-12 and dist < best:
                    best = dist
        out[r] = best


def local_centres(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mid-thickness centre of every triangle and the local thickness.

    Args:
        vertices: (N, 3) [m]; faces: (F, 3) outward triangles.

    Returns:
        centres (F, 3) [m] and thickness (F,) [m].

    Triangles whose inward ray leaves the surface (self-intersecting or folded
    patches) take the mean thickness of the triangles around them.

    Raises:
        ValueError: if every inward ray escapes (the surface is open or inward).
    """
    v = np.ascontiguousarray(vertices, dtype=np.float64)
    f = np.ascontiguousarray(faces, dtype=np.int64)
    tri = v[f]
    g = tri.mean(axis=1)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    # Boxes padded by a hair so that rays grazing a flat (axis-aligned) box still test it.
    pad = 1e-9 * float(np.linalg.norm(v.max(axis=0) - v.min(axis=0)))
    bvh = _build_bvh(tri.min(axis=1) - pad, tri.max(axis=1) + pad, g, 4)
    depth = np.empty(f.shape[0])
    _cast(v, f, g, np.ascontiguousarray(-n), np.arange(f.shape[0]), *bvh, depth)
    # A ray through an edge or vertex of the far side can slip between triangles
    # in floating point: retry those few with slightly tilted directions.
    rng = np.random.default_rng(0)
    for _ in range(8):
        miss = np.flatnonzero(~np.isfinite(depth))
        if miss.size == 0:
            break
        tilt = -n[miss] + 1e-3 * rng.normal(size=(miss.size, 3))
        tilt /= np.linalg.norm(tilt, axis=1, keepdims=True)
        again = np.empty(miss.size)
        _cast(v, f, np.ascontiguousarray(g[miss]), np.ascontiguousarray(tilt),
              miss.astype(np.int64), *bvh, again)
        depth[miss] = again
    miss = ~np.isfinite(depth)
    if miss.all():
        raise ValueError('every inward ray left the surface: it is open or wound inward; '
                         'validate the mesh first.')
    if miss.any():
        # Left through a self-intersecting or folded patch (the cow has one): borrow the
        # thickness of the triangles around it.
        vertex_depth = np.full(v.shape[0], np.nan)
        ok = np.flatnonzero(~miss)
        sums = np.bincount(f[ok].reshape(-1), weights=np.repeat(depth[ok], 3),
                           minlength=v.shape[0])
        counts = np.bincount(f[ok].reshape(-1), minlength=v.shape[0])
        has = counts > 0
        vertex_depth[has] = sums[has] / counts[has]
        fallback = np.nanmean(vertex_depth[f[miss]], axis=1)
        fallback[~np.isfinite(fallback)] = np.median(depth[ok])
        depth[miss] = fallback
    return g - n * (0.5 * depth)[:, None], depth
