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
from scipy.spatial.transform import Rotation

__all__ = [
    'DEVICE_TO_ROS',
    'device_to_ros',
    'quaternion_from_rotation',
    'ros_to_device',
    'rotation_device_to_ros',
]

#: v_ros = DEVICE_TO_ROS @ v_dev.
DEVICE_TO_ROS = np.array(
    [
        [1.0, 0.0, 0.0],
        [0.0, 0.0, -1.0],
        [0.0, 1.0, 0.0],
    ]
)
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


def quaternion_from_rotation(rotation) -> np.ndarray:
    """Unit quaternion ``(x, y, z, w)`` of a rotation matrix (ROS message order).

    Args:
        rotation: Rotation matrix, shape (3, 3), orthonormal (a device reading).

    Returns:
        Quaternion ``(x, y, z, w)``, shape (4,), unit, ``w >= 0``.

    Raises:
        ValueError: Not a (3, 3) matrix, or NaN/inf in it.
    """
    m = _rotation(rotation, 'rotation')
    if not np.all(np.isfinite(m)):
        raise ValueError('rotation is not a rotation matrix (NaN or inf)')
    # assume_valid: a device reading is orthonormal; skipping scipy's re-orthogonalisation
    # keeps this cheap enough for the 1 kHz pose.
    return Rotation.from_matrix(m, assume_valid=True).as_quat(canonical=True)
