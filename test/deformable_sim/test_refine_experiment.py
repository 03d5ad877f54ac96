"""The Figure 6 refinement experiment: outputs, load model, and the property it measures."""
import json
import os

import numpy as np
import pytest

from deformable_sim import shapes
from deformable_sim.experiments.__main__ import main as experiments_main
from deformable_sim.experiments.refinement import deviation_stats, patch_loads
from deformable_sim.model import Scheme, estimate_properties
from deformable_sim.refine import refine_region


@pytest.fixture(scope='module')
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp('refinement')
    rc = experiments_main(['refinement', '--out', str(out), '--quick'])
    assert rc == 0
    with open(out / 'results.json') as fh:
        doc = json.load(fh)
    return out, doc


@pytest.mark.slow
def test_results_json_has_every_shape_mode_scheme(quick_run):
    _, doc = quick_run
    assert set(doc['results']) == {'irregular_sphere', 'breast_phantom'}
    for shape, per_mode in doc['results'].items():
        assert set(per_mode) == {'node', 'patch'}
        for mode, per_scheme in per_mode.items():
            assert set(per_scheme) == {'A', 'B', 'C', 'C_barycentric'}
            for scheme, rows in per_scheme.items():
                assert len(rows['forces_N']) >= 5
                for key in ('std_deviation_m', 'mean_deviation_m', 'final_deviation_m'):
                    vals = np.asarray(rows[key])
                    assert vals.shape == (len(rows['forces_N']),)
                    assert np.all(np.isfinite(vals)) and np.all(vals >= 0)
                # The load really moves the node, in both meshes.
                assert np.all(np.asarray(rows['final_displacement_coarse_m']) > 0)
                assert np.all(np.asarray(rows['final_displacement_refined_m']) > 0)
        setup = doc['setup'][shape]
        assert setup['refined_nodes'] > setup['coarse_nodes']
        assert setup['patch_nodes_refined'] > setup['patch_nodes_coarse'] > 1
        assert abs(setup['volume_change_rel']) < 1e-12       # midpoint split
        assert set(doc['verdict'][shape]) == {'node', 'patch'}


@pytest.mark.slow
def test_report_and_plots_written(quick_run):
    out, doc = quick_run
    report = (out / 'report.md').read_text()
    assert '| scheme |' in report and 'Claim' in report and 'Where the deviation' in report
    for name in doc['plots']:
        data = (out / name).read_bytes()
        assert data[:8] == b'\x89PNG\r\n\x1a\n' and len(data) > 1000
    assert any(name.startswith('refinement_deviation_') for name in doc['plots'])


def test_bad_cli_arguments_exit_with_usage(tmp_path, capsys):
    for argv in (['--forces', '-1'], ['--dt', '0'],
                 ['--patch-radius', '5', '--refine-radius', '2'],
                 ['--schemes', 'Z'], ['--levels', '0']):
        with pytest.raises(SystemExit) as exc:
            experiments_main(['refinement', '--out', str(tmp_path), '--quick'] + argv)
        assert exc.value.code == 2
    assert 'usage' in capsys.readouterr().err


def test_patch_load_is_mesh_independent():
    mesh = shapes.irregular_sphere(2, 0.1)
    node = int(np.argmax(mesh.vertices[:, 2]))
    centre = mesh.vertices[node]
    fine = refine_region(mesh, centre=centre, radius=0.06).mesh
    force = np.array([0.0, 0.0, -1e-3])
    loads = {}
    for label, m in (('coarse', mesh), ('fine', fine)):
        nodes, f = patch_loads(m, centre=centre, radius=0.03, force_n=force)
        np.testing.assert_allclose(f.sum(axis=0), force, rtol=1e-12, atol=1e-18)
        # Only nodes of triangles the patch touches are loaded.
        assert np.all(np.linalg.norm(m.vertices[nodes] - centre, axis=1) < 0.03 + 0.05)
        loads[label] = (m.vertices[nodes], f[:, 2])
    # Same surface, same pressure: the load centroid agrees to quadrature accuracy,
    # while the node sets differ.
    cen = {k: (x * w[:, None]).sum(axis=0) / w.sum() for k, (x, w) in loads.items()}
    assert np.linalg.norm(cen['coarse'] - cen['fine']) < 1e-4
    assert loads['fine'][0].shape[0] > loads['coarse'][0].shape[0]


def test_patch_load_needs_surface():
    mesh = shapes.icosphere(1, 0.1)
    with pytest.raises(ValueError, match='patch'):
        patch_loads(mesh, centre=[1.0, 0.0, 0.0], radius=0.01, force_n=[0.0, 0.0, -1.0])


def test_inner_springs_response_preserved_by_c_not_by_a():
    # Without surface springs every node is its own spring, u_i = f_i / K_i,
    # so the static response follows from the estimation alone. C keeps the
    # stiffness per unit area, so a patch load (per-area) response is
    # unchanged by refinement and a node load (per-node) one grows by the
    # 4x area reduction of the pressed node; A keeps the stiffness per node,
    # so the refined patch gets stiffer.
    mesh = shapes.irregular_sphere(2, 0.1)
    node = int(np.argmax(mesh.vertices[:, 2]))
    centre = mesh.vertices[node]
    fine = refine_region(mesh, centre=centre, radius=0.06).mesh
    ratio = {}
    for scheme in (Scheme.A, Scheme.C_BARYCENTRIC, Scheme.C):
        u = {}
        for label, m in (('coarse', mesh), ('fine', fine)):
            _, k = estimate_properties(m.vertices, m.faces, centre=np.zeros(3), scheme=scheme,
                                       total_mass_kg=0.05, inner_modulus_pa=10.0)
            nodes, f = patch_loads(m, centre=centre, radius=0.02, force_n=[0, 0, -1e-5])
            u[label, 'patch'] = f[nodes == node, 2][0] / k[node]
            u[label, 'node'] = 1e-5 / k[node]
        ratio[scheme] = {mode: u['fine', mode] / u['coarse', mode] for mode in ('patch', 'node')}
    assert ratio[Scheme.C_BARYCENTRIC]['node'] == pytest.approx(4.0, rel=1e-9)
    assert ratio[Scheme.C]['node'] == pytest.approx(4.0, rel=0.02)
    assert ratio[Scheme.C]['patch'] == pytest.approx(1.0, abs=0.05)
    assert ratio[Scheme.A]['patch'] < 0.5


def test_deviation_stats():
    t = np.linspace(0, 1, 11)[:, None] * np.array([[0.0, 0.0, 1.0]])
    same = deviation_stats(t, t.copy())
    assert same == {'mean': 0.0, 'std': 0.0, 'final': 0.0, 'std_late': 0.0}
    shifted = deviation_stats(t, t + np.array([0.0, 0.0, 0.002]))
    assert shifted['mean'] == pytest.approx(0.002)
    assert shifted['std'] == pytest.approx(0.0, abs=1e-15)
    with pytest.raises(ValueError, match='u_coarse'):
        deviation_stats(t, t[:-1])


def test_module_runs_directly(tmp_path):
    from deformable_sim.experiments.refinement import main
    rc = main(['--out', str(tmp_path), '--quick', '--shapes', 'irregular_sphere', '--modes',
               'patch', '--schemes', 'C', '--forces', '1e-4', '2e-4', '3e-4', '4e-4', '5e-4',
               '--no-diagnostics'])
    assert rc == 0
    doc = json.loads((tmp_path / 'results.json').read_text())
    assert list(doc['results']['irregular_sphere']['patch']) == ['C']
    assert os.path.exists(tmp_path / 'report.md')
