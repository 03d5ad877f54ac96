"""The schemes and contact_tip benchmarks run in quick mode and write their reports."""
import csv
import json
import os

import pytest

from benchmarks.__main__ import main as bench_main


def _run(name, tmp_path):
    out = str(tmp_path / name)
    assert bench_main([name, '--out', out, '--quick', *(['--meshes', str(tmp_path)]
                                                      if name == 'schemes' else [])]) == 0
    with open(os.path.join(out, 'results.json')) as fh:
        return out, json.load(fh)


@pytest.mark.slow
def test_schemes_quick_reports_every_scheme_and_rigid_gravity(tmp_path):
    out, res = _run('schemes', tmp_path)
    by = {(r['mesh'], r['scheme']): r for r in res['runs']}
    assert set(by) == {(m, s) for m in ('irregular-sphere', 'liver')
                       for s in ('A', 'B', 'C', 'C_rigid')}
    # The new scheme keeps the volume under gravity on the (non-star-shaped) liver.
    assert by[('liver', 'C_rigid')]['gravity']['max_abs_volume_variation_pct'] < 0.01
    assert by[('liver', 'C_rigid')]['mass_over_stiffness_max_over_min'] < 1 + 1e-9
    for r in res['runs']:
        assert r['press'] and r['press'][0]['top_displacement_m'] > 0
    with open(os.path.join(out, 'schemes.csv')) as fh:
        assert len(list(csv.DictReader(fh))) == len(res['runs'])
    assert open(os.path.join(out, 'report.md')).read().startswith('# Benchmark `schemes`')
    assert all(os.path.getsize(os.path.join(out, f)) > 0 for f in res['figures'])


@pytest.mark.slow
def test_contact_tip_quick_reports_the_cone(tmp_path):
    out, res = _run('contact_tip', tmp_path)
    cone = res['cases']['cone']
    assert cone['recoveries'] == 0 and cone['peak_force_n'] > 0
    assert all(os.path.getsize(os.path.join(out, f)) > 0 for f in res['figures'])
