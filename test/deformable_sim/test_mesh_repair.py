"""Repair levels: one pass that reports every defect with the file's vertex numbers, and closes
what scans leave open. Fixtures are generated here (no ../shared); each test names the defect
class it covers. Before the repair levels, each of these failed: no ``Repair``/``Parts``
options, one defect per error, internal vertex numbers, strips dropped by trimesh, a single
rounding grid for welding.
"""
import os
import re

import numpy as np
import pytest

from deformable_sim import MeshError, build_model, load_mesh, shapes, validate_surface
from deformable_sim.mesh import Parts, Repair
from deformable_sim.mesh_io import strips_to_triangles
from repo_paths import MESHES

DATA = os.fspath(MESHES)


def write_obj(path, v, f, *, leading=()):
    """OBJ with optional unused vertices first, so file numbers differ from internal ones."""
    with open(path, 'w') as fh:
        fh.writelines(f'v {x:.17g} {y:.17g} {z:.17g}\n' for x, y, z in leading)
        fh.writelines(f'v {x:.17g} {y:.17g} {z:.17g}\n' for x, y, z in v)
        fh.writelines(f'f {a} {b} {c}\n' for a, b, c in np.asarray(f) + 1 + len(leading))
    return str(path)


def punch_holes(mesh, count, seed=0):
    """Remove the faces around ``count`` far-apart vertices: ``count`` separate holes."""
    v, f = mesh.vertices, mesh.faces
    rng = np.random.default_rng(seed)
    drop = np.zeros(f.shape[0], dtype=bool)
    edge = np.linalg.norm(v[f[:, 0]] - v[f[:, 1]], axis=1).max()
    centres = []
    for i in rng.permutation(v.shape[0]):
        if all(np.linalg.norm(v[i] - v[j]) > 5 * edge for j in centres):
            centres.append(i)
            drop |= np.any(f == i, axis=1)
        if len(centres) == count:
            break
    return f[~drop]


def boundary_edge_set(f):
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    u, c = np.unique(e, axis=0, return_counts=True)
    return {tuple(x) for x in u[c == 1]}


# --- holes ----------------------------------------------------------------------------------

def test_holes_are_listed_at_basic_and_filled_at_close(tmp_path):
    sphere = shapes.icosphere(3, 0.05)
    holed = punch_holes(sphere, 5)
    edges = len(boundary_edge_set(holed))
    path = write_obj(tmp_path / 'scan.obj', sphere.vertices, holed)
    with pytest.raises(MeshError, match=rf'not watertight, {edges} boundary edges in 5 holes'
                                        r'.*repair=Repair\.CLOSE'):
        load_mesh(path)                                            # BASIC, the default
    mesh = load_mesh(path, repair=Repair.CLOSE)
    assert mesh.repairs.holes_filled == 5 and mesh.repairs.boundary_edges == edges
    assert not boundary_edge_set(mesh.faces)                       # closed
    assert mesh.volume() == pytest.approx(sphere.volume(), rel=0.01)
    # MeshFix adds vertices only inside the holes: every kept vertex is where it was.
    from scipy.spatial import cKDTree
    dist, _ = cKDTree(mesh.vertices).query(sphere.vertices[np.unique(holed)])
    assert dist.max() == 0.0
    assert 'filled by MeshFix' in mesh.repair_report
    build_model(mesh)                                              # simulates


# --- open parts and non-manifold edges ------------------------------------------------------

def three_open_parts():
    vs, fs, off = [], [], 0
    for k, x in enumerate((0.0, 0.06, 0.12)):
        s = shapes.icosphere(3, 0.04 - 0.005 * k)
        keep = s.vertices[s.faces].mean(axis=1)[:, 2] < 0.035 - 0.005 * k   # cap cut off
        vs.append(s.vertices + (x, 0.0, 0.0))
        fs.append(s.faces[keep] + off)
        off += s.vertex_count
    return np.vstack(vs), np.vstack(fs)


def test_open_parts_are_reported_together_and_kept_or_merged(tmp_path):
    v, f = three_open_parts()
    path = write_obj(tmp_path / 'parts.obj', v, f)
    with pytest.raises(MeshError) as err:
        load_mesh(path)
    msg = str(err.value)
    assert '2 defects' in msg                                      # both at once, not one by one
    assert 'boundary edges in 3 holes' in msg and '3 separate components' in msg
    largest = load_mesh(path, repair=Repair.CLOSE)                 # parts=Parts.LARGEST
    assert largest.repairs.parts_dropped == 2
    assert largest.vertices[:, 0].max() < 0.05                     # only the first (largest) part
    merged = load_mesh(path, repair='close', parts=Parts.MERGE)
    assert merged.repairs.parts_joined
    assert np.ptp(merged.vertices[:, 0]) > 0.15                    # all three, one surface
    assert not boundary_edge_set(merged.faces)
    with pytest.raises(MeshError, match='parts=Parts.REJECT'):
        load_mesh(path, repair=Repair.CLOSE, parts=Parts.REJECT)


def test_non_manifold_edge_and_hole_reported_together_then_cut_and_closed():
    s = shapes.icosphere(2, 0.05)
    v, f = s.vertices, s.faces
    a, b = f[0, 0], f[0, 1]
    n = v.shape[0]
    v2 = np.vstack([v, [[0.2, 0.2, 0.2], [0.21, 0.2, 0.2]]])
    f2 = np.vstack([f[1:], f[:1], [[a, b, n], [b, a, n + 1]]])     # a fin on edge a-b...
    f2 = np.delete(f2, 5, axis=0)                                  # ...and a hole elsewhere
    with pytest.raises(MeshError) as err:
        validate_surface(v2, f2)
    msg = str(err.value)
    assert 'non-manifold edges' in msg and f'{min(a, b)}-{max(a, b)} in 4 faces' in msg
    assert 'not watertight' in msg
    mesh = validate_surface(v2, f2, repair=Repair.CLOSE)
    assert mesh.repairs.non_manifold_edges == 1 and mesh.repairs.parts_dropped >= 1
    assert not boundary_edge_set(mesh.faces)
    assert mesh.volume() == pytest.approx(s.volume(), rel=0.02)


# --- triangle strips ------------------------------------------------------------------------

def strip_body(rings=6, segments=10, r=0.03):
    """A closed lat-long body, as triangle strips (one per band, -1 between them) and as faces."""
    v = [(0.0, 0.0, r), (0.0, 0.0, -r)]
    for i in range(1, rings):
        th = np.pi * i / rings
        for j in range(segments):
            ph = 2 * np.pi * j / segments
            v.append((r * np.sin(th) * np.cos(ph), r * np.sin(th) * np.sin(ph), r * np.cos(th)))
    ring = [[2 + (i * segments) + j for j in range(segments)] for i in range(rings - 1)]
    strips = []
    top, bottom = 0, 1
    strips.append([x for j in list(range(segments)) + [0] for x in (ring[0][j], top)][:-1])
    for i in range(rings - 2):
        strips.append([x for j in list(range(segments)) + [0]
                       for x in (ring[i + 1][j], ring[i][j])])
    # Bottom cap walked the other way round, so that it agrees with the last band.
    walk = [1, 0] + list(range(segments - 1, 0, -1))
    strips.append([x for j in walk for x in (ring[-1][j], bottom)][:-1])
    flat = []
    for s in strips:
        flat += s + [-1]
    faces, _ = strips_to_triangles([np.array(flat[:-1])])
    return np.array(v), strips, flat[:-1], faces


def write_strip_ply(path, v, flat, binary):
    header = ['ply', 'format ' + ('binary_little_endian' if binary else 'ascii') + ' 1.0',
              'comment triangle strips, -1 restarts', f'element vertex {len(v)}',
              'property float x', 'property float y', 'property float z',
              'element tristrips 1', 'property list int int vertex_indices', 'end_header']
    with open(path, 'wb') as fh:
        fh.write(('\n'.join(header) + '\n').encode())
        if binary:
            fh.write(np.asarray(v, '<f4').tobytes())
            fh.write(np.asarray([len(flat)] + flat, '<i4').tobytes())
        else:
            fh.write(''.join(f'{x} {y} {z}\n' for x, y, z in np.float32(v)).encode())
            fh.write((' '.join(str(i) for i in [len(flat)] + flat) + '\n').encode())
    return str(path)


@pytest.mark.parametrize('binary', [True, False], ids=['binary', 'ascii'])
def test_ply_triangle_strips_are_decoded(tmp_path, binary):
    v, strips, flat, faces = strip_body()
    assert faces.shape[0] == 2 * 10 * (6 - 1)                      # every band, both caps
    path = write_strip_ply(tmp_path / 'strips.ply', v, flat, binary)
    mesh = load_mesh(path)
    assert (mesh.vertex_count, mesh.face_count) == (v.shape[0], faces.shape[0])
    assert mesh.repairs.triangle_strips == len(strips)
    assert mesh.repairs.flipped_faces == 0                         # strip winding alternates
    direct = validate_surface(np.float32(v).astype(float), faces)
    assert mesh.volume() == pytest.approx(direct.volume(), rel=1e-12)


def test_strip_decoding_alternates_winding_and_skips_joins():
    tris, count = strips_to_triangles([np.array([0, 1, 2, 3, 4, -1, 5, 6, 7, 7, 8])])
    assert count == 2
    assert tris.tolist() == [[0, 1, 2], [2, 1, 3], [2, 3, 4], [5, 6, 7]]


# --- noisy soup -----------------------------------------------------------------------------

def test_noisy_soup_welds_across_grid_cells():
    """5e-9 m noise on an STL-like soup welds at 1e-6 m, also where it straddles a cell."""
    s = shapes.icosphere(3, 0.05)
    tol = 1e-6
    # Put vertex 0 exactly on a rounding-grid cell boundary, where a single grid splits it.
    shift = (np.round(s.vertices[0, 0] / tol) + 0.5) * tol - s.vertices[0, 0]
    v = s.vertices + (shift, 0.0, 0.0)
    rng = np.random.default_rng(1)
    soup = v[s.faces.reshape(-1)] + rng.uniform(-5e-9, 5e-9, (3 * s.face_count, 3))
    mesh = validate_surface(soup, np.arange(3 * s.face_count).reshape(-1, 3),
                            weld_tolerance=tol)
    assert (mesh.vertex_count, mesh.face_count) == (s.vertex_count, s.face_count)
    assert mesh.repairs.welded_vertices == 3 * s.face_count - s.vertex_count
    assert mesh.volume() == pytest.approx(s.volume(), rel=1e-6)


# --- duplicate faces ------------------------------------------------------------------------

def test_duplicate_faces_are_named_with_file_numbers_beside_other_defects(tmp_path):
    s = shapes.icosphere(2, 0.05)
    f = np.vstack([s.faces[1:], s.faces[7:8][:, ::-1]])            # a hole and a duplicate
    path = write_obj(tmp_path / 'dup.obj', s.vertices, f, leading=[(9.0, 9.0, 9.0)])
    with pytest.raises(MeshError) as err:
        load_mesh(path)
    msg = str(err.value)
    assert 'not watertight' in msg
    face = ', '.join(str(i + 2) for i in s.faces[7][::-1])        # 1-based, after one extra
    assert f'1 duplicate faces (e.g. the face on vertices {face})' in msg
    with pytest.raises(MeshError, match='duplicate faces'):
        load_mesh(path, repair=Repair.NONE)
    mesh = load_mesh(path, repair=Repair.CLOSE)
    assert mesh.repairs.duplicate_faces == 1 and mesh.repairs.holes_filled == 1


# --- file-numbered vertices -----------------------------------------------------------------

CUBE = np.array([(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (0, 0, 1), (1, 0, 1), (1, 1, 1),
                 (0, 1, 1)], float)
CUBE_FACES = np.array([(0, 2, 1), (0, 3, 2), (4, 5, 6), (4, 6, 7), (0, 1, 5), (0, 5, 4),
                       (1, 2, 6), (1, 6, 5), (2, 3, 7), (2, 7, 6), (3, 0, 4), (3, 4, 7)])


def edges_in_message(msg):
    listed = re.search(r'boundary edges.*?e\.g\. vertices ([0-9, \-]+)\)', msg).group(1)
    return {tuple(sorted(int(x) for x in e.split('-'))) for e in listed.split(', ')}


def test_obj_message_quotes_the_files_1_based_vertex_numbers(tmp_path):
    extra = [(5.0, 5.0, 5.0), (6.0, 5.0, 5.0), (7.0, 5.0, 5.0)]     # unused: numbers shift
    path = write_obj(tmp_path / 'open_box.obj', CUBE, CUBE_FACES[:-1], leading=extra)
    with pytest.raises(MeshError) as err:
        load_mesh(path)
    msg = str(err.value)
    assert 'OBJ vertex numbers (1-based' in msg
    hole = {tuple(sorted(e)) for e in
            [(3, 4), (4, 7), (7, 3)]}                               # the missing face, 0-based
    assert edges_in_message(msg) == {(a + 1 + 3, b + 1 + 3) for a, b in hole}
    assert '3 vertices are not used by any face (e.g. vertices 1, 2, 3)' in msg


def test_ply_message_quotes_0_based_vertex_numbers(tmp_path):
    v = np.vstack([[(5.0, 5.0, 5.0)], CUBE])
    f = CUBE_FACES[:-1] + 1
    path = tmp_path / 'open_box.ply'
    header = ['ply', 'format ascii 1.0', f'element vertex {len(v)}', 'property float x',
              'property float y', 'property float z', f'element face {len(f)}',
              'property list uchar int vertex_indices', 'end_header']
    body = [f'{x} {y} {z}' for x, y, z in v] + [f'3 {a} {b} {c}' for a, b, c in f]
    path.write_text('\n'.join(header + body) + '\n')
    with pytest.raises(MeshError) as err:
        load_mesh(path)
    msg = str(err.value)
    assert 'PLY vertex numbers (0-based' in msg
    assert edges_in_message(msg) == {(4, 5), (5, 8), (4, 8)}


def test_none_lists_every_defect_in_one_error(tmp_path):
    # Quads (read, not a defect), a UV-seam copy, a degenerate face, an unused vertex, a hole.
    lines = [f'v {x} {y} {z}' for x, y, z in CUBE] + ['v 0 0 0', 'v 7 7 7']
    quads = [(1, 4, 3, 2), (5, 6, 7, 8), (1, 2, 6, 5), (2, 3, 7, 6), (3, 4, 8, 7)]
    lines += ['f ' + ' '.join(map(str, q)) for q in quads]
    lines += ['f 9 1 2']                                           # vertex 9 copies vertex 1
    path = tmp_path / 'many.obj'
    path.write_text('\n'.join(lines) + '\n')
    with pytest.raises(MeshError) as err:
        load_mesh(path, repair=Repair.NONE)
    msg = str(err.value)
    for words in ('duplicate vertices', '9 onto 1', 'degenerate faces', 'not used by any face',
                  'vertex 10', 'not watertight'):
        assert words in msg, (words, msg)
    mesh = load_mesh(path, repair=Repair.CLOSE)
    assert mesh.repairs.triangulated_polygons == 5
    assert mesh.vertex_count == 8 and mesh.volume() == pytest.approx(1.0)


def test_point_cloud_says_there_are_no_triangles(tmp_path):
    path = tmp_path / 'cloud.ply'
    path.write_text('ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\n'
                    'property float y\nproperty float z\nend_header\n'
                    '0 0 0\n1 0 0\n0 1 0\n0 0 1\n')
    with pytest.raises(MeshError, match='4 vertices but no triangles'):
        load_mesh(path)


def test_repair_level_parsing():
    assert Repair.parse(True) is Repair.BASIC and Repair.parse(False) is Repair.NONE
    assert Repair.parse('Close') is Repair.CLOSE
    with pytest.raises(ValueError, match='repair'):
        Repair.parse('everything')


# --- real meshes ----------------------------------------------------------------------------

@pytest.mark.parametrize('name, scale, counts', [
    ('cow.obj', 1.0, (2903, 5804)),
    ('liver-smooth.obj', 0.01, (2194, 4384)),
    ('liver.obj', 0.01, (139, 274)),
])
def test_real_meshes_load_and_close_leaves_closed_ones_alone(name, scale, counts):
    basic = load_mesh(os.path.join(DATA, name), scale=scale)
    closed = load_mesh(os.path.join(DATA, name), scale=scale, repair=Repair.CLOSE)
    assert (basic.vertex_count, basic.face_count) == counts
    assert np.array_equal(basic.vertices, closed.vertices)
    assert np.array_equal(basic.faces, closed.faces)
    assert not closed.repairs.changed_shape()


# --- BVH ray cast ---------------------------------------------------------------------------

def test_bvh_depths_match_a_brute_force_cast_on_the_cow():
    from deformable_sim.local_centres import local_centres
    cow = load_mesh(os.path.join(DATA, 'cow.obj'))
    _, depth = local_centres(cow.vertices, cow.faces)
    tri = cow.vertices[cow.faces]
    g = tri.mean(axis=1)
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    rng = np.random.default_rng(3)
    checked = 0
    for t in rng.choice(cow.face_count, 60, replace=False):
        o, d = g[t], -nrm[t]
        e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
        p = np.cross(d, e2)
        det = np.einsum('ij,ij->i', e1, p)
        with np.errstate(divide='ignore', invalid='ignore'):
            s = o - tri[:, 0]
            u = np.einsum('ij,ij->i', s, p) / det
            q = np.cross(s, e1)
            w = (q @ d) / det
            dist = np.einsum('ij,ij->i', e2, q) / det
        hit = (np.abs(det) >= 1e-12) & (u >= 0) & (u <= 1) & (w >= 0) & (u + w <= 1) & \
            (dist > 1e-12)
        hit[t] = False
        if hit.any():
            assert depth[t] == pytest.approx(dist[hit].min(), rel=1e-12)
            checked += 1
    assert checked > 50
