"""Mesh input: every malformed case gets its own clear error, repairable ones are repaired."""
import os

import numpy as np
import pytest

from deformable_sim import MeshError, build_model, load_mesh, validate_surface
from deformable_sim import shapes
from deformable_sim.mesh import winding_number
from repo_paths import MESHES

DATA = os.fspath(MESHES)
COW = os.path.join(DATA, 'cow.obj')
LIVER = os.path.join(DATA, 'liver-smooth.obj')


@pytest.fixture
def ico():
    m = shapes.icosphere(2, 0.05)
    return m.vertices.copy(), m.faces.copy()


def test_valid_sphere_passes_unchanged(ico):
    mesh = validate_surface(*ico)
    assert not mesh.repairs.any()
    assert mesh.volume() > 0


def test_not_watertight(ico):
    v, f = ico
    with pytest.raises(MeshError, match='not watertight.*boundary edges.*close the holes'):
        validate_surface(v, f[1:])


def test_non_manifold_edge(ico):
    v, f = ico
    a, b = f[0, 0], f[0, 1]
    v2 = np.vstack([v, [[0.2, 0.2, 0.2], [0.21, 0.2, 0.2]]])
    n = v.shape[0]
    fin = np.array([[a, b, n], [b, a, n + 1]])      # two extra faces on one edge
    with pytest.raises(MeshError, match='non-manifold edges'):
        validate_surface(v2, np.vstack([f, fin]))


def test_degenerate_faces_repaired_or_rejected(ico):
    v, f = ico
    bad = np.vstack([f, [[f[0, 0], f[0, 0], f[0, 1]]]])
    assert validate_surface(v, bad).repairs.degenerate_faces == 1
    with pytest.raises(MeshError, match='degenerate faces'):
        validate_surface(v, bad, repair=False)


def test_duplicate_faces_repaired_or_rejected(ico):
    v, f = ico
    bad = np.vstack([f, f[:3]])
    mesh = validate_surface(v, bad)
    assert mesh.repairs.duplicate_faces == 3 and mesh.face_count == f.shape[0]
    with pytest.raises(MeshError, match='duplicate faces'):
        validate_surface(v, bad, repair=False)


def test_inconsistent_winding_repaired_or_rejected(ico):
    v, f = ico
    bad = f.copy()
    bad[:5] = bad[:5, ::-1]
    mesh = validate_surface(v, bad)
    assert mesh.repairs.flipped_faces == 5
    assert np.array_equal(mesh.faces, f)
    with pytest.raises(MeshError, match='inconsistent winding'):
        validate_surface(v, bad, repair=False)


def test_inward_normals_repaired_or_rejected(ico):
    v, f = ico
    mesh = validate_surface(v, f[:, ::-1])
    assert mesh.repairs.inverted and mesh.volume() > 0
    with pytest.raises(MeshError, match='wound inward'):
        validate_surface(v, f[:, ::-1], repair=False)


def test_several_components(ico):
    v, f = ico
    v2 = np.vstack([v, v + 1.0])
    f2 = np.vstack([f, f + v.shape[0]])
    with pytest.raises(MeshError, match='2 separate components'):
        validate_surface(v2, f2)


@pytest.mark.parametrize('value', [np.nan, np.inf, -np.inf])
def test_non_finite_coordinates(ico, value):
    v, f = ico
    v[7, 1] = value
    with pytest.raises(MeshError, match='NaN or infinite coordinates.*vertex 7'):
        validate_surface(v, f)


def test_zero_length_edges(ico):
    v, f = ico
    # A vertex duplicated at the position of vertex 0 and used by one face.
    v2 = np.vstack([v, v[f[0, 0]]])
    f2 = f.copy()
    f2[0, 0] = v.shape[0]
    with pytest.raises(MeshError, match='duplicate vertices'):
        validate_surface(v2, f2, repair=False)
    # Repair welds it back: same surface.
    assert validate_surface(v2, f2).repairs.welded_vertices == 1
    # A neighbour moved onto vertex 0, closer than the edge limit but not welded.
    v3 = v.copy()
    j = f[0, 1]
    v3[j] = v[f[0, 0]] + 1e-12
    with pytest.raises(MeshError, match='zero-length edges'):
        validate_surface(v3, f, weld_tolerance=0.0, min_edge_length=1e-9)


def test_centre_outside_or_on_surface(ico):
    v, f = ico
    with pytest.raises(MeshError, match='lies outside the surface'):
        validate_surface(v, f, centre=(0.2, 0, 0))
    with pytest.raises(MeshError, match='lies on the surface'):
        validate_surface(v, f, centre=v[0])
    mesh = validate_surface(v, f)
    with pytest.raises(MeshError, match='outside'):
        build_model(mesh, centre=(1.0, 1.0, 1.0))
    assert winding_number(v, f, (0, 0, 0)) == pytest.approx(1.0)


def test_bad_shapes_and_indices():
    with pytest.raises(MeshError, match='shape'):
        validate_surface(np.zeros((3, 2)), np.zeros((4, 3), int))
    with pytest.raises(MeshError, match='triangulate'):
        validate_surface(np.zeros((8, 3)), np.zeros((6, 4), int))
    m = shapes.icosphere(1, 1.0)
    f = m.faces.copy()
    f[0, 0] = 999
    with pytest.raises(MeshError, match='out of range'):
        validate_surface(m.vertices, f)


def test_obj_with_uv_seams_and_missing_texture_loads_welded(tmp_path):
    """A cube whose faces carry their own UVs (seams everywhere) and a missing texture."""
    corners = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    lines = ['mtllib missing.mtl', 'usemtl skin']
    vt = 0
    for quad in quads:      # one vertex copy per face corner, as exporters do at UV seams
        for c in quad:
            lines.append('v {} {} {}'.format(*corners[c]))
        lines += ['vt 0 0', 'vt 1 0', 'vt 1 1', 'vt 0 1']
        b = vt + 1
        lines.append(f'f {b}/{b} {b + 1}/{b + 1} {b + 2}/{b + 2}')
        lines.append(f'f {b}/{b} {b + 2}/{b + 2} {b + 3}/{b + 3}')
        vt += 4
    path = tmp_path / 'cube.obj'
    path.write_text('\n'.join(lines) + '\n')
    mesh = load_mesh(path, scale=0.01)
    assert mesh.vertex_count == 8
    assert mesh.repairs.welded_vertices == 16
    assert mesh.volume() == pytest.approx(1e-6, rel=1e-9)


def test_load_errors(tmp_path):
    with pytest.raises(MeshError, match='no such mesh file'):
        load_mesh(tmp_path / 'nope.obj')
    (tmp_path / 'x.dae').write_text('x')
    with pytest.raises(MeshError, match='unsupported mesh format'):
        load_mesh(tmp_path / 'x.dae')
    (tmp_path / 'broken.stl').write_bytes(b'solid x\nfacet nonsense\n')
    with pytest.raises(MeshError):
        load_mesh(tmp_path / 'broken.stl')
    with pytest.raises(ValueError, match='scale'):
        load_mesh(COW, scale=-1)


@pytest.mark.parametrize('ext', ['stl', 'ply', 'off'])
def test_other_formats_round_trip(tmp_path, ext):
    import trimesh
    m = shapes.icosphere(2, 0.05)
    path = tmp_path / f'sphere.{ext}'
    trimesh.Trimesh(m.vertices, m.faces, process=False).export(path)
    loaded = load_mesh(path)
    assert loaded.vertex_count == m.vertex_count
    assert loaded.volume() == pytest.approx(m.volume(), rel=1e-6)


def test_cow_loads_watertight_with_scale():
    cow = load_mesh(COW, scale=0.1)
    full = load_mesh(COW)
    assert cow.volume() == pytest.approx(full.volume() * 1e-3, rel=1e-9)


def test_liver_loads_watertight_in_metres():
    liver = load_mesh(LIVER, scale=0.01)  # the file is in cm
    assert (liver.vertex_count, liver.face_count) == (2194, 4384)
    strict = validate_surface(liver.vertices, liver.faces, repair=False)  # nothing to repair
    assert strict.vertex_count == liver.vertex_count
    extent = np.ptp(liver.vertices, axis=0)
    assert np.all((extent > 0.01) & (extent < 0.2))  # centimetres to a couple of decimetres
    assert liver.volume() > 0.0
