"""Integrate only the region whose motion matters; ordering helpers for locality.

:class:`ActiveRegion` wraps the compiled kernels of an integrator
(:class:`ActiveRegionSemiImplicitEuler`, :class:`ActiveRegionImplicitEuler`)
so that a step visits only the *active* nodes and the springs touching them.
The active set is: nodes with an external force or an attachment spring,
nodes moving faster than ``max(speed_m_s, relative * max speed)`` or displaced
more than ``max(displacement_m, relative * max displacement)`` from where
they were when the region started, all grown by ``rings`` rings of mesh
neighbours; a node stays active for
``linger_steps`` steps after it last qualified. Nodes outside are frozen
(they do not move; their velocity is zeroed when they leave). The set is
recomputed every ``update_every`` steps and whenever the forced nodes change.

The scene should start from equilibrium (at rest, or settled under gravity):
frozen nodes are then exactly where full integration would keep them until
the disturbance reaches them, and the error against full integration is
bounded by what the thresholds let through (the skip benchmark measures it).

:func:`locality_permutation` returns a node order (reverse Cuthill-McKee on
the spring graph) that keeps neighbours close in memory; applying it when a
model is built speeds up the spring loops on large meshes.
"""
from __future__ import annotations

from dataclasses import dataclass
import math
import numbers

import numba as nb
import numpy as np

from .integrators import ImplicitEuler, SemiImplicitEuler
from .model import Control, Model

__all__ = ['RegionPolicy', 'ActiveRegionSemiImplicitEuler', 'ActiveRegionImplicitEuler',
           'locality_permutation', 'node_adjacency']


def locality_permutation(particle_count: int, spring_indices: np.ndarray) -> np.ndarray:
    """Reverse Cuthill-McKee node order of the spring graph, (N,) int64.

    ``perm[k]`` is the old index of new node k: new vertices = old_vertices[perm],
    new faces = inverse[old_faces] with inverse[perm] = arange(N).
    """
    import scipy.sparse as sps
    from scipy.sparse.csgraph import reverse_cuthill_mckee
    sp = np.asarray(spring_indices, dtype=np.int64)
    a = sps.coo_matrix((np.ones(sp.shape[0]), (sp[:, 0], sp[:, 1])),
                       shape=(particle_count, particle_count)).tocsr()
    return np.asarray(reverse_cuthill_mckee((a + a.T).tocsr(), symmetric_mode=True),
                      dtype=np.int64)


def node_adjacency(particle_count: int, spring_indices: np.ndarray):
    """CSR node adjacency of the spring graph: (ptr (N+1,), neighbours (2S,)) int64."""
    sp = np.asarray(spring_indices, dtype=np.int64)
    rows = np.concatenate([sp[:, 0], sp[:, 1]])
    cols = np.concatenate([sp[:, 1], sp[:, 0]])
    order = np.argsort(rows, kind='stable')
    ptr = np.zeros(particle_count + 1, dtype=np.int64)
    np.add.at(ptr, rows + 1, 1)
    return np.cumsum(ptr), np.ascontiguousarray(cols[order])


@dataclass(frozen=True)
class RegionPolicy:
    """What makes a node active (see the module docstring).

    Attributes:
        relative: seeds move or are displaced by more than this fraction of the
            largest speed / displacement.
        speed_m_s: absolute floor of the speed threshold [m/s].
        displacement_m: absolute floor of the displacement threshold [m].
        rings: rings of neighbours added around the seeds.
        linger_steps: steps a node stays active after it last qualified.
        update_every: steps between recomputations of the active set.
    """

    relative: float = 1e-3
    speed_m_s: float = 1e-7
    displacement_m: float = 1e-9
    rings: int = 2
    linger_steps: int = 50
    update_every: int = 1

    def __post_init__(self):
        for name in ('relative', 'speed_m_s', 'displacement_m'):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, numbers.Real) or not (
                    v > 0 and math.isfinite(v)):
                raise ValueError(f'{name} must be a finite positive number, got {v!r}')
        for name, low in (('rings', 0), ('linger_steps', 0), ('update_every', 1)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, numbers.Integral) or v < low:
                raise ValueError(f'{name} must be an integer >= {low}, got {v!r}')


@nb.njit(cache=True, nogil=True)
def _update_region(q, qd, q_start, fixed, ext_active, ext_all, att_nodes, adj_ptr, adj,
                   relative, speed, disp, rings, linger, last_seen, step, mark, frontier, nxt,
                   si_all, sj_all, rest_all, ks_all,
                   nodes, si, sj, rest, ks, qd_out, vecs):
    """Recompute the active set in preallocated buffers; returns (node_count, spring_count).

    last_seen[i]: last step node i qualified (seed or within rings of one).
    mark: scratch (N,) int8. vecs: (V, N, 3) work vectors whose rows of inactive nodes
    are zeroed (the solvers require it).
    """
    n = q.shape[0]
    vmax2 = 0.0
    umax2 = 0.0
    for i in range(n):
        v2 = qd[i, 0] * qd[i, 0] + qd[i, 1] * qd[i, 1] + qd[i, 2] * qd[i, 2]
        dx = q[i, 0] - q_start[i, 0]
        dy = q[i, 1] - q_start[i, 1]
        dz = q[i, 2] - q_start[i, 2]
        u2 = dx * dx + dy * dy + dz * dz
        if v2 > vmax2:
            vmax2 = v2
        if u2 > umax2:
            umax2 = u2
    speed2 = max(speed * speed, relative * relative * vmax2)
    disp2 = max(disp * disp, relative * relative * umax2)
    nf = 0
    for i in range(n):
        mark[i] = 0
        v2 = qd[i, 0] * qd[i, 0] + qd[i, 1] * qd[i, 1] + qd[i, 2] * qd[i, 2]
        dx = q[i, 0] - q_start[i, 0]
        dy = q[i, 1] - q_start[i, 1]
        dz = q[i, 2] - q_start[i, 2]
        if v2 > speed2 or dx * dx + dy * dy + dz * dz > disp2 or not math.isfinite(v2):
            mark[i] = 1
            frontier[nf] = i
            nf += 1
    if ext_all:
        for i in range(n):
            if mark[i] == 0:
                mark[i] = 1
                frontier[nf] = i
                nf += 1
    for a in range(ext_active.shape[0]):
        i = ext_active[a]
        if mark[i] == 0:
            mark[i] = 1
            frontier[nf] = i
            nf += 1
    for a in range(att_nodes.shape[0]):
        i = att_nodes[a]
        if mark[i] == 0:
            mark[i] = 1
            frontier[nf] = i
            nf += 1
    for _ in range(rings):
        nn = 0
        for t in range(nf):
            i = frontier[t]
            for p in range(adj_ptr[i], adj_ptr[i + 1]):
                j = adj[p]
                if mark[j] == 0:
                    mark[j] = 1
                    nxt[nn] = j
                    nn += 1
        for t in range(nn):
            frontier[t] = nxt[t]
        nf = nn
    count = 0
    for i in range(n):
        if mark[i]:
            last_seen[i] = step
        active = (step - last_seen[i] <= linger) and not fixed[i]
        mark[i] = 1 if active else 0
        if active:
            nodes[count] = i
            count += 1
        else:
            qd_out[i, 0] = 0.0
            qd_out[i, 1] = 0.0
            qd_out[i, 2] = 0.0
            for v in range(vecs.shape[0]):
                vecs[v, i, 0] = 0.0
                vecs[v, i, 1] = 0.0
                vecs[v, i, 2] = 0.0
    sc = 0
    for s in range(si_all.shape[0]):
        if mark[si_all[s]] or mark[sj_all[s]]:
            si[sc] = si_all[s]
            sj[sc] = sj_all[s]
            rest[sc] = rest_all[s]
            ks[sc] = ks_all[s]
            sc += 1
    return count, sc


class _RegionMixin:
    """Replaces the integrator's node list and spring arrays by the active region's."""

    def _init_region(self, policy: RegionPolicy | None):
        if policy is not None and not isinstance(policy, RegionPolicy):
            raise TypeError(f'policy must be a RegionPolicy, got {type(policy).__name__}')
        self.policy = policy or RegionPolicy()
        self.active_node_count = 0
        self.active_spring_count = 0

    def _prepare(self, model: Model) -> None:
        super()._prepare(model)
        n = model.particle_count
        self._full = (self._si, self._sj, self._rest, self._ks)
        self._si = self._si.copy()
        self._sj = self._sj.copy()
        self._rest = self._rest.copy()
        self._ks = self._ks.copy()
        self._nodes = np.zeros(n, dtype=self._nodes.dtype)
        self._adj_ptr, self._adj = node_adjacency(n, model.spring_indices)
        self._last_seen = np.full(n, -(2 ** 40), dtype=np.int64)
        self._mark = np.zeros(n, dtype=np.int8)
        self._frontier = np.zeros(n, dtype=np.int64)
        self._nxt = np.zeros(n, dtype=np.int64)
        self._q_start = None
        self._region_step = 0
        self._forced_key = None
        # Rebind the force buffer and the solver's work vectors to views of one array so
        # the region update can zero the rows of inactive nodes in one compiled call.
        vecs = getattr(self, '_vecs', None) or []
        self._region_vecs = np.zeros((len(vecs) + 1, n, 3))
        self._vecs = [self._region_vecs[k] for k in range(len(vecs))]
        self._f = self._region_vecs[len(vecs)]

    def reset_region(self) -> None:
        """Take the current state as the region's reference (call after settling)."""
        self._q_start = None

    def _refresh(self, model: Model, state, control: Control | None) -> None:
        ext_f, ext_idx, ext_all = self._external(model, control)
        att_nodes, _, _ = self._attachments(control)
        if self._q_start is None:
            self._q_start = state.particle_q.copy()
            self._region_step = 0
            force_update = True
        else:
            force_update = False
        key = (ext_all, ext_idx.shape[0], att_nodes.shape[0],
               int(ext_idx[0]) if ext_idx.shape[0] else -1,
               int(att_nodes[0]) if att_nodes.shape[0] else -1)
        if key != self._forced_key:
            self._forced_key = key
            force_update = True
        if force_update or self._region_step % self.policy.update_every == 0:
            p = self.policy
            si_all, sj_all, rest_all, ks_all = self._full
            self._node_count, self._spring_count = _update_region(
                state.particle_q, state.particle_qd, self._q_start, model.particle_fixed,
                ext_idx, ext_all, att_nodes, self._adj_ptr, self._adj, p.relative, p.speed_m_s,
                p.displacement_m, p.rings, p.linger_steps, self._last_seen, self._region_step,
                self._mark, self._frontier, self._nxt, si_all, sj_all, rest_all, ks_all,
                self._nodes, self._si, self._sj, self._rest, self._ks, state.particle_qd,
                self._region_vecs)
            self.active_node_count = int(self._node_count)
            self.active_spring_count = int(self._spring_count)
        self._region_step += 1

    def step(self, model, state_in, state_out, dt, control=None):
        self._bind(model)
        self._copy_in(state_in, state_out)
        state_out.time = state_in.time
        state_out.step_count = state_in.step_count
        self._refresh(model, state_out, control)
        return super().step(model, state_out, state_out, dt, control)


class ActiveRegionSemiImplicitEuler(_RegionMixin, SemiImplicitEuler):
    """SemiImplicitEuler on the active region only (see the module docstring).

    Args:
        policy: what makes a node active.
        substeps, safety: as :class:`SemiImplicitEuler` (the stable step is the
            whole model's, so it is the same as full integration).
    """

    name = 'active_region_semi_implicit_euler'

    def __init__(self, *, policy: RegionPolicy | None = None, substeps='auto',
                 safety: float = 0.9):
        SemiImplicitEuler.__init__(self, substeps=substeps, safety=safety)
        self._init_region(policy)


class ActiveRegionImplicitEuler(_RegionMixin, ImplicitEuler):
    """ImplicitEuler on the active region only (see the module docstring).

    Args:
        policy: what makes a node active.
        newton_iterations, cg_tolerance, cg_max_iterations: as :class:`ImplicitEuler`.
    """

    name = 'active_region_implicit_euler'

    def __init__(self, *, policy: RegionPolicy | None = None, newton_iterations: int = 1,
                 cg_tolerance: float = 1e-6, cg_max_iterations: int = 200):
        ImplicitEuler.__init__(self, newton_iterations=newton_iterations,
                               cg_tolerance=cg_tolerance, cg_max_iterations=cg_max_iterations)
        self._init_region(policy)
