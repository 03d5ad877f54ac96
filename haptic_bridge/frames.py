"""Device frame <-> ROS frame ``haptic_base``: the one place this mapping lives.

The OpenHaptics device frame has x to the right, y up and z toward the user
(OpenGL convention). ``haptic_base`` is ROS z-up: x right, y away from the
user, z up. A vector maps as ``v_ros = (x, -z, y)``, i.e. ``v_ros = M v_dev``
with the proper rotation ``M`` below (det +1), and back with ``M.T``.
Positions, velocities and forces all map this way (units are not touched
here; mm -> m is the binding's business).

Orientations map by conjugation, ``R_ros = M R_dev M.T``: both the base axes
and the stylus body axes are renamed the same way, so the stylus home
orientation (identity in the device frame) is identity in ``haptic_base``.
"""
from __future__ import annotations

import numpy as np

__all__ = [
    'DEVICE_TO_ROS',
    'device_to_ros',
    'quaternion_from_rotation',
    'ros_to_device',
    'rotation_device_to_ros',
    'rotation_ros_to_device',
]

#: v_ros = DEVICE_TO_ROS @ v_dev.
DEVICE_TO_ROS = np.array([
    [1.0, 0.0, 0.0],
    [0.0, 0.0, -1.0],
    [0.0, 1.0, 0.0],
])
DEVICE_TO_ROS.setflags(write=False)


def _vector(v, name: str) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if a.shape[-1:] != (3,):
        raise ValueError(f'{name} must have shape (3,) or (n, 3), got {a.shape}')
    return a


def device_to_ros(vector) -> np.ndarray:
    """Map a vector from the device frame to ``haptic_base``.

    Args:
        vector: Position, velocity or force in the device frame, shape (3,) or
            (n, 3); any unit (the unit is kept).

    Returns:
        The same vector in ``haptic_base``, same shape, ``(x, -z, y)``.
    """
    v = _vector(vector, 'vector')
    return v @ DEVICE_TO_ROS.T


def ros_to_device(vector) -> np.ndarray:
    """Map a vector from ``haptic_base`` to the device frame (inverse of device_to_ros).

    Args:
        vector: Vector in ``haptic_base``, shape (3,) or (n, 3).

    Returns:
        The vector in the device frame, same shape, ``(x, z, -y)``.
    """
    v = _vector(vector, 'vector')
    return v @ DEVICE_TO_ROS


def _rotation(r, name: str) -> np.ndarray:
    a = np.asarray(r, dtype=float)
    if a.shape != (3, 3):
        raise ValueError(f'{name} must have shape (3, 3), got {a.shape}')
    return a


def rotation_device_to_ros(rotation) -> np.ndarray:
    """Map a stylus orientation from the device frame to ``haptic_base``.

    Args:
        rotation: Rotation matrix in the device frame, shape (3, 3).

    Returns:
        ``M R M.T``, shape (3, 3).
    """
    r = _rotation(rotation, 'rotation')
    return DEVICE_TO_ROS @ r @ DEVICE_TO_ROS.T


def rotation_ros_to_device(rotation) -> np.ndarray:
    """Inverse of :func:`rotation_device_to_ros`.

    Args:
        rotation: Rotation matrix in ``haptic_base``, shape (3, 3).

    Returns:
        ``M.T R M``, shape (3, 3).
    """
    r = _rotation(rotation, 'rotation')
    return DEVICE_TO_ROS.T @ r @ DEVICE_TO_ROS


def quaternion_from_rotation(rotation) -> np.ndarray:
    """Unit quaternion ``(x, y, z, w)`` of a rotation matrix (ROS message order).

    Uses the largest of the four candidate divisors (Shepperd), so it is
    accurate for every rotation; ``w >= 0``.

    Args:
        rotation: Rotation matrix, shape (3, 3).

    Returns:
        Quaternion ``(x, y, z, w)``, shape (4,).
    """
    m = _rotation(rotation, 'rotation')
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0.0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = np.array([(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s])
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = np.array([0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s])
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = np.array([(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s])
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = np.array([(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s])
    n = np.linalg.norm(q)
    if not np.isfinite(n) or n == 0.0:
        raise ValueError('rotation is not a rotation matrix (NaN or zero quaternion)')
    q /= n
    return -q if q[3] < 0.0 else q
