"""Property tests of the core's numerical stability, allocation-free hot path, sleep and
active region (issue 6). No timing thresholds.
"""
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings, strategies as st

from deformable_sim import Material, build_model, shapes, validate_surface
from deformable_sim.active_region import (ActiveRegionImplicitEuler,
                                          ActiveRegionSemiImplicitEuler, RegionPolicy)
from deformable_sim.integrators import ImplicitEuler, SemiImplicitEuler
from deformable_sim.simulation import (DivergenceCause, Simulation, SimulationDiverged,
                                       SleepPolicy)


def _random_model(seed, amp, e_inner, ratio, gravity, level=1):
    base = shapes.icosphere(level, 0.05)
    rng = np.random.default_rng(seed)
    radial = 1.0 + amp * rng.uniform(-1, 1, size=base.vertex_count)
    mesh = validate_surface(base.vertices * radial[:, None], base.faces)
    mat = Material.tissue(inner_modulus_pa=e_inner, surface_modulus_pa=e_inner * ratio)
    return build_model(mesh, material=mat.with_gravity(gravity), centre=(0, 0, 0))


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2 ** 16), amp=st.floats(0.0, 0.25),
       e_inner=st.floats(1.0, 1e5), ratio=st.floats(1e-3, 1.0),
       dt=st.floats(1e-4, 3e-2), force=st.floats(0.0, 20.0), gravity=st.booleans(),
       implicit=st.booleans())
def test_simulation_recovers_or_raises_and_never_publishes_non_finite(
        seed, amp, e_inner, ratio, dt, force, gravity, implicit):
    model = _random_model(seed, amp, e_inner, ratio, gravity)
    integ = ImplicitEuler(model) if implicit else SemiImplicitEuler(model, substeps=1)
    sim = Simulation(model, integ, max_recoveries_per_step=5)
    sim.control.set_force(int(seed % model.particle_count), (0.0, 0.0, -force))
    try:
        for _ in range(15):
            sim.step(dt)
            assert np.all(np.isfinite(sim.state.particle_q))
            assert np.all(np.isfinite(sim.state.particle_qd))
    except SimulationDiverged as exc:
        assert isinstance(exc.cause, DivergenceCause)
        assert str(exc.cause) in str(exc)
        assert isinstance(exc.step, int) and exc.step >= 0
    assert np.all(np.isfinite(sim.state.particle_q))


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2 ** 16), amp=st.floats(0.0, 0.25),
       e_inner=st.floats(1.0, 1e5), ratio=st.floats(1e-3, 1.0), dt=st.floats(1e-4, 3e-2),
       kick=st.floats(1e-4, 5e-3))
# Found by hypothesis in a CI-like run (2026-12-17): a converged step (Newton stops on its
# own tolerance in 7-9 iterations) raised the energy by 4.5e-7 J = 1.0e-8 of the start.
@example(seed=0, amp=0.0, e_inner=20133.0, ratio=1.0, dt=0.0234375, kick=0.005)
def test_damped_free_energy_never_rises_with_implicit(seed, amp, e_inner, ratio, dt, kick):
    """Backward Euler with Rayleigh damping loses energy, up to the springs' non-convexity:
    a step changes the energy by -(U's Bregman divergence between the two positions)
    - |dv|^2_M / 2 - h v^T D v, and for a spring with a rest length U is not convex, so a
    converged step may give back a little. The bound: no step raises the energy by more
    than 1e-6 of the start's (the largest rise found, 1.0e-8), and the end is below it.
    """
    model = _random_model(seed, amp, e_inner, ratio, gravity=False)
    rng = np.random.default_rng(seed)
    state, nxt = model.state(), model.state()
    state.particle_q += rng.normal(scale=kick, size=state.particle_q.shape)
    # Backward Euler dissipates energy when its nonlinear solve converges; three Newton
    # iterations do not always converge at dt ~ 0.02 s (hypothesis found seed 438, amp 0,
    # e_inner 3065, dt 0.0234: +4.6e-6 J), so give Newton room to stop on its own tolerance.
    integ = ImplicitEuler(model, newton_iterations=20, cg_tolerance=1e-12,
                          cg_max_iterations=1000)
    energy = [model.energy(state)['total']]
    for _ in range(25):
        integ.step(state, nxt, dt)
        state, nxt = nxt, state
        energy.append(model.energy(state)['total'])
    energy = np.array(energy)
    assert np.all(np.isfinite(energy))
    assert np.all(np.diff(energy) <= 1e-6 * energy[0])
    assert energy[-1] < energy[0]


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2 ** 16), e_inner=st.floats(1.0, 1e5), ratio=st.floats(1e-3, 1.0),
       dt=st.floats(1e-4, 3e-2), force=st.floats(0.0, 5.0))
def test_auto_substepped_explicit_stays_finite(seed, e_inner, ratio, dt, force):
    model = _random_model(seed, 0.1, e_inner, ratio, gravity=True)
    integ = SemiImplicitEuler(model)
    ctl = model.control()
    ctl.set_force(0, (force, 0.0, 0.0))
    state, nxt = model.state(), model.state()
    for _ in range(5):
        integ.step(state, nxt, dt, ctl)
        state, nxt = nxt, state
    assert np.all(np.isfinite(state.particle_q))
    assert np.all(np.isfinite(state.particle_qd))


@pytest.mark.parametrize('make', [SemiImplicitEuler, ImplicitEuler],
                         ids=['explicit', 'implicit'])
def test_hot_path_allocates_nothing(make, traced_peak):
    """No per-step array allocation: the traced peak over 50 steps stays far below the
    size of one (N, 3) array (what is left is a few boxed Python floats).
    """
    model = build_model(shapes.icosphere(4, 0.05), material=Material.tissue())
    one_array = model.particle_count * 3 * 8
    ctl = model.control()
    ctl.set_force(5, (0.0, 0.0, -0.2))
    ctl.set_attachments([7], [[0.0, 0.0, 0.049]], 100.0)
    integ = make(model)
    s0, s1 = model.state(), model.state()

    def integrator_step():
        integ.step(s0, s1, 1e-3, ctl)
    assert traced_peak(integrator_step, 50) < one_array / 8
    sim = Simulation(model, make(model))
    sim.control.set_force(5, (0.0, 0.0, -0.2))
    assert traced_peak(lambda: sim.step(1e-3), 50) < one_array / 8


def test_sleeps_at_rest_and_wakes_on_input():
    model = build_model(shapes.icosphere(2, 0.05), material=Material.tissue())
    sim = Simulation(model, ImplicitEuler(model), sleep=SleepPolicy(after_steps=5))
    for _ in range(3000):
        sim.step(1e-3)
        if sim.sleeping:
            break
    assert sim.sleeping and sim.health.sleeping
    q = sim.state.particle_q.copy()
    t = sim.state.time
    for _ in range(10):
        sim.step(1e-3)
    assert np.array_equal(sim.state.particle_q, q)      # nothing integrated
    assert sim.state.time == pytest.approx(t + 10e-3)
    assert sim.health.slept_steps >= 10
    sim.control.set_force(0, (0.0, 0.0, -0.1))
    sim.step(1e-3)
    assert not sim.sleeping
    assert not np.array_equal(sim.state.particle_q, q)


def test_sleep_wakes_when_state_is_replaced():
    model = build_model(shapes.icosphere(2, 0.05),
                        material=Material.tissue(gravity_m_s2=(0, 0, 0)))
    sim = Simulation(model, ImplicitEuler(model), sleep=SleepPolicy(after_steps=2))
    for _ in range(5):
        sim.step(1e-3)
    assert sim.sleeping
    sim.state.particle_q[0, 2] += 1e-3         # someone moved the body (e.g. refinement)
    sim.step(1e-3)
    assert not sim.sleeping


@pytest.mark.parametrize('full_cls, region_cls', [(ImplicitEuler, ActiveRegionImplicitEuler),
                                                   (SemiImplicitEuler,
                                                    ActiveRegionSemiImplicitEuler)])
def test_active_region_matches_full_integration_on_a_local_press(full_cls, region_cls):
    mat = Material.tissue(inner_modulus_pa=1e5, surface_modulus_pa=20.0, gravity_m_s2=(0, 0, 0))
    model = build_model(shapes.icosphere(3, 0.05), material=mat, centre=(0, 0, 0))
    node = int(np.argmax(model.particle_rest_q[:, 2]))
    res = []
    region = region_cls(model, policy=RegionPolicy(relative=1e-4))
    for integ in (full_cls(model), region):
        ctl = model.control()
        ctl.set_force(node, (0.0, 0.0, -0.05))
        s0, s1 = model.state(), model.state()
        for _ in range(40):
            integ.step(s0, s1, 1e-3, ctl)
            s0, s1 = s1, s0
        res.append(s0.particle_q.copy())
    peak = np.abs(res[0] - model.particle_rest_q).max()
    assert peak > 1e-4
    assert np.abs(res[0] - res[1]).max() < 1e-3 * peak
    assert 0 < region.active_node_count < model.particle_count


def test_recovery_is_reported_per_cause_and_switches_integrator():
    model = build_model(shapes.icosphere(2, 0.05), material=Material.tissue())
    original = SemiImplicitEuler(model, substeps=1)
    sim = Simulation(model, original, switch_after=2)
    sim.control.set_force(0, (0.0, 0.0, -1.0))
    for _ in range(20):
        sim.step(0.01)
    h = sim.health
    assert h.recoveries >= 2
    assert sum(h.recovery_causes.values()) == h.recoveries
    assert set(h.recovery_causes) <= set(DivergenceCause)
    assert set(map(str, h.recovery_causes)) <= {'non-finite state', 'energy growth',
                                                'runaway displacement'}
    assert 'switched from semi_implicit_euler' in h.switched_integrator
    assert sim.integrator is not original
    assert h.integrator == sim.integrator.name
    assert np.all(np.isfinite(sim.state.particle_q))


@pytest.mark.parametrize('bad', [dict(speed_m_s=-1.0), dict(after_steps=0),
                                 dict(speed_m_s=math.nan)])
def test_bad_sleep_policy_raises(bad):
    with pytest.raises(ValueError):
        SleepPolicy(**bad)
