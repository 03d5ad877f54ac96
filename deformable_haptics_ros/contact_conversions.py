"""ContactModel messages (haptic/contact) to and from the two libraries' forms.

The simulator fills a ``deformable_haptics_interfaces/msg/ContactModel`` from a
:class:`deformable_sim.contact_model.ContactModel` (already in the device frame); the
bridge turns a received one into the servo loop's proxy block
(:func:`haptic_bridge.shared.pack_contact_model`). Both work on rclpy's class and on
the Cyclone IdlStruct alike (same field names).
"""
from __future__ import annotations

import math
from typing import Optional

import numpy as np

from haptic_bridge.shared import PROXY_SLOTS, pack_contact_model

__all__ = ['contact_model_to_ros', 'contact_slots_from_ros']


def _set_xyz(target, v) -> None:
    target.x, target.y, target.z = float(v[0]), float(v[1]), float(v[2])


def _xyz(source) -> np.ndarray:
    return np.array([source.x, source.y, source.z], dtype=float)


def contact_model_to_ros(msg, model, *, stamp, frame_id: str, sequence: int):
    """Fill ``msg`` (a ContactModel message, reused) from a device-frame contact model.

    Args:
        msg: the message to fill (rclpy or Cyclone class).
        model: :class:`deformable_sim.contact_model.ContactModel` in the device frame.
        stamp: the stamp of the pose it answers.
        frame_id: the device frame.
        sequence: the simulator's reply count.

    Returns:
        ``msg``.
    """
    msg.header.stamp, msg.header.frame_id = stamp, frame_id
    msg.sequence = int(sequence)
    msg.in_contact = bool(model.in_contact)
    _set_xyz(msg.tool_position, model.tool_position)
    _set_xyz(msg.proxy, model.proxy)
    _set_xyz(msg.contact_point, model.contact_point)
    _set_xyz(msg.normal, model.normal)
    msg.tissue_stiffness_n_per_m = [float(v) for v in np.ravel(model.tissue_stiffness_n_per_m)]
    msg.coupling_stiffness_n_per_m = float(model.coupling_stiffness_n_per_m)
    msg.friction_static = float(model.friction_static)
    msg.friction_kinetic = float(model.friction_kinetic)
    msg.sticking = bool(model.sticking)
    return msg


def contact_slots_from_ros(msg, receipt_time: float,
                           out: Optional[np.ndarray] = None) -> tuple[Optional[np.ndarray], str]:
    """The servo loop's proxy block for a received ContactModel, or why it is refused.

    Args:
        msg: the ContactModel message.
        receipt_time: monotonic time it arrived [s].
        out: a (PROXY_SLOTS,) buffer to fill (default: a new one).

    Returns:
        ``(slots, '')``, or ``(None, reason)`` for a model with non-finite or out-of-range
        values (a negative coefficient, a normal that is not a unit vector in contact).
    """
    tool, proxy, normal = _xyz(msg.tool_position), _xyz(msg.proxy), _xyz(msg.normal)
    stiffness = np.asarray(msg.tissue_stiffness_n_per_m, dtype=float)
    values = np.concatenate([tool, proxy, normal, stiffness,
                             [msg.coupling_stiffness_n_per_m, msg.friction_static,
                              msg.friction_kinetic]])
    if not np.all(np.isfinite(values)):
        return None, 'non-finite contact model'
    if min(msg.friction_static, msg.friction_kinetic, msg.coupling_stiffness_n_per_m) < 0.0:
        return None, 'negative friction or coupling in the contact model'
    if msg.in_contact and not math.isclose(float(np.linalg.norm(normal)), 1.0, abs_tol=1e-3):
        return None, 'contact normal is not a unit vector'
    out = np.zeros(PROXY_SLOTS) if out is None else out
    return pack_contact_model(
        out, in_contact=bool(msg.in_contact), tool=tool, proxy=proxy, normal=normal,
        stiffness=stiffness, coupling_n_per_m=float(msg.coupling_stiffness_n_per_m),
        friction_static=float(msg.friction_static),
        friction_kinetic=float(msg.friction_kinetic), sticking=bool(msg.sticking),
        sequence=int(msg.sequence), receipt_time=receipt_time), ''
