"""The servo benchmark harness runs and writes its three outputs (smoke run, no timing checks)."""

import json

import pytest

from benchmarks import servo_loop


@pytest.mark.slow          # the servo benchmark end to end (servo and stand-in processes)
def test_servo_benchmark_writes_results_report_and_histogram(tmp_path, ros_domain):
    out = tmp_path / 'servo'
    assert (
        servo_loop.main(
            [
                '--out',
                str(out),
                '--duration',
                '0.3',
                '--configs',
                'process',
                '--domain',
                str(ros_domain),
            ]
        )
        == 0
    )
    results = json.loads((out / 'results.json').read_text())
    r = results['configs']['process']
    assert r['ticks'] > 0 and r['interval_median_ms'] > 0.0 and r['pose_rate_hz'] > 0.0
    assert set(r) >= {
        'interval_p99_ms',
        'interval_max_ms',
        'missed_ticks',
        'gaps_over_5ms',
        'meets_goal',
    }
    assert '| process |' in (out / 'report.md').read_text()
    assert (out / 'servo_intervals.png').stat().st_size > 1000
