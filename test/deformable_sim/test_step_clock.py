"""StepClock: a fixed dt, or the time between the stamps of the poses a step answers."""
import math

import numpy as np
import pytest

from benchmarks.teleop_cosim import CosimConfig, DelayConfig, PrescribedDevice, TeleopCosim
from deformable_sim.model import Material
from deformable_sim.scene import BodySpec, ContactSprings, ReplyForce, Scene, build_body, \
    tool_reaction
from deformable_sim.step_clock import StepClock, StepTime, check_step_time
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


def test_pose_stamped_steps_track_a_fine_truth_closer_than_fixed_ones_under_jitter():
    """Poses at 1 kHz reach a 300 Hz simulator 0.5-1 ms late: with a fixed dt the body
    moves by a jittering 2-5 ms of device motion per 3.33 ms step, and a viscous body's
    reaction jitters with it. Stepped by the stamps, the body's reaction at each pose's
    stamp stays closer to the same 300 Hz steps given the device's position at their own
    times.
    """
    material = Material.tissue(gravity_m_s2=(0.0, 0.0, 0.0))
    model = build_body(BodySpec(subdivisions=2, size_m=0.05), material)
    top = int(np.argmax(model.particle_rest_q[:, 2]))
    surface = model.particle_rest_q[top]
    ticks = 700
    t = np.arange(ticks) * 1e-3
    depth = np.clip((t - 0.1) / 0.2, 0.0, 1.0) * 0.002 - 0.0005
    slide = np.clip((t - 0.3) / 0.4, 0.0, 1.0) * 0.01
    positions = surface[None] + np.outer(0.005 - depth, [0, 0, 1.0]) + np.outer(slide, [1.0, 0, 0])
    velocities = np.gradient(positions, 1e-3, axis=0)

    def scene():
        return Scene(model, tool_radius_m=0.005, reply_force=ReplyForce.BODY_REACTION,
                     contact_springs=ContactSprings.PENALTY, coupling_stiffness_n_per_m=1e5)

    # The reference: the same 300 Hz steps, each with the device's position at its own
    # time (no pose delay, no jitter), its reaction interpolated to the poses' stamps.
    fine = scene()
    step_times = np.arange(0.0, (ticks - 1) * 1e-3, DT)
    reference = np.zeros((len(step_times), 3))
    for i, ts in enumerate(step_times):
        fine.step(np.array([np.interp(ts, t, positions[:, c]) for c in range(3)]), None, DT)
        reference[i] = tool_reaction(fine.tools[0].control, fine.sim.state.particle_q)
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
