"""The passivity controller on the scheduler-driven path: the HD double's servo callback.

The stylus sits 3 mm deep under a contact model it never pressed into (the coupling
holds no energy the hand gave it), then rises 2 mm along the contact's force: the
rendered spring would push it out, giving the hand energy it never put in. With the
controller (the default) the servo callback removes most of that; without it the
device does that work. The HD double's scheduler moves the stylus itself, one step per
tick before the servo callback (``hdDoubleSetPoseRamp``), so every servo tick sees the
same motion however loaded the machine is.
"""
import ctypes
import time

import numpy as np

from floor_reply import floor_reply
from haptic_bridge.openhaptics import OpenHapticsDevice
from haptic_bridge.servo_core import ServoConfig
from haptic_bridge.servo_runners import ServoThread

D3 = ctypes.c_double * 3
D9 = ctypes.c_double * 9
EYE = D9(*np.eye(3).ravel())
K = 100.0           # coupling [N/m]
K_TISSUE = 100.0    # tissue along the normal [N/m]


def _force_z(hd):
    out = D3()
    hd.hdDoubleGetForce(out)
    return out[1]                        # device y is ROS z


def _model():
    """The reply to the pose at the origin: proxy 3 mm above it, floor normal +z (ROS)."""
    return floor_reply(1, coupling_n_per_m=K, tissue_n_per_m=K_TISSUE)


def _rise(hd, hd_path, **config):
    """Hold the stylus under the model until the force is rendered, then raise it 2 mm in
    0.02 mm steps, one per scheduler tick (the double's scripted motion); the servo's
    limiter afterwards.
    """
    hd.hdDoubleSetPose(D3(0.0, 0.0, 0.0), EYE)
    cfg = ServoConfig(stiffness_n_per_m=K, damping_ns_per_m=0.0, ramp_time_s=0.01,
                      input_timeout_s=0.5, slew_rate_n_per_s=1000.0, **config)
    runner = ServoThread(OpenHapticsDevice(library_path=hd_path), cfg)
    runner.start()
    try:
        deadline = time.monotonic() + 5.0
        while abs(_force_z(hd) - K * 0.003) > 1e-6 and time.monotonic() < deadline:
            runner.set_contact_model(_model())
            time.sleep(0.005)
        assert abs(_force_z(hd) - K * 0.003) <= 1e-6, _force_z(hd)
        hd.hdDoubleSetPoseRamp(D3(0.0, 0.02, 0.0), 100)
        deadline = time.monotonic() + 5.0
        while hd.hdDoubleRampTicksLeft() > 0 and time.monotonic() < deadline:
            runner.set_contact_model(_model())          # the same reply, kept fresh
            time.sleep(0.005)
        assert hd.hdDoubleRampTicksLeft() == 0
        time.sleep(0.01)
    finally:
        runner.stop()
    limiter, out, summary = runner.loop.core.safety.limiter, runner.latest(), runner.summary
    # What the bridge reads (the output block, the exit summary) is the limiter's.
    assert out.passivity_limited_count == summary['passivity_limited_ticks'] \
        == limiter.passivity_limited_ticks
    assert out.total_injected_energy_j == summary['injected_energy_j'] == limiter.injected_energy_j
    return limiter


def test_hd_servo_callback_runs_the_passivity_controller(hd, hd_path):
    off = _rise(hd, hd_path, passivity_controller=False)
    on = _rise(hd, hd_path)                             # the default
    assert on.passivity_controller and not off.passivity_controller
    # Off: the spring pushed the stylus out, ~0.25 N over 2 mm (0.5 mJ).
    assert off.injected_energy_j > 2e-4 and off.passivity_limited_ticks == 0
    # On: the controller shortened the force on the ticks that saw the stylus move.
    assert on.passivity_limited_ticks > 0
    assert on.injected_energy_j < 0.5 * off.injected_energy_j
    assert on.passivity_removed_j > 0.5 * off.injected_energy_j
