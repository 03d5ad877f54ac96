"""deformable_sim.transform.DeviceToScene: x_s = s R x_d + t, forces back with force_scale."""
import math

import numpy as np
import pytest

from deformable_sim.transform import DeviceToScene

RNG = np.random.default_rng(20240611)
# 120 degrees about (1, 1, 1)/sqrt(3): maps x -> y -> z -> x, easy to check by hand.
ROT_120_XYZW = (0.5, 0.5, 0.5, 0.5)


def test_rotation_of_the_transform_is_the_quaternion_not_its_transpose():
    r = DeviceToScene(rotation_xyzw=ROT_120_XYZW).rotation
    np.testing.assert_allclose(r @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(r @ [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], atol=1e-15)
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-15)
    # Not normalised on input: the direction is what counts.
    np.testing.assert_allclose(DeviceToScene(rotation_xyzw=[2.0 * c for c in ROT_120_XYZW])
                               .rotation, r, atol=1e-15)
    with pytest.raises(ValueError, match=r'device_to_scene\.rotation_xyzw'):
        DeviceToScene(rotation_xyzw=(0.0, 0.0, 0.0, 0.0))


def test_device_to_scene_point_with_rotation_scale_and_translation():
    t = DeviceToScene(translation=(0.1, -0.2, 0.3), rotation_xyzw=ROT_120_XYZW, scale=2.5)
    # x_s = s R x_d + t, by hand: R (1, 0, 0) = (0, 1, 0).
    np.testing.assert_allclose(t.point_to_scene([0.01, 0.0, 0.0]), [0.1, -0.2 + 0.025, 0.3],
                               atol=1e-15)
    for _ in range(20):
        p = RNG.uniform(-0.2, 0.2, size=3)
        scene = t.point_to_scene(p)
        np.testing.assert_allclose(t.point_to_device(scene), p, atol=1e-15)
        np.testing.assert_allclose(t.point_to_scene(t.point_to_device(scene)), scene, atol=1e-15)
        # Distances scale by s.
        p2 = RNG.uniform(-0.2, 0.2, size=3)
        assert np.linalg.norm(t.point_to_scene(p2) - scene) == pytest.approx(
            2.5 * np.linalg.norm(p2 - p), rel=1e-12)


def test_device_to_scene_force_with_rotation_and_force_scale():
    t = DeviceToScene(translation=(5.0, 5.0, 5.0), rotation_xyzw=ROT_120_XYZW, scale=3.0,
                      force_scale=0.5)
    # Forces ignore translation and length scale: rotated back, times force_scale.
    np.testing.assert_allclose(t.force_to_device([0.0, 2.0, 0.0]), [0.5 * 2.0, 0.0, 0.0],
                               atol=1e-15)
    np.testing.assert_allclose(t.force_to_scene([1.0, 0.0, 0.0]), [0.0, 2.0, 0.0], atol=1e-15)
    for _ in range(20):
        f = RNG.normal(size=3)
        np.testing.assert_allclose(t.force_to_device(t.force_to_scene(f)), f, atol=1e-14)
        np.testing.assert_allclose(t.force_to_scene(t.force_to_device(f)), f, atol=1e-14)
        # Rotation keeps the magnitude; only force_scale changes it.
        assert np.linalg.norm(t.force_to_device(f)) == pytest.approx(0.5 * np.linalg.norm(f))


def test_identity_transform_is_the_default():
    t = DeviceToScene()
    p = RNG.normal(size=3)
    np.testing.assert_array_equal(t.point_to_scene(p), p)
    np.testing.assert_array_equal(t.force_to_device(p), p)
    assert t.as_dict() == {'translation': [0.0, 0.0, 0.0], 'rotation_xyzw': [0.0, 0.0, 0.0, 1.0],
                           'scale': 1.0, 'force_scale': 1.0}


@pytest.mark.parametrize('kwargs, field', [
    ({'translation': (0.0, 0.0)}, 'device_to_scene.translation'),
    ({'rotation_xyzw': (0.0, 0.0, 1.0)}, 'device_to_scene.rotation_xyzw'),
    ({'scale': 0.0}, 'device_to_scene.scale'),
    ({'scale': -1.0}, 'device_to_scene.scale'),
    ({'force_scale': -0.1}, 'device_to_scene.force_scale'),
])
def test_device_to_scene_rejects_bad_shapes_and_ranges(kwargs, field):
    with pytest.raises(ValueError, match=field.replace('.', r'\.')):
        DeviceToScene(**kwargs)


@pytest.mark.parametrize('bad', [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize('make, field', [
    (lambda v: DeviceToScene(translation=(0.0, v, 0.0)), 'device_to_scene.translation'),
    (lambda v: DeviceToScene(rotation_xyzw=(0.0, 0.0, v, 1.0)), 'device_to_scene.rotation_xyzw'),
    (lambda v: DeviceToScene(scale=v), 'device_to_scene.scale'),
    (lambda v: DeviceToScene(force_scale=v), 'device_to_scene.force_scale'),
])
def test_non_finite_input_raises_value_error_naming_the_field(make, field, bad):
    with pytest.raises(ValueError, match=field.replace('.', r'\.')):
        make(bad)
