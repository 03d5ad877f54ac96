"""deformable_sim.scene: the bounds no setting can remove (issue 10).

The explicit integrator's substeps per step stay within ``max_substeps``: a step size
and material that need more are refused before anything changes, and a contact that
needs more at run time is stepped by backward Euler and counted. Refinement keeps
within :class:`RefineLimits`. The step statistics follow the latest steps.
"""
import numpy as np
import pytest

from deformable_sim.integrators import SemiImplicitEuler, explicit_substeps
from deformable_sim.model import Material
from deformable_sim.scene import (STEP_WINDOW, BodySpec, RefineLimits, Scene, StepWorkExceeded,
                                  build_body)

DT = 1.0 / 300.0
RADIUS = 0.05
TOP = np.array([0.0, 0.0, RADIUS + 0.001])
STIFF = dict(surface_modulus_pa=1e9, inner_modulus_pa=1e9)


def _body(level=2, **material):
    return build_body(BodySpec(subdivisions=level, size_m=RADIUS),
                      Material(**material) if material else Material())


def _explicit(model, cap, **kwargs):
    return Scene(model, integrator='semi_implicit_euler',
                 integrator_options={'max_substeps': cap}, **kwargs)


def test_explicit_substeps_is_exact_for_huge_counts():
    assert explicit_substeps(1.0, np.inf, 0.9) == 1
    assert explicit_substeps(0.02, 2e-11, 0.9) == 1_111_111_112
    assert explicit_substeps(1e-3, 1.0, 0.9) == 1


def test_a_step_that_needs_more_substeps_than_the_cap_is_refused_with_the_rate_that_works():
    scene = _explicit(_body(**STIFF), 100)
    with pytest.raises(StepWorkExceeded, match='max_substeps = 100') as info:
        scene.check_step_work(0.02)
    exc = info.value
    assert exc.needed > exc.cap == 100 and isinstance(exc, ValueError)
    # At the rate it names, the same body keeps within the cap.
    assert scene.check_step_work(1.0 / exc.min_rate_hz) <= 100
    assert scene.check_step_work(1.0 / float(f'{exc.min_rate_hz:.4g}')) <= 100   # as printed
    with pytest.raises(StepWorkExceeded):
        scene.check_step_work(1.0 / (0.99 * exc.min_rate_hz))


def test_the_implicit_integrator_has_no_substeps_to_refuse():
    scene = Scene(_body(**STIFF), integrator='implicit_euler')
    assert scene.check_step_work(1.0) == 1


def test_a_material_that_breaks_the_cap_is_refused_and_nothing_changes():
    moduli = dict(surface_modulus_pa=1e5, inner_modulus_pa=1e5)
    body = _body(**moduli)
    needed = SemiImplicitEuler(body).substeps_for(DT)
    assert needed > 1
    scene = _explicit(body, 2 * needed)
    model = scene.model
    with pytest.raises(StepWorkExceeded):
        scene.configure(material=Material(mass_kg=1e-6, **moduli), dt=DT)
    assert scene.model is model and scene.check_step_work(DT) == needed
    scene.configure(material=Material(mass_kg=2.0, **moduli), dt=DT)   # heavier: fewer
    assert scene.model is not model and scene.check_step_work(DT) < needed


def test_a_contact_that_needs_more_substeps_than_the_cap_is_stepped_implicitly_and_counted():
    model = _body()
    cap = SemiImplicitEuler(model).substeps_for(DT)       # the free body fits exactly
    scene = _explicit(model, cap, contact_stiffness_n_per_m=1e7)
    assert scene.check_step_work(DT) == cap
    replies = [scene.step(TOP - [0.0, 0.0, 0.0005 * k], None, DT) for k in range(12)]
    health = scene.sim.health
    assert any(r.in_contact for r in replies)
    assert health.substep_cap_hits > 0 and 'max_substeps' in health.last_substep_cap
    assert all(r.stats.substeps <= cap for r in replies)
    assert all(np.all(np.isfinite(r.force_device)) for r in replies)
    [notice] = scene.take_notices()
    assert 'backward Euler' in notice and scene.take_notices() == []
    assert scene.summary()['substep_cap_hits'] == health.substep_cap_hits


# --- refinement limits -----------------------------------------------------------------

def test_refine_limits_check_their_values():
    with pytest.raises(ValueError, match='max_nodes'):
        RefineLimits(max_nodes=0)
    with pytest.raises(ValueError, match='min_interval_s'):
        RefineLimits(min_interval_s=-1.0)


def test_a_refinement_sooner_than_the_interval_is_refused_and_counted():
    scene = Scene(_body(), refine_limits=RefineLimits(max_nodes=100_000, min_interval_s=2.0))
    first = scene.refine(0.01, now_s=10.0)
    assert first.added > 0 and not first.refused
    count = scene.model.particle_count
    again = scene.refine(0.01, now_s=11.0)
    assert again.added == 0 and 'refine.min_interval_s' in again.refused
    assert 'refused' in str(again) and scene.model.particle_count == count
    assert scene.counters.refinements_refused == 1
    assert scene.refine(0.01, now_s=12.5).added > 0


def test_a_refinement_above_the_node_ceiling_is_refused_and_the_body_is_kept():
    model = _body()
    scene = Scene(model, refine_limits=RefineLimits(max_nodes=model.particle_count + 5,
                                                    min_interval_s=0.0))
    done = scene.refine(10.0, now_s=0.0)                   # everything: 4x the triangles
    assert done.added == 0 and 'refine.max_nodes' in done.refused
    assert scene.model is model and scene.summary()['refinements_refused'] == 1
    scene.refine_limits = RefineLimits(max_nodes=model.particle_count, min_interval_s=0.0)
    assert 'already' in scene.refine(0.01, now_s=1.0).refused


def test_three_requests_cannot_grow_the_body_past_the_ceiling():
    scene = Scene(_body(3), refine_limits=RefineLimits(max_nodes=2562, min_interval_s=0.0))
    for k in range(3):                                     # the issue: 642 -> 40,962 nodes
        scene.refine(10.0, now_s=float(k))
    assert scene.model.particle_count <= 2562
    assert scene.counters.refinements_refused >= 1


def test_configure_sets_the_refine_limits():
    scene = Scene(_body())
    assert scene.refine_limits is None
    scene.configure(refine_limits=RefineLimits(max_nodes=10, min_interval_s=0.0))
    assert scene.refine(0.01).refused


# --- statistics that stay current -------------------------------------------------------

def test_step_statistics_follow_the_latest_steps():
    scene = Scene(_body(1))
    counters = scene.counters
    slow = 123.456                                # one very slow step, long ago [s]
    counters.step_time_s.append(slow)
    assert counters.step_time_ms()['step_time_ms_max'] == slow * 1e3
    for _ in range(STEP_WINDOW):
        scene.step(None, None, DT)                # at rest: asleep after a few steps
    assert counters.steps == STEP_WINDOW and len(counters.step_time_s) == STEP_WINDOW
    # It left the window (compared by value, not by a time: a first step that loads
    # compiled kernels on a busy machine may take seconds).
    assert slow not in counters.step_time_s
    assert counters.step_time_ms()['step_time_ms_max'] != slow * 1e3
    assert counters.recent_step_rate_hz() > 0.0
