"""Generated test bodies: icospheres, irregular spheres and ellipsoids, a breast-like phantom.

Irregular node density comes from a Moebius (stereographic) warp of an
icosphere: project from the south pole to the plane, scale the plane by
``s``, project back. The map is conformal, so triangles keep their shape
while their size changes smoothly; node density at the north pole grows by
s^2 and at the south pole shrinks by s^2 (ratio s^4 between the poles). A
small seeded tangential jitter breaks the icosahedral symmetry.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .mesh import SurfaceMesh, validate_surface

__all__ = ['icosphere', 'irregular_sphere', 'irregular_ellipsoid', 'breast_phantom',
           'Phantom', 'subdivisions_for', 'density_ratio']

_ICO_COUNTS = {0: 12, 1: 42, 2: 162, 3: 642, 4: 2562, 5: 10242, 6: 40962, 7: 163842}


def subdivisions_for(node_count: int) -> int:
    """Icosphere subdivision level that has exactly ``node_count`` nodes."""
    for level, count in _ICO_COUNTS.items():
        if count == node_count:
            return level
    raise ValueError(f'node_count must be one of {sorted(_ICO_COUNTS.values())}, got {node_count}')


def _unit_icosphere(subdivisions: int):
    import trimesh
    if not (0 <= subdivisions <= 7):
        raise ValueError(f'subdivisions must be in [0, 7], got {subdivisions}')
    ico = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)
    v = np.asarray(ico.vertices, dtype=np.float64)
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return v, np.asarray(ico.faces, dtype=np.int64)


def icosphere(subdivisions: int = 3, radius: float = 0.05) -> SurfaceMesh:
    """A regular icosphere of ``radius`` [m] with 10*4^s+2 nodes, all on the sphere."""
    v, f = _unit_icosphere(subdivisions)
    return validate_surface(v * radius, f, name=f'icosphere{subdivisions}')


def _moebius_warp(unit: np.ndarray, scale: float) -> np.ndarray:
    """Stereographic scale-by-``scale`` warp of unit vectors (dense at +z for scale > 1)."""
    x, y, z = unit[:, 0], unit[:, 1], unit[:, 2]
    # Project from the north pole; scaling the plane up pushes points toward +z.
    denom = 1.0 - z
    denom = np.where(np.abs(denom) < 1e-15, 1e-15, denom)
    u = x / denom * scale
    w = y / denom * scale
    r2 = u * u + w * w
    out = np.empty_like(unit)
    out[:, 0] = 2 * u / (r2 + 1)
    out[:, 1] = 2 * w / (r2 + 1)
    out[:, 2] = (r2 - 1) / (r2 + 1)
    north = np.abs(1.0 - z) < 1e-15
    out[north] = unit[north]
    return out


def _jitter(unit: np.ndarray, amount: float, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    noise = rng.normal(size=unit.shape) * amount
    noise -= np.sum(noise * unit, axis=1, keepdims=True) * unit   # tangential only
    out = unit + noise
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def density_ratio(mesh: SurfaceMesh) -> float:
    """Max/min of per-node density (1 / one-ring area) over the surface."""
    v, f = mesh.vertices, mesh.faces
    area = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    ring = np.bincount(f.reshape(-1), weights=np.repeat(area, 3), minlength=v.shape[0])
    return float(ring.max() / ring.min())


def irregular_sphere(subdivisions: int = 3, radius: float = 0.05, *, warp: float = 1.6,
                     jitter: float = 0.08, seed: int = 7) -> SurfaceMesh:
    """A sphere of ``radius`` [m] whose node density varies smoothly over the surface.

    Args:
        subdivisions: icosphere level (3: 642 nodes, 4: 2562, 5: 10242).
        radius: [m]; every node lies on the sphere.
        warp: stereographic scale; pole-to-pole density ratio is about warp^4
            (1.6 gives ~6.5x, measured by :func:`density_ratio`).
        jitter: tangential noise in units of the mean edge length.
        seed: noise seed (deterministic).
    """
    if warp < 1:
        raise ValueError(f'warp must be >= 1, got {warp}')
    v, f = _unit_icosphere(subdivisions)
    edge = 1.1 / (2 ** subdivisions)          # ~ mean edge length of the unit icosphere
    v = _jitter(v, jitter * edge, seed)
    v = _moebius_warp(v, warp)
    return validate_surface(v * radius, f, name=f'irregular_sphere{subdivisions}')


def irregular_ellipsoid(subdivisions: int = 3, axes=(0.06, 0.045, 0.035), *, warp: float = 1.6,
                        jitter: float = 0.08, seed: int = 11) -> SurfaceMesh:
    """An irregular sphere stretched to semi-axes ``axes`` [m] (x, y, z)."""
    axes = np.asarray(axes, dtype=np.float64)
    if axes.shape != (3,) or np.any(axes <= 0):
        raise ValueError(f'axes must be three positive lengths [m], got {axes!r}')
    unit = irregular_sphere(subdivisions, 1.0, warp=warp, jitter=jitter, seed=seed)
    # Put the dense pole along x so density and elongation interact.
    v = unit.vertices[:, [2, 0, 1]] * axes
    f = unit.faces
    return validate_surface(v, f, name=f'irregular_ellipsoid{subdivisions}')


@dataclass(frozen=True)
class Phantom:
    """A breast-like phantom: a dome on a flat chest-wall base.

    Attributes:
        mesh: the closed surface (dome + base disk), z up, base at z = 0.
        fixed: nodes on the chest wall (z == 0), held still, (N,) bool.
        apex: index of the node at the top of the dome (the nipple).
    """

    mesh: SurfaceMesh
    fixed: np.ndarray
    apex: int


def breast_phantom(subdivisions: int = 3, base_radius: float = 0.06, height: float = 0.05, *,
                   warp: float = 1.8, seed: int = 5) -> Phantom:
    """A convex dome of ``height`` [m] over a disk of ``base_radius`` [m]; dense at the apex.

    The upper hemisphere of a warped icosphere becomes a half-spheroid dome;
    the lower hemisphere is flattened onto the base disk by an equidistant
    azimuthal map (well-shaped triangles, no slivers at the rim).
    """
    if base_radius <= 0 or height <= 0:
        raise ValueError('base_radius and height must be positive [m]')
    v, f = _unit_icosphere(subdivisions)
    edge = 1.1 / (2 ** subdivisions)
    v = _jitter(v, 0.05 * edge, seed)
    v = _moebius_warp(v, warp)
    out = np.empty_like(v)
    upper = v[:, 2] >= 0
    out[upper, 0] = v[upper, 0] * base_radius
    out[upper, 1] = v[upper, 1] * base_radius
    out[upper, 2] = v[upper, 2] * height
    lower = ~upper
    horiz = np.linalg.norm(v[lower, :2], axis=1)
    theta = np.arccos(np.clip(-v[lower, 2], -1, 1))     # angle from the south pole, [0, pi/2]
    rho = theta / (np.pi / 2)
    scale = np.where(horiz > 1e-15, rho / np.maximum(horiz, 1e-15), 0.0)
    out[lower, 0] = v[lower, 0] * scale * base_radius
    out[lower, 1] = v[lower, 1] * scale * base_radius
    out[lower, 2] = 0.0
    mesh = validate_surface(out, f, name=f'breast_phantom{subdivisions}')
    fixed = np.abs(mesh.vertices[:, 2]) < 1e-12
    apex = int(np.argmax(mesh.vertices[:, 2]))
    return Phantom(mesh, fixed, apex)
