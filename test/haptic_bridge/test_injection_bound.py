"""A spoofed proxy stream cannot inject more energy into the hand than the bound allows.

The servo core runs against a hand: a point mass held by a spring-damper grip,
integrated exactly between ticks while the device holds each force (zero-order
hold), so the work the device does on the hand is measured, not estimated. A
spoofer answers every pose with a proxy 5 mm to one side or the other, flipping at
a chosen rate (the attack of issue 10: +-0.88 N, 281 sign changes in 3 s).
"""

import numpy as np
import pytest

from haptic_bridge.device import DeviceSample
from haptic_bridge.passivity import INJECTION_WINDOW_S
from haptic_bridge.servo_core import ServoConfig, ServoCore

T = 1e-3  # servo period [s]
SUBSTEPS = 5
CLAMP_N = 0.88  # the mock Touch's continuous force


class Hand:
    """A stylus in a hand: mass [kg], grip stiffness [N/m] and damping [N s/m], 1-D in z.

    ``target`` is where the grip pulls the stylus [m]. :meth:`hold` applies a force for
    one servo period and returns the work it did on the stylus [J].
    """

    def __init__(self, *, mass_kg=0.15, grip_n_per_m=100.0, grip_ns_per_m=1.0):
        self.m, self.k, self.b = mass_kg, grip_n_per_m, grip_ns_per_m
        self.x = np.zeros(3)
        self.v = np.zeros(3)
        self.target = np.zeros(3)

    def sample(self, t):
        return DeviceSample(position=self.x.copy(), velocity=self.v.copy(), rotation=np.eye(3),
                            buttons=0, timestamp=t)

    def hold(self, force):
        x0 = self.x.copy()
        h = T / SUBSTEPS
        for _ in range(SUBSTEPS):       # semi-implicit Euler, fine steps
            a = (force - self.k * (self.x - self.target) - self.b * self.v) / self.m
            self.v = self.v + h * a
            self.x = self.x + h * self.v
        return float(force @ (self.x - x0))   # a constant force: work = F . displacement


def _core(**bound):
    cfg = ServoConfig(stiffness_n_per_m=200.0, damping_ns_per_m=0.5, **bound)
    return ServoCore(cfg, max_continuous_force_n=CLAMP_N, device_damping_ns_per_m=4.0,
                     max_stiffness_n_per_m=400.0)


def _spoof(core, *, flip_hz, seconds=4.0):
    """Run the core against a spoofed proxy; per tick (force [N] z, work [J])."""
    hand = Hand()
    ticks = int(seconds / T)
    forces, works = np.zeros(ticks), np.zeros(ticks)
    for i in range(ticks):
        t = i * T
        side = 1.0 if int(t * 2 * flip_hz) % 2 == 0 else -1.0
        proxy = np.array([*(hand.x[:2]), hand.x[2] + side * 0.005, t])
        f = core.step(hand.sample(t), now=t, proxy=proxy)
        forces[i], works[i] = f[2], hand.hold(f)
    return forces, works


def _energy_per_window(works):
    """Net work in each whole window of INJECTION_WINDOW_S [J], the first skipped (ramp-in)."""
    n = int(round(INJECTION_WINDOW_S / T))
    return works[: works.size // n * n].reshape(-1, n).sum(axis=1)[1:]


def _sign_changes(forces, threshold=0.1 * CLAMP_N):
    signs = np.sign(forces[np.abs(forces) > threshold])
    return int(np.count_nonzero(np.diff(signs)))


@pytest.mark.parametrize('flip_hz', [4.0, 47.0], ids=['at-grip-resonance', 'issue-10-rate'])
def test_a_spoofed_stream_injects_no_more_than_the_bound(flip_hz):
    """The windowed bound alone (the passivity controller off)."""
    bound_w = 0.02
    forces, works = _spoof(_core(max_injected_power_w=bound_w, passivity_controller=False),
                           flip_hz=flip_hz)
    per_second = _energy_per_window(works)
    # A physical bound: the work done on the hand in every second stays under P x 1 s
    # (plus one period's prediction error of the controller, far below it).
    assert np.all(per_second <= bound_w * INJECTION_WINDOW_S * 1.01), per_second
    # And the force cannot chatter: at most max_force_reversals_hz flips per second.
    assert _sign_changes(forces) <= 20 * 4


def test_without_the_bounds_at_their_tightest_the_same_stream_does_far_more():
    """The attack is real: at the widest settings the same streams inject and chatter."""
    off = dict(passivity_controller=False)
    tight = _energy_per_window(_spoof(_core(max_injected_power_w=0.02, **off), flip_hz=4.0)[1])
    loose = _core(max_injected_power_w=1.0, max_force_reversals_hz=50.0, **off)
    loose_energy = _energy_per_window(_spoof(loose, flip_hz=4.0)[1])
    assert loose_energy.min() > 5 * tight.max()
    assert loose.safety.limiter.energy_limited_ticks == 0      # 1 W: the bound never acted
    chatter = _sign_changes(_spoof(_core(max_force_reversals_hz=50.0, **off), flip_hz=47.0)[0])
    assert chatter > _sign_changes(_spoof(_core(**off), flip_hz=47.0)[0]) <= 20 * 4


def test_with_the_passivity_controller_the_spoofed_stream_injects_nothing_net():
    """The default (controller on) at the widest windowed bound: the attack's net energy
    over the run is the controller's prediction error only, a thousandth of the windowed
    bound's, and far below what the attack does with the controller off.
    """
    on = _core(max_injected_power_w=1.0, max_force_reversals_hz=50.0)
    works = _spoof(on, flip_hz=4.0, seconds=2.0)[1]
    off = _spoof(_core(max_injected_power_w=1.0, max_force_reversals_hz=50.0,
                       passivity_controller=False), flip_hz=4.0, seconds=2.0)[1]
    assert works.sum() <= 1e-3 * 1.0 * 2.0                  # 2 s at 1 W: 2 J
    assert works.sum() < 1e-3 * off.sum()
    limiter = on.safety.limiter
    assert limiter.passivity_limited_ticks > 0 and limiter.energy_limited_ticks == 0
    assert limiter.injected_energy_j == pytest.approx(works[:-1].sum(), abs=1e-12)


def _press(core, *, delay_ticks=3, depth_m=0.01, seconds=3.0):
    """A hand pushes the stylus 1 cm into a wall at z = 0 and lets go; the wall's proxy
    (the god object: the stylus projected onto z >= 0) arrives ``delay_ticks`` late.
    Per tick: force z [N].
    """
    hand = Hand(grip_n_per_m=300.0, grip_ns_per_m=3.0)
    hand.x[2] = hand.target[2] = 0.005
    ticks = int(seconds / T)
    sent, forces = [], np.zeros(ticks)
    for i in range(ticks):
        t = i * T
        # 5 mm above, down to depth_m below over 1 s, held 0.5 s, back up over 1 s.
        s = np.clip(min(t - 0.2, 2.7 - t), 0.0, 1.0)
        hand.target[2] = 0.005 - s * (0.005 + depth_m)
        sent.append(hand.x.copy())
        answered = sent[max(0, i - delay_ticks)]
        proxy = np.array([answered[0], answered[1], max(answered[2], 0.0), t])
        forces[i] = core.step(hand.sample(t), now=t, proxy=proxy)[2]
        hand.hold(np.array([0.0, 0.0, forces[i]]))
    return forces


def test_a_normal_press_renders_as_without_the_bound():
    bounded = _core()                       # the defaults
    forces = _press(bounded)
    unbounded = _press(_core(max_injected_power_w=1.0, max_force_reversals_hz=50.0))
    assert forces.max() > 0.8                # the press reaches the clamp region
    np.testing.assert_allclose(forces, unbounded, atol=1e-3)
    assert bounded.safety.limiter.reversal_blocked_ticks == 0


@pytest.mark.parametrize('field, value', [
    ('max_injected_power_w', 0.0), ('max_injected_power_w', 2.0),
    ('max_injected_power_w', float('nan')), ('max_force_reversals_hz', 0.0),
    ('max_force_reversals_hz', 1000.0),
])
def test_the_bounds_cannot_be_configured_away(field, value):
    from haptic_bridge.safety import SafetyConfig
    with pytest.raises(ValueError, match=field):
        SafetyConfig(max_force_n=1.0, **{field: value})
    with pytest.raises(ValueError, match=field):
        ServoConfig(**{field: value})


def test_the_bounds_travel_with_the_live_settings():
    cfg = ServoConfig(max_injected_power_w=0.2, max_force_reversals_hz=5.0)
    back = ServoConfig().with_live_settings(cfg.live_settings())
    assert (back.max_injected_power_w, back.max_force_reversals_hz) == (0.2, 5.0)
    core = _core()
    core.reconfigure(back)
    limiter = core.safety.limiter
    assert (limiter.max_power_w, limiter.max_reversals_hz) == (0.2, 5.0)


def test_a_blocked_reversal_holds_the_force_at_zero_instead_of_flipping():
    from haptic_bridge.passivity import InjectionLimiter
    limiter = InjectionLimiter(max_power_w=1.0, max_reversals_hz=1.0)
    up, down = np.array([0.0, 0.0, 0.5]), np.array([0.0, 0.0, -0.5])
    assert limiter.limit(up, 0.0, position=None, clamp_n=CLAMP_N)[2] == 0.5
    assert limiter.limit(down, 0.1, position=None, clamp_n=CLAMP_N)[2] == -0.5   # the one
    assert limiter.limit(up, 0.2, position=None, clamp_n=CLAMP_N)[2] == 0.0      # blocked
    assert limiter.reversal_blocked_ticks == 1 and limiter.reversal_count == 1
    # A second later the window has room again.
    assert limiter.limit(up, 1.2, position=None, clamp_n=CLAMP_N)[2] == 0.5
