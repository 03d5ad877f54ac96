"""The experiment commands run and write well-formed results (short settings)."""
import json
import math
import subprocess
import sys

import pytest

from deformable_sim.experiments.__main__ import main
from repo_paths import ROOT


@pytest.fixture(scope='module')
def force_run(tmp_path_factory):
    """One short force experiment, shared by the tests that read it."""
    out = tmp_path_factory.mktemp('force')
    assert main(['force', '--out', str(out), '--subdivisions', '2', '--duration', '0.2']) == 0
    return json.loads((out / 'results.json').read_text())


def _finite(x):
    return isinstance(x, (int, float)) and math.isfinite(x)


@pytest.mark.slow
def test_gravity_experiment_writes_results(tmp_path):
    assert main(['gravity', '--out', str(tmp_path), '--subdivisions', '2',
                 '--duration', '0.3']) == 0
    doc = json.loads((tmp_path / 'results.json').read_text())
    assert set(doc['results']) == {'irregular_sphere', 'irregular_ellipsoid', 'breast_phantom'}
    for per_set in doc['results'].values():
        assert set(per_set) == {'paper', 'paper_1m', 'tissue'}
        for per_scheme in per_set.values():
            assert set(per_scheme) == {'A', 'B', 'C', 'C_barycentric'}
            for entry in per_scheme.values():
                assert _finite(entry['max_volume_variation_pct'])
    # Scheme C on the sphere translates rigidly: no volume change, up to round-off.
    assert doc['results']['irregular_sphere']['tissue']['C']['max_volume_variation_pct'] < 1e-6
    for plot in doc['plots']:
        assert (tmp_path / plot).stat().st_size > 1000
    assert '| irregular_sphere |' in (tmp_path / 'report.md').read_text()


@pytest.mark.slow
def test_force_experiment_writes_results(force_run):
    rows = force_run['results']['irregular_sphere']['paper']['C']
    assert len(rows['forces_N']) >= 5
    assert len(rows['mean_volume_variation_pct']) == len(rows['forces_N'])
    assert all(_finite(x) and x >= 0 for x in rows['mean_volume_variation_pct'])
    # A bigger push moves the pressed node further.
    assert rows['node_displacement_m'] == sorted(rows['node_displacement_m'])


def test_unknown_experiment_is_an_error(capsys):
    assert main(['nope']) == 2
    assert 'unknown experiment' in capsys.readouterr().err


def test_module_entry_point_prints_usage():
    out = subprocess.run([sys.executable, '-m', 'deformable_sim.experiments', '--help'],
                         capture_output=True, text=True, cwd=ROOT, check=True)
    assert 'gravity' in out.stdout and 'refinement' in out.stdout


@pytest.mark.slow
def test_force_experiment_presses_dense_and_coarse_nodes(force_run):
    for shape in force_run['results'].values():
        rows = shape['tissue']['C']
        assert rows['sparse_node']['node'] != rows['node']
        assert len(rows['sparse_node']['mean_volume_variation_pct']) == len(rows['forces_N'])
