"""Each benchmark runs in quick mode and writes well-formed results (no timing asserts)."""
import json
import math
import os

import pytest

from benchmarks.__main__ import BENCHMARKS, main as bench_main


def _numbers(obj):
    if isinstance(obj, bool) or obj is None:
        return
    if isinstance(obj, (int, float)):
        yield obj
    elif isinstance(obj, dict):
        for v in obj.values():
            yield from _numbers(v)
    elif isinstance(obj, list):
        for v in obj:
            yield from _numbers(v)


EXPECTED_KEYS = {
    'step': ['explicit', 'implicit', 'reference_figures', 'sizes'],
    'work_precision': ['scenarios', 'recommendation'],
    'stability': ['runs', 'counts', 'volume_band_pct'],
    'skip': ['zero_terms', 'sleep', 'active_region'],
    'scaling': ['sizes', 'results'],
}


@pytest.mark.parametrize('name', sorted(EXPECTED_KEYS))
def test_benchmark_quick_run_writes_results(name, tmp_path):
    out = str(tmp_path / name)
    assert bench_main([name, '--out', out, '--quick']) == 0
    with open(os.path.join(out, 'results.json')) as fh:
        res = json.load(fh)
    assert res['benchmark'] == name and res['quick'] is True
    for key in ['machine'] + EXPECTED_KEYS[name]:
        assert key in res, key
    assert res['machine']['cpu_count'] >= 1 and res['machine']['numba']
    nums = list(_numbers(res))
    assert nums and all(math.isfinite(x) for x in nums)
    report = open(os.path.join(out, 'report.md')).read()
    assert report.startswith(f'# Benchmark `{name}`')
    assert res['figures'] and all(os.path.getsize(os.path.join(out, f)) > 0
                                  for f in res['figures'])


def test_step_results_cover_both_kernels_and_sizes(tmp_path):
    out = str(tmp_path / 'step')
    bench_main(['step', '--out', out, '--quick'])
    res = json.load(open(os.path.join(out, 'results.json')))
    for n in res['sizes']:
        assert set(res['explicit'][str(n)]) == {'fast', 'reference'}
        assert res['explicit'][str(n)]['fast']['ms_per_substep'] > 0


def test_stability_counts_add_up(tmp_path):
    out = str(tmp_path / 'stab')
    bench_main(['stability', '--out', out, '--quick'])
    res = json.load(open(os.path.join(out, 'results.json')))
    assert sum(res['counts'].values()) == len(res['runs'])
    assert all(r['status'] in ('stable', 'recovered', 'refused', 'failed') for r in res['runs'])
    # The explicit integrator refuses (up front, with the reason) what its cap would bind.
    refused = [r for r in res['runs'] if r['status'] == 'refused']
    assert all(r['integrator'] == 'explicit' and 'substep cap' in r['cause'] for r in refused)


def test_servo_entry_is_registered_and_dispatches_or_explains(tmp_path, capsys):
    assert 'servo' in BENCHMARKS and BENCHMARKS['servo'][0] == 'benchmarks.servo_loop'
    try:
        import benchmarks.servo_loop  # noqa: F401
    except ModuleNotFoundError:
        assert bench_main(['servo', '--out', str(tmp_path), '--quick']) == 3
        assert 'not available' in capsys.readouterr().err
    else:
        # The haptics developer's module: its own tests run it; here only the seam.
        assert callable(benchmarks.servo_loop.main)


def test_unknown_benchmark_name_is_rejected(capsys):
    assert bench_main(['nope']) == 2
    assert 'unknown benchmark' in capsys.readouterr().err
