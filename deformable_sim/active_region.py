"""Integrate only the region whose motion matters.

:class:`ActiveRegionSemiImplicitEuler` and :class:`ActiveRegionImplicitEuler`
answer their integrator's active-set hook
(:meth:`~deformable_sim.integrators.Integrator._active_set`) so that a step
visits only the *active* nodes and the springs touching them.
The active set is: nodes with an external force, an attachment spring or a point
contact (its triangle's three nodes),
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
"""
from __future__ import annotations

from dataclasses import dataclass
import math

import numba as nb
import numpy as np

from deformable_haptics_common.validation import check_int, check_real

from .integrators import (ActiveSet, CompiledImplicitEuler, ImplicitEuler, IntegratorKind,
                          SemiImplicitEuler)
from .kernels import Inputs, SpringArrays
from .model import Model

__all__ = ['RegionPolicy', 'ActiveRegionSemiImplicitEuler', 'ActiveRegionImplicitEuler',
           'ActiveRegionCompiledImplicitEuler', 'node_adjacency']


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
            check_real(name, getattr(self, name), lo=0.0, lo_open=True)
        for name, low in (('rings', 0), ('linger_steps', 0), ('update_every', 1)):
            check_int(name, getattr(self, name), lo=low)


@nb.njit(cache=True, nogil=True)
def _seed(rows, mark, frontier, nf):
    """Mark the unmarked nodes of ``rows`` as seeds; returns the new frontier length."""
    for a in range(rows.shape[0]):
        i = rows[a]
        if mark[i] == 0:
            mark[i] = 1
            frontier[nf] = i
            nf += 1
    return nf


@nb.njit(cache=True, nogil=True)
def _update_region(q, qd, q_start, fixed, inputs, adj_ptr, adj, thresholds, rings, linger,
                   last_seen, step, mark, frontier, nxt, full, nodes, region, vecs):
    """Recompute the active set in preallocated buffers; returns (node_count, spring_count).

    inputs: the step's Inputs (plain tuple): its forced rows, attached nodes and point
    contacts' triangle nodes are seeds; thresholds: (relative, speed [m/s],
    displacement [m]); last_seen[i]: last step node i qualified (seed or within rings
    of one); mark: scratch (N,) int8; full, region: SpringArrays (plain tuples) of all
    springs and of the region's (written here). vecs: (N, 3) work vectors whose rows of
    inactive nodes are zeroed (the solvers require it); qd's rows are zeroed too.
    """
    inputs = Inputs(*inputs)
    full = SpringArrays(*full)
    region = SpringArrays(*region)
    relative, speed, disp = thresholds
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
    if inputs.force_all:
        for i in range(n):
            if mark[i] == 0:
                mark[i] = 1
                frontier[nf] = i
                nf += 1
    nf = _seed(inputs.force_rows, mark, frontier, nf)
    nf = _seed(inputs.attach_nodes, mark, frontier, nf)
    for c in range(inputs.contact_nodes.shape[0]):
        nf = _seed(inputs.contact_nodes[c], mark, frontier, nf)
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
            qd[i, 0] = 0.0
            qd[i, 1] = 0.0
            qd[i, 2] = 0.0
            for v in vecs:
                v[i, 0] = 0.0
                v[i, 1] = 0.0
                v[i, 2] = 0.0
    sc = 0
    for s in range(full.si.shape[0]):
        if mark[full.si[s]] or mark[full.sj[s]]:
            region.si[sc] = full.si[s]
            region.sj[sc] = full.sj[s]
            region.rest_length[sc] = full.rest_length[s]
            region.stiffness[sc] = full.stiffness[s]
            sc += 1
    return count, sc


class _RegionMixin:
    """Answers the integrator's active-set hook with the active region (module docstring).

    Attributes:
        policy: the RegionPolicy.
        region: the ActiveSet of the last step.
        active_node_count, active_spring_count: its sizes.
    """

    def _set_policy(self, policy: RegionPolicy | None) -> None:
        if policy is not None and not isinstance(policy, RegionPolicy):
            raise TypeError(f'policy must be a RegionPolicy, got {type(policy).__name__}')
        self.policy = policy or RegionPolicy()

    def _init_region(self, policy: RegionPolicy | None) -> None:
        self._set_policy(policy)
        n = self.model.particle_count
        full = self.springs
        self._region_springs = SpringArrays(*(a.copy() for a in full))
        self.region = ActiveSet(np.zeros(n, dtype=full.si.dtype), 0,
                                tuple(self._region_springs), 0)
        self._adj_ptr, self._adj = node_adjacency(n, self.model.spring_indices)
        self._last_seen = np.full(n, -(2 ** 40), dtype=np.int64)
        self._mark = np.zeros(n, dtype=np.int8)
        self._frontier = np.zeros(n, dtype=np.int64)
        self._nxt = np.zeros(n, dtype=np.int64)
        self._q_start = None
        self._region_step = 0
        self._forced_key = None

    @property
    def active_node_count(self) -> int:
        """Nodes integrated by the last step."""
        return self.region.node_count

    @property
    def active_spring_count(self) -> int:
        """Springs evaluated by the last step."""
        return self.region.spring_count

    def reset_region(self) -> None:
        """Take the current state as the region's reference (call after settling)."""
        self._q_start = None

    def _active_set(self, state, inputs) -> ActiveSet:
        force_rows, force_all, attach_nodes = inputs[1], inputs[2], inputs[3]
        contact_nodes = inputs[6]
        force_update = self._q_start is None
        if force_update:
            self._q_start = state.particle_q.copy()
            self._region_step = 0
        key = (force_all, force_rows.shape[0], attach_nodes.shape[0],
               int(force_rows[0]) if force_rows.shape[0] else -1,
               int(attach_nodes[0]) if attach_nodes.shape[0] else -1,
               contact_nodes.shape[0],
               int(contact_nodes[0, 0]) if contact_nodes.shape[0] else -1)
        if key != self._forced_key:
            self._forced_key = key
            force_update = True
        if force_update or self._region_step % self.policy.update_every == 0:
            p = self.policy
            region = self.region
            region.node_count, region.spring_count = _update_region(
                state.particle_q, state.particle_qd, self._q_start, self.model.particle_fixed,
                inputs, self._adj_ptr, self._adj, (p.relative, p.speed_m_s, p.displacement_m),
                p.rings, p.linger_steps, self._last_seen, self._region_step, self._mark,
                self._frontier, self._nxt, self.full_set.springs, region.nodes,
                region.springs, self.row_vectors())
        self._region_step += 1
        return self.region


class ActiveRegionSemiImplicitEuler(_RegionMixin, SemiImplicitEuler):
    """SemiImplicitEuler on the active region only (see the module docstring).

    Args:
        model: the body.
        policy: what makes a node active.
        substeps, safety, max_substeps: as :class:`SemiImplicitEuler` (the stable step
            is the whole model's, so it is the same as full integration).
    """

    kind = IntegratorKind.ACTIVE_REGION_SEMI_IMPLICIT_EULER
    point_contacts = False

    def __init__(self, model: Model, *, policy: RegionPolicy | None = None, substeps='auto',
                 safety: float = 0.9, max_substeps: int | None = SemiImplicitEuler.MAX_SUBSTEPS):
        SemiImplicitEuler.__init__(self, model, substeps=substeps, safety=safety,
                                   max_substeps=max_substeps)
        self._init_region(policy)

    def options(self) -> dict:
        return dict(SemiImplicitEuler.options(self), policy=self.policy)

    def _configure(self, *, policy=None, **options) -> None:
        SemiImplicitEuler._configure(self, **options)
        if policy is not None:
            self._set_policy(policy)


class ActiveRegionImplicitEuler(_RegionMixin, ImplicitEuler):
    """ImplicitEuler on the active region only (see the module docstring).

    Args:
        model: the body.
        policy: what makes a node active.
        newton_iterations, cg_tolerance, cg_max_iterations: as :class:`ImplicitEuler`.
    """

    kind = IntegratorKind.ACTIVE_REGION_IMPLICIT_EULER
    point_contacts = False

    def __init__(self, model: Model, *, policy: RegionPolicy | None = None,
                 newton_iterations: int = 1, cg_tolerance: float = 1e-6,
                 cg_max_iterations: int = 200):
        ImplicitEuler.__init__(self, model, newton_iterations=newton_iterations,
                               cg_tolerance=cg_tolerance, cg_max_iterations=cg_max_iterations)
        self._init_region(policy)

    def options(self) -> dict:
        return dict(ImplicitEuler.options(self), policy=self.policy)

    def _configure(self, *, policy=None, **options) -> None:
        ImplicitEuler._configure(self, **options)
        if policy is not None:
            self._set_policy(policy)


class ActiveRegionCompiledImplicitEuler(_RegionMixin, CompiledImplicitEuler):
    """CompiledImplicitEuler on the active region only (see the module docstring): the same
    compiled backward-Euler step over the region's nodes and the springs touching them,
    point contacts included (their nodes are seeds, so a tool's contact is always
    integrated).

    The step runs in the model's node numbering with block-Jacobi PCG (the full-set
    integrator's RCM numbering, node pairs and coarse groups are for whole-body steps).
    The volume term is global: its pressure is evaluated over every triangle, but frozen
    nodes do not move with it, so a press's small whole-body bulge is what the region
    leaves out. The region grows by ``rings`` rings a step while its edge still moves, so a
    sustained press spreads over a soft body within a fraction of a second and then costs
    what the whole body costs; the gain is for a touch that is brief or local (a stiff
    interior), or a large mesh. Measured 2026-12-17 (``python -m benchmarks real_meshes
    --mesh liver-smooth --mesh armadillo --mesh icosphere-40962 --scheme C``, its settled
    press: tissue, at rest under gravity, then 0.5 N spread over the 10 nodes nearest the
    top; error against the converged whole-body step, RMS over all nodes of the peak
    displacement; step min / median; AMD EPYC, 2 cores, load below 1): the 40,962-node
    icosphere at dt 10 ms (20 steps) 4.2 / 12.1 ms, 3.5 % off, at most 6,150 nodes active,
    against the whole body's 156 / 174 ms, 4.7 % off, at the default budget; at 2 x 8 PCG
    iterations with ``warm_start='velocity_change'`` 2.6 / 4.4 ms, 7.4 % off (the region's
    smaller system converges in fewer iterations). The 12,602-node armadillo at 1/300 s
    (60 steps): at most 12,083 nodes active, 1.3 / 29.2 ms against 23.7 / 37.3 ms, both
    0.37 % off. The 2,194-node liver at 1 ms: every node active within the 150 steps, no
    gain. A stiff interior keeps a press local (``python -m benchmarks skip``, 10,242-node
    icosphere, E_inner 100 kPa, E_surface 20 Pa, 0.05 N, dt 1 ms, 100 steps): 1.11 ms a
    step against the whole body's 5.80 ms, 1,323 nodes active on average, 1.2e-8 of the
    peak displacement apart (RMS).

    Args:
        model: the body.
        policy: what makes a node active.
        newton_iterations, cg_tolerance, cg_max_iterations, step_relative, warm_start: as
            :class:`~deformable_sim.integrators.CompiledImplicitEuler`.
    """

    kind = IntegratorKind.ACTIVE_REGION_COMPILED_IMPLICIT_EULER
    point_contacts = True

    def __init__(self, model: Model, *, policy: RegionPolicy | None = None,
                 newton_iterations: int = 2, cg_tolerance: float = 1e-3,
                 cg_max_iterations: int = 50, step_relative: bool = True,
                 warm_start: str = 'correction'):
        CompiledImplicitEuler.__init__(self, model, newton_iterations=newton_iterations,
                                       cg_tolerance=cg_tolerance,
                                       cg_max_iterations=cg_max_iterations,
                                       step_relative=step_relative, warm_start=warm_start,
                                       node_order='model', coarse_groups=0, pair_threshold=0.0)
        self._init_region(policy)

    #: CompiledImplicitEuler's options that a region step does not use (__init__ fixes them).
    WHOLE_BODY_OPTIONS = ('node_order', 'coarse_groups', 'pair_threshold')

    def options(self) -> dict:
        return {**{k: v for k, v in CompiledImplicitEuler.options(self).items()
                   if k not in self.WHOLE_BODY_OPTIONS}, 'policy': self.policy}

    def _configure(self, *, policy=None, **options) -> None:
        CompiledImplicitEuler._configure(self, **options)
        if policy is not None:
            self._set_policy(policy)
