"""Tick-by-tick tests of the force safety layer and the passivity clamp (no threads)."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from haptic_bridge.coupling import clamp_coupling
from haptic_bridge.device import DeviceSample
from haptic_bridge.safety import ForceSafety, SafetyConfig
from haptic_bridge.servo_core import ServoConfig, ServoCore

T = 1e-3


def _run(safety, commands, times, input_times):
    return np.array([safety.filter(c, t, ti) for c, t, ti in zip(commands, times, input_times)])


def _norms(forces):
    return np.linalg.norm(forces, axis=1)


def test_start_ramps_in_and_reaches_command():
    cfg = SafetyConfig(max_force_n=0.88, ramp_time_s=0.1, slew_rate_n_per_s=1000.0)
    s = ForceSafety(cfg)
    n = 200
    times = np.arange(n) * T
    out = _run(s, [np.array([0.0, 0.0, 0.5])] * n, times, times)
    gain_bound = np.minimum(1.0, (np.arange(n) + 1) * T / cfg.ramp_time_s)
    assert np.all(_norms(out) <= gain_bound * 0.5 + 1e-12)
    assert out[0, 2] < 0.5 * 0.02
    np.testing.assert_allclose(out[-1], [0.0, 0.0, 0.5], atol=1e-12)


def test_stale_input_ramps_to_zero_within_timeout_plus_ramp():
    cfg = SafetyConfig(
        max_force_n=0.88, input_timeout_s=0.05, ramp_time_s=0.1, slew_rate_n_per_s=5.0
    )
    s = ForceSafety(cfg)
    cmd = np.array([0.3, -0.2, 0.4])
    t_last = 0.5
    times = np.arange(1000) * T
    inputs = np.minimum(times, t_last)  # input stops arriving at t_last
    out = _run(s, [cmd] * times.size, times, inputs)
    norms = _norms(out)
    full = np.linalg.norm(cmd)
    before = times < t_last + cfg.input_timeout_s - T / 2
    after = times >= t_last + cfg.input_timeout_s + cfg.ramp_time_s
    # Not ramped down early, fully zero after timeout + ramp, never rising in between.
    np.testing.assert_allclose(norms[(times > 0.3) & before], full, rtol=1e-12)
    assert np.all(norms[after] == 0.0)
    assert np.all(np.diff(norms[times > t_last]) <= 1e-15)
    assert s.status().stale


def test_stale_ramp_uses_real_time_across_late_ticks():
    cfg = SafetyConfig(max_force_n=1.0, input_timeout_s=0.05, ramp_time_s=0.1)
    s = ForceSafety(cfg)
    for i in range(300):
        s.filter([0.5, 0.0, 0.0], i * T, i * T)
    # Inputs stop at 0.299; one tick arrives only 0.2 s later: must already be zero.
    f = s.filter([0.5, 0.0, 0.0], 0.299 + 0.05 + 0.1 + 0.05, 0.299)
    assert np.all(f == 0.0)


def test_no_input_yet_gives_zero():
    s = ForceSafety(SafetyConfig(max_force_n=1.0))
    for i in range(50):
        assert np.all(s.filter([0.5, 0.5, 0.5], i * T, None) == 0.0)
        assert np.all(s.filter([0.5, 0.5, 0.5], i * T, math.nan) == 0.0)


def test_resume_after_staleness_ramps_in_again():
    cfg = SafetyConfig(
        max_force_n=1.0, input_timeout_s=0.02, ramp_time_s=0.1, slew_rate_n_per_s=1000.0
    )
    s = ForceSafety(cfg)
    cmd = np.array([0.0, 0.8, 0.0])
    t = 0.0
    for _ in range(200):  # fresh: full force
        s.filter(cmd, t, t)
        t += T
    t_stop = t
    for _ in range(300):  # stale: down to zero
        f = s.filter(cmd, t, t_stop)
        t += T
    assert np.all(f == 0.0)
    t_resume = t
    norms = []
    for _ in range(200):  # fresh again
        norms.append(np.linalg.norm(s.filter(cmd, t, t)))
        t += T
    norms = np.array(norms)
    bound = np.minimum(1.0, (np.arange(norms.size) + 1) * T / cfg.ramp_time_s) * 0.8
    assert np.all(norms <= bound + 1e-12)
    assert norms[-1] == pytest.approx(0.8)
    assert t_resume > t_stop


def test_nan_command_zero_that_tick_then_recovers_gradually():
    cfg = SafetyConfig(max_force_n=1.0, slew_rate_n_per_s=100.0)
    s = ForceSafety(cfg)
    t = 0.0
    for _ in range(400):
        f = s.filter([0.6, 0.0, 0.0], t, t)
        t += T
    assert f[0] == pytest.approx(0.6)
    for bad in ([math.nan, 0.0, 0.0], [0.0, math.inf, 0.0], [0.0, 0.0, -math.inf]):
        f = s.filter(bad, t, t)
        t += T
        assert np.all(f == 0.0)
        f_next = s.filter([0.6, 0.0, 0.0], t, t)
        t += T
        assert 0.0 < np.linalg.norm(f_next) <= 100.0 * T + 1e-12
    assert s.status().nonfinite_count == 3


def test_late_tick_does_not_allow_a_bigger_step():
    cfg = SafetyConfig(max_force_n=1.0, slew_rate_n_per_s=50.0)
    s = ForceSafety(cfg)
    t = 0.0
    for _ in range(400):
        f0 = s.filter([0.1, 0.0, 0.0], t, t)
        t += T
    t += 0.02  # a 20 ms late tick
    f1 = s.filter([0.9, 0.0, 0.0], t, t)
    assert np.linalg.norm(f1 - f0) <= 50.0 * T + 1e-12


def test_trip_latches_zero():
    s = ForceSafety(SafetyConfig(max_force_n=1.0))
    for i in range(300):
        s.filter([0.5, 0.0, 0.0], i * T, i * T)
    s.trip('HD_DEVICE_FAULT')
    for i in range(300, 320):
        assert np.all(s.filter([0.5, 0.0, 0.0], i * T, i * T) == 0.0)
    assert s.status().faulted and 'HD_DEVICE_FAULT' in s.status().fault_reason


vec = st.lists(
    st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=64), st.floats(-50.0, 50.0)),
    min_size=3,
    max_size=3,
)


@settings(max_examples=150, deadline=None)
@given(
    commands=st.lists(vec, min_size=1, max_size=120),
    gaps=st.lists(st.floats(0.0, 0.2), min_size=120, max_size=120),
    fresh=st.lists(st.booleans(), min_size=120, max_size=120),
    clamp=st.floats(0.05, 8.0),
    slew=st.floats(0.01, 1000.0),
    ramp=st.floats(0.001, 10.0),
)
def test_force_never_exceeds_clamp_and_is_finite(commands, gaps, fresh, clamp, slew, ramp):
    s = ForceSafety(SafetyConfig(max_force_n=clamp, slew_rate_n_per_s=slew, ramp_time_s=ramp))
    t = 0.0
    last_input = None
    prev = np.zeros(3)
    for i, c in enumerate(commands):
        t += max(gaps[i], 1e-6)
        if fresh[i]:
            last_input = t
        f = s.filter(c, t, last_input)
        assert f.shape == (3,)
        assert np.all(np.isfinite(f))
        assert np.linalg.norm(f) <= clamp * (1 + 1e-12)
        # A rise is never more than one period of slew (falls may be faster: NaN, staleness).
        if np.linalg.norm(f) > np.linalg.norm(prev):
            assert np.linalg.norm(f) - np.linalg.norm(prev) <= slew * 1e-3 * (1 + 1e-9) + 1e-12
        prev = f


@pytest.mark.parametrize(
    'field,value',
    [
        ('input_timeout_s', 0.0),
        ('input_timeout_s', 5.0),
        ('ramp_time_s', 0.0),
        ('ramp_time_s', math.inf),
        ('slew_rate_n_per_s', 0.0),
        ('slew_rate_n_per_s', 1e6),
        ('max_force_n', -1.0),
        ('max_force_n', math.nan),
    ],
)
def test_safety_cannot_be_configured_away(field, value):
    kwargs = {'max_force_n': 1.0, field: value}
    with pytest.raises(ValueError, match=field):
        SafetyConfig(**kwargs)


def test_safety_accepts_numpy_scalars_and_rejects_bools():
    SafetyConfig(max_force_n=np.float32(0.88), ramp_time_s=np.float64(0.1))
    with pytest.raises(TypeError, match='ramp_time_s'):
        SafetyConfig(max_force_n=1.0, ramp_time_s=True)


# --- passivity clamp -------------------------------------------------------


def test_gains_inside_bound_are_kept():
    g = clamp_coupling(
        stiffness_n_per_m=200.0, damping_ns_per_m=1.0, device_damping_ns_per_m=4.0, period_s=1e-3
    )
    assert not g.clamped and g.reason == ''
    assert (g.stiffness_n_per_m, g.damping_ns_per_m) == (200.0, 1.0)


@pytest.mark.parametrize('k,b', [(20000.0, 0.0), (1000.0, 10.0), (0.0, -8.0), (7000.0, 0.5)])
def test_gains_outside_bound_are_scaled_inside(k, b):
    b_dev, period, margin = 4.0, 1e-3, 0.9
    g = clamp_coupling(
        stiffness_n_per_m=k,
        damping_ns_per_m=b,
        device_damping_ns_per_m=b_dev,
        period_s=period,
        margin=margin,
    )
    lhs = g.stiffness_n_per_m * period / 2 + abs(g.damping_ns_per_m)
    assert g.clamped and 'device damping' in g.reason
    assert lhs == pytest.approx(margin * b_dev)
    assert lhs < b_dev
    # Same factor on both: the ratio is kept.
    if k > 0 and b != 0:
        assert g.stiffness_n_per_m / g.damping_ns_per_m == pytest.approx(k / b)
    assert np.sign(g.damping_ns_per_m) == np.sign(b)


def test_stiffness_capped_at_device_nominal_max():
    g = clamp_coupling(
        stiffness_n_per_m=1000.0,
        damping_ns_per_m=0.0,
        device_damping_ns_per_m=4.0,
        period_s=1e-3,
        max_stiffness_n_per_m=400.0,
    )
    assert g.stiffness_n_per_m == 400.0 and g.clamped and 'nominal max stiffness' in g.reason


def test_zero_device_damping_allows_no_coupling():
    g = clamp_coupling(
        stiffness_n_per_m=100.0, damping_ns_per_m=0.2, device_damping_ns_per_m=0.0, period_s=1e-3
    )
    assert g.stiffness_n_per_m == 0.0 and g.damping_ns_per_m == 0.0 and g.clamped


@pytest.mark.parametrize(
    'kwargs,match',
    [
        ({'stiffness_n_per_m': -1.0}, 'stiffness_n_per_m'),
        ({'period_s': 0.0}, 'period_s'),
        ({'margin': 1.0}, 'margin'),
        ({'device_damping_ns_per_m': math.nan}, 'device_damping_ns_per_m'),
    ],
)
def test_clamp_coupling_rejects_bad_input(kwargs, match):
    base = dict(
        stiffness_n_per_m=100.0, damping_ns_per_m=0.1, device_damping_ns_per_m=4.0, period_s=1e-3
    )
    base.update(kwargs)
    with pytest.raises(ValueError, match=match):
        clamp_coupling(**base)


def test_core_renders_the_coupling_as_spring_minus_damper():
    # The clamped gains drive the core's coupling: F = k (x_proxy - x_device) - b v.
    cfg = ServoConfig(
        stiffness_n_per_m=100.0, damping_ns_per_m=0.5, ramp_time_s=0.001, slew_rate_n_per_s=1000.0
    )
    core = ServoCore(cfg, max_continuous_force_n=3.0, device_damping_ns_per_m=4.0)
    sample = DeviceSample(
        position=np.zeros(3),
        velocity=np.array([0.1, 0.0, 0.0]),
        rotation=np.eye(3),
        buttons=0,
        timestamp=0.0,
    )
    for i in range(10):
        f = core.step(sample, now=i * 1e-3, proxy=np.array([0.0, 0.0, 0.01, i * 1e-3]))
    np.testing.assert_allclose(f, [-0.05, 0.0, 1.0])
    assert (core.stiffness_n_per_m, core.damping_ns_per_m) == (100.0, 0.5)


# --- servo core: the same guarantees with coupling and feed-forward ---------


def _sample(position=(0.0, 0.0, 0.0), velocity=(0.0, 0.0, 0.0)):
    return DeviceSample(
        position=np.array(position, float),
        velocity=np.array(velocity, float),
        rotation=np.eye(3),
        buttons=0,
        timestamp=0.0,
    )


def test_feedback_step_10x_is_slew_limited():
    cfg = ServoConfig(
        stiffness_n_per_m=0.0,
        damping_ns_per_m=0.0,
        feedforward_gain=1.0,
        slew_rate_n_per_s=20.0,
        ramp_time_s=0.01,
    )
    core = ServoCore(cfg, max_continuous_force_n=1.75, device_damping_ns_per_m=5.0)
    proxy = np.array([0.0, 0.0, 0.0, 0.0])
    t = 0.0
    forces = []
    for i in range(400):
        fb_z = 0.08 if i < 200 else 0.8  # 10x step at tick 200
        proxy[3] = t
        forces.append(
            core.step(_sample(), now=t, proxy=proxy, feedback=np.array([0.0, 0.0, fb_z, t]))
        )
        t += T
    forces = np.array(forces)
    assert forces[199, 2] == pytest.approx(0.08)
    steps = np.linalg.norm(np.diff(forces[195:], axis=0), axis=1)
    assert np.all(steps <= 20.0 * T + 1e-12)
    assert forces[201, 2] == pytest.approx(0.08 + 2 * 20.0 * T)
    assert forces[-1, 2] == pytest.approx(0.8)


def test_core_clamps_to_device_continuous_force():
    cfg = ServoConfig(
        stiffness_n_per_m=400.0, damping_ns_per_m=0.0, slew_rate_n_per_s=1000.0, ramp_time_s=0.01
    )
    core = ServoCore(cfg, max_continuous_force_n=0.88, device_damping_ns_per_m=4.0)
    t = 0.0
    for _ in range(100):
        f = core.step(
            _sample(), now=t, proxy=np.array([0.0, 0.0, 0.05, t])
        )  # 400 * 0.05 = 20 N asked
        t += T
    assert np.linalg.norm(f) == pytest.approx(0.88)
    assert core.safety.status().clamp_active
    # A user limit below the device's wins; one above it does not.
    assert (
        ServoCore(
            ServoConfig(max_force_n=0.5), max_continuous_force_n=0.88, device_damping_ns_per_m=4.0
        ).force_clamp_n
        == 0.5
    )
    assert (
        ServoCore(
            ServoConfig(max_force_n=5.0), max_continuous_force_n=0.88, device_damping_ns_per_m=4.0
        ).force_clamp_n
        == 0.88
    )


def test_core_nan_proxy_zero_force_that_tick():
    cfg = ServoConfig(stiffness_n_per_m=100.0, damping_ns_per_m=0.0, ramp_time_s=0.01)
    core = ServoCore(cfg, max_continuous_force_n=0.88, device_damping_ns_per_m=4.0)
    t = 0.0
    for _ in range(100):
        core.step(_sample(), now=t, proxy=np.array([0.0, 0.0, 0.002, t]))
        t += T
    f = core.step(_sample(), now=t, proxy=np.array([math.nan, 0.0, 0.002, t]))
    assert np.all(f == 0.0)


def test_core_feedforward_requires_fresh_feedback():
    cfg = ServoConfig(
        stiffness_n_per_m=0.0,
        damping_ns_per_m=0.0,
        feedforward_gain=1.0,
        ramp_time_s=0.01,
        input_timeout_s=0.02,
    )
    core = ServoCore(cfg, max_continuous_force_n=0.88, device_damping_ns_per_m=4.0)
    t = 0.0
    for _ in range(200):  # fresh proxy, feedback frozen at t=0
        f = core.step(
            _sample(),
            now=t,
            proxy=np.array([0.0, 0.0, 0.0, t]),
            feedback=np.array([0.0, 0.0, 0.5, 0.0]),
        )
        t += T
    assert np.all(f == 0.0)
    assert core.safety.status().stale


def test_core_free_space_flag_drops_the_spring_but_keeps_damping_and_freshness():
    cfg = ServoConfig(
        stiffness_n_per_m=200.0, damping_ns_per_m=1.0, ramp_time_s=0.01, slew_rate_n_per_s=1000.0
    )
    core = ServoCore(cfg, max_continuous_force_n=0.88, device_damping_ns_per_m=4.0)
    t = 0.0
    for _ in range(100):  # proxy 2 mm behind a stylus moving at 0.1 m/s, in free space
        f = core.step(
            _sample(velocity=(0.1, 0.0, 0.0)), now=t, proxy=np.array([-0.002, 0.0, 0.0, t, 1.0])
        )
        t += T
    np.testing.assert_allclose(f, [-0.1, 0.0, 0.0], atol=1e-12)  # damping only: -b v
    assert not core.safety.status().stale
    for _ in range(100):  # the same offset in contact: spring too
        f = core.step(
            _sample(velocity=(0.1, 0.0, 0.0)), now=t, proxy=np.array([-0.002, 0.0, 0.0, t, 0.0])
        )
        t += T
    np.testing.assert_allclose(f, [-0.5, 0.0, 0.0], atol=1e-12)


def test_core_stale_feedback_ramps_to_zero_within_timeout_plus_ramp():
    cfg = ServoConfig(
        stiffness_n_per_m=100.0,
        damping_ns_per_m=0.0,
        feedforward_gain=1.0,
        ramp_time_s=0.1,
        input_timeout_s=0.05,
    )
    core = ServoCore(cfg, max_continuous_force_n=0.88, device_damping_ns_per_m=4.0)
    t, t_fb = 0.0, 0.0
    out = []
    for i in range(700):
        if t < 0.3:
            t_fb = t  # feedback stops at 0.3 s; the proxy keeps coming
        out.append(
            (
                t,
                core.step(
                    _sample(),
                    now=t,
                    proxy=np.array([0.0, 0.0, 0.002, t]),
                    feedback=np.array([0.0, 0.0, 0.3, t_fb]),
                ),
            )
        )
        t += T
    full = [f for tt, f in out if 0.25 < tt < 0.3]
    np.testing.assert_allclose(full[-1], [0.0, 0.0, 0.5], atol=1e-9)
    late = [f for tt, f in out if tt >= t_fb + 0.05 + 0.1 + 1e-9]
    assert late and all(np.all(f == 0.0) for f in late)
