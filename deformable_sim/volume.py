"""Enclosed volume by the divergence theorem (METHOD.md eq. 4).

    V = (1/3) sum_t (A_t / 3) N_t . (x_1 + x_2 + x_3)

With A_t N_t = (x_2 - x_1) x (x_3 - x_1) / 2 this is
sum_t ((x_2 - x_1) x (x_3 - x_1)) . (x_1 + x_2 + x_3) / 18, which needs no
square root and no normalisation, so it is cheap enough for every step and
exact for any closed surface (concave or not, any origin).
"""
from __future__ import annotations

import numba as nb
import numpy as np

__all__ = ['mesh_volume', 'volume_kernel']


@nb.njit(cache=True, fastmath=False, nogil=True)
def volume_kernel(q: np.ndarray, tri: np.ndarray) -> float:
    """Eq. 4 volume [m^3] of positions q (N, 3) over triangles tri (F, 3)."""
    total = 0.0
    for t in range(tri.shape[0]):
        a = tri[t, 0]
        b = tri[t, 1]
        c = tri[t, 2]
        e1x = q[b, 0] - q[a, 0]
        e1y = q[b, 1] - q[a, 1]
        e1z = q[b, 2] - q[a, 2]
        e2x = q[c, 0] - q[a, 0]
        e2y = q[c, 1] - q[a, 1]
        e2z = q[c, 2] - q[a, 2]
        nx = e1y * e2z - e1z * e2y
        ny = e1z * e2x - e1x * e2z
        nz = e1x * e2y - e1y * e2x
        sx = q[a, 0] + q[b, 0] + q[c, 0]
        sy = q[a, 1] + q[b, 1] + q[c, 1]
        sz = q[a, 2] + q[b, 2] + q[c, 2]
        total += nx * sx + ny * sy + nz * sz
    return total / 18.0


def mesh_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Enclosed volume [m^3] (positive for outward winding).

    Args:
        vertices: positions [m], shape (N, 3).
        faces: triangles, shape (F, 3), integer.
    """
    q = np.ascontiguousarray(vertices, dtype=np.float64)
    tri = np.ascontiguousarray(faces, dtype=np.int64)
    return float(volume_kernel(q, tri))
