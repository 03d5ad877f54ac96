"""The local contact model on the scheduler-driven path: the HD double's servo callback."""
import ctypes
import time

import numpy as np
import pytest

from floor_reply import floor_reply
from haptic_bridge.openhaptics import OpenHapticsDevice
from haptic_bridge.servo_core import ServoConfig
from haptic_bridge.servo_runners import ServoThread

D3 = ctypes.c_double * 3
D9 = ctypes.c_double * 9
K = 100.0           # coupling [N/m]
K_TISSUE = 100.0    # tissue along the normal [N/m]


def _force_ros(hd):
    out = D3()
    hd.hdDoubleGetForce(out)
    x, y, z = out[:]
    return np.array([x, -z, y])          # device (x, y, z) -> ROS (x, -z, y)


def _wait(cond, timeout=5.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.005)
    return False


def _model(sequence):
    """The reply to the pose at the origin: proxy 3 mm above it, floor normal +z (ROS)."""
    return floor_reply(sequence, coupling_n_per_m=K, tissue_n_per_m=K_TISSUE)


@pytest.mark.parametrize('local', [True, False])
def test_hd_servo_callback_renders_the_model_at_the_stylus_position(hd, hd_path, local):
    """Stylus 1 mm deeper and 2 mm sideways than the pose the reply answers: the local
    model renders the series stiffness along the normal and no tangential force; the
    reply's proxy alone pulls the stylus back with the coupling's k in every direction.
    """
    hd.hdDoubleSetPose(D3(0.0, 0.0, 0.0), D9(*np.eye(3).ravel()))
    cfg = ServoConfig(stiffness_n_per_m=K, damping_ns_per_m=0.0, ramp_time_s=0.01,
                      input_timeout_s=0.2, slew_rate_n_per_s=1000.0, local_model=local,
                      local_model_blend_s=0.001)
    runner = ServoThread(OpenHapticsDevice(library_path=hd_path), cfg)
    runner.start()
    try:
        sequence = [1]

        def fed(expected):
            runner.set_contact_model(_model(sequence[0]))   # the same reply, kept fresh
            return np.allclose(_force_ros(hd), expected, atol=1e-6)
        assert _wait(lambda: fed([0.0, 0.0, K * 0.003]))
        hd.hdDoubleSetPose(D3(2.0, -1.0, 0.0), D9(*np.eye(3).ravel()))   # ROS x +2, z -1 mm
        if local:
            series = K * K_TISSUE / (K + K_TISSUE)
            expected = [0.0, 0.0, K * 0.003 + series * 0.001]
        else:
            expected = [-K * 0.002, 0.0, K * 0.004]
        assert _wait(lambda: fed(expected)), _force_ros(hd)
    finally:
        runner.stop()
    assert np.all(_force_ros(hd) == 0.0)
