"""A stand-in simulator for the servo tests: a flat tissue answering poses late, at 300 Hz.

The tissue's surface is the plane z = 0 (outward normal +z) on a spring of stiffness
``tissue_n_per_m``; the tool is a point. A pose x below the surface is answered with the
god-object proxy on the pressed surface, ``p_z = k x_z / (k + k_t)``, the coupling force
``k (p - x)`` and the local contact model (normal +z, K_local = k_t along z, the friction
coefficients). ``drift_n`` adds a force the local model cannot predict (the tissue
relaxing): each reply's proxy sits ``drift_n / k`` higher than the plane model says.
"""
import numpy as np

from haptic_bridge.shared import PROXY_SLOTS, pack_contact_model


class PlaneTissue:
    """Replies to poses at ``rate_hz``, each ``delay_s`` after the pose it answers."""

    def __init__(self, *, tissue_n_per_m=150.0, coupling_n_per_m=200.0, rate_hz=300.0,
                 delay_s=0.002, friction_static=0.0, friction_kinetic=0.0, drift_n=0.0):
        self.k_t = tissue_n_per_m
        self.k = coupling_n_per_m
        self.period = 1.0 / rate_hz
        self.delay = delay_s
        self.mu_s, self.mu_k = friction_static, friction_kinetic
        self.drift_n = drift_n
        self.sequence = 0
        self._next_step = None
        self._pending = []     # (arrival time, slots)

    def answer(self, x):
        """The proxy block for a pose x [m] (3,)."""
        x = np.asarray(x, float)
        self.sequence += 1
        slots = np.zeros(PROXY_SLOTS)
        if x[2] >= 0.0:
            return pack_contact_model(
                slots, in_contact=False, tool=x, proxy=x, normal=np.zeros(3),
                stiffness=np.zeros(9), coupling_n_per_m=self.k, friction_static=self.mu_s,
                friction_kinetic=self.mu_k, sticking=False, sequence=self.sequence,
                receipt_time=0.0)
        p = x.copy()
        p[2] = self.k * x[2] / (self.k + self.k_t) + self.drift_n / self.k
        return pack_contact_model(
            slots, in_contact=True, tool=x, proxy=p, normal=np.array([0.0, 0.0, 1.0]),
            stiffness=np.diag([0.0, 0.0, self.k_t]), coupling_n_per_m=self.k,
            friction_static=self.mu_s, friction_kinetic=self.mu_k, sticking=False,
            sequence=self.sequence, receipt_time=0.0)

    def tick(self, now, device_position):
        """Take the pose at ``now`` if a step is due; return the replies arriving by now."""
        if self._next_step is None:
            self._next_step = now
        if now >= self._next_step - 1e-12:
            self._next_step += self.period
            self._pending.append((now + self.delay, self.answer(device_position)))
        arrived = [s for t, s in self._pending if t <= now + 1e-12]
        self._pending = [(t, s) for t, s in self._pending if t > now + 1e-12]
        for slots in arrived:
            slots[3] = now
        return arrived
