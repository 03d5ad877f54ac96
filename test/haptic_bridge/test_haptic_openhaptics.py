"""The OpenHaptics ctypes binding against the C test double (hd_double/hd_double.c)."""

import ctypes
import math
import os
import time

import numpy as np
import pytest

from haptic_bridge.device import DeviceFault
from haptic_bridge.factory import DeviceKind, DeviceSpec
from haptic_bridge.frames import DEVICE_TO_ROS
from haptic_bridge.openhaptics import HD, HD_ERROR_NAMES, OpenHapticsDevice, hd_error_name
from haptic_bridge.servo_core import ServoConfig
from haptic_bridge.servo_runners import ServoProcess, ServoThread

D3 = ctypes.c_double * 3
D9 = ctypes.c_double * 9


@pytest.fixture
def device(hd, hd_path):
    dev = OpenHapticsDevice(library_path=hd_path)
    yield dev
    dev.stop()


def _force(hd):
    out = D3()
    hd.hdDoubleGetForce(out)
    return np.array(out[:])


def _wait(cond, timeout=5.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.005)
    return cond()


def _rot_y(deg):
    a = math.radians(deg)
    return np.array(
        [[math.cos(a), 0.0, math.sin(a)], [0.0, 1.0, 0.0], [-math.sin(a), 0.0, math.cos(a)]]
    )


def _rot_x(deg):
    a = math.radians(deg)
    return np.array(
        [[1.0, 0.0, 0.0], [0.0, math.cos(a), -math.sin(a)], [0.0, math.sin(a), math.cos(a)]]
    )


def test_error_name_table_matches_headers():
    assert HD_ERROR_NAMES[0x0102] == 'HD_INVALID_OPERATION'
    assert HD_ERROR_NAMES[0x0103] == 'HD_INVALID_INPUT_TYPE'
    assert HD_ERROR_NAMES[0x0201] == 'HD_EXCEEDED_MAX_FORCE'
    assert HD_ERROR_NAMES[0x0300] == 'HD_DEVICE_FAULT'
    assert HD_ERROR_NAMES[0x0301] == 'HD_DEVICE_ALREADY_INITIATED'
    assert len(set(HD_ERROR_NAMES.values())) == len(HD_ERROR_NAMES) == 22
    assert hd_error_name(0x0999) == 'HD_UNKNOWN_ERROR_0x0999'


def test_start_reads_nominal_data_and_enables_forces(hd, device):
    device.start()
    assert device.model_name == 'Touch (hd_double)'
    assert device.nominal_max_force_n == pytest.approx(3.3)
    assert device.nominal_max_continuous_force_n == pytest.approx(0.88)
    assert device.device_damping_ns_per_m == pytest.approx(4.0)  # 0.004 N s/mm
    assert device.nominal_max_stiffness_n_per_m == pytest.approx(400.0)  # 0.4 N/mm
    # Device box x [-80, 80], y [-60, 60], z [-35, 35] mm -> ROS (x, -z, y) in m.
    np.testing.assert_allclose(device.workspace.minimum, [-0.08, -0.035, -0.06])
    np.testing.assert_allclose(device.workspace.maximum, [0.08, 0.035, 0.06])
    assert (
        hd.hdDoubleInitialized()
        and hd.hdDoubleForceOutputEnabled()
        and hd.hdDoubleSchedulerRunning()
    )


def test_reads_position_and_velocity_in_metres_in_ros_frame(hd, device):
    device.start()
    hd.hdDoubleSetPose(D3(10.0, 20.0, 30.0), D9(*np.eye(3).ravel()))
    hd.hdDoubleSetVelocity(D3(-5.0, 0.0, 40.0))
    hd.hdDoubleSetButtons(3)
    s = device.read()
    np.testing.assert_allclose(s.position, [0.010, -0.030, 0.020])
    np.testing.assert_allclose(s.velocity, [-0.005, -0.040, 0.0])
    assert s.buttons == HD.DEVICE_BUTTON_1 | HD.DEVICE_BUTTON_2


def test_known_rotation_comes_out_right_not_transposed(hd, device):
    device.start()
    r_dev = _rot_y(30.0) @ _rot_x(50.0)
    assert not np.allclose(r_dev, r_dev.T)
    hd.hdDoubleSetPose(D3(0.0, 0.0, 0.0), D9(*r_dev.ravel()))
    s = device.read()
    expected = DEVICE_TO_ROS @ r_dev @ DEVICE_TO_ROS.T
    np.testing.assert_allclose(s.rotation, expected, atol=1e-12)
    assert not np.allclose(s.rotation, expected.T, atol=1e-3)
    # The stylus axis (device -z, pointing away from the user) seen in ROS.
    tool_axis_dev = r_dev @ np.array([0.0, 0.0, -1.0])
    np.testing.assert_allclose(
        s.rotation @ (DEVICE_TO_ROS @ [0.0, 0.0, -1.0]), DEVICE_TO_ROS @ tool_axis_dev
    )


def test_sets_force_in_device_frame(hd, device):
    device.start()
    device.write_force(np.array([0.1, 0.2, 0.3]))
    np.testing.assert_allclose(_force(hd), [0.1, 0.3, -0.2])  # ROS (x, y, z) -> device (x, z, -y)


def test_servo_callback_runs_tick_sets_force_and_zeroes_on_unschedule(hd, device):
    device.start()
    samples = []

    def tick(sample):
        samples.append(sample)
        return np.array([0.0, 0.0, 0.5])

    device.schedule_servo(tick)
    assert device._servo_handle > 0xFFFFFFFF  # c_ulong restype: not truncated
    assert _wait(lambda: len(samples) > 20)
    np.testing.assert_allclose(_force(hd), [0.0, 0.5, 0.0])
    device.unschedule_servo()
    assert np.all(_force(hd) == 0.0)
    assert hd.hdDoubleActiveCallbacks() == 0
    assert device.fault is None


def test_init_failure_reported_by_hd_name(hd, hd_path):
    hd.hdDoubleInjectInitFailure(HD.COMM_ERROR)
    dev = OpenHapticsDevice(library_path=hd_path, device_name='Default PHANToM')
    with pytest.raises(DeviceFault) as info:
        dev.start()
    assert info.value.error_names == ('HD_COMM_ERROR',)
    assert 'Default PHANToM' in str(info.value)
    assert not hd.hdDoubleInitialized()


def test_device_fault_mid_run_stops_force(hd, device):
    device.start()
    hd.hdDoubleInjectFaultAfterTicks(hd.hdDoubleTicks() + 40)
    device.schedule_servo(lambda s: np.array([0.3, 0.0, 0.0]))
    assert _wait(lambda: device.fault is not None)
    assert 'HD_DEVICE_FAULT' in device.fault.error_names
    assert hd.hdDoubleFaulted()
    time.sleep(0.02)
    assert np.all(_force(hd) == 0.0)
    assert hd.hdDoubleNonzeroForcesAfterFault() == 0
    assert hd.hdDoubleActiveCallbacks() == 0
    with pytest.raises(DeviceFault):
        device.write_force(np.array([0.1, 0.0, 0.0]))


def test_exceeded_max_force_reported_and_zeroed(hd, device):
    device.start()
    with pytest.raises(DeviceFault) as info:
        device.write_force(np.array([5.0, 0.0, 0.0]))  # nominal max is 3.3 N
    assert 'HD_EXCEEDED_MAX_FORCE' in info.value.error_names
    assert hd.hdDoubleMaxForceSet() == pytest.approx(5.0)
    assert np.all(_force(hd) == 0.0)
    assert device.fault is not None


def test_exceeded_max_force_in_servo_callback(hd, device):
    device.start()
    device.schedule_servo(lambda s: np.array([0.0, 4.0, 0.0]))
    assert _wait(lambda: device.fault is not None)
    assert 'HD_EXCEEDED_MAX_FORCE' in device.fault.error_names
    time.sleep(0.02)
    assert np.all(_force(hd) == 0.0) and hd.hdDoubleActiveCallbacks() == 0


def test_raising_tick_stops_output(hd, device):
    device.start()

    def bad_tick(sample):
        raise ZeroDivisionError('bug')

    device.schedule_servo(bad_tick)
    assert _wait(lambda: device.fault is not None)
    assert 'ZeroDivisionError' in str(device.fault)
    assert np.all(_force(hd) == 0.0)


def test_calibration_needs_update_is_updated(hd, device):
    hd.hdDoubleSetCalibration(HD.CALIBRATION_NEEDS_UPDATE)
    device.start()
    assert hd.hdDoubleCalibrationUpdates() == 1
    assert (
        hd.hdDoubleLastCalibrationStyle() == HD.CALIBRATION_INKWELL
    )  # the style the double supports
    assert device.calibration_updated


def test_calibration_needs_manual_input_refuses_to_start(hd, device):
    hd.hdDoubleSetCalibration(HD.CALIBRATION_NEEDS_MANUAL_INPUT)
    with pytest.raises(DeviceFault, match='inkwell'):
        device.start()
    assert not hd.hdDoubleInitialized() and not hd.hdDoubleSchedulerRunning()


def test_clean_stop_leaves_zero_force_and_closed_device(hd, device):
    device.start()
    device.schedule_servo(lambda s: np.array([0.2, 0.0, 0.0]))
    assert _wait(lambda: abs(_force(hd)[0] - 0.2) < 1e-12)
    device.stop()
    assert np.all(_force(hd) == 0.0)
    assert not hd.hdDoubleSchedulerRunning()
    assert not hd.hdDoubleForceOutputEnabled()
    assert not hd.hdDoubleInitialized()
    assert hd.hdDoubleActiveCallbacks() == 0
    device.stop()  # twice is fine


def test_missing_library_is_a_clear_fault(tmp_path):
    with pytest.raises(DeviceFault, match='cannot load the OpenHaptics library'):
        OpenHapticsDevice(library_path=str(tmp_path / 'libHD.so')).start()


# --- the servo loop on the HD double, end to end (no DDS) -------------------


def test_servo_thread_on_hd_double_couples_and_ramps_out_when_stale(hd, hd_path):
    hd.hdDoubleSetPose(D3(0.0, 0.0, 0.0), D9(*np.eye(3).ravel()))
    cfg = ServoConfig(
        stiffness_n_per_m=100.0,
        damping_ns_per_m=0.0,
        ramp_time_s=0.05,
        input_timeout_s=0.05,
        slew_rate_n_per_s=100.0,
    )
    runner = ServoThread(OpenHapticsDevice(library_path=hd_path), cfg)
    info = runner.start()
    try:
        assert info['scheduler_driven'] and info['force_clamp_n'] == pytest.approx(0.88)

        # Proxy 3 mm above the stylus (ROS z) -> 0.3 N up = device +y.
        def fed_force():
            runner.set_proxy(np.array([0.0, 0.0, 0.003]))
            return _force(hd)

        assert _wait(lambda: np.allclose(fed_force(), [0.0, 0.3, 0.0], atol=1e-9))
        out = runner.latest()
        np.testing.assert_allclose(out.force, [0.0, 0.0, 0.3], atol=1e-9)
        assert not out.stale and out.tick_count > 0
        # Stop feeding: after timeout + ramp the force is zero and the loop keeps running.
        assert _wait(lambda: np.all(_force(hd) == 0.0))
        out = runner.latest()
        assert out.stale and out.gain == 0.0 and runner.alive
    finally:
        summary = runner.stop()
    assert np.all(_force(hd) == 0.0) and not hd.hdDoubleSchedulerRunning()
    assert hd.hdDoubleMaxForceSet() <= 0.3 + 1e-9  # never more than the rendered spring
    assert summary['ticks'] > 50 and summary['peak_force_n'] == pytest.approx(0.3)
    assert summary['fault'] == ''


def test_servo_process_on_hd_double_reports_device_fault(hd_path, monkeypatch):
    # The double in the servo process reads its fault injection from the environment.
    monkeypatch.setenv('HD_DOUBLE_FAULT_AFTER_TICKS', '300')
    monkeypatch.setenv('HD_DOUBLE_POSITION_MM', '0,0,0')
    spec = DeviceSpec(kind=DeviceKind.OPENHAPTICS, library_path=hd_path)
    runner = ServoProcess(spec, ServoConfig(stiffness_n_per_m=100.0, damping_ns_per_m=0.0))
    try:
        info = runner.start()
        assert info['model'] == 'Touch (hd_double)' and info['pid'] != os.getpid()
        events = []

        def faulted():
            runner.set_proxy(np.array([0.0, 0.0, 0.002]))
            events.extend(runner.poll_events())
            return any(e['type'] == 'fault' for e in events)

        assert _wait(faulted, timeout=10.0)
        fault = [e for e in events if e['type'] == 'fault'][0]
        assert 'HD_DEVICE_FAULT' in fault['names']
        out = runner.latest()
        assert out.faulted and np.all(out.force == 0.0)
    finally:
        summary = runner.stop()
        runner.close()
    assert 'HD_DEVICE_FAULT' in summary['fault_names']


def test_servo_process_open_failure_is_reported(hd_path, monkeypatch):
    monkeypatch.setenv('HD_DOUBLE_INIT_FAILURE', str(HD.DEVICE_FAULT))
    runner = ServoProcess(DeviceSpec(kind='openhaptics', library_path=hd_path), ServoConfig())
    with pytest.raises(DeviceFault, match='HD_DEVICE_FAULT'):
        runner.start()
    runner.close()
