"""The 1 kHz local contact model: proxy and force every tick between simulator replies.

The simulator answers a pose every few milliseconds (300 Hz); rendering its proxy
as it comes makes the force a staircase. With each reply it also sends a local
model of the contact (``haptic/contact``, :class:`~haptic_bridge.shared.ProxySlot`):
the device point x0 it answers, the proxy p0, the outward normal n of the contact
plane, the tissue's stiffness K_local there and the friction coefficients. Between
replies the servo loop moves the proxy with the device x every tick (the
intermediate representation of Adachi 1995, Mark et al. 1996, Cavusoglu and Tendick
2000):

- along the normal the proxy sits on tissue of stiffness ``k_n = n^T K_local n``, in
  series with the coupling k: it sinks by ``k / (k_n + k)`` of the device's normal
  motion, so the depth ``d = n . (p - x)`` and the normal force ``k d`` change with
  the series stiffness ``(1/k_n + 1/k)^-1`` per metre pressed. ``d <= 0``: the device
  has left the plane, the proxy is the device point (no force);
- along the plane the proxy follows the friction cone of Ruspini et al. 1997
  (:func:`deformable_haptics_common.friction.friction_offset`, the rule the simulator
  runs): it holds its place while the tangential force ``k |u|`` is inside
  ``mu_s k d``, otherwise slides on the kinetic cone ``mu_k k d``; frictionless, it
  stays over the device point.

When a new reply arrives, the model switches to it without a jump: the difference
between the old model's proxy and the new one's at the same device position is
added to the new proxy and decays as ``exp(-t / blend_time_s)``; the force at the
switch tick is the old model's force, and it moves to the new one within a few
blend times. A reply older (by its sequence) than the model rendered, overtaken on the
wire by a newer one, is not taken (a sequence more than ``REORDER_WINDOW`` below the
current one is a restarted simulator and is taken).

The force law is the simulator's: the proxy above moves with the coupling ``k_c`` the
reply was solved with (its ``coupling`` slot), so between replies the model gives the
force ``k_c (p - x)`` the simulator would answer at x. The servo renders it through its
own coupling k with the proxy ``x + (k_c / k) (p - x)``; under the contract (the
simulator solves with the k the bridge announces) ``k_c = k`` and that is p itself.
"""

from __future__ import annotations

import math

import numpy as np

from deformable_haptics_common.validation import check_real
from deformable_haptics_common.friction import friction_offset
from haptic_bridge.shared import ProxySlot

__all__ = ['LocalContactModel', 'REORDER_WINDOW']

REORDER_WINDOW = 64
"""Replies a reordered (late) reply may lag the newest one by (0.2 s at 300 Hz)."""


class LocalContactModel:
    """Proxy of the latest contact model at the device's current position, blended.

    Args:
        blend_time_s: time constant of the blend to a new reply [s], > 0.
    """

    def __init__(self, blend_time_s: float = 0.01):
        self.blend_time_s = check_real('coupling.local_model_blend_s', blend_time_s, lo=0.0,
                                       lo_open=True, hi=1.0)
        self.sequence = math.nan
        self.in_contact = False
        self.tool = np.zeros(3)
        self.proxy = np.zeros(3)
        self.normal = np.zeros(3)
        self.normal_stiffness_n_per_m = 0.0
        self.coupling_n_per_m = 0.0   # k_c the reply was solved with (0: the servo's k)
        self.friction_static = 0.0
        self.friction_kinetic = 0.0
        self.sticking = False
        self.touching = False         # this tick's device point is under the contact plane
        self.anchor = np.zeros(3)     # the proxy's place on the surface (friction)
        self.offset = np.zeros(3)     # blend offset at the switch [m]
        self.switch_time = -math.inf
        self._out = np.zeros(3)
        self._proxy = np.zeros(3)
        self._u = np.zeros(3)
        self._friction = False
        self._n = self._t = (0.0, 0.0, 0.0)
        self._depth0 = 0.0
        self._offset_size = 0.0
        self.switches = 0
        self.older_ignored = 0        # replies overtaken by a newer one, not taken
        self._ignored = math.nan

    @staticmethod
    def has_model(slots: np.ndarray) -> bool:
        """Whether a proxy block holds a contact model."""
        return slots.shape[0] > ProxySlot.MODEL and slots[ProxySlot.MODEL] > 0.5

    def _take(self, slots: np.ndarray) -> None:
        S = ProxySlot
        self.sequence = float(slots[S.SEQUENCE])
        self.in_contact = bool(slots[S.IN_CONTACT] > 0.5)
        self.tool[:] = slots[S.TOOL : S.TOOL + 3]
        self.proxy[:] = slots[S.MODEL_PROXY : S.MODEL_PROXY + 3]
        n = slots[S.NORMAL : S.NORMAL + 3]
        size = math.sqrt(float(n @ n))
        k = slots[S.STIFFNESS : S.STIFFNESS + 9].reshape(3, 3)
        if self.in_contact and size > 0.0 and math.isfinite(size):
            self.normal[:] = n / size
            kn = float(self.normal @ k @ self.normal)
            self.normal_stiffness_n_per_m = kn if math.isfinite(kn) and kn > 0.0 else math.inf
        else:
            self.in_contact = False
            self.normal[:] = 0.0
            self.normal_stiffness_n_per_m = 0.0
        kc = float(slots[S.COUPLING])
        self.coupling_n_per_m = kc if math.isfinite(kc) and kc > 0.0 else 0.0
        self.friction_static = max(0.0, float(slots[S.FRICTION_STATIC]))
        self.friction_kinetic = max(0.0, float(slots[S.FRICTION_KINETIC]))
        self.sticking = bool(slots[S.STICKING] > 0.5)
        self.anchor[:] = self.proxy
        self._friction = self.friction_static > 0.0 or self.friction_kinetic > 0.0
        self._n = tuple(float(v) for v in self.normal)
        self._t = tuple(float(v) for v in self.tool)
        self._depth0 = float(self.normal @ (self.proxy - self.tool))

    def _model_proxy(self, x: np.ndarray, k: float, commit: bool) -> np.ndarray:
        """The model's proxy at device point x [m] (3,) with coupling k [N/m].

        Float arithmetic on the three components (numpy on 3-vectors costs more than
        the arithmetic); the friction rule runs only with friction.
        """
        out = self._out
        if commit:
            self.touching = False
        x0, x1, x2 = float(x[0]), float(x[1]), float(x[2])
        if not self.in_contact or k <= 0.0:
            out[0], out[1], out[2] = x0, x1, x2
            return out
        n0, n1, n2 = self._n
        t0, t1, t2 = self._t
        kn = self.normal_stiffness_n_per_m
        kc = self.coupling_n_per_m or k          # the simulator's force law: k_c (p - x)
        sink = 1.0 if math.isinf(kn) else kc / (kn + kc)   # a rigid surface does not give
        dxn = n0 * (x0 - t0) + n1 * (x1 - t1) + n2 * (x2 - t2)
        depth = self._depth0 + (sink - 1.0) * dxn
        if depth <= 0.0:
            if commit:
                self.sticking = False
                self.anchor[:] = x
            out[0], out[1], out[2] = x0, x1, x2
            return out
        p0, p1, p2 = x0 + depth * n0, x1 + depth * n1, x2 + depth * n2
        sticking = False
        if self._friction:
            a = self.anchor
            b0, b1, b2 = float(a[0]) - x0, float(a[1]) - x1, float(a[2]) - x2
            bn = n0 * b0 + n1 * b1 + n2 * b2
            tangential = self._u
            tangential[0], tangential[1], tangential[2] = b0 - n0 * bn, b1 - n1 * bn, b2 - n2 * bn
            offset, sticking = friction_offset(tangential, kc * depth, kc, self.friction_static,
                                               self.friction_kinetic, self.sticking)
            p0, p1, p2 = p0 + float(offset[0]), p1 + float(offset[1]), p2 + float(offset[2])
        if commit:
            self.touching = True
            self.sticking = sticking
            if self._friction:
                a = self.anchor
                a[0], a[1], a[2] = p0, p1, p2
        if kc != k:            # the servo's coupling k renders k_c (p - x)
            scale = kc / k
            p0, p1, p2 = x0 + scale * (p0 - x0), x1 + scale * (p1 - x1), x2 + scale * (p2 - x2)
        out[0], out[1], out[2] = p0, p1, p2
        return out

    def update(self, slots: np.ndarray, position: np.ndarray, now: float,
               stiffness_n_per_m: float) -> tuple[np.ndarray, bool]:
        """The proxy to render this tick.

        Args:
            slots: the proxy block (:class:`~haptic_bridge.shared.ProxySlot`), with a model.
            position: the device position [m], (3,).
            now: the tick's time [s].
            stiffness_n_per_m: the coupling k the loop renders [N/m].

        Returns:
            ``(proxy [m] (3,), free)``: free when there is no contact and no blend left
            (the loop then renders no spring).
        """
        k = float(stiffness_n_per_m)
        sequence = float(slots[ProxySlot.SEQUENCE])
        if sequence != self.sequence and not self._newer(sequence):
            if sequence != self._ignored:
                self._ignored = sequence
                self.older_ignored += 1
        elif sequence != self.sequence:
            before = self._model_proxy(position, k, commit=False) + self._blend(now)
            self._take(slots)
            self.offset[:] = before - self._model_proxy(position, k, commit=False)
            self._offset_size = float(np.abs(self.offset).max())
            self.switch_time = now
            self.switches += 1
        weight = self._weight(now)
        proxy = self._proxy
        np.multiply(self.offset, weight, out=proxy)
        proxy += self._model_proxy(position, k, commit=True)
        free = not self.touching and weight * self._offset_size <= 1e-9
        return proxy, free

    def _newer(self, sequence: float) -> bool:
        """Whether a reply numbered ``sequence`` supersedes the model rendered."""
        current = self.sequence
        return not (sequence < current) or current - sequence > REORDER_WINDOW

    def _weight(self, now: float) -> float:
        """The share of the switch offset left at ``now``: 0 before any switch."""
        age = now - self.switch_time
        if not age < math.inf:
            return 0.0
        return math.exp(-max(age, 0.0) / self.blend_time_s)

    def _blend(self, now: float) -> np.ndarray:
        """The blend offset left at ``now`` [m] (3,)."""
        return self.offset * self._weight(now)
