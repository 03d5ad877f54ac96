"""benchmarks.backends: the window arithmetic (the runs themselves are a benchmark)."""
import pytest

from benchmarks.backends import report_md, window_metrics


def test_rate_acceptance_and_latency_from_counters():
    # Bridge publishes 1000 poses/s; the simulator accepts 950/s; diagnostics at 1 Hz,
    # the simulator's half a second after the bridge's.
    bridge = [(100.0 + i, 1000 * i) for i in range(6)]
    sim = [(100.5 + i, 500 + 950 * i) for i in range(5)]
    feedback = [(10.0 + 0.002 + 0.001 * (i % 3), 10.0) for i in range(300)]
    m = window_metrics(sim, bridge, feedback)
    assert m['pose_rate_hz'] == pytest.approx(1000.0)
    assert m['acceptance'] == pytest.approx(0.95)
    assert m['latency_ms_median'] == pytest.approx(3.0)
    assert m['feedback_count'] == 300


def test_too_few_samples_give_none_not_a_number():
    m = window_metrics([(1.0, 5)], [(1.0, 10)], [])
    assert m['pose_rate_hz'] is None and m['acceptance'] is None
    assert m['latency_ms_median'] is None


def test_simulator_samples_outside_the_bridge_span_are_not_extrapolated():
    bridge = [(10.0, 0), (11.0, 1000)]
    sim = [(9.0, 0), (10.2, 100), (10.8, 700), (12.0, 2000)]
    m = window_metrics(sim, bridge, [])
    assert m['acceptance'] == pytest.approx(600 / 600)


def test_report_names_skipped_pairs():
    text = report_md({'machine': {}, 'duration_s': 1, 'settle_s': 1, 'pairs': [
        {'simulator_backend': 'rclpy', 'bridge_backend': 'rclpy', 'skipped': 'no rclpy'},
        {'simulator_backend': 'cyclonedds', 'bridge_backend': 'cyclonedds',
         'pose_rate_hz': 999.0, 'acceptance': 0.99, 'latency_ms_median': 1.0,
         'latency_ms_p99': 2.0, 'ready_after_s': 3.0, 'simulator_exit': 0, 'bridge_exit': 0}]})
    assert 'skipped: no rclpy' in text
    assert '| cyclonedds | cyclonedds | 999.0 | 99.0 |' in text
