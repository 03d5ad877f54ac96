"""Surface-mesh input: load, sanitize, repair, validate.

Everything downstream (property estimation, springs, volume) assumes one
closed, 2-manifold, consistently and outward wound triangle surface with
finite coordinates and no zero-length edges. This module is the gate. In one
pass over the mesh it finds every defect, then either repairs what the
chosen :class:`Repair` level allows or raises one :class:`MeshError` that
lists every defect it found (counts, examples with the file's own vertex
numbers, and what to do):

- ``Repair.NONE``: nothing is changed; any defect raises.
- ``Repair.BASIC`` (the default): repairs that keep the shape: weld
  vertices closer than a tolerance (UV seams, STL soups), drop degenerate
  and duplicate faces and unused vertices, make the winding consistent and
  outward. Holes, non-manifold edges and several parts raise.
- ``Repair.CLOSE``: BASIC, then the surface is closed where it is open:
  non-manifold edges are cut, parts are kept or joined (:class:`Parts`) and
  every hole is filled, by MeshFix (:mod:`deformable_sim.mesh_repair`).

Files are read by :mod:`deformable_sim.mesh_io` (OBJ, PLY with faces or
triangle strips, OFF, STL; quads and polygons are triangulated).
What was repaired is in ``mesh.repairs`` (counts) and ``mesh.repair_report``
(one line per repair, with examples), and is logged by the
``deformable_sim.mesh`` logger (a warning when the shape was changed).
"""
from __future__ import annotations

from dataclasses import dataclass, field, fields
import enum
import logging
import os
from typing import Sequence

import numpy as np

__all__ = [
    'MeshError',
    'Repair',
    'Parts',
    'SurfaceMesh',
    'RepairLog',
    'load_mesh',
    'validate_surface',
    'winding_number',
    'unique_edges',
]

_log = logging.getLogger(__name__)


class MeshError(ValueError):
    """A surface mesh that cannot be simulated; the message says why and what to do."""


class Repair(enum.Enum):
    """How much :func:`load_mesh` / :func:`validate_surface` may change a mesh.

    NONE: validate only. BASIC: shape-preserving repairs (weld, drop degenerate
    and duplicate faces and unused vertices, fix the winding). CLOSE: BASIC,
    then cut non-manifold edges, keep or join parts and fill holes with MeshFix;
    this changes the surface where it was open.
    """

    NONE = 'none'
    BASIC = 'basic'
    CLOSE = 'close'

    @classmethod
    def parse(cls, value: 'Repair | str | bool') -> 'Repair':
        """Accept a Repair, its name or value (case-insensitive), or a bool.

        True means BASIC and False NONE (the meaning of the old ``repair`` flag).
        """
        if isinstance(value, cls):
            return value
        if isinstance(value, (bool, np.bool_)):
            return cls.BASIC if value else cls.NONE
        if isinstance(value, str):
            for r in cls:
                if value.strip().lower() in (r.value, r.name.lower()):
                    return r
        raise ValueError(f'repair must be one of {[r.name for r in cls]} (or a bool), '
                         f'got {value!r}')


_RANK = {Repair.NONE: 0, Repair.BASIC: 1, Repair.CLOSE: 2}
_NEVER = 3   # rank of a defect that no level repairs


class Parts(enum.Enum):
    """What ``Repair.CLOSE`` does with a mesh of several separate parts.

    LARGEST: keep the part with the most triangles, drop the others (a fin cut
    off at a non-manifold edge is such a part). MERGE: let MeshFix join the
    nearest open parts into one surface by bridging their boundaries (parts that
    are closed already cannot be joined and still raise). REJECT: several parts
    raise, at every level.
    """

    LARGEST = 'largest'
    MERGE = 'merge'
    REJECT = 'reject'


@dataclass
class RepairLog:
    """What validation changed on the way in.

    Attributes:
        welded_vertices: vertices merged into another one within the weld tolerance.
        degenerate_faces: faces dropped for a repeated vertex or zero area.
        duplicate_faces: faces dropped for repeating another face's vertex set.
        unused_vertices: vertices dropped because no face uses them.
        flipped_faces: faces turned to agree with their neighbours' winding.
        inverted: whether whole parts were turned outward.
        non_manifold_edges: edges in more than two faces, cut by MeshFix.
        holes_filled: boundary loops filled by MeshFix.
        boundary_edges: boundary edges those holes had.
        parts_dropped: separate parts dropped (``Parts.LARGEST``).
        parts_joined: whether open parts were joined (``Parts.MERGE``).
        added_vertices: vertices MeshFix added inside filled holes.
        triangulated_polygons: quads and larger polygons fan-triangulated on reading.
        triangle_strips: triangle strips decoded on reading (PLY ``tristrips``).
        details: one line per repair with counts and examples (file vertex numbers).
    """

    welded_vertices: int = 0
    degenerate_faces: int = 0
    duplicate_faces: int = 0
    unused_vertices: int = 0
    flipped_faces: int = 0
    inverted: bool = False
    non_manifold_edges: int = 0
    holes_filled: int = 0
    boundary_edges: int = 0
    parts_dropped: int = 0
    parts_joined: bool = False
    added_vertices: int = 0
    triangulated_polygons: int = 0
    triangle_strips: int = 0
    details: list = field(default_factory=list)

    _READING = ('triangulated_polygons', 'triangle_strips', 'details')
    _SHAPE = ('non_manifold_edges', 'holes_filled', 'parts_dropped', 'parts_joined')

    def any(self) -> bool:
        """Whether anything was repaired (triangulating on reading is not a repair)."""
        return any(getattr(self, f.name) for f in fields(self) if f.name not in self._READING)

    def changed_shape(self) -> bool:
        """Whether a ``Repair.CLOSE`` step changed the surface (filled, cut or dropped)."""
        return any(getattr(self, name) for name in self._SHAPE)

    def __str__(self) -> str:
        parts = [f'{f.name}={getattr(self, f.name)}' for f in fields(self)
                 if f.name != 'details' and getattr(self, f.name)]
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

    @property
    def repair_report(self) -> str:
        """What validation repaired, one line per repair with examples ('' if nothing)."""
        return '\n'.join(self.repairs.details)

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
        return SurfaceMesh(self.vertices * float(scale), self.faces.copy(), self.repairs,
                           self.name)


def unique_edges(faces: np.ndarray) -> np.ndarray:
    """Unique undirected edges of a triangle list, shape (edge_count, 2), sorted i < j."""
    faces = np.asarray(faces, dtype=np.int64)
    if faces.size == 0:
        return np.zeros((0, 2), dtype=np.int64)
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    e.sort(axis=1)
    # One int64 key per edge: np.unique on rows (axis=0) sorts a void view, ~50x slower.
    n = int(e.max()) + 1
    key = np.sort(e[:, 0] * n + e[:, 1])
    key = key[np.concatenate(([True], key[1:] != key[:-1]))]
    return np.stack([key // n, key % n], axis=1)


# --- reading --------------------------------------------------------------------------------

def load_mesh(path: str | os.PathLike, *, scale: float = 1.0,
              repair: Repair | str | bool = Repair.BASIC, parts: Parts | str = Parts.LARGEST,
              weld_tolerance: float | None = None, centre: Sequence[float] | None = None
              ) -> SurfaceMesh:
    """Load an OBJ/STL/PLY/OFF file, repair it as far as ``repair`` allows, validate it.

    Texture coordinates, normals and materials are ignored (OBJ files with
    textures load without pillow); vertices duplicated along UV seams are welded
    by position. Quads and polygons are fan-triangulated, PLY triangle strips
    (a ``tristrips`` element, ``-1`` restarts) decoded.

    Args:
        path: mesh file; the extension selects the format.
        scale: factor from file units to metres (e.g. 0.001 for millimetres).
        repair: :class:`Repair` level (or its name). The default, BASIC, only
            repairs what keeps the shape, so a scan with holes raises with advice
            instead of being changed silently; CLOSE also fills holes, cuts
            non-manifold edges and handles parts (see ``parts``); NONE repairs
            nothing. True / False mean BASIC / NONE.
        parts: what CLOSE does with several separate parts (:class:`Parts`;
            default: keep the largest).
        weld_tolerance: distance [m, after scaling] under which vertices are
            merged (transitively); default 1e-9 of the bounding-box diagonal.
        centre: object centre [m] to check (must be strictly inside).

    Returns:
        The validated mesh; ``mesh.repairs`` / ``mesh.repair_report`` say what
        was repaired.

    Raises:
        MeshError: unreadable file, or defects the level cannot repair; the
            message lists every defect found, with the file's vertex numbers
            (1-based for OBJ, 0-based for PLY/OFF, facet corners for STL).
        ValueError: a bad argument.
    """
    from .mesh_io import MeshReadError, read_mesh_file

    path = os.fspath(path)
    if isinstance(scale, bool) or not isinstance(scale, (int, float, np.floating, np.integer)) \
            or not np.isfinite(scale) or scale <= 0:
        raise ValueError(f'scale must be a finite positive number, got {scale!r}')
    level = Repair.parse(repair)
    parts = Parts(parts)
    if not os.path.isfile(path):
        raise MeshError(f'{path}: no such mesh file; check the path (parameter "mesh").')
    ext = os.path.splitext(path)[1].lower().lstrip('.')
    if ext not in ('obj', 'stl', 'ply', 'off'):
        raise MeshError(f'{path}: unsupported mesh format ".{ext}"; use OBJ, STL, PLY or OFF.')
    name = os.path.basename(path)
    try:
        raw = read_mesh_file(path, ext)
    except (MeshReadError, OSError, UnicodeError, ValueError) as exc:
        raise MeshError(f'{path}: could not be read as {ext.upper()} ({exc}); '
                        'check that the file is a valid triangle mesh.') from exc
    if raw.faces.shape[0] == 0:
        what = ('PLY "face" (polygons) and "tristrips" elements' if ext == 'ply'
                else 'f lines' if ext == 'obj' else 'faces')
        raise MeshError(f'{path}: {raw.vertices.shape[0]} vertices but no triangles (the loader '
                        f'reads {what}); a point cloud must be meshed first (e.g. Poisson '
                        'reconstruction in MeshLab).')
    source = _Numbering(raw.numbering_base, raw.numbering)
    extra = []
    if raw.out_of_range_count:
        ex = ', '.join(f'{w} {n}: vertex {val}' for w, n, val in raw.out_of_range[:3])
        extra.append(_Defect(_NEVER, f'{raw.out_of_range_count} faces name a vertex the file does '
                                     f'not have ({raw.vertices.shape[0]} vertices; e.g. {ex})',
                                     'the file is truncated or corrupt: export it again.'))
    mesh = _validate(raw.vertices * float(scale), raw.faces, level=level, parts=parts,
                     weld_tolerance=weld_tolerance, min_edge_length=None, name=name,
                     source=source, extra=extra)
    log = mesh.repairs
    log.triangulated_polygons = raw.polygons_triangulated
    log.triangle_strips = raw.strips
    if raw.polygons_triangulated:
        log.details.insert(0, f'read: {raw.polygons_triangulated} quads/polygons '
                              'fan-triangulated')
    if raw.strips:
        log.details.insert(0, f'read: {raw.strips} triangle strips decoded into '
                              f'{raw.strip_triangles} triangles')
    if centre is not None:
        _check_centre_arg(centre)
        check_centre(mesh.vertices, mesh.faces, np.asarray(centre, dtype=np.float64), name=name)
    return mesh


# --- validation -----------------------------------------------------------------------------

@dataclass
class _Numbering:
    """How vertex indices are shown in messages: the file's numbers where known."""

    base: int
    what: str
    origin: np.ndarray | None = None   # current index -> file index (0-based), -1 = new

    def label(self, i) -> str:
        i = int(i)
        if self.origin is not None:
            i = int(self.origin[i])
            if i < 0:
                return 'new'
        return str(i + self.base)

    def edges(self, e: np.ndarray, k: int = 3) -> str:
        return ', '.join(f'{self.label(a)}-{self.label(b)}' for a, b in e[:k])

    def vertices(self, idx, k: int = 3) -> str:
        return ', '.join(self.label(i) for i in list(idx)[:k])

    def vertex_list(self, idx, k: int = 3) -> str:
        """'vertex 7' or 'vertices 7, 9, 12' (the first k)."""
        idx = list(idx)
        return ('vertex ' if len(idx) == 1 else 'vertices ') + self.vertices(idx, k)


@dataclass
class _Defect:
    rank: int    # the lowest repair level (rank) that repairs it; _NEVER if none
    found: str   # what is wrong: counts and examples
    fix: str     # what to do about it
    done: str = ''   # what the repair did, for the report

    def line(self, repaired: bool) -> str:
        return f'{self.found}: {self.done}' if repaired and self.done else \
            f'{self.found}; {self.fix}'


def _weld_map(v: np.ndarray, tol: float, ok: np.ndarray) -> np.ndarray:
    """Representative of each vertex after merging vertices within ``tol`` [m].

    Pairs closer than the tolerance are found with a KD-tree and merged
    transitively (union-find as graph components), so noise that straddles any
    grid cell boundary still welds. The representative is the lowest index of each
    cluster and keeps its coordinates. ``ok`` marks the vertices that take part
    (finite ones).
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    n = v.shape[0]
    rep = np.arange(n)
    idx = np.flatnonzero(ok)
    pts = v[idx]
    if tol > 0:
        from scipy.spatial import cKDTree
        pairs = cKDTree(pts).query_pairs(tol, output_type='ndarray')
    else:
        order = np.lexsort(pts.T[::-1])
        same = np.all(pts[order[1:]] == pts[order[:-1]], axis=1)
        pairs = np.stack([order[:-1][same], order[1:][same]], axis=1)
    if pairs.shape[0] == 0:
        return rep
    m = pts.shape[0]
    graph = coo_matrix((np.ones(pairs.shape[0]), (pairs[:, 0], pairs[:, 1])), shape=(m, m))
    count, label = connected_components(graph, directed=False)
    first = np.full(count, m, dtype=np.int64)
    np.minimum.at(first, label, np.arange(m))
    rep[idx] = idx[first[label]]
    return rep


def _components(faces: np.ndarray, vertex_count: int) -> np.ndarray:
    """Part label per face (faces sharing a vertex are in one part), labels 0..parts-1."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    a = np.concatenate([faces[:, 0], faces[:, 1]])
    b = np.concatenate([faces[:, 1], faces[:, 2]])
    graph = coo_matrix((np.ones(a.shape[0]), (a, b)), shape=(vertex_count, vertex_count))
    _, label = connected_components(graph, directed=False)
    _, face_label = np.unique(label[faces[:, 0]], return_inverse=True)
    return face_label.reshape(-1)


def _edge_table(faces: np.ndarray, vertex_count: int):
    """Directed half-edges, their face, their undirected key, sorted by key, and counts."""
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    face_of = np.tile(np.arange(faces.shape[0]), 3)
    lo = directed.min(axis=1)
    hi = directed.max(axis=1)
    key = lo * vertex_count + hi
    order = np.argsort(key, kind='stable')
    key_sorted = key[order]
    uniq, start, counts = np.unique(key_sorted, return_index=True, return_counts=True)
    return directed, face_of, order, uniq, start, counts


def _orientation(faces, directed, face_of, order, start, counts):
    """Per-face flips that make the winding consistent across manifold edges.

    Works on the double cover of the face graph: node (t, s) is face t with flip
    s; an edge shared by two faces joins (a, s) to (b, s) when they traverse it in
    opposite directions (consistent) and to (b, 1 - s) otherwise. A face whose
    two nodes fall in one component lies on a non-orientable patch.

    Returns:
        (flip mask shape (F,) with the minority flipped in each patch, non-orientable
        face mask shape (F,)).
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    f_count = faces.shape[0]
    two = counts == 2
    p = order[start[two]]
    q = order[start[two] + 1]
    fa, fb = face_of[p], face_of[q]
    same = np.all(directed[p] == directed[q], axis=1)
    shift = np.where(same, f_count, 0)
    rows = np.concatenate([fa, fa + f_count])
    cols = np.concatenate([fb + shift, fb + f_count - shift])
    graph = coo_matrix((np.ones(rows.shape[0]), (rows, cols)), shape=(2 * f_count, 2 * f_count))
    _, label = connected_components(graph, directed=False)
    lab0, lab1 = label[:f_count], label[f_count:]
    bad = lab0 == lab1
    patch = np.minimum(lab0, lab1)
    flip = lab0 != patch
    size = np.bincount(patch)
    flipped = np.bincount(patch, weights=flip.astype(np.float64), minlength=size.shape[0])
    invert = 2 * flipped > size
    flip ^= invert[patch]
    flip &= ~bad
    return flip, bad


def validate_surface(vertices, faces, *, repair: Repair | str | bool = True,
                     weld_tolerance: float | None = None, centre: Sequence[float] | None = None,
                     name: str = 'mesh', min_edge_length: float | None = None,
                     parts: Parts | str = Parts.LARGEST) -> SurfaceMesh:
    """Check (and repair as far as ``repair`` allows) a closed triangle surface.

    Args:
        vertices: node positions [m], shape (vertex_count, 3).
        faces: triangle vertex indices, shape (face_count, 3).
        repair: :class:`Repair` level; True (default) is BASIC (weld, drop
            degenerate/duplicate faces and unused vertices, fix winding), False
            is NONE (every defect raises), CLOSE also closes the surface.
        weld_tolerance: merge distance [m]; default 1e-9 of the bbox diagonal.
        centre: optional object centre [m]; must lie strictly inside.
        name: used in error messages.
        min_edge_length: edges shorter than this [m] are rejected; default
            1e-9 of the bounding-box diagonal.
        parts: what CLOSE does with several parts (:class:`Parts`).

    Returns:
        A :class:`SurfaceMesh` with outward winding.

    Raises:
        MeshError: listing every defect found (counts, 0-based vertex indices
            into ``vertices`` as examples) and the fix.
    """
    mesh = _validate(vertices, faces, level=Repair.parse(repair), parts=Parts(parts),
                     weld_tolerance=weld_tolerance, min_edge_length=min_edge_length, name=name,
                     source=_Numbering(0, 'vertex indices into the given array (0-based)'),
                     extra=[])
    if centre is not None:
        _check_centre_arg(centre)
        check_centre(mesh.vertices, mesh.faces, np.asarray(centre, dtype=np.float64), name=name)
    return mesh


def _check_centre_arg(centre) -> None:
    c = np.asarray(centre, dtype=np.float64)
    if c.shape != (3,) or not np.all(np.isfinite(c)):
        raise ValueError(f'centre must be 3 finite numbers [m], got {centre!r}')


def _validate(vertices, faces, *, level: Repair, parts: Parts, weld_tolerance, min_edge_length,
              name: str, source: _Numbering, extra: list) -> SurfaceMesh:
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] < 4:
        raise MeshError(f'{name}: vertices must have shape (N, 3) with N >= 4, got {v.shape}.')
    if f.ndim != 2 or f.shape[1] != 3 or f.shape[0] < 4:
        raise MeshError(f'{name}: faces must be triangles, shape (F, 3) with F >= 4, got '
                        f'{f.shape}; triangulate quads/polygons first.')
    if not np.issubdtype(f.dtype, np.integer):
        if not np.all(np.isfinite(f)) or not np.all(np.mod(f, 1) == 0):
            raise MeshError(f'{name}: face indices must be integers.')
    f = f.astype(np.int64)
    if f.min() < 0 or f.max() >= v.shape[0]:
        raise MeshError(f'{name}: face indices out of range [0, {v.shape[0] - 1}] '
                        f'(min {int(f.min())}, max {int(f.max())}).')
    finite = np.isfinite(v).all(axis=1)
    if not finite.any():
        raise MeshError(f'{name}: no vertex has finite coordinates.')
    diag = float(np.linalg.norm(v[finite].max(axis=0) - v[finite].min(axis=0)))
    if diag <= 0:
        raise MeshError(f'{name}: all vertices coincide.')
    tol = 1e-9 * diag if weld_tolerance is None else float(weld_tolerance)
    if not np.isfinite(tol) or tol < 0:
        raise ValueError('weld_tolerance must be a finite number >= 0 [m], got '
                         f'{weld_tolerance!r}')
    min_edge = 1e-9 * diag if min_edge_length is None else float(min_edge_length)
    numbering = _Numbering(source.base, source.what, np.arange(v.shape[0]))
    state = _Pass(v, f, numbering, tol, min_edge, name, diag)
    defects = list(extra) + state.analyse(finite, parts)
    rank = _RANK[level]
    if any(d.rank > rank for d in defects):
        raise MeshError(_compose(name, level, defects, numbering.what))
    log = state.log
    log.details.extend(d.line(True) for d in defects)
    v, f, numbering = state.v, state.f, state.numbering
    if state.needs_close:
        v, f, numbering = _close(v, f, numbering, parts, log, name, tol, min_edge, diag)
    if log.any():
        _log.log(logging.WARNING if log.changed_shape() else logging.INFO,
                 '%s: repaired at level %s:\n  %s', name, level.name,
                 '\n  '.join(log.details))
    return SurfaceMesh(np.ascontiguousarray(v), np.ascontiguousarray(f, dtype=np.int64), log, name)


def _compose(name: str, level: Repair, defects: list, what: str) -> str:
    stop = [d for d in defects if d.rank > _RANK[level]]
    lines = [f'{name}: {len(stop)} defect{"s" if len(stop) > 1 else ""} that repair level '
             f'{level.name} does not repair (vertex numbers are {what}):']
    lines += [f'  - {d.line(False)}' for d in stop]
    fixable = [d for d in defects if d.rank <= _RANK[level]]
    if fixable:
        lines.append('  also found (this level would repair them):')
        lines += [f'  - {d.line(True)}' for d in fixable]
    return '\n'.join(lines)


def _close(v, f, numbering, parts, log, name, tol, min_edge, diag):
    """Repair.CLOSE: keep the largest closed part ourselves, or close the surface with MeshFix."""
    from scipy.spatial import cKDTree
    from .mesh_repair import close_surface
    result = close_surface(v, f, parts=parts, name=name)
    # Original vertices keep their exact coordinates: recover their file numbers by position.
    dist, idx = cKDTree(v).query(result.vertices, distance_upper_bound=max(tol, 1e-12 * diag))
    matched = np.isfinite(dist)
    origin = np.where(matched, numbering.origin[np.minimum(idx, v.shape[0] - 1)], -1)
    log.added_vertices = int((~matched).sum())
    log.holes_filled = result.holes_filled
    log.parts_dropped = result.parts_removed
    log.parts_joined = result.parts_joined
    log.details.append(f'MeshFix: {result.holes_filled} holes filled ({log.added_vertices} '
                       f'vertices added), {result.parts_removed} parts dropped'
                       + (', nearest open parts joined' if result.parts_joined else ''))
    after = _Numbering(numbering.base, numbering.what, origin)
    second = _Pass(result.vertices, result.faces, after, tol, min_edge, name, diag)
    defects = second.analyse(np.isfinite(result.vertices).all(axis=1), parts)
    left = [d for d in defects if d.rank > _RANK[Repair.BASIC]]
    if left:
        raise MeshError(f'{name}: MeshFix could not close the surface; still (vertex numbers are '
                        f'{after.what}, "new" = added by the fill):\n'
                        + '\n'.join(f'  - {d.line(False)}' for d in left)
                        + '\n  Remesh it (e.g. MeshLab: Remeshing, Simplification and '
                          'Reconstruction) or try parts=Parts.LARGEST.')
    for key in ('welded_vertices', 'degenerate_faces', 'duplicate_faces', 'unused_vertices',
                'flipped_faces'):
        setattr(log, key, getattr(log, key) + getattr(second.log, key))
    log.inverted = log.inverted or second.log.inverted
    log.details.extend(f'after MeshFix: {d.line(True)}' for d in defects)
    return second.v, second.f, second.numbering


class _Pass:
    """One analysis pass: finds every defect and applies the BASIC repairs as it goes.

    The BASIC repairs are always applied to the working copy, so that what is
    found after them (holes, parts, winding) is what a repaired mesh would
    have; whether the level allows them is decided afterwards from the defects.
    """

    def __init__(self, v, f, numbering, tol, min_edge, name, diag):
        self.v, self.f, self.numbering = v, f, numbering
        self.tol, self.min_edge, self.name, self.diag = tol, min_edge, name, diag
        self.log = RepairLog()
        self.needs_close = False

    def analyse(self, finite: np.ndarray, parts: Parts) -> list:
        v, f, num = self.v, self.f, self.numbering
        out: list[_Defect] = []
        log = self.log

        # Non-finite coordinates: nothing to repair them with. Faces using them are set
        # aside so that the rest can still be checked and reported.
        if not finite.all():
            bad_faces = ~finite[f].all(axis=1)
            bad = np.flatnonzero(~finite & np.isin(np.arange(v.shape[0]), f[bad_faces]))
            if bad.size:
                out.append(_Defect(_NEVER, f'{bad.size} vertices have NaN or infinite coordinates '
                                           f'(e.g. {num.vertex_list(bad)})',
                                           'fix or remove them in the source file.'))
                f = f[~bad_faces]

        # Weld vertices within the tolerance (UV seams, STL soups, scanner noise).
        rep = _weld_map(v, self.tol, finite)
        merged = np.flatnonzero(rep != np.arange(v.shape[0]))
        if merged.size:
            ex = ', '.join(f'{num.label(i)} onto {num.label(rep[i])}' for i in merged[:3])
            out.append(_Defect(1, f'{merged.size} duplicate vertices (within {self.tol:.3g} m of '
                                  f'another; e.g. {ex})',
                               'load with repair=Repair.BASIC to weld them', 'welded'))
            log.welded_vertices = int(merged.size)
            f = rep[f]

        # Zero-length edges between distinct vertices (welding removes those within the weld
        # tolerance; what is left would make spring directions undefined).
        edges = unique_edges(f)
        edges = edges[edges[:, 0] != edges[:, 1]]
        length = np.linalg.norm(v[edges[:, 1]] - v[edges[:, 0]], axis=1)
        short = length < self.min_edge
        if short.any():
            out.append(_Defect(_NEVER, f'{int(short.sum())} zero-length edges (shorter than '
                                       f'{self.min_edge:.3g} m; e.g. vertices '
                                       f'{num.edges(edges[short])})',
                               'weld the vertices (a larger weld_tolerance) or remesh.'))

        # Degenerate faces: repeated index or zero area.
        repeated = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 2] == f[:, 0])
        area2 = np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
        degenerate = repeated | (area2 <= self.min_edge * self.min_edge)
        if degenerate.any():
            k = np.flatnonzero(degenerate)
            out.append(_Defect(1, f'{k.size} degenerate faces (zero area or a repeated vertex; '
                                  f'e.g. the face on vertices {num.vertices(f[k[0]])})',
                               'load with repair=Repair.BASIC to drop them', 'dropped'))
            log.degenerate_faces = int(k.size)
            f = f[~degenerate]

        # Duplicate faces (same vertex set, either winding): keep the first.
        key = np.sort(f, axis=1)
        order = np.lexsort(key.T[::-1])
        dup_sorted = np.all(key[order[1:]] == key[order[:-1]], axis=1)
        dup = np.zeros(f.shape[0], dtype=bool)
        dup[order[1:][dup_sorted]] = True     # lexsort is stable: the later copies
        if dup.any():
            k = np.flatnonzero(dup)
            out.append(_Defect(1, f'{k.size} duplicate faces (e.g. the face on vertices '
                                  f'{num.vertices(f[k[0]])})',
                               'load with repair=Repair.BASIC to drop them', 'dropped'))
            log.duplicate_faces = int(k.size)
            f = f[~dup]
        if f.shape[0] == 0:
            raise MeshError(_compose(self.name, Repair.NONE, out + [_Defect(
                _NEVER, 'no faces are left after dropping the defective ones',
                'export the mesh again.')],
                num.what))

        # Unused vertices (those welded onto another are not counted again).
        used = np.zeros(v.shape[0], dtype=bool)
        used[f.reshape(-1)] = True
        unused = np.flatnonzero(~used & (rep == np.arange(v.shape[0])))
        if unused.size:
            out.append(_Defect(1, f'{unused.size} vertices are not used by any face (e.g. '
                                  f'{num.vertex_list(unused)})',
                               'load with repair=Repair.BASIC to drop them', 'dropped'))
            log.unused_vertices = int(unused.size)
        if not used.all():
            remap = np.cumsum(used) - 1
            v = v[used]
            f = remap[f]
            num = _Numbering(num.base, num.what, num.origin[used])

        # Closed and 2-manifold: every undirected edge in exactly two faces.
        n = v.shape[0]
        directed, face_of, order, uniq, start, counts = _edge_table(f, n)
        ukeys = np.stack([uniq // n, uniq % n], axis=1)
        boundary = counts == 1
        over = counts > 2
        if over.any():
            ex = ', '.join(f'{num.label(a)}-{num.label(b)} in {c} faces'
                           for (a, b), c in zip(ukeys[over][:3], counts[over][:3]))
            out.append(_Defect(2, f'{int(over.sum())} non-manifold edges shared by more than two '
                                  f'faces (e.g. vertices {ex})',
                               'repair=Repair.CLOSE cuts them (MeshFix), or split the mesh into '
                               'separate closed surfaces', 'cut by MeshFix'))
            log.non_manifold_edges = int(over.sum())
        if boundary.any():
            holes = self._holes(ukeys[boundary], n)
            sizes = sorted(np.bincount(holes).tolist(), reverse=True)
            out.append(_Defect(2, f'not watertight, {int(boundary.sum())} boundary edges in '
                                  f'{len(sizes)} hole{"s" if len(sizes) > 1 else ""} (edges per '
                                  f'hole: {sizes[:8]}{"..." if len(sizes) > 8 else ""}; e.g. '
                                  f'vertices {num.edges(ukeys[boundary])})',
                               'close the holes: repair=Repair.CLOSE fills them (MeshFix), or '
                               'fill them in a mesh editor before loading', 'filled by MeshFix'))
            log.boundary_edges = int(boundary.sum())

        # Separate parts.
        part = _components(f, n)
        part_count = int(part.max()) + 1
        open_edge = np.zeros(f.shape[0], dtype=bool)
        bad_keys = ~(counts == 2)
        if bad_keys.any():
            bad_half = np.repeat(bad_keys, counts)     # per sorted half-edge
            open_edge[face_of[order[bad_half]]] = True
        part_open = np.bincount(part, weights=open_edge, minlength=part_count) > 0
        if part_count > 1:
            sizes = np.bincount(part)
            how = {Parts.LARGEST: 'repair=Repair.CLOSE keeps the largest (parts=Parts.LARGEST)',
                   Parts.MERGE: 'repair=Repair.CLOSE joins the nearest open ones '
                                '(parts=Parts.MERGE)',
                   Parts.REJECT: 'parts=Parts.REJECT refuses them'}[parts]
            rank = _NEVER if parts is Parts.REJECT else 2
            out.append(_Defect(rank, f'{part_count} separate components (parts) (face counts '
                                     f'{sorted(sizes.tolist(), reverse=True)[:5]}; '
                                     f'{int(part_open.sum())} of them open)',
                               f'{how}; or simulate one closed surface per model: split the file '
                               'or delete the extra parts',
                               {Parts.LARGEST: 'the largest kept',
                                Parts.MERGE: 'joined by MeshFix', Parts.REJECT: ''}[parts]))

        # Consistent winding across the manifold edges, then outward per closed part.
        flip, nonorientable = _orientation(f, directed, face_of, order, start, counts)
        if nonorientable.any():
            k = np.flatnonzero(nonorientable)
            out.append(_Defect(_NEVER, f'the surface is not orientable ({k.size} faces on a '
                                       'Moebius-like patch, e.g. the face on vertices '
                                       f'{num.vertices(f[k[0]])})',
                               'it cannot enclose a volume: remesh it.'))
        if flip.any():
            k = np.flatnonzero(flip)
            out.append(_Defect(1, f'inconsistent winding ({k.size} faces wound against their '
                                  f'neighbours; e.g. the face on vertices '
                                  f'{num.vertices(f[k[0]])})',
                               'load with repair=Repair.BASIC to fix it', 'turned'))
            log.flipped_faces = int(k.size)
            f = f.copy()
            f[flip] = f[flip][:, ::-1]
        a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
        det = np.einsum('ij,ij->i', a - v.mean(axis=0), np.cross(b - a, c - a))
        part_volume = np.bincount(part, weights=det, minlength=part_count) / 6.0
        closed = ~part_open
        tiny = 1e-12 * self.diag ** 3
        flat = closed & (np.abs(part_volume) <= tiny)
        if flat.any():
            out.append(_Defect(_NEVER, f'zero enclosed volume ({int(flat.sum())} closed part(s) '
                                       'are flat)',
                               'the surface is flat: it cannot enclose a volume.'))
        inward = closed & (part_volume < -tiny)
        if inward.any() and not nonorientable.any():
            out.append(_Defect(1, f'faces are wound inward (negative enclosed volume, '
                                  f'{int(inward.sum())} of {part_count} parts)',
                               'load with repair=Repair.BASIC to flip them', 'turned outward'))
            log.inverted = True
            turn = inward[part]
            f = f.copy()
            f[turn] = f[turn][:, ::-1]

        self.v, self.f, self.numbering = v, f, num
        self.needs_close = bool(over.any() or boundary.any() or part_count > 1)
        return out

    @staticmethod
    def _holes(boundary_edges: np.ndarray, n: int) -> np.ndarray:
        """Hole label per boundary edge (edges of one boundary loop share a label)."""
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components
        a, b = boundary_edges[:, 0], boundary_edges[:, 1]
        graph = coo_matrix((np.ones(a.shape[0]), (a, b)), shape=(n, n))
        _, label = connected_components(graph, directed=False)
        _, hole = np.unique(label[a], return_inverse=True)
        return hole.reshape(-1)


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


def check_centre(vertices: np.ndarray, faces: np.ndarray, centre: np.ndarray, *,
                 name: str = 'mesh') -> None:
    """Raise MeshError if ``centre`` is outside the surface or on it."""
    dist = _point_surface_distance(vertices, faces, centre)
    diag = float(np.linalg.norm(vertices.max(axis=0) - vertices.min(axis=0)))
    if dist < 1e-6 * diag:
        raise MeshError(f'{name}: the centre {np.round(centre, 6).tolist()} m lies on the '
                        'surface; give a point strictly inside the object.')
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
