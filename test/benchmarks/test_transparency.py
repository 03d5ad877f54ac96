"""``python -m benchmarks transparency --quick``: runs, writes the table, finite figures."""
import json
import math
import os

import numpy as np
import pytest

from benchmarks.__main__ import main as bench_main
from benchmarks.transparency import PERIOD_S, SCHEMES, band_rms, held_truth_pct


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
            assert m['held_truth_pct_of_rms'] >= 0.0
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


def test_phases_split_a_slide_into_press_slide_and_hold():
    from benchmarks.transparency import make_trajectory, phases
    traj = make_trajectory('slide', np.zeros(3), np.array([0.0, 0.0, 1.0]),
                           np.array([1.0, 0.0, 0.0]), quick=True)
    ph = phases(traj)
    assert ph[0] == 'free'
    # Pressed in, then slid along the tangent, then held: in that order, each present.
    order = [p for i, p in enumerate(ph) if p != 'free' and (i == 0 or ph[i - 1] != p)]
    assert order == ['press', 'slide', 'hold']
    assert np.all(traj.velocities[ph == 'slide'] @ [1.0, 0.0, 0.0] > 0.0)
    assert np.all(traj.depth[ph == 'hold'] > 0.0)


def test_measures_split_the_error_along_and_across_the_normal_and_by_phase():
    from benchmarks.transparency import make_trajectory, measures
    traj = make_trajectory('press_hold', np.zeros(3), np.array([0.0, 0.0, 1.0]),
                           np.array([1.0, 0.0, 0.0]), quick=True)
    n = len(traj.positions)
    truth = np.zeros((n, 3))
    truth[:, 2] = 0.1 * np.clip(traj.depth, 0.0, None) / 0.003
    force = truth + [0.003, 0.0, 0.004]          # 3 mN across, 4 mN along the normal
    force[truth[:, 2] == 0.0] = 0.0
    m = measures(traj, force, truth, 0.0)
    split = np.hypot(m['normal_rms_error_pct_of_rms'], m['tangential_rms_error_pct_of_rms'])
    assert split == pytest.approx(m['rms_error_pct_of_rms'], rel=1e-9)
    assert m['normal_rms_error_pct_of_rms'] / m['tangential_rms_error_pct_of_rms'] == \
        pytest.approx(4.0 / 3.0, rel=1e-6)
    assert set(m['rms_error_pct_of_rms_by_phase']) == {'press', 'hold'}
    # Hold: the truth is largest there, the error the same: a smaller share of it.
    by = m['rms_error_pct_of_rms_by_phase']
    assert by['hold'] == pytest.approx(by['press'], rel=0.05)


def test_a_substepped_truth_reads_one_force_per_tick(tmp_path):
    from benchmarks.transparency import (Trajectory, bodies, ground_truth, make_trajectory,
                                         vertex_normal)
    (_, model, points), = bodies(True, str(tmp_path))[0]
    node = points['top']
    normal = vertex_normal(model, node)
    tangent = np.cross(normal, [0.0, 1.0, 0.0])
    tap = make_trajectory('tap', model.particle_rest_q[node], normal,
                          tangent / np.linalg.norm(tangent), quick=True)
    end = int(np.argmax(tap.depth)) + 1            # up to the deepest point: a lean test
    traj = Trajectory('tap', tap.positions[:end], tap.velocities[:end], tap.depth[:end],
                      tap.pressing[:end], tap.normal)
    one = ground_truth(model, traj, True, 1)
    two = ground_truth(model, traj, True, 2)
    assert one['force_n'].shape == two['force_n'].shape == traj.positions.shape
    # Both press back along the normal at the deepest point, and not identically.
    deepest = int(np.argmax(traj.depth))
    assert one['force_n'][deepest] @ normal > 0.0 and two['force_n'][deepest] @ normal > 0.0
    assert not np.allclose(one['force_n'], two['force_n'])
    with pytest.raises(ValueError, match='substeps must be an integer >= 1'):
        ground_truth(model, traj, True, 0)


def test_the_held_truth_is_the_truth_at_the_time_each_rendered_reply_answers():
    """A truth ramping at 1 N/s, each tick rendering the reply to a pose stamped 5 ms
    earlier: the held truth is 5 mN off throughout; answering 5 ms ahead, not at all.
    """
    from types import SimpleNamespace
    ticks = 400
    t = np.arange(ticks) * PERIOD_S
    truth = np.zeros((ticks, 3))
    truth[:, 2] = 0.01 + t                                   # N, in contact throughout
    steps = ticks // 5
    stamps = np.arange(steps) * 5 * PERIOD_S                 # step s answers the pose at 5 s ms
    sequence = np.maximum(np.arange(ticks) // 5 - 1, -1)     # held: one step behind
    record = SimpleNamespace(sim_pose_time_s=stamps, reply_sequence=sequence)
    rms = math.sqrt(np.mean(truth[:, 2] ** 2))
    ages = t[sequence >= 0] - stamps[sequence[sequence >= 0]]
    expected = 100.0 * math.sqrt(np.mean(ages ** 2)) / rms   # 1 N/s x the age
    assert held_truth_pct(record, truth) == pytest.approx(expected, rel=1e-9)
    assert held_truth_pct(record, truth) > held_truth_pct(record, truth, lead_s=0.005)
    no_reply = SimpleNamespace(sim_pose_time_s=stamps, reply_sequence=np.full(ticks, -1))
    assert held_truth_pct(no_reply, truth) is None


def test_the_staircase_band_follows_the_simulators_rate_and_bad_rates_are_refused(tmp_path):
    from benchmarks.transparency import STAIRCASE_BAND_HZ, main, staircase_band
    assert staircase_band(300.0) == STAIRCASE_BAND_HZ
    lo, hi = staircase_band(100.0)
    assert lo < 100.0 < hi and hi - lo == pytest.approx((STAIRCASE_BAND_HZ[1]
                                                         - STAIRCASE_BAND_HZ[0]) / 3)
    for bad in (['--sim-rate-hz', '0.5'], ['--sim-rate-hz', '100', '--sim-compute-s', '0.01'],
                ['--sim-compute-s', '-0.001']):
        with pytest.raises(SystemExit) as exit_info:
            main(['--out', str(tmp_path / 'x'), *bad])
        assert exit_info.value.code == 2
