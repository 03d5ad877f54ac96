"""``python -m benchmarks transparency --quick``: runs, writes the table, finite figures."""
import json
import math
import os

import numpy as np
import pytest

from benchmarks.__main__ import main as bench_main
from benchmarks.transparency import SCHEMES, band_rms


@pytest.fixture(scope='module')
def quick_run(tmp_path_factory):
    out = str(tmp_path_factory.mktemp('transparency'))
    assert bench_main(['transparency', '--out', out, '--quick']) == 0
    with open(os.path.join(out, 'results.json')) as fh:
        results = json.load(fh)
    with open(os.path.join(out, 'report.md')) as fh:
        report = fh.read()
    return out, results, report


@pytest.mark.slow
def test_quick_run_reports_every_scheme_per_case_with_finite_figures(quick_run):
    out, res, report = quick_run
    assert res['benchmark'] == 'transparency' and res['quick'] is True
    assert [c['trajectory'] for c in res['cases']] == ['press_hold', 'tap']
    names = [s[0] for s in SCHEMES]
    for case in res['cases']:
        assert list(case['schemes']) == names
        for m in case['schemes'].values():
            assert m['truth_peak_n'] > 0.0
            for key in ('rms_error_n', 'peak_error_n', 'staircase_rms_n', 'penetration_mm',
                        'energy_injected_mj', 'tissue_stiffness_n_per_m'):
                assert math.isfinite(m[key]), key
            assert 0.0 <= m['rms_error_n'] <= m['peak_error_n']
    # The table and the done-when verdict are in the report, with the figure.
    assert '| mesh | trajectory | scheme | truth peak [N] |' in report
    assert 'Done-when' in report and 'transparency.png' in res['figures']
    assert os.path.getsize(os.path.join(out, 'transparency.png')) > 0


@pytest.mark.slow
def test_local_model_removes_the_staircase_of_the_reply_proxy(quick_run):
    _, res, _ = quick_run
    press = res['cases'][0]['schemes']
    assert press['local_model']['staircase_rms_n'] < 0.5 * press['today']['staircase_rms_n']


def test_band_rms_of_a_sinusoid_is_its_rms_in_band_and_zero_outside():
    t = np.arange(2000) * 1e-3
    x = 0.01 * np.sin(2 * np.pi * 300.0 * t) + 0.5 * t
    assert band_rms(x, (280.0, 320.0)) == pytest.approx(0.01 / math.sqrt(2), rel=0.02)
    assert band_rms(x, (100.0, 200.0)) < 1e-4
