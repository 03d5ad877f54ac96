"""The time-domain passivity observer and controller (haptic_bridge.passivity), tick by tick.

The observer's sums are checked on scripted samples with values exact in binary
floating point (so the sums are exact); the controller against an active contact: a
wall whose force arrives 30 ms late, pressed by a hand that then holds loosely (the
classic delayed-wall instability), with the device's work on the hand measured by an
exact zero-order hold, not estimated.
"""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from haptic_bridge.device import DeviceSample
from haptic_bridge.passivity import InjectionLimiter
from haptic_bridge.safety import ForceSafety, SafetyConfig
from haptic_bridge.servo_core import ServoConfig, ServoCore

T = 1e-3
CLAMP_N = 0.88
FAR = 1e9     # a clamp that keeps the reversal stage out of the way (threshold 10 % of it)


def _limiter(**kw):
    kw.setdefault('max_power_w', 1.0)
    kw.setdefault('max_reversals_hz', 50.0)
    return InjectionLimiter(**kw)


def test_the_observer_sums_the_work_of_each_held_force_exactly():
    """Work over a period is the force held during it times the displacement; the sums
    (since start, over the window, over the contact) are those works added up.
    """
    # Multiples of 1/8 N and 1/1024 m: every product and sum is exact.
    forces = np.array([[0.125, 0.0, 0.5], [0.25, -0.125, 0.375], [0.0, 0.0, -0.25],
                       [0.5, 0.5, 0.0], [-0.125, 0.25, 0.625], [0.0, 0.0, 0.0]])
    positions = np.array([[0, 0, 0], [1, 0, -2], [3, -1, -2], [3, 0, 1], [2, 2, 2],
                          [0, 1, 4]], dtype=float) / 1024.0
    limiter = _limiter(passivity_controller=False)
    for i, (f, x) in enumerate(zip(forces, positions)):
        out = limiter.limit(f, i * T, position=x, clamp_n=FAR)
        np.testing.assert_array_equal(out, f)           # 1 W: nothing to limit
    expected = 0.0
    for i in range(1, len(forces)):
        expected += float(forces[i - 1] @ (positions[i] - positions[i - 1]))
    assert expected != 0.0
    assert limiter.injected_energy_j == expected
    assert limiter.window_energy_j == expected
    assert limiter.contact_energy_j == expected
    # A second later the window has let the old works go; the other sums keep them.
    limiter.limit(np.zeros(3), 2.0, position=positions[-1], clamp_n=FAR)
    assert limiter.window_energy_j == 0.0
    assert limiter.injected_energy_j == expected == limiter.contact_energy_j


def test_credit_is_forgotten_in_free_space_a_debt_is_not():
    limiter = _limiter()
    up = np.array([0.0, 0.0, 0.5])                     # the tissue pushes the stylus up
    # The hand presses 4 mm down against it: the device takes 2 mJ (a credit).
    for i in range(5):
        limiter.limit(up, i * T, position=np.array([0.0, 0.0, -i / 1024.0]), clamp_n=FAR)
    credit = limiter.contact_energy_j
    assert credit == -0.5 * 4 / 1024.0
    # In free space (no spring) the credit goes: it cannot be handed back later.
    limiter.limit(np.zeros(3), 5 * T, position=np.array([0.0, 0.0, -4 / 1024.0]),
                  clamp_n=FAR, free=True)
    assert limiter.contact_energy_j == 0.0 and limiter.credit_forgotten_j == -credit
    assert limiter.injected_energy_j == credit          # the observer's total keeps it
    # A debt (here: the controller off while the force pushed along the motion) stays.
    limiter.configure(max_power_w=1.0, max_reversals_hz=50.0, passivity_controller=False)
    limiter.limit(up, 6 * T, position=np.array([0.0, 0.0, -4 / 1024.0]), clamp_n=FAR)
    limiter.limit(up, 7 * T, position=np.array([0.0, 0.0, -2 / 1024.0]), clamp_n=FAR)
    debt = limiter.contact_energy_j
    assert debt == 0.5 * 2 / 1024.0
    limiter.limit(np.zeros(3), 8 * T, position=np.array([0.0, 0.0, -2 / 1024.0]),
                  clamp_n=FAR, free=True)
    assert limiter.contact_energy_j == debt


def test_a_passive_contact_is_rendered_untouched():
    """A damped spring (b > k T / 2, Colgate's bound) pressed in and let out: the
    controller never acts, the force is the command, and the device ends with a credit.
    """
    k, b = 300.0, 0.5
    limiter = _limiter(max_power_w=0.05)
    t = np.arange(600) * T
    z = -0.005 * np.sin(np.pi * t / t[-1])              # 5 mm in and back out
    v = np.gradient(z, T)
    for i in range(t.size):
        cmd = np.array([0.0, 0.0, -k * z[i] - b * v[i]])
        out = limiter.limit(cmd, t[i], position=np.array([0.0, 0.0, z[i]]), clamp_n=FAR)
        np.testing.assert_array_equal(out, cmd)
    assert limiter.passivity_limited_ticks == 0 and limiter.energy_limited_ticks == 0
    assert limiter.injected_energy_j < 0.0


@settings(max_examples=30, deadline=None)
@given(st.lists(st.tuples(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0), st.floats(-1.0, 1.0),
                          st.floats(-1e-3, 1e-3), st.floats(-1e-3, 1e-3), st.floats(-1e-3, 1e-3),
                          st.booleans()), min_size=2, max_size=40))
def test_the_controller_only_shortens_the_force_along_the_motion(ticks):
    limiter = _limiter(max_power_w=0.001)
    x = np.zeros(3)
    last = None
    for i, (fx, fy, fz, dx, dy, dz, free) in enumerate(ticks):
        force = np.array([fx, fy, fz])
        x = x + np.array([dx, dy, dz])
        out = limiter.limit(force, i * T, position=x, clamp_n=FAR, free=free)
        assert np.linalg.norm(out) <= np.linalg.norm(force) * (1 + 1e-12) + 1e-15
        if last is not None:
            step = x - last
            change = out - force
            # Only a damping along the last displacement: never towards the motion,
            # nothing across it.
            assert float(out @ step) <= float(force @ step) + 1e-15
            np.testing.assert_allclose(np.cross(change, step), 0.0, atol=1e-12)
        last = x.copy()


class _Hand:
    """A stylus in a hand along z: mass 0.15 kg, grip 100 N/m, 0.5 N s/m about ``target``.

    ``hold(force)`` applies the force for one period (fine semi-implicit Euler steps) and
    returns the work it did on the stylus [J], exact for the held force.
    """

    def __init__(self, z0):
        self.m, self.k, self.b = 0.15, 100.0, 0.5
        self.z, self.v, self.target = z0, 0.0, z0

    def sample(self, t):
        return DeviceSample(position=np.array([0.0, 0.0, self.z]),
                            velocity=np.array([0.0, 0.0, self.v]), rotation=np.eye(3),
                            buttons=0, timestamp=t)

    def hold(self, fz, substeps=5):
        z0, h = self.z, T / substeps
        for _ in range(substeps):
            self.v += h * (fz - self.k * (self.z - self.target) - self.b * self.v) / self.m
            self.z += h * self.v
        return fz * (self.z - z0)


def _delayed_wall(controller, *, delay_ticks=30, seconds=2.0, k_wall=300.0):
    """A hand presses 5 mm into a wall at z = 0 whose force -k_wall z arrives
    ``delay_ticks`` late (fed forward as the simulator's feedback; the bridge's own spring
    sits on the device, k (proxy - x) = 0), then holds. Per tick: force z [N], work [J], z.
    """
    core = ServoCore(ServoConfig(damping_ns_per_m=0.0, feedforward_gain=1.0, ramp_time_s=0.01,
                                 max_injected_power_w=1.0, passivity_controller=controller),
                     max_continuous_force_n=CLAMP_N, device_damping_ns_per_m=4.0,
                     max_stiffness_n_per_m=400.0)
    hand = _Hand(0.003)
    ticks = int(seconds / T)
    zs, forces, works = np.zeros(ticks), np.zeros(ticks), np.zeros(ticks)
    for i in range(ticks):
        t = i * T
        hand.target = 0.003 - 0.008 * min(1.0, max(0.0, (t - 0.1) / 0.3))
        zs[i] = hand.z
        late = zs[max(0, i - delay_ticks)]
        wall = np.array([0.0, 0.0, -k_wall * min(late, 0.0), t])
        proxy = np.array([0.0, 0.0, hand.z, t])
        forces[i] = core.step(hand.sample(t), now=t, proxy=proxy, feedback=wall)[2]
        works[i] = hand.hold(forces[i])
    return forces, works, zs, core.safety.limiter


def test_the_controller_removes_the_energy_a_delayed_wall_generates():
    f_off, w_off, z_off, off = _delayed_wall(False)
    f_on, w_on, z_on, on = _delayed_wall(True)
    late = slice(1200, 2000)            # the hand holds still: what moves is the loop's doing
    # Without it: a limit cycle fed by the delay (energy into the hand, large motion).
    assert w_off.sum() > 5e-3
    assert np.ptp(z_off[late]) > 0.01
    # With it: no net energy at any time (up to its one-period prediction error), and
    # the stylus settles instead.
    assert np.cumsum(w_on).max() <= 1e-4
    assert w_on.sum() <= 1e-4
    assert np.ptp(z_on[late]) < 0.2 * np.ptp(z_off[late])
    assert np.abs(f_on).max() <= CLAMP_N
    assert on.passivity_limited_ticks > 0 and off.passivity_limited_ticks == 0
    assert on.injected_energy_j == pytest.approx(w_on[:-1].sum(), abs=1e-12)


def test_the_controller_is_on_by_default_and_can_be_turned_off():
    from deformable_haptics_ros.bridge_parameters import PARAMETERS, servo_config
    assert ServoConfig().passivity_controller is True
    assert SafetyConfig(max_force_n=1.0).passivity_controller is True
    core = ServoCore(ServoConfig(), max_continuous_force_n=CLAMP_N, device_damping_ns_per_m=4.0)
    assert core.safety.limiter.passivity_controller is True
    assert PARAMETERS['safety.passivity_controller'].default is True
    assert not PARAMETERS['safety.passivity_controller'].live
    defaults = {name: p.default for name, p in PARAMETERS.items()}
    assert servo_config(defaults).passivity_controller is True
    off = servo_config({**defaults, 'safety.passivity_controller': False})
    assert ServoCore(off, max_continuous_force_n=CLAMP_N,
                     device_damping_ns_per_m=4.0).safety.limiter.passivity_controller is False
    # Live settings keep it (it is not one of them).
    assert ServoConfig(passivity_controller=False).with_live_settings(
        ServoConfig().live_settings()).passivity_controller is False
    with pytest.raises(TypeError, match='passivity_controller'):
        SafetyConfig(max_force_n=1.0, passivity_controller='yes')
    safety = ForceSafety(SafetyConfig(max_force_n=1.0))
    safety.reconfigure(SafetyConfig(max_force_n=1.0, passivity_controller=False))
    assert safety.limiter.passivity_controller is False
