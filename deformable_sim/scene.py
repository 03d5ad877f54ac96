"""The scene the simulator node steps: one body, one tool, one device, no ROS.

A :class:`Scene` owns the model, the :class:`~deformable_sim.simulation.Simulation`
stepping it, the tool contact (a god-object proxy, :mod:`deformable_sim.contact`),
the optional floating anchors and the device-to-scene transform. Each haptic step
is one call::

    reply = scene.step(tool_position_device, user_force_device, dt)

with the latest inputs in the device frame (``None`` where there is no fresh
one). In :attr:`Interaction.CONTACT` the tool position drives the proxy and the
reply is the proxy and the coupling force k (proxy - tool), both in the device
frame; in :attr:`Interaction.FORCE` the user's force pushes the node nearest the
tool and the reply is that node and the reaction. :meth:`Scene.refine` rebuilds
simulation, tool and anchors on a refined mesh keeping the state, within the
scene's :class:`RefineLimits`; :meth:`Scene.reset` puts the body back at rest;
:meth:`Scene.configure` and :meth:`Scene.set_coupling_stiffness` are the live settings.

Work per step is bounded whatever the settings: the explicit integrator's substeps
by its ``max_substeps`` (:meth:`Scene.check_step_work` refuses a step size and
material that would need more; a contact that needs more at run time is stepped by
backward Euler, see :mod:`deformable_sim.simulation`), the implicit one's by its
Newton and CG iteration caps.

:func:`~deformable_sim.body.build_body` builds the body from a
:class:`~deformable_sim.body.BodySpec` (a mesh file or one of the generated shapes); the
scene re-exports both with :class:`~deformable_sim.body.Shape`.
"""
from __future__ import annotations

import collections
import dataclasses
from dataclasses import dataclass, field
import enum
import time
from typing import Optional

import numpy as np

from deformable_haptics_common.validation import check_choice, check_int, check_real

from .anchors import FloatingAnchors
from .body import BodySpec, Shape, build_body
from .contact import ToolContact
from .contact_model import (ContactModel, LocalStiffness, build_contact_model,
                            contact_model_to_device)
from .friction import CoulombFriction
from .integrators import SemiImplicitEuler, StepStats, explicit_substeps, make_integrator
from .model import Material, Model, build_model
from .refine import refine_model
from .simulation import Simulation, SimulationDiverged
from .transform import DeviceToScene

__all__ = ['Interaction', 'Shape', 'BodySpec', 'build_body', 'StepReply', 'SceneCounters',
           'Refinement', 'RefineLimits', 'StepWorkExceeded', 'Scene']

STEP_WINDOW = 10_000
"""Steps the rolling step statistics keep (33 s at 300 Hz): they follow the latest steps."""


class StepWorkExceeded(ValueError):
    """An explicit step of ``dt`` would need more substeps than the integrator's cap.

    Attributes:
        needed: substeps the stability bound asks for; cap: the integrator's max_substeps.
        dt: the step [s]; stable_dt: the stable explicit substep [s].
        min_rate_hz: the lowest step rate [Hz] (dt = 1 / rate) the cap allows.
    """

    def __init__(self, needed: int, cap: int, dt: float, stable_dt: float, safety: float):
        self.needed, self.cap, self.dt, self.stable_dt = needed, cap, dt, stable_dt
        self.min_rate_hz = 1.001 / (cap * safety * stable_dt)    # a margin for round-off
        super().__init__(f'semi-implicit Euler would need {needed} substeps per step of '
                         f'{dt:g} s (stable substep {stable_dt:.3g} s), above max_substeps = '
                         f'{cap}; a step rate of at least {self.min_rate_hz:.4g} Hz keeps '
                         'within it')


@dataclass(frozen=True)
class RefineLimits:
    """What :meth:`Scene.refine` refuses.

    Attributes:
        max_nodes: a refinement that would leave more nodes than this is refused.
        min_interval_s: a refinement sooner than this after the previous attempt is
            refused [s] (0: none).
    """

    max_nodes: int = 2562
    min_interval_s: float = 1.0

    def __post_init__(self):
        check_int('max_nodes', self.max_nodes, lo=1)
        check_real('min_interval_s', self.min_interval_s, lo=0.0)


class Interaction(enum.Enum):
    """What the device does to the body."""

    CONTACT = 'contact'
    """The device pose drives a sphere tool; the reply is the proxy and the coupling force."""
    FORCE = 'force'
    """The user's force pushes the node nearest the device point."""


@dataclass
class StepReply:
    """What one :meth:`Scene.step` answers.

    Attributes:
        proxy_device: the proxy (contact) or the pushed node (force) in the device
            frame [m], (3,); None when there was nothing to answer.
        force_device: the force on the tool in the device frame [N], (3,): k (proxy -
            tool) in contact mode, the reaction to the user's force in force mode;
            None with ``proxy_device``.
        in_contact: the tool touches the body (contact), or a force is applied (force).
        stats: what the integrator step did (None when the body diverged).
        problem: why an input got no answer: the body diverged and was reset, or the
            reply was not finite; empty otherwise.
        diverged: the body diverged in this step and was reset to rest.
    """

    proxy_device: Optional[np.ndarray] = None
    force_device: Optional[np.ndarray] = None
    in_contact: bool = False
    stats: Optional[StepStats] = None
    problem: str = ''
    diverged: bool = False
    contact: Optional[ContactModel] = None
    """Contact mode: the local contact model in the device frame (contact_model.py)."""

    @property
    def answered(self) -> bool:
        """Whether there is a proxy and force to send back."""
        return self.proxy_device is not None


@dataclass
class SceneCounters:
    """What a Scene has done since it was built (its step times: the latest ``window``).

    Attributes:
        steps: calls of :meth:`Scene.step`.
        replies: steps that answered an input; ``contact_replies``: of them in contact.
        peak_force_n: largest |force| of a reply, device frame [N].
        diverged_resets: steps whose body diverged and was reset.
        refinements: refinements that added nodes; ``refinements_refused``: requests
            :class:`RefineLimits` refused.
        max_abs_volume_variation_pct: largest |volume variation| sampled by
            :meth:`Scene.sample_volume` [%].
        step_time_s: wall time of the latest steps [s]; ``step_start_s``: their start
            times (``time.perf_counter``) [s]; both keep the latest :data:`STEP_WINDOW`.
    """

    steps: int = 0
    replies: int = 0
    contact_replies: int = 0
    peak_force_n: float = 0.0
    diverged_resets: int = 0
    refinements: int = 0
    refinements_refused: int = 0
    max_abs_volume_variation_pct: float = 0.0
    step_time_s: collections.deque = field(
        default_factory=lambda: collections.deque(maxlen=STEP_WINDOW))
    step_start_s: collections.deque = field(
        default_factory=lambda: collections.deque(maxlen=STEP_WINDOW))

    def recent_step_rate_hz(self) -> float:
        """Steps per second over the kept steps (0 with fewer than two) [Hz]."""
        starts = self.step_start_s
        span = starts[-1] - starts[0] if len(starts) > 1 else 0.0
        return (len(starts) - 1) / span if span > 0 else 0.0

    def step_time_ms(self) -> dict:
        """Median, 99th percentile and maximum of the kept step times [ms]."""
        times = np.asarray(self.step_time_s or [0.0]) * 1e3
        return {'step_time_ms_median': float(np.median(times)),
                'step_time_ms_p99': float(np.percentile(times, 99)),
                'step_time_ms_max': float(times.max())}


@dataclass
class Refinement:
    """What :meth:`Scene.refine` did: around ``centre`` [m] (3,), radius [m], nodes added;
    ``refused``: why :class:`RefineLimits` refused it (empty: not refused).
    """

    centre: np.ndarray
    radius_m: float
    added: int
    particle_count: int = field(default=0)
    refused: str = ''

    def __str__(self) -> str:
        if self.refused:
            return f'refinement refused: {self.refused}'
        if not self.added:
            return f'refinement within {self.radius_m} m: no triangle there, nothing added'
        return (f'refined around {np.round(self.centre, 4).tolist()} m, r={self.radius_m} m: '
                f'+{self.added} nodes, now {self.particle_count}')


class Scene:
    """One deformable body, its simulation, the tool and the device transform.

    Args:
        model: the body (see :func:`build_body`).
        integrator: integrator kind for :func:`~deformable_sim.integrators.make_integrator`.
        integrator_options: its keyword options (e.g. ``newton_iterations``, ``cg_tolerance``).
        interaction: CONTACT or FORCE (or their string values).
        floating: anchors follow the body's rigid fit (needs an implicit integrator
            and a body without fixed nodes).
        transform: device-to-scene transform; default identity.
        tool_radius_m: tool sphere radius [m].
        contact_stiffness_n_per_m: contact penalty per triangle [N/m].
        coupling_stiffness_n_per_m: device-proxy coupling [N/m], the one the haptic
            bridge renders (it announces it; see :meth:`set_coupling_stiffness`).
        refine_limits: what :meth:`refine` refuses; None: nothing (library use).

    Raises:
        ValueError: an argument the core refuses (the message names it).
    """

    def __init__(self, model: Model, *, integrator: str = 'compiled_implicit_euler',
                 integrator_options: Optional[dict] = None,
                 interaction: Interaction | str = Interaction.CONTACT, floating: bool = False,
                 transform: Optional[DeviceToScene] = None, tool_radius_m: float = 0.005,
                 contact_stiffness_n_per_m: float = 2000.0,
                 coupling_stiffness_n_per_m: float = 200.0,
                 refine_limits: Optional[RefineLimits] = None):
        self.interaction = check_choice('interaction', interaction, Interaction)
        self.integrator_options = dict(integrator_options or {})
        self.sim = Simulation(model, make_integrator(integrator, model,
                                                     **self.integrator_options))
        if floating and integrator == 'semi_implicit_euler':
            raise ValueError('floating anchors need integrator implicit_euler (the explicit '
                             'integrator would need them refitted at every substep)')
        self.anchors = FloatingAnchors(model) if floating else None
        self.transform = transform if transform is not None else DeviceToScene()
        self.tool = ToolContact(model, radius_m=tool_radius_m,
                                contact_stiffness_n_per_m=contact_stiffness_n_per_m,
                                coupling_stiffness_n_per_m=coupling_stiffness_n_per_m)
        self.last_proxy: Optional[np.ndarray] = None
        """The last proxy in the scene [m] (3,), kept after a release: where to refine."""
        self.counters = SceneCounters()
        self.refine_limits = refine_limits
        self._last_refine_s: Optional[float] = None
        self._cap_hits_told = 0
        self._stiffness: Optional[LocalStiffness] = None
        self._contact_input = None

    def __str__(self) -> str:
        m = self.model
        return (f'{m.mesh.name}: {m.particle_count} nodes, scheme {m.scheme.value}, '
                f'{self.sim.integrator.name}, interaction {self.interaction.value}')

    @property
    def model(self) -> Model:
        """The body being simulated (replaced by :meth:`refine` and material changes)."""
        return self.sim.model

    # --- the step ----------------------------------------------------------------------
    def step(self, tool_position_device, user_force_device, dt: float) -> StepReply:
        """Apply the latest inputs, advance the body by ``dt`` and answer.

        Args:
            tool_position_device: the tool centre in the device frame [m], (3,), or None
                when there is no fresh pose (the tool is released).
            user_force_device: the user's force in the device frame [N], (3,), or None
                (force mode only; needs a tool position to say where it pushes).
            dt: the step [s].
        """
        t0 = time.perf_counter()
        reply = self._answer(tool_position_device, user_force_device, dt)
        c = self.counters
        c.steps += 1
        c.step_start_s.append(t0)
        c.step_time_s.append(time.perf_counter() - t0)
        if reply.answered:
            c.replies += 1
            c.contact_replies += reply.in_contact
            c.peak_force_n = max(c.peak_force_n, float(np.linalg.norm(reply.force_device)))
        c.diverged_resets += reply.diverged
        return reply

    def _answer(self, tool_position_device, user_force_device, dt: float) -> StepReply:
        reply = self._apply_inputs(tool_position_device, user_force_device)
        if self.anchors is not None:
            self.anchors.update(self.sim.state.particle_q, self.sim.state.particle_qd, dt)
        try:
            stats = self.sim.step(dt)
        except SimulationDiverged as exc:
            self.reset()
            return StepReply(problem=f'{exc}; the body was reset to rest', diverged=True)
        if reply is None:
            return StepReply(stats=stats)
        proxy_scene, force_scene, in_contact = reply
        proxy = self.transform.point_to_device(proxy_scene)
        force = self.transform.force_to_device(force_scene)
        if not (np.all(np.isfinite(proxy)) and np.all(np.isfinite(force))):
            return StepReply(stats=stats, problem='non-finite proxy or force')
        return StepReply(proxy, force, in_contact, stats, contact=self._contact_model(dt))

    def _contact_model(self, dt: float) -> Optional[ContactModel]:
        if self._contact_input is None:
            return None
        res, device = self._contact_input
        if self._stiffness is None or self._stiffness.model is not self.model:
            self._stiffness = LocalStiffness(self.model)
        model = build_contact_model(res, device, self.sim.state.particle_q, self.sim.control,
                                    self.tool, self._stiffness, dt)
        return contact_model_to_device(model, self.transform)

    def set_friction(self, static: float, kinetic: float) -> None:
        """Coulomb friction at the proxy (mu_s >= mu_k >= 0; 0, 0: frictionless)."""
        self.tool.friction = CoulombFriction(static, kinetic) if static or kinetic else None

    def _apply_inputs(self, position_device, force_device):
        """Set the control for this step; the (proxy, force, in_contact) in the scene or None."""
        control = self.sim.control
        self._contact_input = None
        if self.interaction is Interaction.CONTACT:
            if position_device is not None:
                device = self.transform.point_to_scene(position_device)
                res = self.tool.update(device, self.sim.state.particle_q, control)
                self.last_proxy = res.proxy
                self._contact_input = (res, device)
                return res.proxy, res.force_n, res.in_contact
            if control.attach_nodes.size or self.tool.proxy is not None:
                control.clear_attachments()      # tool released: no contact query, no force
                self.tool.reset()
            return None
        if position_device is not None and force_device is not None:
            q = self.sim.state.particle_q
            device = self.transform.point_to_scene(position_device)
            node = int(np.argmin(np.sum((q - device) ** 2, axis=1)))
            force = self.transform.force_to_scene(force_device)
            control.set_force(node, force)
            return q[node].copy(), -force, True
        if not control.empty:
            control.clear()
        return None

    # --- refine and reset ----------------------------------------------------------------
    def refine(self, radius_m: float, centre=None, *, now_s: Optional[float] = None
               ) -> Refinement:
        """Refine the surface within ``radius_m`` [m] of ``centre`` [m] (3,) and step on.

        ``centre`` defaults to the last proxy, or the highest node when the tool has
        not touched yet. Old nodes keep their state bit for bit; the tool keeps its
        proxy and settings, the anchors are rebuilt on the refined body. Within
        :attr:`refine_limits`: a request sooner than ``min_interval_s`` after the
        previous one (``now_s``: ``time.monotonic()`` [s] by default), or one that would
        leave more than ``max_nodes`` nodes, changes nothing and is counted in
        ``counters.refinements_refused``; the Refinement says why.
        """
        radius_m = check_real('radius_m', radius_m, lo=0.0, lo_open=True)
        limits, now_s = self.refine_limits, time.monotonic() if now_s is None else now_s
        q = self.sim.state.particle_q
        if centre is None:
            centre = self.last_proxy if self.last_proxy is not None else \
                q[int(np.argmax(q[:, 2]))]
        centre = np.array(centre, dtype=np.float64)
        count = self.model.particle_count
        if limits is not None:
            refused = ''
            if self._last_refine_s is not None and \
                    now_s - self._last_refine_s < limits.min_interval_s:
                refused = (f'{now_s - self._last_refine_s:.3g} s after the previous request, '
                           f'sooner than refine.min_interval_s = {limits.min_interval_s:g} s')
            elif count >= limits.max_nodes:
                refused = f'{count} nodes already, refine.max_nodes = {limits.max_nodes}'
            if refused:
                return self._refused(centre, radius_m, refused)
            self._last_refine_s = now_s
        new_model, new_state, result = refine_model(self.model, self.sim.state, centre=centre,
                                                    radius=radius_m)
        if result.is_noop:
            return Refinement(centre, radius_m, 0, count)
        if limits is not None and new_model.particle_count > limits.max_nodes:
            return self._refused(centre, radius_m, (
                f'it would leave {new_model.particle_count} nodes, above refine.max_nodes = '
                f'{limits.max_nodes} (now {count}); a smaller radius adds fewer'))
        self._replace_model(new_model, new_state)
        self.counters.refinements += 1
        return Refinement(centre, radius_m, int(result.new_vertex_count),
                          new_model.particle_count)

    def _refused(self, centre, radius_m: float, reason: str) -> Refinement:
        self.counters.refinements_refused += 1
        return Refinement(centre, radius_m, 0, self.model.particle_count, refused=reason)

    def reset(self) -> None:
        """Body back at rest, inputs cleared, tool released, anchors at rest."""
        self.sim.reset()
        self.tool.reset()
        self.last_proxy = None
        if self.anchors is not None:
            self.anchors.reset()

    def _replace_model(self, model: Model, state) -> None:
        self.sim = self.sim.with_model(model, state)
        if self.anchors is not None:
            self.anchors = FloatingAnchors(model)
        proxy = self.tool.proxy
        self.tool = self._new_tool(model, self.tool.radius, self.tool.k_contact)
        self.tool.proxy = proxy

    def _new_tool(self, model, radius_m, contact_stiffness_n_per_m) -> ToolContact:
        tool = ToolContact(model, radius_m=radius_m,
                           contact_stiffness_n_per_m=contact_stiffness_n_per_m,
                           coupling_stiffness_n_per_m=self.tool.k_coupling)
        tool.friction = self.tool.friction
        return tool

    # --- live settings -------------------------------------------------------------------
    def configure(self, *, material: Optional[Material] = None,
                  tool_radius_m: Optional[float] = None,
                  contact_stiffness_n_per_m: Optional[float] = None,
                  transform: Optional[DeviceToScene] = None,
                  integrator_options: Optional[dict] = None, dt: Optional[float] = None,
                  refine_limits: Optional[RefineLimits] = None) -> None:
        """Change live settings all together, or raise before changing anything.

        Args:
            material: re-estimate the body's properties on the current rest mesh; the
                body keeps its state (positions, velocities, anchors).
            tool_radius_m, contact_stiffness_n_per_m: the tool; it keeps its proxy.
            transform: a new device-to-scene transform; the tool is released (its scene
                position jumps) and starts again from the next pose.
            integrator_options: ``newton_iterations`` (int >= 1) and ``cg_tolerance``
                (in (0, 1)) of an implicit integrator; ignored by one without them.
            dt: the step the caller will use [s]: with the new material it must keep
                within the explicit integrator's cap (:meth:`check_step_work`).
            refine_limits: new :class:`RefineLimits`.

        Raises:
            StepWorkExceeded: ``dt`` and the material need more substeps than the cap.
            ValueError, TypeError: a value the core refuses (the message names it).
        """
        new_model = None
        if material is not None:
            m = self.model
            new_model = build_model(m.mesh, scheme=m.scheme, material=material,
                                    centre=m.centre, fixed_nodes=m.particle_fixed)
            new_model.inner_anchor = m.inner_anchor.copy()
        radius = self.tool.radius if tool_radius_m is None else tool_radius_m
        k_contact = (self.tool.k_contact if contact_stiffness_n_per_m is None
                     else contact_stiffness_n_per_m)
        tool = self._new_tool(self.model if new_model is None else new_model, radius,
                              k_contact)
        options = self._checked_options(integrator_options or {})
        if dt is not None:
            self.check_step_work(dt, new_model)
        # Everything is checked: apply.
        if refine_limits is not None:
            self.refine_limits = refine_limits
        if new_model is not None:
            self._replace_model(new_model, self.sim.state.copy())
        tool.proxy = self.tool.proxy
        self.tool = tool
        if options:
            self.integrator_options.update(options)
            self.sim.set_integrator_options(**options)
        if transform is not None:
            self.transform = transform
            self.sim.control.clear_attachments()
            self.tool.reset()

    def check_step_work(self, dt: float, model: Optional[Model] = None) -> int:
        """Substeps an explicit step of ``dt`` [s] takes on ``model`` (default: the body).

        1 for an implicit integrator (its work is bounded by its iteration caps).

        Raises:
            StepWorkExceeded: more than the explicit integrator's ``max_substeps``.
        """
        integrator = self.sim.integrator
        if not isinstance(integrator, SemiImplicitEuler):
            return 1
        stable = integrator.stable_dt if model is None else model.stable_dt_explicit()
        needed = explicit_substeps(dt, stable, integrator.safety) \
            if integrator.substeps == 'auto' else int(integrator.substeps)
        if integrator.max_substeps is not None and needed > integrator.max_substeps:
            raise StepWorkExceeded(needed, integrator.max_substeps, dt, stable,
                                   integrator.safety)
        return needed

    @staticmethod
    def _checked_options(options: dict) -> dict:
        checked = {}
        for name, value in options.items():
            if name == 'newton_iterations':
                checked[name] = check_int(name, value, lo=1)
            elif name == 'cg_tolerance':
                checked[name] = check_real(name, value, lo=0.0, hi=1.0, lo_open=True,
                                           hi_open=True)
            else:
                raise ValueError(f'unknown live integrator option {name!r}')
        return checked

    def set_coupling_stiffness(self, stiffness_n_per_m: float) -> None:
        """The coupling the haptic bridge renders [N/m] (> 0), from the next step on."""
        self.tool.set_coupling_stiffness(stiffness_n_per_m)

    @property
    def coupling_stiffness_n_per_m(self) -> float:
        """The coupling stiffness the proxy solve and the reply force use [N/m]."""
        return self.tool.k_coupling

    def sample_volume(self) -> float:
        """The volume variation now [%], recorded in ``counters`` (O(F): not every step)."""
        dv = self.sim.volume_variation_pct()
        c = self.counters
        c.max_abs_volume_variation_pct = max(c.max_abs_volume_variation_pct, abs(dv))
        return dv

    def summary(self) -> dict:
        """Counters and step-time statistics (of the latest :data:`STEP_WINDOW` steps)."""
        c, h = self.counters, self.sim.health
        return {'mesh': self.model.mesh.name, 'nodes': self.model.particle_count,
                'steps': c.steps, 'recent_step_rate_hz': c.recent_step_rate_hz(),
                **c.step_time_ms(), 'feedback_published': c.replies,
                'contact_replies': c.contact_replies, 'peak_feedback_n': c.peak_force_n,
                'coupling_stiffness_n_per_m': self.tool.k_coupling,
                'recoveries': h.recoveries, 'substep_cap_hits': h.substep_cap_hits,
                'max_abs_volume_variation_pct': c.max_abs_volume_variation_pct,
                'diverged_resets': c.diverged_resets, 'refinements': c.refinements,
                'refinements_refused': c.refinements_refused}

    def take_notices(self) -> list:
        """What changed in the step's bounds since the last call (texts; [] if nothing)."""
        hits, told = self.sim.health.substep_cap_hits, self._cap_hits_told
        self._cap_hits_told = hits
        if hits <= told:
            return []
        return [f'{hits - told} explicit steps needed more than max_substeps and were taken '
                f'by backward Euler; the last: {self.sim.health.last_substep_cap}']

    def describe(self) -> dict:
        """The values the step now uses and the body's health (numbers, strings, dicts)."""
        h = self.sim.health
        out = {'nodes': self.model.particle_count,
               'volume_variation_pct': self.sim.volume_variation_pct(),
               'energy_total_j': h.energy.get('total', 0.0),
               'kinetic_energy_j': h.energy.get('kinetic', 0.0), 'integrator': h.integrator,
               'substeps': h.substeps, 'cg_iterations': h.cg_iterations,
               'substep_cap_hits': h.substep_cap_hits, 'last_substep_cap': h.last_substep_cap,
               'recoveries': h.recoveries, 'last_recovery': h.last_recovery,
               'refinements_refused': self.counters.refinements_refused,
               'material': dataclasses.asdict(self.model.material),
               'tool': {'radius_m': self.tool.radius,
                        'contact_stiffness_n_per_m': self.tool.k_contact},
               'coupling_stiffness_n_per_m': self.tool.k_coupling,
               'device_to_scene': self.transform.as_dict()}
        # The running integrator's (recovery may have switched to another one).
        for name in ('newton_iterations', 'cg_tolerance', 'max_substeps'):
            if hasattr(self.sim.integrator, name):
                out[name] = getattr(self.sim.integrator, name)
        return out
