"""Surface-mesh input: load, sanitize, validate.

Everything downstream (property estimation, springs, volume) assumes one
closed, 2-manifold, consistently and outward wound triangle surface with
finite coordinates and no zero-length edges. This module is the gate: it
either repairs what can be repaired without changing the shape (welding
duplicate vertices, dropping degenerate or duplicate faces and unused
vertices, making the winding consistent and outward) or raises
:class:`MeshError` naming the defect, its count and what to do.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import os
from typing import Sequence

import numpy as np

__all__ = [
    'MeshError',
    'SurfaceMesh',
    'RepairLog',
    'load_mesh',
    'validate_surface',
    'winding_number',
    'unique_edges',
]


class MeshError(ValueError):
    """A surface mesh that cannot be simulated; the message says why and what to do."""


@dataclass
class RepairLog:
    """What :func:`validate_surface` changed on the way in (counts)."""

    welded_vertices: int = 0
    degenerate_faces: int = 0
    duplicate_faces: int = 0
    unused_vertices: int = 0
    flipped_faces: int = 0
    inverted: bool = False

    def any(self) -> bool:
        """Whether anything was repaired."""
        return bool(self.welded_vertices or self.degenerate_faces or self.duplicate_faces
                    or self.unused_vertices or self.flipped_faces or self.inverted)

    def __str__(self) -> str:
        parts = [f'{name}={value}' for name, value in vars(self).items() if value]
        return ', '.join(parts) if parts else 'nothing repaired'


@dataclass(frozen=True)
class SurfaceMesh:
    """A validated closed triangle surface.

    Attributes:
        vertices: node rest positions [m], shape (vertex_count, 3), float64.
        faces: vertex indices of each triangle, outward (counter-clockwise seen
            from outside), shape (face_count, 3), int64.
        repairs: what was repaired when the mesh was validated.
        name: where the mesh came from (file name or generator), for messages.
    """

    vertices: np.ndarray
    faces: np.ndarray
    repairs: RepairLog = field(default_factory=RepairLog, compare=False)
    name: str = 'mesh'

    @property
    def vertex_count(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def face_count(self) -> int:
        return int(self.faces.shape[0])

    def edges(self) -> np.ndarray:
        """Unique undirected edges, shape (edge_count, 2), int64, i < j."""
        return unique_edges(self.faces)

    def volume(self) -> float:
        """Enclosed volume [m^3] by the divergence theorem."""
        from .volume import mesh_volume
        return mesh_volume(self.vertices, self.faces)

    def centroid(self) -> np.ndarray:
        """Volume centroid [m], shape (3,)."""
        a, b, c = (self.vertices[self.faces[:, k]] for k in range(3))
        det = np.einsum('ij,ij->i', a, np.cross(b, c))
        total = det.sum()
        if abs(total) < 1e-300:
            raise MeshError(f'{self.name}: zero enclosed volume; the surface is flat or empty.')
        return ((a + b + c) * det[:, None]).sum(axis=0) / (4.0 * total)

    def scaled(self, scale: float) -> 'SurfaceMesh':
        """A copy with all coordinates multiplied by ``scale``."""
        return SurfaceMesh(self.vertices * float(scale), self.faces.copy(), self.repairs, self.name)


def unique_edges(faces: np.ndarray) -> np.ndarray:
    """Unique undirected edges of a triangle list, shape (edge_count, 2), sorted i < j."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    e.sort(axis=1)
    return np.unique(e, axis=0)


def load_mesh(path: str | os.PathLike, *, scale: float = 1.0, repair: bool = True,
              weld_tolerance: float | None = None, centre: Sequence[float] | None = None
              ) -> SurfaceMesh:
    """Load an OBJ/STL/PLY/OFF file and validate it as a closed surface.

    Texture coordinates and materials are ignored (OBJ files with textures load
    without pillow); vertices duplicated along UV seams are welded by position.

    Args:
        path: mesh file; the extension selects the format.
        scale: factor from file units to metres (e.g. 0.001 for millimetres).
        repair: repair what can be repaired without changing the shape; with
            False any such defect raises instead.
        weld_tolerance: distance [m, after scaling] under which vertices are
            merged; default 1e-9 of the bounding-box diagonal.
        centre: object centre [m] to check (must be strictly inside).

    Returns:
        The validated mesh.

    Raises:
        MeshError: unreadable file or a defect that cannot be repaired.
        ValueError: a bad argument.
    """
    import trimesh

    path = os.fspath(path)
    if not isinstance(scale, (int, float, np.floating, np.integer)) or not np.isfinite(scale) \
            or scale <= 0:
        raise ValueError(f'scale must be a finite positive number, got {scale!r}')
    if not os.path.isfile(path):
        raise MeshError(f'{path}: no such mesh file; check the path (parameter "mesh").')
    ext = os.path.splitext(path)[1].lower().lstrip('.')
    if ext not in ('obj', 'stl', 'ply', 'off'):
        raise MeshError(f'{path}: unsupported mesh format ".{ext}"; use OBJ, STL, PLY or OFF.')
    try:
        kwargs = {'process': False, 'maintain_order': True}
        if ext == 'obj':
            kwargs['skip_materials'] = True
        loaded = trimesh.load_mesh(path, file_type=ext, **kwargs)
    except Exception as exc:  # trimesh raises many types on malformed files
        raise MeshError(f'{path}: could not be read as {ext.upper()} ({exc}); '
                        'check that the file is a valid triangle mesh.') from exc
    if isinstance(loaded, trimesh.Scene):
        geoms = [g for g in loaded.geometry.values() if isinstance(g, trimesh.Trimesh)]
        if not geoms:
            raise MeshError(f'{path}: contains no triangle geometry.')
        loaded = trimesh.util.concatenate(geoms) if len(geoms) > 1 else geoms[0]
    vertices = np.asarray(loaded.vertices, dtype=np.float64) * float(scale)
    faces = np.asarray(loaded.faces, dtype=np.int64)
    return validate_surface(vertices, faces, repair=repair, weld_tolerance=weld_tolerance,
                            centre=centre, name=os.path.basename(path))


def _weld(vertices: np.ndarray, faces: np.ndarray, tolerance: float):
    """Merge vertices closer than ``tolerance`` (grid snapping on two offset grids)."""
    if tolerance <= 0:
        keys = vertices
    else:
        keys = np.round(vertices / tolerance)
    _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    welded = vertices.shape[0] - first.shape[0]
    return vertices[first], inverse[faces], welded


def _face_components(faces: np.ndarray, vertex_count: int) -> np.ndarray:
    """Connected-component label per face (faces sharing a vertex are connected)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    f = faces.shape[0]
    rows = np.repeat(np.arange(f), 3)
    graph = coo_matrix((np.ones(3 * f), (rows, faces.reshape(-1))), shape=(f, vertex_count))
    adjacency = graph @ graph.T
    _, labels = connected_components(adjacency, directed=False)
    return labels


def _orient_consistently(faces: np.ndarray) -> tuple[np.ndarray, int]:
    """Flip faces so every interior edge is traversed once in each direction.

    Breadth-first over face adjacency; returns the new faces and the flip count.
    Raises MeshError for non-orientable surfaces.
    """
    f = faces.shape[0]
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    face_of = np.tile(np.arange(f), 3)
    key = np.sort(directed, axis=1)
    order = np.lexsort((key[:, 1], key[:, 0]))
    key_sorted = key[order]
    # Manifold and closed already checked: edges come in pairs.
    a = order[0::2]
    b = order[1::2]
    assert np.all(key_sorted[0::2] == key_sorted[1::2])
    fa, fb = face_of[a], face_of[b]
    same_dir = np.all(directed[a] == directed[b], axis=1)  # same direction -> must differ in flip
    neighbours = [[] for _ in range(f)]
    for x, y, s in zip(fa.tolist(), fb.tolist(), same_dir.tolist()):
        neighbours[x].append((y, s))
        neighbours[y].append((x, s))
    flip = np.full(f, -1, dtype=np.int8)
    for seed in range(f):
        if flip[seed] >= 0:
            continue
        flip[seed] = 0
        stack = [seed]
        while stack:
            cur = stack.pop()
            for nxt, s in neighbours[cur]:
                want = flip[cur] ^ int(s)
                if flip[nxt] < 0:
                    flip[nxt] = want
                    stack.append(nxt)
                elif flip[nxt] != want:
                    raise MeshError('the surface is not orientable (e.g. a Moebius strip); '
                                    'it cannot enclose a volume.')
    out = faces.copy()
    flipped = flip.astype(bool)
    out[flipped] = out[flipped][:, ::-1]
    return out, int(flipped.sum())


def winding_number(vertices: np.ndarray, faces: np.ndarray, point: Sequence[float]) -> float:
    """Generalised winding number of a closed surface around ``point``.

    1 strictly inside an outward surface, 0 outside (Van Oosterom-Strackee
    solid angles summed over faces).
    """
    p = np.asarray(point, dtype=np.float64)
    a = vertices[faces[:, 0]] - p
    b = vertices[faces[:, 1]] - p
    c = vertices[faces[:, 2]] - p
    la, lb, lc = (np.linalg.norm(x, axis=1) for x in (a, b, c))
    num = np.einsum('ij,ij->i', a, np.cross(b, c))
    den = (la * lb * lc + np.einsum('ij,ij->i', a, b) * lc
           + np.einsum('ij,ij->i', b, c) * la + np.einsum('ij,ij->i', c, a) * lb)
    return float(np.sum(2.0 * np.arctan2(num, den)) / (4.0 * np.pi))


def validate_surface(vertices, faces, *, repair: bool = True, weld_tolerance: float | None = None,
                     centre: Sequence[float] | None = None, name: str = 'mesh',
                     min_edge_length: float | None = None) -> SurfaceMesh:
    """Check (and, where shape-preserving, repair) a closed triangle surface.

    Args:
        vertices: node positions [m], shape (vertex_count, 3).
        faces: triangle vertex indices, shape (face_count, 3).
        repair: weld duplicate vertices, drop degenerate/duplicate faces and
            unused vertices, fix winding; with False these raise instead.
        weld_tolerance: merge distance [m]; default 1e-9 of the bbox diagonal.
        centre: optional object centre [m]; must lie strictly inside.
        name: used in error messages.
        min_edge_length: edges shorter than this [m] are rejected; default
            1e-9 of the bounding-box diagonal.

    Returns:
        A :class:`SurfaceMesh` with outward winding.

    Raises:
        MeshError: naming the defect, its count and the fix.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    log = RepairLog()
    if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] < 4:
        raise MeshError(f'{name}: vertices must have shape (N, 3) with N >= 4, got {v.shape}.')
    if f.ndim != 2 or f.shape[1] != 3 or f.shape[0] < 4:
        raise MeshError(f'{name}: faces must be triangles, shape (F, 3) with F >= 4, got {f.shape}; '
                        'triangulate quads/polygons first.')
    if not np.issubdtype(f.dtype, np.integer):
        if not np.all(np.isfinite(f)) or not np.all(np.mod(f, 1) == 0):
            raise MeshError(f'{name}: face indices must be integers.')
    f = f.astype(np.int64)
    bad = ~np.isfinite(v).all(axis=1)
    if bad.any():
        raise MeshError(f'{name}: {int(bad.sum())} vertices have NaN or infinite coordinates '
                        f'(first: vertex {int(np.flatnonzero(bad)[0])}); fix or remove them '
                        'in the source file.')
    if f.min() < 0 or f.max() >= v.shape[0]:
        raise MeshError(f'{name}: face indices out of range [0, {v.shape[0] - 1}] '
                        f'(min {int(f.min())}, max {int(f.max())}).')
    diag = float(np.linalg.norm(v.max(axis=0) - v.min(axis=0)))
    if diag <= 0:
        raise MeshError(f'{name}: all vertices coincide.')
    tol = 1e-9 * diag if weld_tolerance is None else float(weld_tolerance)
    min_edge = 1e-9 * diag if min_edge_length is None else float(min_edge_length)

    # Duplicate vertices (UV seams, STL soup) are merged by position.
    v2, f2, welded = _weld(v, f, tol)
    if welded:
        if not repair:
            raise MeshError(f'{name}: {welded} duplicate vertices (same position); '
                            'load with repair=True to weld them.')
        v, f = v2, f2
        log.welded_vertices = welded

    # Zero-length edges between distinct vertices (welding removes those within the weld
    # tolerance; what is left would make spring directions undefined).
    edges = unique_edges(f)
    edges = edges[edges[:, 0] != edges[:, 1]]
    length = np.linalg.norm(v[edges[:, 1]] - v[edges[:, 0]], axis=1)
    short = length < min_edge
    if short.any():
        raise MeshError(f'{name}: {int(short.sum())} zero-length edges (shorter than '
                        f'{min_edge:.3g} m); weld the vertices (repair=True) or remesh.')

    # Degenerate faces: repeated index or zero area.
    repeated = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 2] == f[:, 0])
    area2 = np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    degenerate = repeated | (area2 <= (min_edge * min_edge))
    if degenerate.any():
        if not repair:
            raise MeshError(f'{name}: {int(degenerate.sum())} degenerate faces (zero area or a '
                            f'repeated vertex; first: face {int(np.flatnonzero(degenerate)[0])}); '
                            'load with repair=True to drop them.')
        f = f[~degenerate]
        log.degenerate_faces = int(degenerate.sum())

    # Duplicate faces (same vertex set, either winding).
    key = np.sort(f, axis=1)
    _, first = np.unique(key, axis=0, return_index=True)
    if first.shape[0] != f.shape[0]:
        dup = f.shape[0] - first.shape[0]
        if not repair:
            raise MeshError(f'{name}: {dup} duplicate faces; load with repair=True to drop them.')
        f = f[np.sort(first)]
        log.duplicate_faces = dup

    # Unused vertices.
    used = np.zeros(v.shape[0], dtype=bool)
    used[f.reshape(-1)] = True
    if not used.all():
        if not repair:
            raise MeshError(f'{name}: {int((~used).sum())} vertices are not used by any face; '
                            'load with repair=True to drop them.')
        remap = np.cumsum(used) - 1
        v = v[used]
        f = remap[f]
        log.unused_vertices = int((~used).sum())

    # Closed and 2-manifold: every undirected edge in exactly two faces.
    directed = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    undirected = np.sort(directed, axis=1)
    uniq, counts = np.unique(undirected, axis=0, return_counts=True)
    if np.any(counts > 2):
        n = int(np.sum(counts > 2))
        e = uniq[np.argmax(counts > 2)]
        raise MeshError(f'{name}: {n} non-manifold edges shared by more than two faces (first: '
                        f'vertices {int(e[0])}-{int(e[1])}); split the mesh into separate '
                        'closed surfaces or remesh.')
    if np.any(counts == 1):
        n = int(np.sum(counts == 1))
        e = uniq[np.argmax(counts == 1)]
        raise MeshError(f'{name}: not watertight, {n} boundary edges (first: vertices '
                        f'{int(e[0])}-{int(e[1])}); close the holes (e.g. trimesh.repair.fill_holes '
                        'or a remesher) before loading.')

    # One connected component.
    labels = _face_components(f, v.shape[0])
    count = int(labels.max()) + 1
    if count > 1:
        sizes = np.bincount(labels)
        raise MeshError(f'{name}: {count} separate components (face counts '
                        f'{sorted(sizes.tolist(), reverse=True)[:5]}); simulate one closed surface '
                        'per model: split the file or delete the extra parts.')

    # Consistent winding, then outward.
    f_oriented, flipped = _orient_consistently(f)
    if flipped:
        # Report the minority as "flipped" so the count reads naturally.
        flipped = min(flipped, f.shape[0] - flipped)
        if flipped and not repair:
            raise MeshError(f'{name}: inconsistent winding ({flipped} faces wound against their '
                            'neighbours); load with repair=True to fix it.')
        log.flipped_faces = flipped
        f = f_oriented
    from .volume import mesh_volume
    volume = mesh_volume(v, f)
    if volume < 0:
        if not repair:
            raise MeshError(f'{name}: faces are wound inward (negative enclosed volume); '
                            'load with repair=True to flip them.')
        f = f[:, ::-1].copy()
        log.inverted = True
        volume = -volume
    if volume <= 0:
        raise MeshError(f'{name}: zero enclosed volume; the surface is flat.')

    if centre is not None:
        c = np.asarray(centre, dtype=np.float64)
        if c.shape != (3,) or not np.all(np.isfinite(c)):
            raise ValueError(f'centre must be 3 finite numbers [m], got {centre!r}')
        check_centre(v, f, c, name=name)
    return SurfaceMesh(np.ascontiguousarray(v), np.ascontiguousarray(f, dtype=np.int64), log, name)


def check_centre(vertices: np.ndarray, faces: np.ndarray, centre: np.ndarray, *,
                 name: str = 'mesh') -> None:
    """Raise MeshError if ``centre`` is outside the surface or on it."""
    dist = _point_surface_distance(vertices, faces, centre)
    diag = float(np.linalg.norm(vertices.max(axis=0) - vertices.min(axis=0)))
    if dist < 1e-6 * diag:
        raise MeshError(f'{name}: the centre {np.round(centre, 6).tolist()} m lies on the surface; '
                        'give a point strictly inside the object.')
    w = winding_number(vertices, faces, centre)
    if w < 0.5:
        raise MeshError(f'{name}: the centre {np.round(centre, 6).tolist()} m lies outside the '
                        f'surface (winding number {w:.3f}); give a point inside the object or '
                        'leave the centre unset to use the volume centroid.')


def _point_surface_distance(vertices: np.ndarray, faces: np.ndarray, p: np.ndarray) -> float:
    """Distance from p to the closest point of the triangle surface [m]."""
    import trimesh
    closest = trimesh.triangles.closest_point(
        vertices[faces], np.repeat(p[None, :], faces.shape[0], axis=0))
    d = np.linalg.norm(closest - p, axis=1)
    return float(d.min())
