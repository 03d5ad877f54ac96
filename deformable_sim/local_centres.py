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

Brute-force ray casting in a compiled kernel with a bounding-sphere reject:
O(F^2) once at model build (about 0.2 s for the cow's 5.8k faces here).
"""
from __future__ import annotations

import math

import numba as nb
import numpy as np

__all__ = ['local_centres']


@nb.njit(cache=True, nogil=True)
def _cast(vertices, faces, origins, directions, sphere_c, sphere_r, self_index, out):
    eps = 1e-12
    for r in range(origins.shape[0]):
        ox, oy, oz = origins[r, 0], origins[r, 1], origins[r, 2]
        dx, dy, dz = directions[r, 0], directions[r, 1], directions[r, 2]
        best = np.inf
        for t in range(faces.shape[0]):
            if t == self_index[r]:
                continue
            # Reject triangles whose bounding sphere misses the ray (or lies behind it).
            cx, cy, cz = sphere_c[t, 0] - ox, sphere_c[t, 1] - oy, sphere_c[t, 2] - oz
            along = cx * dx + cy * dy + cz * dz
            rad = sphere_r[t]
            if along < -rad or along - rad > best:
                continue
            perp2 = cx * cx + cy * cy + cz * cz - along * along
            if perp2 > rad * rad:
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
            inv = 1.0 / det
            sx, sy, sz = ox - a[0], oy - a[1], oz - a[2]
            u = (sx * px + sy * py + sz * pz) * inv
            if u < 0.0 or u > 1.0:
                continue
            qx = sy * e1z - sz * e1y
            qy = sz * e1x - sx * e1z
            qz = sx * e1y - sy * e1x
            v = (dx * qx + dy * qy + dz * qz) * inv
            if v < 0.0 or u + v > 1.0:
                continue
            dist = (e2x * qx + e2y * qy + e2z * qz) * inv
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
    sphere_r = np.linalg.norm(tri - g[:, None, :], axis=2).max(axis=1) * (1 + 1e-9)
    depth = np.empty(f.shape[0])
    _cast(v, f, g, np.ascontiguousarray(-n), g, sphere_r, np.arange(f.shape[0]), depth)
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
        _cast(v, f, np.ascontiguousarray(g[miss]), np.ascontiguousarray(tilt), g, sphere_r,
              miss.astype(np.int64), again)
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
