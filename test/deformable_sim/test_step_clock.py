"""StepClock: a fixed dt, or the time between the stamps of the poses a step answers;
PosePredictor: the point a step answers, ahead of the pose by the reply's age.
"""
import math

import numpy as np
import pytest

from benchmarks.teleop_cosim import CosimConfig, DelayConfig, PrescribedDevice, TeleopCosim
from deformable_sim.model import Material
from deformable_sim.scene import BodySpec, ContactSprings, ReplyForce, Scene, build_body, \
    tool_reaction
from deformable_sim.step_clock import PosePredictor, StepClock, StepTime, check_step_time
from haptic_bridge.servo_core import ServoConfig

DT = 1.0 / 300.0


def test_fixed_steps_are_dt_whatever_the_stamps():
    clock = StepClock(DT)
    assert [clock.advance(t) for t in (0.0, 0.002, None, 0.009, math.nan)] == [DT] * 5


def test_pose_stamped_steps_follow_the_stamps_and_keep_the_body_on_the_poses_clock():
    clock = StepClock(DT, StepTime.POSE_STAMPS)
    stamps = [10.0, 10.002, 10.006, 10.009, 10.014, 10.016]
    steps = [clock.advance(t) for t in stamps]
    assert steps[0] == DT                           # the first pose sets the body's time
    np.testing.assert_allclose(steps[1:], np.diff(stamps), rtol=0, atol=1e-12)
    assert clock.body_time_s == pytest.approx(stamps[-1], abs=1e-12)
    assert (clock.steps_clamped, clock.resyncs) == (0, 1)


def test_a_long_or_short_gap_is_clamped_and_caught_up_later():
    clock = StepClock(DT, StepTime.POSE_STAMPS)
    clock.advance(0.0)
    assert clock.advance(0.1 * DT) == pytest.approx(0.25 * DT)      # the least
    assert clock.steps_clamped == 1
    # 3 dt after it: a step of 2 dt (the most), then the rest of the way.
    assert clock.advance(3.25 * DT) == pytest.approx(2 * DT)
    assert clock.advance(3.3 * DT) == pytest.approx(1.05 * DT)
    assert clock.body_time_s == pytest.approx(3.3 * DT)
    assert clock.steps_clamped == 2


def test_poses_slower_than_the_steps_give_dt_then_what_is_left_to_the_next_stamp():
    clock = StepClock(DT, StepTime.POSE_STAMPS)
    clock.advance(1.0)
    assert clock.advance(1.0) == DT and clock.advance(1.0) == DT      # no new pose
    assert clock.advance(1.01) == pytest.approx(0.01 - 2 * DT)
    assert clock.body_time_s == pytest.approx(1.01) and clock.steps_clamped == 0


def test_integer_stamps_keep_nanoseconds_far_from_their_epoch():
    clock = StepClock(DT, StepTime.POSE_STAMPS)
    start = 1_797_490_948_287_000_001                 # 2026 in ns since 1970
    clock.advance_ns(start)
    assert clock.advance_ns(start + 3_000_001) == pytest.approx(3.000001e-3, abs=1e-15)
    assert clock.advance_ns(None) == DT


def test_no_pose_steps_dt_and_a_far_pose_resets_the_body_time():
    clock = StepClock(DT, StepTime.POSE_STAMPS)
    assert clock.advance(None) == DT and math.isnan(clock.body_time_s)
    clock.advance(5.0)
    assert clock.advance(None) == DT
    assert clock.body_time_s == pytest.approx(5.0 + DT)
    assert clock.advance(50.0) == DT                           # another clock, or a pause
    assert clock.body_time_s == 50.0 and clock.resyncs == 2
    assert clock.summary() == {'step_time': 'pose_stamps', 'steps_clamped': 0,
                               'step_clock_resyncs': 2}


@pytest.mark.parametrize('integrator', ['compiled_bdf2', 'prefactored_implicit_euler',
                                        'semi_implicit_euler'])
def test_pose_stamps_are_refused_with_an_integrator_that_keeps_a_fixed_dt(integrator):
    with pytest.raises(ValueError, match=f"step_time 'pose_stamps'.*{integrator}.*'fixed'"):
        check_step_time('pose_stamps', integrator)
    assert check_step_time('fixed', integrator) is StepTime.FIXED
    assert check_step_time('pose_stamps', 'compiled_implicit_euler') is StepTime.POSE_STAMPS
    assert check_step_time('auto', integrator) is StepTime.FIXED
    assert check_step_time('auto', 'compiled_implicit_euler') is StepTime.POSE_STAMPS


@pytest.mark.parametrize('bad', [dict(dt_s=0.0), dict(dt_s=DT, min_ratio=1.5),
                                 dict(dt_s=DT, max_ratio=0.5), dict(dt_s=DT, mode='stamps'),
                                 dict(dt_s=DT, mode='auto')])
def test_bad_settings_are_refused(bad):
    with pytest.raises((ValueError, TypeError)):
        StepClock(**bad)


def _press_and_slide():
    """A 2 mm press then a 1 cm slide across the top of the 162-node phantom over 0.7 s at
    1 kHz, and the reference: the same 300 Hz steps, each with the device's position at
    its own time (no pose delay, no jitter).

    Returns:
        (tick times [s] (N,), positions and velocities (N, 3), a Scene factory, the
        reference's step times [s] (S,), its tool reaction [N] (S, 3)).
    """
    material = Material.tissue(gravity_m_s2=(0.0, 0.0, 0.0))
    model = build_body(BodySpec(subdivisions=2, size_m=0.05), material)
    top = int(np.argmax(model.particle_rest_q[:, 2]))
    ticks = 700
    t = np.arange(ticks) * 1e-3
    depth = np.clip((t - 0.1) / 0.2, 0.0, 1.0) * 0.002 - 0.0005
    slide = np.clip((t - 0.3) / 0.4, 0.0, 1.0) * 0.01
    positions = (model.particle_rest_q[top][None] + np.outer(0.005 - depth, [0, 0, 1.0])
                 + np.outer(slide, [1.0, 0, 0]))
    velocities = np.gradient(positions, 1e-3, axis=0)

    def scene():
        return Scene(model, tool_radius_m=0.005, reply_force=ReplyForce.BODY_REACTION,
                     contact_springs=ContactSprings.PENALTY, coupling_stiffness_n_per_m=1e5)

    fine = scene()
    step_times = np.arange(0.0, (ticks - 1) * 1e-3, DT)
    reference = np.zeros((len(step_times), 3))
    for i, ts in enumerate(step_times):
        fine.step(np.array([np.interp(ts, t, positions[:, c]) for c in range(3)]), None, DT)
        reference[i] = tool_reaction(fine.tools[0].control, fine.sim.state.particle_q)
    return t, positions, velocities, scene, step_times, reference


def test_pose_stamped_steps_track_a_fine_truth_closer_than_fixed_ones_under_jitter():
    """Poses at 1 kHz reach a 300 Hz simulator 0.5-1 ms late: with a fixed dt the body
    moves by a jittering 2-5 ms of device motion per 3.33 ms step, and a viscous body's
    reaction jitters with it. Stepped by the stamps, the body's reaction at each pose's
    stamp stays closer to the same 300 Hz steps given the device's position at their own
    times.
    """
    t, positions, velocities, scene, step_times, reference = _press_and_slide()
    ticks = len(t)
    errors = {}
    for mode in StepTime:
        config = CosimConfig(servo=ServoConfig(damping_ns_per_m=0.0), sim_rate_hz=300.0,
                             pose_delay=DelayConfig(latency_s=5e-4, jitter_s=5e-4),
                             reply_delay=DelayConfig(latency_s=5e-4, jitter_s=5e-4),
                             step_time=mode, seed=3)
        record = TeleopCosim(scene(), PrescribedDevice(positions, velocities), config,
                             sim_coupling_n_per_m=1e5).run(ticks)
        ok = record.sim_answered & np.isfinite(record.sim_pose_time_s)
        stamp = record.sim_pose_time_s[ok]
        truth = np.stack([np.interp(stamp, step_times, reference[:, c]) for c in range(3)], 1)
        inside = np.linalg.norm(truth, axis=1) > 0
        diff = record.sim_force_n[ok][inside] - truth[inside]
        errors[mode] = float(np.sqrt(np.mean(np.sum(diff ** 2, axis=1))))
        assert inside.sum() > 50
    assert errors[StepTime.POSE_STAMPS] < 0.6 * errors[StepTime.FIXED], errors


def test_the_cosimulation_resolves_auto_for_its_scenes_integrator():
    model = build_body(BodySpec(subdivisions=1, size_m=0.05),
                       Material.tissue(gravity_m_s2=(0.0, 0.0, 0.0)))
    positions = np.tile([0.0, 0.0, 0.2], (20, 1))
    assert CosimConfig(step_time='auto').step_time is StepTime.AUTO
    for integrator in ('compiled_implicit_euler', 'compiled_bdf2'):
        scene = Scene(model, integrator=integrator)
        record = TeleopCosim(scene, PrescribedDevice(positions),
                             CosimConfig(step_time='auto')).run(20)
        steps = record.sim_time_s.size
        stamps = record.sim_pose_time_s[record.sim_answered]
        elapsed = scene.sim.state.time
        if integrator == 'compiled_bdf2':             # fixed: BDF2 keeps its dt
            assert elapsed == pytest.approx(steps * DT, abs=1e-12)
        else:                                         # the first step dt, then the stamps
            assert elapsed == pytest.approx(DT + stamps[-1] - stamps[0], abs=1e-12)
            assert elapsed != pytest.approx(steps * DT, abs=1e-6)
    with pytest.raises(ValueError, match="step_time 'pose_stamps'.*compiled_bdf2"):
        TeleopCosim(Scene(model, integrator='compiled_bdf2'), PrescribedDevice(positions),
                    CosimConfig(step_time='pose_stamps')).run(20)


# --- PosePredictor ------------------------------------------------------------------------

MS = 1_000_000   # ns


def test_no_lead_answers_the_pose_itself():
    lead = PosePredictor(0.0)
    x = np.array([0.1, 0.2, 0.3])
    assert lead.predict_ns(x, 0) is x
    assert lead.predict_ns(x + 1.0, 3 * MS) is not x and lead.velocity_m_s.tolist() == [0, 0, 0]


def test_the_lead_extrapolates_the_velocity_between_the_last_two_new_poses():
    lead = PosePredictor(0.004)
    v = np.array([0.01, -0.02, 0.005])
    x0 = np.array([0.0, 0.0, 0.1])
    np.testing.assert_array_equal(lead.predict_ns(x0, 10 * MS), x0)     # one pose: no velocity
    for k, gap in enumerate((3, 4, 2, 3), start=1):
        stamp = 10 * MS + sum((3, 4, 2, 3)[:k]) * MS
        x = x0 + v * (stamp - 10 * MS) * 1e-9
        np.testing.assert_allclose(lead.predict_ns(x, stamp), x + 0.004 * v, atol=1e-15)
    # The same pose again (poses slower than the steps): the same point.
    np.testing.assert_allclose(lead.predict_ns(x, stamp), x + 0.004 * v, atol=1e-15)
    np.testing.assert_allclose(lead.predict(x, stamp * 1e-9), x + 0.004 * v, atol=1e-12)


@pytest.mark.parametrize('second_stamp_ms', [10 + 25, 10 - 2, None])
def test_a_pause_a_stamp_that_goes_back_or_none_gives_no_velocity(second_stamp_ms):
    lead = PosePredictor(0.004, max_gap_s=0.02)
    lead.predict_ns(np.zeros(3), 10 * MS)
    x = np.array([0.001, 0.0, 0.0])
    stamp = None if second_stamp_ms is None else second_stamp_ms * MS
    np.testing.assert_array_equal(lead.predict_ns(x, stamp), x)
    assert not lead.velocity_m_s.any()


def test_the_lead_is_bounded_and_counted():
    lead = PosePredictor(0.05, max_lead_m=0.002)
    lead.predict_ns(np.zeros(3), 0)
    out = lead.predict_ns(np.array([0.0, 0.003, 0.0]), 3 * MS)      # 1 m/s x 50 ms = 5 cm
    np.testing.assert_allclose(out, [0.0, 0.005, 0.0], atol=1e-15)
    assert lead.limited == 1


def test_a_non_finite_pose_is_passed_on_for_the_scene_to_refuse():
    lead = PosePredictor(0.004)
    bad = np.array([0.0, math.nan, 0.0])
    assert lead.predict_ns(bad, 0) is bad


@pytest.mark.parametrize('bad', [dict(lead_s=-0.001), dict(lead_s=0.2), dict(lead_s=math.nan),
                                 dict(max_gap_s=0.0), dict(max_lead_m=0.0)])
def test_bad_lead_settings_are_refused(bad):
    with pytest.raises(ValueError):
        PosePredictor(**{'lead_s': 0.004, **bad})


def test_a_lead_brings_the_felt_force_closer_to_the_bodys_force_at_the_time_it_is_felt():
    """Replies are felt about 5 ms after their poses left (transport, the wait for a step,
    the step, the reply's transport, the hold until the next). Answering the point the hand
    will be 4 ms after the stamp, the force the servo renders at each tick stays closer to
    the same 300 Hz body given the device's position at each step's own time.
    """
    t, positions, velocities, scene, step_times, reference = _press_and_slide()
    ticks = len(t)
    felt_reference = np.stack([np.interp(t, step_times, reference[:, c]) for c in range(3)], 1)
    inside = np.linalg.norm(felt_reference, axis=1) > 0
    errors = {}
    for lead_s in (0.0, 0.004):
        config = CosimConfig(servo=ServoConfig(damping_ns_per_m=0.0, local_model_blend_s=0.003),
                             sim_rate_hz=300.0,
                             pose_delay=DelayConfig(latency_s=5e-4, jitter_s=5e-4),
                             reply_delay=DelayConfig(latency_s=5e-4, jitter_s=5e-4),
                             sim_compute_s=1.5e-3, step_time=StepTime.POSE_STAMPS, seed=3,
                             lead_s=lead_s)
        record = TeleopCosim(scene(), PrescribedDevice(positions, velocities), config,
                             sim_coupling_n_per_m=1e5).run(ticks)
        diff = record.force_n[inside] - felt_reference[inside]
        errors[lead_s] = float(np.sqrt(np.mean(np.sum(diff ** 2, axis=1))))
        # Free space answers with the pose sent: the servo renders nothing before contact.
        before = np.flatnonzero(inside)[0]
        assert not record.force_n[:before - 10].any()
    assert errors[0.004] < 0.8 * errors[0.0], errors      # seeds 0, 1, 3, 7: 0.55-0.57x
