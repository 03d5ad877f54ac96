"""Local surface refinement inside a sphere of influence, with property re-estimation.

Irregular node density is the point of the method (METHOD.md): detail goes
where the tool touches. :func:`refine_region` subdivides the triangles that
meet a sphere (centre, radius) and closes the border conformingly, so the
result is again one closed, 2-manifold, consistently wound surface without
T-junctions. :func:`refine_model` does the same to a built model and its
state mid-simulation: properties are re-estimated on the refined mesh
(same total mass, same scheme) and the state is carried over (old nodes keep
their positions and velocities; new nodes are interpolated from their
parents), so the shape does not jump.

Refinement rule (one pass)
    1. *Selection*: a triangle is selected when the closed ball (centre,
       radius) intersects it, i.e. the closest point of the triangle to the
       centre is within ``radius``. This contains the "a vertex inside" and
       "the centroid inside" rules and also catches large triangles that the
       ball cuts without containing any of their vertices.
    2. *Red split*: every edge of a selected triangle is split at a new node.
    3. *Conforming closure* (longest-edge / Rivara rule): any triangle with a
       split edge also splits its longest edge (ties broken by edge index);
       this propagates until stable. It terminates because the longest edge
       strictly grows along each propagation path, and it keeps the angles
       bounded away from zero under repeated refinement (bisection through
       the longest edge never halves the smallest angle more than once).
    4. *Splitting*: 3 split edges -> 4 triangles (1-to-4, children similar to
       the parent); 1 split edge (the longest) -> 2 triangles; 2 split edges
       (the longest and one other) -> 3 triangles (bisect the longest, then
       join the two new nodes). Every child keeps its parent's winding.

Placement of new nodes (:class:`RefinementMethod`)
    * ``midpoint``: the edge midpoint. The piecewise-linear surface is
      unchanged, so the enclosed volume (and the rest shape) is kept exactly;
      this is the default because the re-estimation experiment must compare
      the *same* body at two densities.
    * ``butterfly``: the interpolating 8-point butterfly mask
      (1/2, 1/2 on the edge, 1/8, 1/8 on the opposite nodes, -1/16 on the
      four wing nodes). Old nodes stay where they are (needed for the state
      transfer) and the new nodes lie close to the smooth surface through
      them: on a sphere the volume moves towards the sphere's.
    * ``loop``: Loop's edge mask (3/8, 3/8 on the edge, 1/8, 1/8 on the
      opposite nodes) *without* Loop's vertex smoothing, because old nodes
      must keep their positions. Offered because it is the familiar mask;
      on a convex surface it pulls new nodes inward (volume shrinks
      slightly), so prefer ``butterfly`` for a smooth result.

Every new node is a fixed linear combination of old nodes
(:attr:`RefinementResult.interpolation`); the same weights carry positions,
velocities, rest positions and anchors, which is what makes the state
transfer jump-free.
"""
from __future__ import annotations

from dataclasses import dataclass
import enum
from typing import Sequence

import numpy as np
import scipy.sparse as sp

from deformable_haptics_common.validation import check_int, check_real, check_vector

from .mesh import SurfaceMesh

__all__ = [
    'RefinementMethod',
    'SelectionConfiguration',
    'RefinementResult',
    'refine_region',
    'faces_touching_ball',
    'refine_model',
]


class RefinementMethod(enum.Enum):
    """Where new edge nodes are placed (see the module docstring)."""

    MIDPOINT = 'midpoint'
    BUTTERFLY = 'butterfly'
    LOOP = 'loop'


class SelectionConfiguration(enum.Enum):
    """Which node positions the sphere of influence is tested against."""

    REST = 'rest'
    DEFORMED = 'deformed'


@dataclass(frozen=True)
class RefinementResult:
    """The refined mesh and how it relates to the input mesh.

    Attributes:
        mesh: the refined surface. Its first ``old_vertex_count`` vertices are
            the input vertices, unchanged and in the same order.
        old_vertex_count: vertex count of the input mesh.
        interpolation: sparse (new_vertex_count_total, old_vertex_count) CSR
            matrix W with rows summing to 1; ``W @ x_old`` gives any nodal
            quantity (positions [m], velocities [m/s], ...) on the refined
            mesh. Rows of old vertices are the identity. Butterfly weights may
            be negative.
        new_vertex_edges: for each new vertex (row k is vertex
            ``old_vertex_count + k``) the two end nodes of the edge it splits,
            as indices into the *refined* mesh (always smaller than the new
            vertex's index), shape (new_vertex_count, 2), int64.
        face_parent: for each refined face, the input face it lies in,
            shape (refined_face_count,), int64.
        split_face_mask: input faces that were subdivided (selected or by the
            closure), shape (input_face_count,), bool.
        selected_face_mask: input faces selected by the sphere in the first
            pass, shape (input_face_count,), bool.
        method: the node placement used.
        levels: passes performed that changed the mesh.
    """

    mesh: SurfaceMesh
    old_vertex_count: int
    interpolation: sp.csr_matrix
    new_vertex_edges: np.ndarray
    face_parent: np.ndarray
    split_face_mask: np.ndarray
    selected_face_mask: np.ndarray
    method: RefinementMethod
    levels: int

    @property
    def new_vertex_count(self) -> int:
        """Number of vertices added."""
        return int(self.mesh.vertex_count - self.old_vertex_count)

    @property
    def is_noop(self) -> bool:
        """True when nothing was refined (the sphere met no triangle)."""
        return self.new_vertex_count == 0

    def interpolate(self, values: np.ndarray) -> np.ndarray:
        """Carry a nodal quantity to the refined mesh.

        Args:
            values: per old vertex, shape (old_vertex_count,) or
                (old_vertex_count, k).

        Returns:
            Per refined vertex, shape (vertex_count,) or (vertex_count, k);
            old vertices' values are copied bit-exactly.
        """
        v = np.asarray(values)
        if v.shape[:1] != (self.old_vertex_count,):
            raise ValueError(f'values must have {self.old_vertex_count} rows (one per old '
                             f'vertex), got shape {v.shape}')
        out = np.asarray(self.interpolation @ v.astype(np.float64, copy=False))
        # Exact copy for old nodes: the sparse product adds 0-weight terms only,
        # but copying makes "old nodes keep their state" hold bit for bit.
        out[:self.old_vertex_count] = v
        return out


# ---------------------------------------------------------------------------
# argument checking


def _as_method(method) -> RefinementMethod:
    if isinstance(method, RefinementMethod):
        return method
    if isinstance(method, str):
        try:
            return RefinementMethod(method.lower())
        except ValueError:
            pass
    raise ValueError(f'method must be one of {[m.value for m in RefinementMethod]} '
                     f'(or a RefinementMethod), got {method!r}')


def _mesh_arrays(mesh) -> tuple[np.ndarray, np.ndarray]:
    if not hasattr(mesh, 'vertices') or not hasattr(mesh, 'faces'):
        raise TypeError(f'mesh must be a SurfaceMesh (with .vertices and .faces), got '
                        f'{type(mesh).__name__}')
    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.faces)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f'mesh.vertices must have shape (N, 3), got {v.shape}')
    if f.ndim != 2 or f.shape[1] != 3 or not np.issubdtype(f.dtype, np.integer):
        raise ValueError(f'mesh.faces must be integer triangles, shape (F, 3), got '
                         f'{f.shape} {f.dtype}')
    if f.size and (f.min() < 0 or f.max() >= v.shape[0]):
        raise ValueError('mesh.faces index vertices out of range')
    return v, f.astype(np.int64, copy=False)


# ---------------------------------------------------------------------------
# geometry


def faces_touching_ball(vertices: np.ndarray, faces: np.ndarray, centre: Sequence[float],
                        radius: float) -> np.ndarray:
    """Triangles that the closed ball (centre, radius) intersects.

    Args:
        vertices: node positions [m], shape (N, 3).
        faces: triangles, shape (F, 3), int.
        centre: ball centre [m], shape (3,).
        radius: ball radius [m], > 0.

    Returns:
        Mask of the intersected faces, shape (F,), bool.
    """
    c = check_vector('centre', centre, (3,))
    r = check_real('radius', radius, lo=0.0, lo_open=True)
    a = vertices[faces[:, 0]]
    b = vertices[faces[:, 1]]
    d = vertices[faces[:, 2]]
    r2 = r * r

    def segment_dist2(p, q):
        pq = q - p
        t = np.einsum('ij,ij->i', c - p, pq) / np.maximum(np.einsum('ij,ij->i', pq, pq), 1e-300)
        t = np.clip(t, 0.0, 1.0)
        x = p + t[:, None] * pq
        return np.einsum('ij,ij->i', x - c, x - c)

    # The closest point is on an edge, or inside the triangle at the
    # projection of the centre onto its plane.
    hit = (segment_dist2(a, b) <= r2) | (segment_dist2(b, d) <= r2) | (segment_dist2(d, a) <= r2)
    n = np.cross(b - a, d - a)
    nn = np.einsum('ij,ij->i', n, n)
    h = np.einsum('ij,ij->i', c - a, n)
    ok = nn > 0
    plane_d2 = np.where(ok, h * h / np.where(ok, nn, 1.0), np.inf)
    proj = c - (h / np.where(ok, nn, 1.0))[:, None] * n
    # Inside test: the projection is on the inner side of all three edges.
    inside = np.ones(faces.shape[0], dtype=bool)
    for p, q in ((a, b), (b, d), (d, a)):
        inside &= np.einsum('ij,ij->i', np.cross(q - p, proj - p), n) >= 0
    hit |= ok & inside & (plane_d2 <= r2)
    return hit


def _edge_table(faces: np.ndarray):
    """Unique edges and, per face corner k, the edge (f[k], f[k+1])."""
    fc = faces.shape[0]
    directed = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    key = np.sort(directed, axis=1)
    edges, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    if np.any(counts != 2):
        raise ValueError(f'mesh must be closed and 2-manifold (every edge in exactly two faces; '
                         f'{int(np.sum(counts != 2))} edges are not); validate it with '
                         'deformable_sim.mesh.validate_surface first')
    face_edges = inverse.reshape(-1).reshape(3, fc).T.copy()  # (F, 3): edge k = (f[k], f[k+1])
    return edges, face_edges


def _edge_opposites(faces: np.ndarray, face_edges: np.ndarray, edge_count: int):
    """For each edge its two faces and the vertex opposite to it in each."""
    fc = faces.shape[0]
    edge_faces = np.full((edge_count, 2), -1, dtype=np.int64)
    edge_opp = np.full((edge_count, 2), -1, dtype=np.int64)
    flat_e = face_edges.T.reshape(-1)                  # corner-major: k * F + f
    flat_f = np.tile(np.arange(fc), 3)
    flat_o = np.concatenate([faces[:, 2], faces[:, 0], faces[:, 1]])  # opposite of edge k
    order = np.argsort(flat_e, kind='stable')
    e_sorted = flat_e[order]
    first = np.ones(order.shape[0], dtype=bool)
    first[1:] = e_sorted[1:] != e_sorted[:-1]
    slot = np.where(first, 0, 1)
    edge_faces[e_sorted, slot] = flat_f[order]
    edge_opp[e_sorted, slot] = flat_o[order]
    return edge_faces, edge_opp


def _close_marks(vertices, faces, edges, face_edges, marked):
    """Propagate edge marks by the longest-edge rule until stable (in place)."""
    length = np.linalg.norm(vertices[edges[:, 1]] - vertices[edges[:, 0]], axis=1)
    # Strict total order on edges: by length, ties by index, so "longest" is unique
    # and the propagation provably terminates.
    rank = np.empty(edges.shape[0], dtype=np.int64)
    rank[np.lexsort((np.arange(edges.shape[0]), length))] = np.arange(edges.shape[0])
    longest_corner = np.argmax(rank[face_edges], axis=1)
    longest_edge = face_edges[np.arange(faces.shape[0]), longest_corner]
    while True:
        touched = marked[face_edges].any(axis=1)
        need = touched & ~marked[longest_edge]
        if not need.any():
            return longest_corner
        marked[longest_edge[need]] = True


def _refine_once(vertices, faces, selected, method, sharp=None):
    """One pass of refinement.

    Returns (new faces, W (N+K, N) sparse, split edge ends (K, 2), face parent, split mask).
    """
    n = vertices.shape[0]
    fc = faces.shape[0]
    edges, face_edges = _edge_table(faces)
    marked = np.zeros(edges.shape[0], dtype=bool)
    marked[face_edges[selected].reshape(-1)] = True
    longest_corner = _close_marks(vertices, faces, edges, face_edges, marked)

    split_edges = np.flatnonzero(marked)
    k = split_edges.shape[0]
    edge_vertex = np.full(edges.shape[0], -1, dtype=np.int64)
    edge_vertex[split_edges] = n + np.arange(k)
    ends = edges[split_edges]

    # Interpolation weights of the new nodes.
    if method is RefinementMethod.MIDPOINT:
        rows = np.repeat(np.arange(k), 2)
        cols = ends.reshape(-1)
        vals = np.full(2 * k, 0.5)
    else:
        edge_faces, edge_opp = _edge_opposites(faces, face_edges, edges.shape[0])
        a, b = ends[:, 0], ends[:, 1]
        c, d = edge_opp[split_edges, 0], edge_opp[split_edges, 1]
        if method is RefinementMethod.LOOP:
            rows = np.repeat(np.arange(k), 4)
            cols = np.stack([a, b, c, d], axis=1).reshape(-1)
            vals = np.tile([3 / 8, 3 / 8, 1 / 8, 1 / 8], k)
        else:
            # Wings: across the four outer edges of the two faces of (a, b).
            # Edge id from a vertex pair, vectorised through a sorted key search.
            key = edges[:, 0] * np.int64(n) + edges[:, 1]
            order = np.argsort(key)

            def edge_id(p, q):
                lo, hi = np.minimum(p, q), np.maximum(p, q)
                pos = np.searchsorted(key[order], lo * np.int64(n) + hi)
                return order[pos]

            f0, f1 = edge_faces[split_edges, 0], edge_faces[split_edges, 1]
            wings = []
            for opp, face in ((c, f0), (d, f1)):
                for end in (a, b):
                    e = edge_id(end, opp)
                    other = np.where(edge_faces[e, 0] == face, edge_opp[e, 1], edge_opp[e, 0])
                    wings.append(other)
            rows = np.repeat(np.arange(k), 8)
            cols = np.stack([a, b, c, d] + wings, axis=1).reshape(-1)
            vals = np.tile([1 / 2, 1 / 2, 1 / 8, 1 / 8, -1 / 16, -1 / 16, -1 / 16, -1 / 16], k)
    new_rows = sp.csr_matrix((vals, (rows, cols)), shape=(k, n))
    if sharp is not None and method is not RefinementMethod.MIDPOINT:
        # Edges between two sharp nodes (a clamped base, a crease) are split
        # at their midpoint whatever the method, so such a boundary stays put.
        on_sharp = (sharp[ends[:, 0]] & sharp[ends[:, 1]]).astype(np.float64)
        mid = sp.csr_matrix((np.full(2 * k, 0.5), (np.repeat(np.arange(k), 2), ends.reshape(-1))),
                            shape=(k, n))
        new_rows = (sp.diags(on_sharp) @ mid + sp.diags(1.0 - on_sharp) @ new_rows).tocsr()
        new_rows.eliminate_zeros()
    w = sp.vstack([sp.identity(n, format='csr'), new_rows], format='csr')
    w.sum_duplicates()

    # Split the faces, rotated so corner 0 starts the longest edge.
    fm = marked[face_edges]                       # (F, 3)
    count = fm.sum(axis=1)
    rot = longest_corner
    idx = (rot[:, None] + np.arange(3)[None, :]) % 3
    ar = np.arange(fc)[:, None]
    fr = faces[ar, idx]                           # (a, b, c), longest edge (a, b)
    mr = fm[ar, idx]                              # marks of (ab, bc, ca)
    vr = edge_vertex[face_edges[ar, idx]]         # new node on (ab, bc, ca) or -1
    A, B, C = fr[:, 0], fr[:, 1], fr[:, 2]
    M, Nn, P = vr[:, 0], vr[:, 1], vr[:, 2]

    out, parent = [], []

    def emit(mask, *tris):
        ids = np.flatnonzero(mask)
        for t in tris:
            out.append(np.stack([x[ids] for x in t], axis=1))
            parent.append(ids)

    # Untouched faces keep their exact corner order (not the rotated one).
    emit(count == 0, tuple(faces[:, k] for k in range(3)))
    emit(count == 3, (A, M, P), (M, B, Nn), (P, Nn, C), (M, Nn, P))
    emit((count == 1), (A, M, C), (M, B, C))
    two = count == 2
    emit(two & mr[:, 1], (A, M, C), (M, B, Nn), (M, Nn, C))
    emit(two & mr[:, 2], (A, M, P), (M, C, P), (M, B, C))
    # Sanity: every split face has its longest edge split (closure invariant).
    assert not np.any((count > 0) & ~mr[:, 0])
    new_faces = np.concatenate(out).astype(np.int64)
    face_parent = np.concatenate(parent).astype(np.int64)
    order = np.argsort(face_parent, kind='stable')  # children next to each other, by parent
    return new_faces[order], w, ends, face_parent[order], count > 0


def refine_region(mesh: SurfaceMesh, *, centre: Sequence[float], radius: float,
                  method: RefinementMethod | str = RefinementMethod.MIDPOINT, levels: int = 1,
                  min_edge_length: float | None = None,
                  selection_vertices: np.ndarray | None = None,
                  sharp_vertices: np.ndarray | None = None) -> RefinementResult:
    """Refine a closed surface inside a sphere of influence.

    Args:
        mesh: closed, 2-manifold, consistently wound surface (a validated
            :class:`~deformable_sim.mesh.SurfaceMesh`).
        centre: centre of the sphere of influence [m], shape (3,).
        radius: its radius [m], > 0.
        method: node placement, ``'midpoint'`` (volume-exact),
            ``'butterfly'`` (smooth, interpolating) or ``'loop'`` (Loop's edge
            mask without vertex smoothing).
        levels: passes; each pass re-selects the (now finer) triangles that
            meet the sphere, so the node spacing inside shrinks by 2**levels.
        min_edge_length: selected triangles whose longest edge is shorter
            than this [m] are not split further (a cap on the density);
            None for no cap. The closure may still split such triangles to
            stay conforming.
        selection_vertices: positions [m] the sphere is tested against,
            shape (vertex_count, 3) (e.g. the deformed configuration); default
            ``mesh.vertices``. New nodes are placed from ``mesh.vertices``.
        sharp_vertices: mask of nodes, shape (vertex_count,) bool, whose
            connecting edges are always split at the midpoint (e.g. a clamped
            flat base that smooth placement would bulge); a new node on such
            an edge is sharp too. Default none.

    Returns:
        The refined mesh and the parent mapping. If the sphere meets no
        triangle the result is a no-op (``is_noop``) whose mesh is the input.

    Raises:
        ValueError: a bad argument, naming it.
        TypeError: ``mesh`` is not a mesh.
    """
    v, f = _mesh_arrays(mesh)
    c = check_vector('centre', centre, (3,))
    r = check_real('radius', radius, lo=0.0, lo_open=True)
    m = _as_method(method)
    lv = check_int('levels', levels, lo=1)
    cap = None if min_edge_length is None else check_real('min_edge_length', min_edge_length,
                                                          lo=0.0, lo_open=True)
    if selection_vertices is None:
        sel_v = v
    else:
        sel_v = np.asarray(selection_vertices, dtype=np.float64)
        if sel_v.shape != v.shape or not np.all(np.isfinite(sel_v)):
            raise ValueError(f'selection_vertices must be finite with shape {v.shape} (one row '
                             f'per mesh vertex), got {sel_v.shape}')

    if sharp_vertices is None:
        sharp = None
    else:
        sharp = np.asarray(sharp_vertices)
        if sharp.dtype != bool or sharp.shape != (v.shape[0],):
            raise ValueError(f'sharp_vertices must be a bool mask of shape ({v.shape[0]},), got '
                             f'{sharp.dtype} {sharp.shape}')
    n0, f0 = v.shape[0], f.shape[0]
    w_total = sp.identity(n0, format='csr')
    ends_all = []
    face_parent = np.arange(f0, dtype=np.int64)
    selected_first = None
    done = 0
    for _ in range(lv):
        sel = faces_touching_ball(sel_v, f, c, r)
        if cap is not None:
            ln = np.linalg.norm(v[f] - v[np.roll(f, -1, axis=1)], axis=2).max(axis=1)
            sel &= ln >= cap
        if selected_first is None:
            selected_first = sel.copy()
        if not sel.any():
            break
        f, w_step, ends, parent_step, _ = _refine_once(v, f, sel, m, sharp)
        if sharp is not None:
            sharp = np.concatenate([sharp, sharp[ends[:, 0]] & sharp[ends[:, 1]]])
        v = np.asarray(w_step @ v)
        sel_v = np.asarray(w_step @ sel_v)
        w_total = (w_step @ w_total).tocsr()
        ends_all.append(ends)
        face_parent = face_parent[parent_step]
        done += 1
    if done == 0:
        return RefinementResult(
            mesh=mesh if isinstance(mesh, SurfaceMesh) else SurfaceMesh(v.copy(), f.copy()),
            old_vertex_count=n0, interpolation=w_total,
            new_vertex_edges=np.zeros((0, 2), dtype=np.int64), face_parent=face_parent,
            split_face_mask=np.zeros(f0, dtype=bool),
            selected_face_mask=np.zeros(f0, dtype=bool), method=m, levels=0)
    w_total.eliminate_zeros()
    # Old vertices bit-exact (the products above only multiply by 1.0 and add 0s).
    v[:n0] = np.asarray(mesh.vertices, dtype=np.float64)
    split = np.bincount(face_parent, minlength=f0) > 1
    name = getattr(mesh, 'name', 'mesh')
    out = SurfaceMesh(np.ascontiguousarray(v), np.ascontiguousarray(f), name=f'{name}+refined')
    return RefinementResult(
        mesh=out, old_vertex_count=n0, interpolation=w_total,
        new_vertex_edges=np.concatenate(ends_all).astype(np.int64), face_parent=face_parent,
        split_face_mask=split, selected_face_mask=selected_first, method=m, levels=done)


def _as_selection(value) -> SelectionConfiguration:
    if isinstance(value, SelectionConfiguration):
        return value
    if isinstance(value, str):
        try:
            return SelectionConfiguration(value.lower())
        except ValueError:
            pass
    raise ValueError(f'select_on must be one of {[s.value for s in SelectionConfiguration]}, '
                     f'got {value!r}')


def refine_model(model, state, *, centre: Sequence[float], radius: float,
                 method: RefinementMethod | str = RefinementMethod.MIDPOINT, levels: int = 1,
                 min_edge_length: float | None = None,
                 select_on: SelectionConfiguration | str = SelectionConfiguration.DEFORMED,
                 scheme=None, material=None):
    """Refine a built model and carry its state over (usable mid-simulation).

    The rest mesh is refined with :func:`refine_region`; properties are
    re-estimated on the refined mesh by :func:`~deformable_sim.model.build_model`
    with the same scheme, material (so the same total mass) and centre;
    fixed nodes stay fixed and a new node is fixed when both ends of the edge
    it splits are (such edges are always split at the midpoint, so a clamped
    base stays flat). The state is transferred with the refinement's
    interpolation weights:

    * old nodes keep their positions and velocities bit for bit;
    * new nodes get the weighted positions of their parents in the *deformed*
      configuration and the weighted velocities; their rest positions and
      inner-spring anchors are the same weights applied to the *rest*
      configuration (old anchors are kept).

    With ``method='midpoint'`` the deformed surface is the same
    piecewise-linear surface before and after, so the shape and the enclosed
    volume do not change at all. Linear momentum is conserved (exactly for
    barycentric lumping, ``Scheme.C_BARYCENTRIC``, whose masses satisfy
    ``W^T m_new = m_old``; to ~1e-4 for eq. 2's distance weights). Kinetic
    energy therefore cannot rise; it drops where the velocity field is not
    resolved by the coarse mesh (new nodes take the mean velocity of their
    parents, an inelastic merge): by at most 3/8 for a single moving node,
    7-37 % measured under a point press, < 0.5 % for a smooth field. Scheme A
    (M/N on every node) moves mass density into the refined region, so there
    kinetic energy can rise.

    Args:
        model: the :class:`~deformable_sim.model.Model` to refine.
        state: its current :class:`~deformable_sim.model.State`.
        centre: centre of the sphere of influence [m], shape (3,) (e.g. the
            tool position).
        radius: its radius [m].
        method: node placement (see :class:`RefinementMethod`).
        levels: refinement passes.
        min_edge_length: density cap [m] (see :func:`refine_region`).
        select_on: test the sphere against the deformed (default: where the
            tool touches) or the rest configuration.
        scheme: estimation scheme for the refined model; default the model's.
        material: material for the refined model; default the model's.

    Returns:
        (new_model, new_state, result). When nothing is refined
        (``result.is_noop``) the input model and a copy of the state come back.

    Raises:
        ValueError: a bad argument, naming it.
        TypeError: ``model`` or ``state`` of the wrong type.
    """
    from .model import Model, Scheme, State, build_model

    if not isinstance(model, Model):
        raise TypeError(f'model must be a Model, got {type(model).__name__}')
    if not isinstance(state, State):
        raise TypeError(f'state must be a State, got {type(state).__name__}')
    n = model.particle_count
    for name in ('particle_q', 'particle_qd'):
        arr = getattr(state, name)
        if arr.shape != (n, 3) or not np.all(np.isfinite(arr)):
            raise ValueError(f'state.{name} must be finite with shape ({n}, 3) to match the '
                             f'model, got {arr.shape}')
    sel = _as_selection(select_on)
    scheme = model.scheme if scheme is None else Scheme.parse(scheme)
    material = model.material if material is None else material

    rest = SurfaceMesh(model.particle_rest_q, model.tri_indices, name=model.mesh.name)
    result = refine_region(
        rest, centre=centre, radius=radius, method=method, levels=levels,
        min_edge_length=min_edge_length,
        selection_vertices=state.particle_q if sel is SelectionConfiguration.DEFORMED else None,
        sharp_vertices=model.particle_fixed if model.particle_fixed.any() else None)
    if result.is_noop:
        return model, state.copy(), result

    fixed = np.concatenate([model.particle_fixed, np.zeros(result.new_vertex_count, dtype=bool)])
    for k, (a, b) in enumerate(result.new_vertex_edges):
        # Ends always have smaller indices, so one forward sweep suffices.
        fixed[n + k] = fixed[a] and fixed[b]
    new_model = build_model(result.mesh, scheme=scheme, material=material, centre=model.centre,
                            fixed_nodes=fixed)
    new_model.inner_anchor = np.ascontiguousarray(result.interpolate(model.inner_anchor))
    new_state = State(np.ascontiguousarray(result.interpolate(state.particle_q)),
                      np.ascontiguousarray(result.interpolate(state.particle_qd)),
                      state.time, state.step_count)
    # A fixed node does not move: keep new fixed nodes exactly where the fixed
    # ends hold them (their weights only involve fixed parents).
    new_state.particle_qd[fixed] = 0.0
    return new_model, new_state, result
