"""The 1 kHz local contact model: the force between replies, the blend at a reply, friction.

The servo loop runs tick by tick on an injected clock with the mock device; replies come
from :class:`plane_tissue.PlaneTissue` (a flat tissue at 300 Hz, 2 ms late).
"""
import math

import numpy as np
import pytest

from haptic_bridge.local_model import LocalContactModel
from haptic_bridge.mock import MockDevice, ScenarioConfig
from haptic_bridge.servo_core import ServoConfig
from haptic_bridge.servo_loop import ServoLoop
from haptic_bridge.shared import PROXY_SLOTS, ProxySlot, ServoShared, pack_contact_model
from plane_tissue import PlaneTissue

T = 1e-3
K = 200.0            # coupling [N/m]
K_TISSUE = 150.0     # tissue [N/m]
SERIES = K * K_TISSUE / (K + K_TISSUE)
SPEED = 0.02         # press speed [m/s]


class FakeClock:
    def __init__(self, t=10.0):
        self.t = t

    def __call__(self):
        return self.t

    def sleep(self, dt):
        self.t += dt


def _config(**kw):
    # No ramp, no slew limit worth the name, no damping: the coupling force itself.
    return ServoConfig(stiffness_n_per_m=K, damping_ns_per_m=0.0, ramp_time_s=0.001,
                       slew_rate_n_per_s=1000.0, max_injected_power_w=1.0, **kw)


def _press(config, tissue, *, seconds=0.45, scenario=None):
    """Tick a mock press into the tissue; returns (times, positions, forces, reply ticks)."""
    clock = FakeClock()
    scenario = scenario or ScenarioConfig(kind='press', point=(0.0, 0.0, 0.001),
                                          direction=(0.0, 0.0, -1.0), depth_m=0.006,
                                          speed_m_per_s=SPEED, start_delay_s=0.05,
                                          hold_time_s=1.0)
    dev = MockDevice(scenario, clock=clock)
    shared = ServoShared(ring_size=1024)
    loop = ServoLoop(dev, config, shared, clock=clock, sleep=clock.sleep)
    loop.open()
    times, xs, fs, replies = [], [], [], []
    try:
        for i in range(int(seconds / T)):
            clock.t += T
            position = dev.read().position
            arrived = tissue.tick(clock.t, position)
            for slots in arrived:
                shared.proxy.write(slots)
            if arrived:
                replies.append(i)
            f = loop.tick()
            times.append(clock.t)
            xs.append(position)
            fs.append(f.copy())
    finally:
        loop.close()
    return np.array(times), np.array(xs), np.array(fs), replies


def _moving(xs):
    """Ticks while the device moves down inside the tissue (after the first contact)."""
    v = np.diff(xs[:, 2], prepend=xs[0, 2])
    return np.flatnonzero((xs[:, 2] < -0.001) & (v < -0.5 * SPEED * T))


def test_force_follows_a_moving_device_between_replies_without_a_staircase():
    _, xs, fs, _ = _press(_config(), PlaneTissue(tissue_n_per_m=K_TISSUE))
    _, xs0, fs0, _ = _press(_config(local_model=False), PlaneTissue(tissue_n_per_m=K_TISSUE))
    moving = _moving(xs)
    assert moving.size > 100
    dfz = np.diff(fs[:, 2])[moving[:-1]]
    dfz_old = np.diff(fs0[:, 2])[moving[:-1]]
    step = SERIES * SPEED * T          # the tissue's force change per tick [N]
    # Every tick the force grows by the series stiffness times the device's motion ...
    np.testing.assert_allclose(dfz, step, rtol=0.02)
    # ... where the reply's proxy, frozen until the next reply, made a sawtooth: the force
    # grew with the coupling's k alone and fell back at each reply.
    np.testing.assert_allclose(np.max(dfz_old), K * SPEED * T, rtol=0.02)
    assert np.min(dfz_old) < -step
    # Both follow the same tissue: they differ by at most k v (delay + reply period).
    assert np.max(np.abs(fs[moving, 2] - fs0[moving, 2])) < K * SPEED * 0.006


def test_blend_at_a_reply_has_no_jump_above_the_stated_bound():
    """A reply the model could not predict (0.2 N of relaxation) is blended in over ~3 ms.

    Bound: with the device still, no tick changes the force by more than
    k |e| (1 - exp(-T / tau)), e the proxy offset between the two models; without the
    local model the whole k |e| arrives in one tick.
    """
    drift = 0.2
    hold = ScenarioConfig(kind='hold', point=(0.0, 0.0, -0.004))
    cfg = _config(local_model_blend_s=0.003)
    # Steady state on the plane model, then every reply says 0.2 N more.
    tissue = PlaneTissue(tissue_n_per_m=K_TISSUE)
    clock = FakeClock()
    dev = MockDevice(hold, clock=clock)
    shared = ServoShared(ring_size=1024)
    loop = ServoLoop(dev, cfg, shared, clock=clock, sleep=clock.sleep)
    loop.open()
    forces = []
    for i in range(300):
        clock.t += T
        if i == 150:
            tissue.drift_n = drift
        for slots in tissue.tick(clock.t, dev.read().position):
            shared.proxy.write(slots)
        forces.append(loop.tick()[2])
    loop.close()
    fz = np.array(forces)
    before = SERIES * 0.004
    assert fz[140] == pytest.approx(before, rel=1e-6)
    assert fz[-1] == pytest.approx(before + drift, rel=1e-3)
    bound = drift * (1.0 - math.exp(-T / 0.003)) + 1e-9
    assert np.max(np.abs(np.diff(fz[140:]))) <= bound
    assert bound < 0.3 * drift


def _model(proxy_z=-0.002, tool_z=-0.004, mu_s=0.0, mu_k=0.0, sequence=1):
    return pack_contact_model(
        np.zeros(PROXY_SLOTS), in_contact=True, tool=np.array([0.0, 0.0, tool_z]),
        proxy=np.array([0.0, 0.0, proxy_z]), normal=np.array([0.0, 0.0, 1.0]),
        stiffness=np.diag([0.0, 0.0, 1e12]), coupling_n_per_m=K, friction_static=mu_s,
        friction_kinetic=mu_k, sticking=False, sequence=sequence, receipt_time=0.0)


def test_friction_sticks_below_the_static_cone_and_slides_on_the_kinetic_one():
    """Device 2 mm under a rigid plane (F_n = 0.4 N), pulled along x 0.1 mm per tick."""
    model = LocalContactModel(blend_time_s=1e-4)
    slots = _model(mu_s=0.5, mu_k=0.3)
    fn = K * 0.002
    x = np.array([0.0, 0.0, -0.004])
    model.update(slots, x, 0.0, K)      # blend time 0.1 ms: gone by the next call
    tangential, sticking = [], []
    for i in range(1, 80):
        x = np.array([1e-4 * i, 0.0, -0.004])
        p, free = model.update(slots, x, 1.0 + i * T, K)
        assert not free
        f = K * (p - x)
        assert f[2] == pytest.approx(fn)
        tangential.append(-f[0])
        sticking.append(model.sticking)
    tangential = np.array(tangential)
    stuck = np.array(sticking)
    # While it sticks the proxy stays put: the tangential force is k times the pull ...
    pull = 1e-4 * np.arange(1, 80)
    np.testing.assert_allclose(tangential[stuck], K * pull[stuck])
    assert np.all(tangential[stuck] <= 0.5 * fn + 1e-12)
    # ... it slips once k u passes mu_s F_n and then drags at mu_k F_n.
    assert stuck[0] and not stuck[-1]
    assert K * pull[np.argmin(stuck)] > 0.5 * fn
    np.testing.assert_allclose(tangential[~stuck], 0.3 * fn)


def test_frictionless_model_renders_no_tangential_force_and_releases_above_the_plane():
    model = LocalContactModel()
    slots = _model()
    model.update(slots, np.array([0.0, 0.0, -0.004]), 0.0, K)    # the first reply blends in
    p, _ = model.update(slots, np.array([0.003, 0.0, -0.004]), 1.0, K)
    assert K * (p - np.array([0.003, 0.0, -0.004])) == pytest.approx([0.0, 0.0, K * 0.002])
    x = np.array([0.003, 0.0, 0.0005])       # above the proxy plane
    p, free = model.update(slots, x, 1.0, K)
    assert free and np.array_equal(p, x)


def test_local_model_follows_the_tissue_in_series_with_the_coupling():
    model = LocalContactModel()
    kt = 300.0
    slots = _model()
    slots[ProxySlot.STIFFNESS + 8] = kt
    x0 = np.array([0.0, 0.0, -0.004])
    model.update(slots, x0, 0.0, K)     # the first reply blends in from no force
    f0 = K * (model.update(slots, x0, 1.0, K)[0] - x0)
    assert f0[2] == pytest.approx(K * 0.002)
    x1 = x0 - np.array([0.0, 0.0, 0.001])
    f1 = K * (model.update(slots, x1, 1.001, K)[0] - x1)
    assert (f1 - f0)[2] == pytest.approx(0.001 * K * kt / (K + kt))


def test_a_reply_overtaken_on_the_wire_is_not_taken_and_a_restart_is():
    model = LocalContactModel()
    x = np.array([0.0, 0.0, -0.004])
    newer = _model(proxy_z=-0.001, sequence=200)
    older = _model(proxy_z=-0.003, sequence=198)
    model.update(newer, x, 0.0, K)
    settled = model.update(newer, x, 1.0, K)[0].copy()
    assert settled[2] == pytest.approx(-0.001)
    # The older reply arrives last (jitter): the newer model stays, counted once.
    for now in (1.001, 1.002):
        np.testing.assert_array_equal(model.update(older, x, now, K)[0], settled)
    assert model.older_ignored == 1 and model.switches == 1
    # A restarted simulator numbers from 0 again: far below, so taken.
    restarted = _model(proxy_z=-0.002, sequence=0)
    model.update(restarted, x, 2.0, K)
    assert model.switches == 2
    assert model.update(restarted, x, 3.0, K)[0][2] == pytest.approx(-0.002)


def test_force_law_is_the_simulators_coupling_rendered_through_the_servos_k():
    """A reply solved with k_c = 1000 N/m, rendered with k = 200 N/m: the force is
    k_c (p - x) with the proxy sinking by k_c / (k_n + k_c), what the simulator answers.
    """
    kc, kt = 1000.0, 300.0
    slots = _model(proxy_z=-0.0035, tool_z=-0.004)
    slots[ProxySlot.STIFFNESS + 8] = kt
    slots[ProxySlot.COUPLING] = kc
    model = LocalContactModel()
    x0 = np.array([0.0, 0.0, -0.004])
    model.update(slots, x0, 0.0, K)
    f0 = K * (model.update(slots, x0, 1.0, K)[0] - x0)
    assert f0[2] == pytest.approx(kc * 0.0005)
    x1 = x0 - np.array([0.0, 0.0, 0.0002])
    f1 = K * (model.update(slots, x1, 1.001, K)[0] - x1)
    assert (f1 - f0)[2] == pytest.approx(0.0002 * kc * kt / (kc + kt))
