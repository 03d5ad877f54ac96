"""Local refinement geometry: conformity, winding, volume, provenance, arguments."""
import os

import numpy as np
import pytest
import trimesh

from deformable_sim.mesh import SurfaceMesh, load_mesh, validate_surface
from deformable_sim.refine import (RefinementMethod, faces_touching_ball, refine_region)
from repo_paths import MESHES

COW = os.fspath(MESHES / 'cow.obj')
RADIUS = 0.05
METHODS = ['midpoint', 'butterfly', 'loop']


def icosphere(subdivisions=2, radius=RADIUS):
    ico = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return validate_surface(np.asarray(ico.vertices), np.asarray(ico.faces), repair=False)


def irregular_sphere():
    """An icosphere made irregular by refining a cap, then pushed onto the sphere."""
    base = icosphere(2)
    r = refine_region(base, centre=base.vertices[0], radius=0.02, levels=2)
    v = r.mesh.vertices / np.linalg.norm(r.mesh.vertices, axis=1, keepdims=True) * RADIUS
    return validate_surface(v, r.mesh.faces, repair=False)


def min_angle_deg(mesh):
    v, f = mesh.vertices, mesh.faces
    out = []
    for k in range(3):
        a, b, c = v[f[:, k]], v[f[:, (k + 1) % 3]], v[f[:, (k + 2) % 3]]
        u, w = b - a, c - a
        cos = np.einsum('ij,ij->i', u, w) / np.linalg.norm(u, axis=1) / np.linalg.norm(w, axis=1)
        out.append(np.degrees(np.arccos(np.clip(cos, -1, 1))))
    return float(np.min(out))


def pinch_vertices(faces):
    """Vertices whose faces do not form a single fan."""
    nxt = {}
    for a, b, c in faces.tolist():
        for p, q, r in ((a, b, c), (b, c, a), (c, a, b)):
            nxt.setdefault(p, {})[q] = r
    pinched = set()
    for p, ring in nxt.items():
        start = next(iter(ring))
        cur, steps = start, 0
        while True:
            cur = ring[cur]
            steps += 1
            if cur == start or steps > len(ring):
                break
        if steps != len(ring):
            pinched.add(p)
    return pinched


def assert_closed_oriented_manifold(mesh, euler_characteristic=2, known_pinches=frozenset()):
    """Independent of validate_surface: directed-edge pairing and vertex links."""
    v, f = mesh.vertices, mesh.faces
    assert f.dtype == np.int64 and v.dtype == np.float64
    assert np.all(np.isfinite(v))
    # Every vertex used.
    assert np.array_equal(np.unique(f), np.arange(v.shape[0]))
    directed = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    # Each directed edge exactly once (consistent winding, no edge in > 2 faces)
    # and its reverse present (watertight, and no T-junction: a hanging node
    # leaves a directed edge without its twin).
    keys = directed[:, 0] * v.shape[0] + directed[:, 1]
    assert np.unique(keys).shape[0] == keys.shape[0], 'a directed edge repeats'
    twins = directed[:, 1] * v.shape[0] + directed[:, 0]
    assert np.all(np.isin(twins, keys)), 'an edge has no twin (hole or T-junction)'
    # Vertex-manifold: the faces around each vertex form a single fan.
    assert pinch_vertices(f) <= set(known_pinches)
    edges = np.unique(np.sort(directed, axis=1), axis=0).shape[0]
    assert v.shape[0] - edges + f.shape[0] == euler_characteristic
    # No zero-area faces.
    area2 = np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    assert np.all(area2 > 0)
    # validate_surface agrees without repairing anything.
    validate_surface(v, f, repair=False)


@pytest.mark.parametrize('method', METHODS)
@pytest.mark.parametrize('seed', [0, 1, 2])
def test_refined_mesh_is_closed_oriented_manifold(method, seed):
    mesh = irregular_sphere()
    rng = np.random.default_rng(seed)
    centre = mesh.vertices[rng.integers(mesh.vertex_count)] + rng.normal(0, 0.003, 3)
    r = refine_region(mesh, centre=centre, radius=rng.uniform(0.005, 0.03), method=method)
    assert not r.is_noop
    assert_closed_oriented_manifold(r.mesh)
    assert r.method is RefinementMethod(method)


def test_midpoint_keeps_volume_and_surface_exactly():
    mesh = irregular_sphere()
    r = refine_region(mesh, centre=mesh.vertices[5], radius=0.02, method='midpoint')
    assert r.mesh.volume() == pytest.approx(mesh.volume(), rel=1e-12)

    def area(m):
        v, f = m.vertices, m.faces
        return 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]),
                                    axis=1)
    # Children tile their parent: per-parent areas add up.
    child_area = np.bincount(r.face_parent, weights=area(r.mesh), minlength=mesh.face_count)
    np.testing.assert_allclose(child_area, area(mesh), rtol=1e-12)
    # New nodes are edge midpoints.
    ends = r.new_vertex_edges
    np.testing.assert_allclose(r.mesh.vertices[mesh.vertex_count:],
                               0.5 * (r.mesh.vertices[ends[:, 0]] + r.mesh.vertices[ends[:, 1]]),
                               rtol=0, atol=1e-15)


def test_smooth_methods_volume_within_stated_tolerance():
    # Stated tolerance: on a sphere, butterfly moves the volume towards the
    # sphere's (never past it) and loop shrinks it; both by < 1 %.
    mesh = icosphere(2)
    v_sphere = 4.0 / 3.0 * np.pi * RADIUS ** 3
    v0 = mesh.volume()
    vb = refine_region(mesh, centre=mesh.vertices[0], radius=0.03,
                       method='butterfly').mesh.volume()
    vl = refine_region(mesh, centre=mesh.vertices[0], radius=0.03, method='loop').mesh.volume()
    assert v0 < vb < v_sphere
    assert vl < v0
    assert abs(vb - v0) / v0 < 0.01 and abs(vl - v0) / v0 < 0.01
    # Butterfly nodes land near the sphere: radial error well below the
    # chord midpoints' sagitta.
    rb = refine_region(mesh, centre=mesh.vertices[0], radius=0.03, method='butterfly')
    rm = refine_region(mesh, centre=mesh.vertices[0], radius=0.03, method='midpoint')
    err_b = np.abs(np.linalg.norm(rb.mesh.vertices[mesh.vertex_count:], axis=1) - RADIUS)
    err_m = np.abs(np.linalg.norm(rm.mesh.vertices[mesh.vertex_count:], axis=1) - RADIUS)
    assert err_b.max() < 0.25 * err_m.max()


@pytest.mark.parametrize('method', METHODS)
def test_old_indices_and_untouched_faces_preserved(method):
    mesh = irregular_sphere()
    r = refine_region(mesh, centre=mesh.vertices[3], radius=0.015, method=method)
    n = mesh.vertex_count
    assert r.old_vertex_count == n
    assert np.array_equal(r.mesh.vertices[:n], mesh.vertices)
    assert np.all(r.new_vertex_edges < (n + np.arange(r.new_vertex_count))[:, None])
    # A face with one child is the very same triangle.
    single = np.bincount(r.face_parent, minlength=mesh.face_count) == 1
    assert np.array_equal(single, ~r.split_face_mask)
    kept = ~r.split_face_mask[r.face_parent]
    assert np.array_equal(r.mesh.faces[kept], mesh.faces[r.face_parent[kept]])
    # Every selected face was split, and splitting stays local.
    assert np.all(r.split_face_mask[r.selected_face_mask])
    assert r.split_face_mask.sum() < 0.5 * mesh.face_count


@pytest.mark.parametrize('method', METHODS)
def test_interpolation_matrix_reproduces_new_positions(method):
    mesh = irregular_sphere()
    r = refine_region(mesh, centre=mesh.vertices[7], radius=0.02, method=method)
    w = r.interpolation
    assert w.shape == (r.mesh.vertex_count, mesh.vertex_count)
    np.testing.assert_allclose(np.asarray(w.sum(axis=1)).ravel(), 1.0, atol=1e-14)
    np.testing.assert_allclose(w @ mesh.vertices, r.mesh.vertices, atol=1e-15)
    # interpolate() copies old rows exactly and rejects wrong shapes.
    x = np.random.default_rng(0).normal(size=(mesh.vertex_count, 3))
    y = r.interpolate(x)
    assert np.array_equal(y[:mesh.vertex_count], x)
    with pytest.raises(ValueError, match='values'):
        r.interpolate(x[:-1])


def test_repeated_refinement_stays_valid_and_well_shaped():
    mesh = irregular_sphere()
    alpha0 = min_angle_deg(mesh)
    cur = mesh
    rng = np.random.default_rng(4)
    counts = [mesh.vertex_count]
    for k in range(5):
        centre = mesh.vertices[0] + rng.normal(0, 0.004, 3)  # same region, jittered
        r = refine_region(cur, centre=centre, radius=0.012, method='midpoint')
        assert_closed_oriented_manifold(r.mesh)
        assert r.mesh.volume() == pytest.approx(mesh.volume(), rel=1e-12)
        assert np.array_equal(r.mesh.vertices[:cur.vertex_count], cur.vertices)
        # Longest-edge closure: angles never fall below half the input's.
        assert min_angle_deg(r.mesh) >= 0.5 * alpha0 - 1e-9
        cur = r.mesh
        counts.append(cur.vertex_count)
    assert all(b > a for a, b in zip(counts, counts[1:]))


def test_levels_equal_successive_calls():
    mesh = irregular_sphere()
    kw = dict(centre=mesh.vertices[2], radius=0.01, method='butterfly')
    r3 = refine_region(mesh, levels=3, **kw)
    r1 = refine_region(mesh, **kw)
    r2 = refine_region(r1.mesh, **kw)
    r3b = refine_region(r2.mesh, **kw)
    assert r3.levels == 3
    assert np.array_equal(r3.mesh.faces, r3b.mesh.faces)
    np.testing.assert_allclose(r3.mesh.vertices, r3b.mesh.vertices, atol=1e-15)
    chained = r3b.interpolation @ r2.interpolation @ r1.interpolation
    np.testing.assert_allclose(r3.interpolation.toarray(), chained.toarray(), atol=1e-15)
    assert np.array_equal(r3.face_parent, r1.face_parent[r2.face_parent[r3b.face_parent]])
    assert np.array_equal(r3.new_vertex_edges, np.concatenate(
        [r1.new_vertex_edges, r2.new_vertex_edges, r3b.new_vertex_edges]))
    # Spacing at the centre shrinks by 2**levels: the edges at the vertex
    # the sphere is centred on are split once per level.
    def incident_length(m, i):
        e = m.edges()
        e = e[np.any(e == i, axis=1)]
        return np.linalg.norm(m.vertices[e[:, 1]] - m.vertices[e[:, 0]], axis=1).mean()
    ratio = incident_length(r3.mesh, 2) / incident_length(mesh, 2)
    assert ratio == pytest.approx(1 / 8, rel=0.1)  # exactly 1/8 for midpoints


@pytest.mark.parametrize('method', METHODS)
def test_overlapping_regions(method):
    mesh = irregular_sphere()
    a = refine_region(mesh, centre=mesh.vertices[0], radius=0.02, method=method)
    c2 = 0.5 * (mesh.vertices[0] + mesh.vertices[40])
    b = refine_region(a.mesh, centre=c2, radius=0.02, method=method)
    assert_closed_oriented_manifold(b.mesh)
    assert b.mesh.vertex_count > a.mesh.vertex_count
    assert np.array_equal(b.mesh.vertices[:mesh.vertex_count], mesh.vertices)


def test_selection_is_ball_triangle_intersection():
    mesh = icosphere(1)
    f0 = mesh.faces[0]
    tri = mesh.vertices[f0]
    centroid = tri.mean(axis=0)
    normal = np.cross(tri[1] - tri[0], tri[2] - tri[0])
    normal /= np.linalg.norm(normal)
    # A small ball just outside the face centre touches only that face,
    # though it contains none of its vertices.
    centre = centroid + 0.001 * normal
    sel = faces_touching_ball(mesh.vertices, mesh.faces, centre, 0.0011)
    assert np.flatnonzero(sel).tolist() == [0]
    assert not faces_touching_ball(mesh.vertices, mesh.faces, centre, 0.0009).any()
    r = refine_region(mesh, centre=centre, radius=0.0011)
    assert r.selected_face_mask.tolist() == sel.tolist()
    assert_closed_oriented_manifold(r.mesh)
    # A ball at a vertex touches exactly that vertex's one-ring.
    sel_v = faces_touching_ball(mesh.vertices, mesh.faces, mesh.vertices[0], 1e-9)
    assert np.array_equal(sel_v, np.any(mesh.faces == 0, axis=1))


def test_empty_region_is_noop():
    mesh = icosphere(2)
    far = refine_region(mesh, centre=[1.0, 0.0, 0.0], radius=0.1)
    tiny = refine_region(mesh, centre=[0.0, 0.0, 0.0], radius=1e-6)  # inside, off the surface
    for r in (far, tiny):
        assert r.is_noop and r.levels == 0 and r.new_vertex_count == 0
        assert r.mesh is mesh
        assert np.array_equal(r.interpolation.toarray(), np.eye(mesh.vertex_count))
        assert np.array_equal(r.face_parent, np.arange(mesh.face_count))
        assert not r.split_face_mask.any() and not r.selected_face_mask.any()
    # A density cap above the current edge length is a no-op too.
    capped = refine_region(mesh, centre=mesh.vertices[0], radius=0.02, min_edge_length=1.0)
    assert capped.is_noop


def test_min_edge_length_caps_density():
    mesh = icosphere(2)
    edge = np.linalg.norm(mesh.vertices[mesh.edges()[:, 1]] - mesh.vertices[mesh.edges()[:, 0]],
                          axis=1)
    r = refine_region(mesh, centre=mesh.vertices[0], radius=0.01, levels=6,
                      min_edge_length=0.3 * edge.min())
    assert 1 <= r.levels < 6
    assert_closed_oriented_manifold(r.mesh)


def test_selection_on_deformed_configuration():
    mesh = icosphere(2)
    moved = mesh.vertices + np.array([0.5, 0.0, 0.0])
    r = refine_region(mesh, centre=moved[0], radius=0.01, selection_vertices=moved)
    assert not r.is_noop
    assert np.all(r.mesh.vertices[:, 0] < 0.06)  # placed from mesh.vertices, not the selection
    with pytest.raises(ValueError, match='selection_vertices'):
        refine_region(mesh, centre=moved[0], radius=0.01, selection_vertices=moved[:3])


def test_non_convex_mesh_refines_validly():
    cow = load_mesh(COW)
    chi = cow.vertex_count - cow.edges().shape[0] + cow.face_count
    pinched = pinch_vertices(cow.faces)  # the input has one; refinement must add none
    size = np.ptp(cow.vertices, axis=0).max()
    r = refine_region(cow, centre=cow.vertices[100], radius=0.05 * size, method='butterfly',
                      levels=2)
    assert r.new_vertex_count > 0
    assert_closed_oriented_manifold(r.mesh, euler_characteristic=chi, known_pinches=pinched)


@pytest.mark.parametrize('kwargs, name', [
    (dict(radius=0.0), 'radius'),
    (dict(radius=-1.0), 'radius'),
    (dict(radius=float('nan')), 'radius'),
    (dict(radius=True), 'radius'),
    (dict(radius='1'), 'radius'),
    (dict(centre=[0.0, 0.0]), 'centre'),
    (dict(centre=[0.0, np.inf, 0.0]), 'centre'),
    (dict(centre='abc'), 'centre'),
    (dict(method='cubic'), 'method'),
    (dict(method=3), 'method'),
    (dict(levels=0), 'levels'),
    (dict(levels=1.5), 'levels'),
    (dict(min_edge_length=-0.1), 'min_edge_length'),
])
def test_bad_arguments_raise_value_error_naming_them(kwargs, name):
    mesh = icosphere(1)
    args = dict(centre=mesh.vertices[0], radius=0.01)
    args.update(kwargs)
    with pytest.raises(ValueError, match=name):
        refine_region(mesh, **args)


def test_bad_mesh_raises():
    with pytest.raises(TypeError, match='mesh'):
        refine_region(np.zeros((4, 3)), centre=[0, 0, 0], radius=1.0)
    ico = icosphere(1)
    open_mesh = SurfaceMesh(ico.vertices, ico.faces[1:])  # a hole
    with pytest.raises(ValueError, match='closed'):
        refine_region(open_mesh, centre=ico.vertices[0], radius=0.05, method='butterfly')
