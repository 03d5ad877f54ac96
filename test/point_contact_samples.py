"""A point (penalty) contact on a model's top, shared by the point-contact and the
active-region tests.
"""
import numpy as np

from deformable_sim.model import Control


def top_contact(model, k=2000.0, depth=0.002, hold=(0.0, 0.0, 0.0), k_t=0.0):
    """A control with one point contact inside the topmost triangle (weights 0.2, 0.3, 0.5,
    normal +z), ``depth`` [m] deep at rest; stiffness ``k``, tangential ``k_t`` [N/m].
    """
    q = model.particle_rest_q
    t = int(np.argmax(q[model.tri_indices].mean(axis=1)[:, 2]))
    tri = model.tri_indices[t:t + 1]
    w = np.array([[0.2, 0.3, 0.5]])
    n = np.array([[0.0, 0.0, 1.0]])
    target = (w[0] @ q[tri[0]])[None, :] - depth * n          # pen(rest) = depth
    control = Control(np.zeros((model.particle_count, 3)))
    control.set_contacts(tri, w, n, k, target, np.array([hold], dtype=float),
                         tangential_stiffness=k_t)
    return control
