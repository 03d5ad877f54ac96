"""benchmarks real_meshes: its quick run on the repository's liver writes every scheme's and
integrator's row (no timing asserts); missing meshes are skipped with a message.
"""
import json
import math
import os

import pytest

from benchmarks import real_meshes
from deformable_sim import Scheme
from repo_paths import MESHES


@pytest.mark.slow
def test_quick_run_on_test_data_writes_rows(tmp_path):
    meshes = os.fspath(MESHES)
    bo = real_meshes.run(str(tmp_path), True, meshes, only=['liver-smooth', 'armadillo'],
                         schemes=[s.value for s in (Scheme.A, Scheme.C)], steps_override=13)
    bo.write()
    res = json.load(open(tmp_path / 'results.json'))
    assert [r['scheme'] for r in res['runs']] == ['A', 'C']
    assert any('armadillo' in s for s in res['skipped'])      # not in test/data
    for entry in res['runs']:
        assert entry['nodes'] == 2194 and entry['build_s'] > 0
        labels = [r['integrator'] for r in entry['integrators']]
        assert labels[0].startswith('Compiled 2x50')
        for r in entry['integrators']:
            for key in ('step_min_s', 'step_median_s', 'error_rel_peak', 'volume_gravity_pct',
                        'volume_press_pct'):
                assert math.isfinite(r[key]) and r[key] >= 0, key
    # The settled press (target meshes, scheme C only): whole body and active region.
    settled = {e['scheme']: e.get('settled') for e in res['runs']}
    assert settled['A'] is None and settled['C']['peak_displacement_m'] > 0
    rows = settled['C']['integrators']
    assert [r['integrator'].startswith('Active region') for r in rows] == [False, True, True]
    for r in rows:
        assert math.isfinite(r['error_rel_peak']) and 0 < r['most_active_nodes'] <= 2194
    report = open(tmp_path / 'report.md').read()
    assert '## Targets' in report and 'liver-smooth' in report
    assert '## Settled body, local press' in report

