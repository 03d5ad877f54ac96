"""Coulomb friction at the god-object proxy: the friction cone of Ruspini et al. 1997.

The frictionless proxy solve (:class:`~deformable_sim.contact.ToolContact`) gives the
proxy ``p_free`` on the surface nearest the device point d; there the coupling force
``k_c (p_free - d)`` is normal to the surface, ``F_n = k_c |p_free - d|``. Friction
keeps the proxy where it was on the surface (``p_prev``, moved onto the tangent plane
of ``p_free``) as long as the tangential coupling force that takes stays inside the
static cone, ``k_c |u| <= mu_s F_n`` (u: the tangential offset ``p - p_free``): the
proxy *sticks*. Outside the cone the proxy *slips*: it moves towards ``p_free`` until
the tangential force is on the kinetic cone, ``k_c |u| = mu_k F_n``. A slipping proxy
sticks again once its offset fits inside the kinetic cone (so mu_s >= mu_k gives the
usual stick-slip hysteresis). With ``mu_s = mu_k = 0`` the proxy is ``p_free``.

:func:`friction_offset` is the pure rule on 3-vectors; :class:`CoulombFriction` holds
the coefficients and the stick/slip state between updates. The rule lives in
:mod:`deformable_haptics_common.friction`: the haptic bridge's 1 kHz local model
(:mod:`haptic_bridge.local_model`) runs the same one.
"""
from __future__ import annotations

import math

import numpy as np

from deformable_haptics_common.friction import friction_offset
from deformable_haptics_common.validation import check_real

__all__ = ['CoulombFriction', 'friction_offset']


class CoulombFriction:
    """Static and kinetic Coulomb friction at a proxy, with its stick/slip state.

    Args:
        static: mu_s (>= 0).
        kinetic: mu_k (>= 0, at most mu_s).

    Raises:
        ValueError: a coefficient out of range (the message names it).
    """

    def __init__(self, static: float = 0.0, kinetic: float = 0.0):
        self.static = check_real('contact.friction_static', static, lo=0.0, hi=10.0)
        self.kinetic = check_real('contact.friction_kinetic', kinetic, lo=0.0, hi=10.0)
        if self.kinetic > self.static:
            raise ValueError(f'contact.friction_kinetic ({self.kinetic:g}) must not exceed '
                             f'contact.friction_static ({self.static:g}): set mu_k <= mu_s')
        self.sticking = True
        """The proxy holds its place; a proxy that has just touched starts at rest (the static
        cone applies)."""

    @property
    def active(self) -> bool:
        """Whether either coefficient is non-zero."""
        return self.static > 0.0 or self.kinetic > 0.0

    def reset(self) -> None:
        """The tool was released: the next touch starts at rest (the static cone)."""
        self.sticking = True

    def constrain(self, free_proxy: np.ndarray, previous_proxy: np.ndarray,
                  device_point: np.ndarray, coupling_n_per_m: float) -> np.ndarray:
        """The proxy with friction, from the frictionless one (Ruspini's friction cone).

        Args:
            free_proxy: the frictionless proxy on the surface [m], (3,).
            previous_proxy: the proxy of the previous update [m], (3,).
            device_point: the device point [m], (3,).
            coupling_n_per_m: k_c [N/m].

        Returns:
            The proxy [m], (3,); updates :attr:`sticking`.
        """
        pull = free_proxy - device_point
        depth = math.sqrt(float(pull @ pull))
        if depth <= 0.0 or not self.active:
            self.sticking = self.active
            return free_proxy
        normal = pull / depth
        back = previous_proxy - free_proxy
        tangential = back - normal * float(normal @ back)
        offset, self.sticking = friction_offset(tangential, coupling_n_per_m * depth,
                                                coupling_n_per_m, self.static, self.kinetic,
                                                self.sticking)
        return free_proxy + offset
