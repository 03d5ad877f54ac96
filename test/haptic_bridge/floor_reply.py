"""The reply the HD double's servo-callback tests feed: a floor 3 mm above the stylus.

The simulator's answer to the pose at the origin: in contact, the proxy 3 mm above it,
the floor's normal +z (ROS frame), the tissue's stiffness ``tissue_n_per_m`` along the
normal only, no friction.
"""
import time

import numpy as np

from haptic_bridge.shared import PROXY_SLOTS, pack_contact_model


def floor_reply(sequence: int, *, coupling_n_per_m: float, tissue_n_per_m: float):
    """The packed contact model (PROXY_SLOTS,), received now (time.monotonic)."""
    return pack_contact_model(
        np.zeros(PROXY_SLOTS), in_contact=True, tool=np.zeros(3),
        proxy=np.array([0.0, 0.0, 0.003]), normal=np.array([0.0, 0.0, 1.0]),
        stiffness=np.diag([0.0, 0.0, tissue_n_per_m]), coupling_n_per_m=coupling_n_per_m,
        friction_static=0.0, friction_kinetic=0.0, sticking=False, sequence=sequence,
        receipt_time=time.monotonic())
