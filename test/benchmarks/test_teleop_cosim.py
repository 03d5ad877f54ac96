"""benchmarks.teleop_cosim: ServoCore at 1 kHz and a Scene at 300 Hz over delay lines."""
import numpy as np
import pytest

from benchmarks.teleop_cosim import (CosimConfig, DelayConfig, DelayLine, PrescribedDevice,
                                     TeleopCosim)
from deformable_sim.model import Material
from deformable_sim.scene import BodySpec, Scene, build_body
from haptic_bridge.device import DeviceSample
from haptic_bridge.servo_core import ServoConfig

RADIUS = 0.05      # sphere [m]
TOOL = 0.005       # tool radius [m]
PERIOD = 1e-3


@pytest.fixture(scope='module')
def model():
    return build_body(BodySpec(subdivisions=2, size_m=RADIUS),
                      Material.tissue(gravity_m_s2=(0.0, 0.0, 0.0)))


def _top(model):
    return float(model.particle_rest_q[:, 2].max())


def _scene(model):
    return Scene(model, integrator='implicit_euler',
                 integrator_options={'newton_iterations': 1, 'cg_tolerance': 1e-3})


def _servo(**kw):
    # No damping, a short ramp: the spring force itself.
    kw.setdefault('damping_ns_per_m', 0.0)
    return ServoConfig(ramp_time_s=0.01, **kw)


def _hold_then_press(model, ticks, *, start_tick, depth_m, speed=0.02):
    """Stylus still just above the surface, then pressed straight down to depth_m."""
    t = np.arange(ticks) * PERIOD
    press = np.clip((t - start_tick * PERIOD) * speed, 0.0, depth_m + 0.001) - 0.001
    z = _top(model) + TOOL - press
    positions = np.stack([np.zeros(ticks), np.zeros(ticks), z], axis=1)
    return positions


def test_free_space_renders_no_force(model):
    positions = np.tile([0.0, 0.0, _top(model) + 0.02], (200, 1))
    record = TeleopCosim(_scene(model), PrescribedDevice(positions),
                         CosimConfig(servo=_servo())).run(200)
    assert record.reply_sequence[-1] >= 0          # replies came ...
    assert not record.reply_in_contact.any()       # ... all free space
    np.testing.assert_array_equal(record.force_n, 0.0)
    assert record.injected_energy_j(PERIOD) == 0.0


@pytest.mark.parametrize('local_model', [False, True])
def test_press_renders_a_force_opposing_the_press(model, local_model):
    ticks = 300
    positions = _hold_then_press(model, ticks, start_tick=20, depth_m=0.003)
    record = TeleopCosim(_scene(model), PrescribedDevice(positions),
                         CosimConfig(servo=_servo(local_model=local_model))).run(ticks)
    assert record.reply_in_contact[-1]
    fz = record.force_n[:, 2]
    assert fz[-1] > 0.1                               # pushes the stylus back up (+z)
    assert np.all(fz >= -1e-9)                        # never pulls it in
    # Along the (irregular) sphere's normal near its top: within 20 degrees of +z.
    assert fz[-1] > np.cos(np.radians(20.0)) * np.linalg.norm(record.force_n[-1])
    # Pressed in, the device takes energy from the hand: power F . v <= 0.
    assert record.injected_energy_j(PERIOD) < 0.0
    # The servo's force is its coupling k (proxy - device) on the latest reply: the
    # reply's own force is the same spring at the pose it answered.
    reply = record.reply_force_n[-1]
    assert reply[2] > 0.0 and abs(reply[2] - fz[-1]) < 0.5 * fz[-1]


def test_with_delay_the_first_reply_arrives_after_the_delay(model):
    latency, ticks = 0.04, 120
    positions = np.tile([0.0, 0.0, _top(model) + 0.02], (ticks, 1))
    config = CosimConfig(servo=_servo(), pose_delay=DelayConfig(latency_s=latency),
                         reply_delay=DelayConfig(latency_s=latency))
    record = TeleopCosim(_scene(model), PrescribedDevice(positions), config).run(ticks)
    first = int(np.argmax(record.reply_sequence >= 0))
    # The first pose reaches the simulator at 40 ms, its first step after that answers
    # (<= 1 / 300 s later) and the reply comes back 40 ms after that.
    assert 2 * latency - 1e-9 <= record.time_s[first] <= 2 * latency + 1 / 300 + PERIOD
    assert np.all(record.reply_sequence[:first] == -1)
    assert record.reply_arrival_s[0] - record.reply_sent_s[0] == pytest.approx(latency, abs=PERIOD)
    # Steps before the first pose arrived had nothing to answer.
    assert not record.sim_answered[record.sim_time_s < latency - 1e-9].any()


def test_jitter_reorders_replies_and_keep_newest_drops_the_older(model):
    ticks = 150
    positions = np.tile([0.0, 0.0, _top(model) + 0.02], (ticks, 1))
    runs = {}
    for keep in (False, True):
        config = CosimConfig(servo=_servo(), reply_delay=DelayConfig(0.005, 0.02), seed=3,
                             keep_newest_reply=keep)
        runs[keep] = TeleopCosim(_scene(model), PrescribedDevice(positions), config).run(ticks)
    last_wins, newest = runs[False], runs[True]
    assert last_wins.replies_reordered > 0
    # Last arrival wins: the sequence held goes back at times; kept newest: never.
    assert np.any(np.diff(last_wins.reply_sequence) < 0)
    assert np.all(np.diff(newest.reply_sequence) >= 0)
    assert newest.replies_dropped_older > 0


def test_delay_line_is_seeded_and_orders_by_delivery():
    lines = [DelayLine(DelayConfig(0.01, 0.01), np.random.default_rng(7)) for _ in range(2)]
    due = [[line.send(0.001 * k, k) for k in range(50)] for line in lines]
    assert due[0] == due[1]
    got = lines[0].deliver(1.0)
    assert sorted(got, key=lambda k: due[0][k]) == got and sorted(got) == list(range(50))
    assert not lines[0].deliver(2.0)
    with pytest.raises(ValueError, match='latency_s'):
        DelayConfig(latency_s=-0.1)


class _Spring:
    """A device held by a spring to a point: the hand-model interface (reset, advance)."""

    def __init__(self, z0):
        self.z = z0
        self.v = 0.0
        self.forces = []

    def _sample(self):
        return DeviceSample(position=np.array([0.0, 0.0, self.z]),
                            velocity=np.array([0.0, 0.0, self.v]), rotation=np.eye(3),
                            buttons=0, timestamp=0.0)

    def reset(self, period_s):
        return self._sample()

    def advance(self, force_n, dt):
        self.forces.append(np.array(force_n))
        self.v = -0.02                       # pushes down at 2 cm/s whatever it feels
        self.z += self.v * dt
        return self._sample()


def test_device_side_is_pluggable_and_gets_the_rendered_force(model):
    hand = _Spring(_top(model) + TOOL + 0.0005)
    record = TeleopCosim(_scene(model), hand, CosimConfig(servo=_servo())).run(200)
    np.testing.assert_array_equal(np.array(hand.forces), record.force_n)
    assert record.force_n[-1, 2] > 0.0
    with pytest.raises(ValueError, match='positions'):
        PrescribedDevice(np.zeros((4, 2)))


def test_each_step_records_the_stamp_of_the_pose_it_answered(model):
    # Free space far above the body: cheap steps. Poses 2 ms late, no jitter: a step at t
    # answers a pose sent within a pose period before t - 2 ms (the last one delivered,
    # round-off deciding a pose due exactly at t), and records its stamp and position.
    ticks = 40
    positions = np.stack([np.arange(ticks) * 1e-4, np.zeros(ticks),
                          np.full(ticks, _top(model) + 0.05)], axis=1)
    config = CosimConfig(servo=_servo(), pose_delay=DelayConfig(latency_s=0.002))
    record = TeleopCosim(_scene(model), PrescribedDevice(positions), config).run(ticks)
    answered = record.sim_answered
    assert answered.sum() >= 10 and np.all(np.isnan(record.sim_pose_time_s[~answered]))
    stamps = record.sim_pose_time_s[answered]
    latest = record.sim_time_s[answered] - 0.002
    assert np.all(stamps <= latest + 1e-9) and np.all(stamps > latest - PERIOD - 1e-9)
    ticks_answered = np.rint(stamps / PERIOD).astype(int)
    np.testing.assert_array_equal(record.sim_tool_m[answered], positions[ticks_answered])
