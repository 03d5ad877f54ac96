"""The device-to-scene transform: where the haptic device's workspace sits in the scene.

A similarity transform x_s = s R x_d + t takes a point from the device frame
(ROS z-up metres, the frame of ``haptic/pose``) to the scene; forces go the
other way, rotated back and multiplied by ``force_scale``. The rotation is a
:class:`scipy.spatial.transform.Rotation`, so no quaternion algebra is written
here.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from deformable_haptics_common.validation import check_real, check_vector

__all__ = ['DeviceToScene']


class DeviceToScene:
    """Similarity transform from the device frame to the scene: x_s = s R x_d + t.

    Args:
        translation: t, the device origin in the scene [m], (3,).
        rotation_xyzw: R as a quaternion (x, y, z, w), (4,); normalised here, so only
            its direction counts (a zero quaternion is refused).
        scale: s, scene metres per device metre (> 0).
        force_scale: device newtons per scene newton (>= 0; 1: the user feels the
            scene's reaction force in newtons, 0: nothing).

    Attributes:
        translation: t [m], (3,).
        rotation: R as a rotation matrix, (3, 3).
        scale, force_scale: as given, floats.

    Raises:
        ValueError: an argument of the wrong shape, non-finite or out of range (the
            message names it as the simulator's ``device_to_scene.*`` parameter).
    """

    def __init__(self, translation=(0.0, 0.0, 0.0), rotation_xyzw=(0.0, 0.0, 0.0, 1.0),
                 scale: float = 1.0, force_scale: float = 1.0):
        self.translation = check_vector('device_to_scene.translation', translation, (3,))
        quat = check_vector('device_to_scene.rotation_xyzw', rotation_xyzw, (4,))
        norm = float(np.linalg.norm(quat))
        if norm < 1e-9:
            raise ValueError(f'device_to_scene.rotation_xyzw: {quat.tolist()} has no direction '
                             f'(norm {norm:g})')
        self.rotation_xyzw = quat / norm
        self.rotation = Rotation.from_quat(self.rotation_xyzw).as_matrix()
        self.scale = check_real('device_to_scene.scale', scale, lo=0.0, lo_open=True)
        self.force_scale = check_real('device_to_scene.force_scale', force_scale, lo=0.0)

    def point_to_scene(self, p_device) -> np.ndarray:
        """Device-frame point [m], (3,) -> scene point [m], (3,)."""
        return self.scale * (self.rotation @ np.asarray(p_device, float)) + self.translation

    def point_to_device(self, p_scene) -> np.ndarray:
        """Scene point [m], (3,) -> device-frame point [m], (3,)."""
        return self.rotation.T @ (np.asarray(p_scene, float) - self.translation) / self.scale

    def force_to_scene(self, f_device) -> np.ndarray:
        """Force the user applies, device frame [N], (3,) -> scene force [N], (3,)."""
        return self.rotation @ np.asarray(f_device, float) / max(self.force_scale, 1e-300)

    def force_to_device(self, f_scene) -> np.ndarray:
        """Scene force [N], (3,) -> force rendered on the device [N], (3,)."""
        return self.force_scale * (self.rotation.T @ np.asarray(f_scene, float))

    def as_dict(self) -> dict:
        """Plain values (lists and floats) for diagnostics."""
        return {'translation': self.translation.tolist(),
                'rotation_xyzw': self.rotation_xyzw.tolist(), 'scale': self.scale,
                'force_scale': self.force_scale}
