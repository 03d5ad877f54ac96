"""Mock device scenarios, CSV replay validation, force recording and the frame mapping."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from haptic_bridge.device import DeviceFault, WorkspaceBox
from haptic_bridge.frames import (
    DEVICE_TO_ROS,
    device_to_ros,
    ros_to_device,
    rotation_device_to_ros,
)
from haptic_bridge.mock import MockDevice, Scenario, ScenarioConfig, load_replay_csv


class FakeClock:
    def __init__(self, t=100.0):
        self.t = t

    def __call__(self):
        return self.t

    def advance(self, dt):
        self.t += dt


def _device(**kwargs):
    clock = FakeClock()
    dev = MockDevice(ScenarioConfig(**kwargs), clock=clock)
    dev.start()
    return dev, clock


def test_hold_stays_still():
    dev, clock = _device(kind='hold', point=(0.01, -0.02, 0.03))
    for _ in range(5):
        s = dev.read()
        np.testing.assert_array_equal(s.position, [0.01, -0.02, 0.03])
        np.testing.assert_array_equal(s.velocity, 0.0)
        np.testing.assert_array_equal(s.rotation, np.eye(3))
        clock.advance(0.3)


def test_press_timeline_depth_speed_hold_retract():
    dev, clock = _device(
        kind=Scenario.PRESS,
        point=(0.0, 0.0, 0.02),
        direction=(0.0, 0.0, -2.0),
        depth_m=0.01,
        speed_m_per_s=0.02,
        hold_time_s=1.0,
        start_delay_s=0.5,
        user_force_n=1.5,
    )

    def at(t):
        clock.t = 100.0 + t
        return dev.read()

    s = at(0.25)
    np.testing.assert_allclose(s.position, [0, 0, 0.02])
    np.testing.assert_allclose(s.user_force, 0.0)
    s = at(0.75)  # 0.25 s into the approach at 0.02 m/s
    np.testing.assert_allclose(s.position, [0, 0, 0.015])
    np.testing.assert_allclose(s.velocity, [0, 0, -0.02])
    np.testing.assert_allclose(s.user_force, [0, 0, -1.5])
    s = at(1.5)  # holding at full depth (approach takes 0.5 s)
    np.testing.assert_allclose(s.position, [0, 0, 0.01])
    np.testing.assert_allclose(s.velocity, 0.0)
    np.testing.assert_allclose(s.user_force, [0, 0, -1.5])
    s = at(2.25)  # retracting
    np.testing.assert_allclose(s.position, [0, 0, 0.015])
    np.testing.assert_allclose(s.velocity, [0, 0, 0.02])
    np.testing.assert_allclose(s.user_force, 0.0)
    s = at(5.0)
    np.testing.assert_allclose(s.position, [0, 0, 0.02])


def test_poke_is_sinusoid_with_matching_velocity():
    dev, clock = _device(
        kind='poke',
        point=(0.0, 0.0, 0.0),
        direction=(1.0, 0.0, 0.0),
        amplitude_m=0.004,
        frequency_hz=2.0,
    )
    dt = 1e-6
    for t in (0.0, 0.1, 0.37):
        clock.t = 100.0 + t
        s = dev.read()
        assert s.position[0] == pytest.approx(0.004 * math.sin(2 * math.pi * 2.0 * t))
        clock.t += dt
        s2 = dev.read()
        assert s.velocity[0] == pytest.approx(
            (s2.position[0] - s.position[0]) / dt, rel=1e-4, abs=1e-9
        )


def test_circle_stays_on_circle_in_plane():
    dev, clock = _device(
        kind='circle',
        point=(0.01, 0.0, 0.02),
        direction=(0.0, 0.0, 1.0),
        radius_m=0.02,
        frequency_hz=0.5,
    )
    for t in np.linspace(0, 2, 17):
        clock.t = 100.0 + t
        s = dev.read()
        r = s.position - np.array([0.01, 0.0, 0.02])
        assert np.linalg.norm(r) == pytest.approx(0.02)
        assert r[2] == pytest.approx(0.0, abs=1e-15)
        assert abs(np.dot(r, s.velocity)) < 1e-12
        assert np.linalg.norm(s.velocity) == pytest.approx(0.02 * 2 * math.pi * 0.5)


def test_replay_interpolates_and_reports_force(tmp_path):
    path = tmp_path / 'traj.csv'
    path.write_text(
        't,x,y,z,fx,fy,fz\n# a comment\n1.0,0,0,0,0,0,0\n2.0,0.01,0,0.02,0,0,-2\n\n'
        '3.0,0.01,0,0.02,0,0,0\n'
    )
    dev, clock = _device(kind='replay', replay_path=str(path))
    clock.t = 100.5
    s = dev.read()
    np.testing.assert_allclose(s.position, [0.005, 0.0, 0.01])
    np.testing.assert_allclose(s.velocity, [0.01, 0.0, 0.02])
    np.testing.assert_allclose(s.user_force, [0.0, 0.0, -1.0])
    clock.t = 110.0
    s = dev.read()
    np.testing.assert_allclose(s.position, [0.01, 0.0, 0.02])
    np.testing.assert_allclose(s.velocity, 0.0)


@pytest.mark.parametrize(
    'text,match',
    [
        ('', 'empty file'),
        ('a,b,c\n1,2,3\n', 'header must be'),
        ('t,x,y,z\n0,0,0,0\n', 'at least 2 data rows'),
        ('t,x,y,z\n0,0,0,0\n1,0,0\n', r':3: expected 4 columns'),
        ('t,x,y,z\n0,0,0,0\n1,0,zero,0\n', r':3: non-numeric'),
        ('t,x,y,z\n0,0,0,0\n1,0,nan,0\n', r':3: NaN or inf'),
        ('t,x,y,z\n0,0,0,0\n0,0,0,1\n', r':3: t = 0.0 is not after'),
    ],
)
def test_replay_csv_validation(tmp_path, text, match):
    path = tmp_path / 'bad.csv'
    path.write_text(text)
    with pytest.raises(ValueError, match=match):
        load_replay_csv(str(path))


def test_replay_missing_file_and_missing_path(tmp_path):
    with pytest.raises(ValueError, match='does not exist'):
        load_replay_csv(str(tmp_path / 'nope.csv'))
    with pytest.raises(ValueError, match='replay_path'):
        ScenarioConfig(kind='replay')


@pytest.mark.parametrize(
    'kwargs,match',
    [
        ({'kind': 'wiggle'}, 'scenario must be one of'),
        ({'direction': (0.0, 0.0, 0.0)}, 'direction must not be all zeros'),
        ({'point': (0.0, 0.0)}, 'point must have shape'),
        ({'speed_m_per_s': 0.0}, 'speed_m_per_s'),
        ({'depth_m': -0.01}, 'depth_m'),
        ({'point': (0.0, math.nan, 0.0)}, 'point must be finite'),
    ],
)
def test_scenario_config_rejects_bad_values(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ScenarioConfig(**kwargs)


def test_records_every_written_force_with_time():
    dev, clock = _device(kind='hold')
    for i in range(5000):  # crosses the 4096-row chunk boundary
        clock.advance(1e-3)
        dev.write_force(np.array([i * 1e-4, 0.0, -i * 1e-4]))
    rec = dev.recorded_forces()
    assert rec.shape == (5000, 4)
    np.testing.assert_allclose(rec[:, 0], np.arange(1, 5001) * 1e-3, atol=1e-9)
    np.testing.assert_allclose(rec[:, 1], np.arange(5000) * 1e-4)
    dev.stop()
    assert dev.recorded_forces().shape == (5001, 4) and np.all(
        dev.recorded_forces()[-1, 1:] == 0.0
    )


def test_injected_fault_raises_hd_device_fault():
    clock = FakeClock()
    dev = MockDevice('hold', clock=clock, fault_after_s=0.5)
    dev.start()
    dev.read()
    dev.write_force(np.array([0.1, 0.0, 0.0]))
    clock.advance(0.6)
    with pytest.raises(DeviceFault) as info:
        dev.read()
    assert info.value.error_names == ('HD_DEVICE_FAULT',)
    assert np.all(dev.last_force == 0.0)
    with pytest.raises(DeviceFault):
        dev.write_force(np.array([0.1, 0.0, 0.0]))


def test_mock_read_before_start_is_an_error():
    with pytest.raises(RuntimeError, match='start'):
        MockDevice().read()


def test_workspace_box_validation():
    with pytest.raises(ValueError, match='below minimum'):
        WorkspaceBox(np.array([0.0, 0.0, 0.0]), np.array([1.0, -1.0, 1.0]))
    box = MockDevice().workspace
    assert box.contains(np.zeros(3)) and not box.contains(np.array([1.0, 0.0, 0.0]))


# --- frames ---------------------------------------------------------------


def test_frame_axes():
    # device x right, y up, z toward user -> ROS x right, y away from user, z up
    np.testing.assert_array_equal(device_to_ros([1.0, 0.0, 0.0]), [1.0, 0.0, 0.0])
    np.testing.assert_array_equal(device_to_ros([0.0, 1.0, 0.0]), [0.0, 0.0, 1.0])
    np.testing.assert_array_equal(device_to_ros([0.0, 0.0, 1.0]), [0.0, -1.0, 0.0])
    np.testing.assert_array_equal(device_to_ros([1.0, 2.0, 3.0]), [1.0, -3.0, 2.0])
    assert np.linalg.det(DEVICE_TO_ROS) == pytest.approx(1.0)


finite = st.floats(-1e3, 1e3)


@settings(max_examples=50, deadline=None)
@given(
    v=st.lists(finite, min_size=3, max_size=3),
    q=st.lists(st.floats(-1, 1), min_size=4, max_size=4),
)
def test_frame_round_trips(v, q):
    v = np.array(v)
    np.testing.assert_allclose(ros_to_device(device_to_ros(v)), v, atol=1e-12)
    np.testing.assert_allclose(device_to_ros(ros_to_device(v)), v, atol=1e-12)
    q = np.array(q)
    if np.linalg.norm(q) < 1e-3:
        q = np.array([1.0, 0.0, 0.0, 0.0])
    w, x, y, z = q / np.linalg.norm(q)
    r = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    r_ros = rotation_device_to_ros(r)
    # Conjugation by the frame map: undone by the inverse conjugation.
    np.testing.assert_allclose(DEVICE_TO_ROS.T @ r_ros @ DEVICE_TO_ROS, r, atol=1e-12)
    np.testing.assert_allclose(r_ros @ r_ros.T, np.eye(3), atol=1e-12)
    # Conjugation keeps the rotation consistent with the vector map.
    np.testing.assert_allclose(r_ros @ device_to_ros(v), device_to_ros(r @ v), atol=1e-9)
    assert np.linalg.det(r_ros) == pytest.approx(1.0)


def test_frames_batch_and_bad_shape():
    pts = np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]])
    np.testing.assert_array_equal(device_to_ros(pts), [[1.0, -3.0, 2.0], [4.0, -6.0, 5.0]])
    with pytest.raises(ValueError, match='shape'):
        device_to_ros([1.0, 2.0])
    with pytest.raises(ValueError, match='shape'):
        rotation_device_to_ros(np.eye(4))


@settings(max_examples=50, deadline=None)
@given(q=st.lists(st.floats(-1, 1), min_size=4, max_size=4))
def test_quaternion_from_rotation_round_trip(q):
    from haptic_bridge.frames import quaternion_from_rotation

    q = np.array(q)
    if np.linalg.norm(q) < 1e-3:
        q = np.array([0.0, 0.0, 0.0, 1.0])
    x, y, z, w = q / np.linalg.norm(q)
    r = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    expected = np.array([x, y, z, w]) * (1 if w >= 0 else -1)
    got = quaternion_from_rotation(r)
    # q and -q are the same rotation; at w == 0 either sign is right.
    assert np.allclose(got, expected, atol=1e-9) or (
        abs(w) < 1e-9 and np.allclose(got, -expected, atol=1e-9)
    )
