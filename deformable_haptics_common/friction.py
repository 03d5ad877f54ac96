"""The Coulomb friction-cone rule at a god-object proxy (Ruspini et al. 1997), numpy only.

One rule shared by the simulator's proxy (:mod:`deformable_sim.friction`) and the
haptic bridge's 1 kHz local model (:mod:`haptic_bridge.local_model`), so the two
sides stick and slip alike. The proxy holds its place while the tangential coupling
force ``k |u|`` (u: its tangential offset) is inside the static cone ``mu_s F_n``;
outside it slides to the kinetic cone ``mu_k F_n``; a sliding proxy sticks again
inside the kinetic cone.
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ['friction_offset']


def friction_offset(tangential_offset: np.ndarray, normal_force_n: float,
                    coupling_n_per_m: float, mu_static: float, mu_kinetic: float,
                    sticking: bool) -> tuple[np.ndarray, bool]:
    """The proxy's tangential offset from its frictionless place, and whether it sticks.

    Args:
        tangential_offset: where the previous proxy lies on the tangent plane, relative
            to the frictionless proxy [m], (3,) (normal part already removed).
        normal_force_n: the normal coupling force F_n [N] (<= 0: no contact, no friction).
        coupling_n_per_m: the coupling stiffness k_c [N/m] (> 0).
        mu_static, mu_kinetic: Coulomb coefficients (>= 0).
        sticking: the proxy stuck at the previous update (a slipping proxy re-sticks
            inside the kinetic cone, a sticking one holds inside the static cone).

    Returns:
        ``(offset [m] (3,), sticking)``: the offset to add to the frictionless proxy.
    """
    if normal_force_n <= 0.0 or (mu_static <= 0.0 and mu_kinetic <= 0.0):
        return np.zeros(3), False
    size = math.sqrt(float(tangential_offset @ tangential_offset))
    tangential_force = coupling_n_per_m * size
    hold = (mu_static if sticking else mu_kinetic) * normal_force_n
    if tangential_force <= hold:
        return tangential_offset.copy(), True
    reach = mu_kinetic * normal_force_n / coupling_n_per_m
    return tangential_offset * (reach / size), False
