"""Floating anchors: inner springs that follow the body's best rigid fit (beyond the paper).

The paper ties every node to a fixed anchor, so the object can never move or
rotate as a whole. With :class:`FloatingAnchors` the anchors are the rest
positions carried by the best rigid transform of the current
positions (shape matching, Mueller et al. 2005): X_i = R (X0_i - c0) + c, with
c the stiffness-weighted centre sum_i K_i x_i / sum_i K_i of the current
positions (c0 of the rest ones) and R the rotation of the polar decomposition
of A = sum_i K_i (x_i - c)(X0_i - c0)^T. Rigid motion then costs no
inner-spring energy while deformation is resisted exactly as before.

The fit is weighted by the inner stiffness K_i, not by the mass, because the
anchor forces are -K_i (x_i - X_i): with K-weights their sum is
sum K_i (X_i - x_i) = R sum K_i (X0_i - c0) + c sum K_i - sum K_i x_i = 0, and
their torque about c, the antisymmetric part of R S R^T (A = R S), is zero, so
the anchors neither push nor spin a free body. A mass-weighted fit (as before)
leaves a net force wherever m_i / K_i varies (scheme C off the sphere): a
released liver drifted 10 mm in 0.5 s. Measured on the smooth liver (scheme C,
released from a 10 % squash, no damping, 0.2 s): semi-implicit Euler with the fit
at each substep keeps the momentum at round-off (1.8e-14 kg m/s, against
0.080 kg m/s with mass weights); implicit Euler, whose solve moves the nodes
away from the predicted positions the fit was made at, keeps it to 4.7e-6 kg m/s
(8.9e-3 with mass weights).

Call :meth:`update` where the integrator evaluates its forces: before each
:class:`~deformable_sim.integrators.ImplicitEuler` step with ``qd`` and ``dt``
(its forces act at the end of the step, so the anchors must be fitted to the
predicted end positions: measured, rigid spin and drift are then kept to
0.04 % of kinetic energy over 100 steps), and before each single substep of
:class:`~deformable_sim.integrators.SemiImplicitEuler` with ``dt=0``. Anchors
a step late act as a drag on rigid motion, a step early as negative damping.
It writes ``model.inner_anchor`` in place.
"""
from __future__ import annotations

import numpy as np

from .model import Model

__all__ = ['FloatingAnchors']


class FloatingAnchors:
    """Keeps ``model.inner_anchor`` on the stiffness-weighted best rigid fit of the positions.

    Args:
        model: a body without fixed nodes (a fixed node pins the body: use
            ordinary anchors then).

    Attributes:
        rotation: R of the last fit, shape (3, 3).
        centre: c of the last fit [m], shape (3,): the K-weighted centre of the
            positions (the centre of mass only where K_i / m_i is uniform).
    """

    def __init__(self, model: Model):
        if model.particle_fixed.any():
            raise ValueError('FloatingAnchors needs a body without fixed nodes; '
                             f'this one has {int(model.particle_fixed.sum())}')
        self.model = model
        k = model.inner_stiffness
        if not np.all(np.isfinite(k)) or k.sum() <= 0:
            raise ValueError('FloatingAnchors needs positive inner stiffness (the fit is '
                             'weighted by K_i)')
        self._w = k / k.sum()
        self._rest_com = self._w @ model.particle_rest_q
        self._rest_rel = model.particle_rest_q - self._rest_com      # (N, 3)
        self._weighted_rest = self._rest_rel * self._w[:, None]
        self.rotation = np.eye(3)
        self.centre = self._rest_com.copy()

    def update(self, q: np.ndarray, qd: np.ndarray | None = None, dt: float = 0.0) -> None:
        """Move the anchors to the rigid fit of q + dt qd (the positions predicted at the end
        of the coming step, so a moving body is not dragged back by anchors one step late).

        Args:
            q: positions [m], (N, 3).
            qd: velocities [m/s], (N, 3), or None.
            dt: the coming step [s].
        """
        if qd is not None and dt > 0.0:
            q = q + dt * qd
        com = self._w @ q                                              # K-weighted
        a = (q - com).T @ self._weighted_rest                          # (3, 3)
        u, _, vt = np.linalg.svd(a)
        d = np.sign(np.linalg.det(u @ vt)) or 1.0
        r = u @ np.diag((1.0, 1.0, d)) @ vt
        self.rotation, self.centre = r, com
        np.matmul(self._rest_rel, r.T, out=self.model.inner_anchor)
        self.model.inner_anchor += com

    def reset(self) -> None:
        """Anchors back at the rest positions."""
        np.copyto(self.model.inner_anchor, self.model.particle_rest_q)
        self.rotation = np.eye(3)
        self.centre = self._rest_com.copy()
