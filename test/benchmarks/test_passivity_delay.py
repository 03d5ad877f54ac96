"""benchmarks.passivity_delay (quick) and benchmarks.hand_model: behaviour, not timing."""
import json
import os

import numpy as np
import pytest

from benchmarks.__main__ import main as bench_main
from benchmarks.hand_model import HandDevice, HandParameters, press_reference

CLAMP_N = 0.88     # the co-simulation's device (the mock's continuous force)


@pytest.fixture(scope='module')
def quick(tmp_path_factory):
    out = str(tmp_path_factory.mktemp('passivity_delay'))
    assert bench_main(['passivity_delay', '--out', out, '--quick']) == 0
    with open(os.path.join(out, 'results.json')) as fh:
        return out, json.load(fh)


@pytest.mark.slow
def test_with_50_ms_and_20_ms_jitter_the_controller_injects_no_net_energy(quick):
    out, results = quick
    runs = {r['scheme']: r for r in results['runs']}
    assert set(runs) == {'off', 'tdpa', 'transparent'}
    on, off = runs['tdpa'], runs['off']
    assert (on['delay_ms'], on['jitter_ms']) == (50.0, 20.0) and on['grip'] == 'loose'
    # The default: no net energy into the hand over the press, at no time, force bounded.
    assert on['injected_energy_j'] <= 1e-4
    assert on['max_running_energy_j'] <= 1e-4
    assert on['peak_force_n'] <= CLAMP_N + 1e-9
    assert on['passivity_limited_ticks'] > 0
    # Off: the delay drives the loosely held stylus into a limit cycle it pays for.
    assert off['injected_energy_j'] > 1e-3
    assert off['hold_velocity_rms_m_s'] > 2.0 * on['hold_velocity_rms_m_s']
    assert off['passivity_limited_ticks'] == 0
    # The transparent profile (no coupling damper, a stiff simulator coupling): the same
    # controller keeps it from injecting net energy and bounds the force.
    profile = runs['transparent']
    assert profile['injected_energy_j'] <= 1e-4
    assert profile['max_running_energy_j'] <= 1e-4
    assert profile['peak_force_n'] <= CLAMP_N + 1e-9
    # The benchmark's figure is the servo observer's own sum.
    for r in (on, off, profile):
        assert r['observer_injected_energy_j'] == pytest.approx(r['injected_energy_j'],
                                                                abs=1e-12)
    for name in ('report.md', 'energy_vs_delay.png', 'press_50ms_20ms.png'):
        assert os.path.getsize(os.path.join(out, name)) > 0


def test_the_hand_tracks_its_reference_and_yields_to_a_force():
    params = HandParameters()
    ref = press_reference([0.0, 0.0, 0.01], [0.0, 0.0, -2.0], depth_m=0.01,
                          speed_m_per_s=0.05, start_s=0.05, hold_s=0.05)
    hand = HandDevice(ref, params, substeps=5)
    first = hand.reset(1e-3)
    np.testing.assert_array_equal(first.position, [0.0, 0.0, 0.01])
    ticks = int(round((ref.duration_s + 0.8) / 1e-3))
    for _ in range(ticks):
        sample = hand.advance(np.zeros(3), 1e-3)
    # No force: back where it started, at rest (the grip's damping settles it).
    np.testing.assert_allclose(sample.position, [0.0, 0.0, 0.01], atol=1e-4)
    assert np.linalg.norm(sample.velocity) < 1e-3
    # A steady force moves the hand off its reference by F / k_grip.
    for _ in range(1500):
        sample = hand.advance(np.array([0.0, 0.0, 0.6]), 1e-3)
    assert sample.position[2] - 0.01 == pytest.approx(0.6 / params.grip_stiffness_n_per_m,
                                                      rel=1e-3)


@pytest.mark.parametrize('kwargs, match', [
    (dict(direction=[0.0, 0.0, 0.0]), 'direction'),
    (dict(depth_m=0.0), 'depth_m'),
    (dict(speed_m_per_s=-1.0), 'speed_m_per_s'),
])
def test_press_reference_refuses_bad_input(kwargs, match):
    args = dict(start_m=[0.0, 0.0, 0.0], direction=[0.0, 0.0, -1.0], depth_m=0.01,
                speed_m_per_s=0.05)
    args.update(kwargs)
    start, direction = args.pop('start_m'), args.pop('direction')
    with pytest.raises(ValueError, match=match):
        press_reference(start, direction, **args)
