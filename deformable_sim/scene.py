"""The scene the simulator node steps: one body, one or several tools, no ROS.

A :class:`Scene` owns the model, the :class:`~deformable_sim.simulation.Simulation`
stepping it, the tool contact (a god-object proxy, :mod:`deformable_sim.contact`),
the optional floating anchors and the device-to-scene transform. Each haptic step
is one call::

    reply = scene.step(tool_position_device, user_force_device, dt)

with the latest inputs in the device frame (``None`` where there is no fresh
one). A scene built with several ``tool_names`` (or given more by
:meth:`Scene.add_tool`) steps them all on the one body::

    replies = scene.step_tools([(left_position, None), (right_position, None)], dt)

Each :class:`SceneTool` has its own :class:`~deformable_sim.contact.ToolContact`
(radius, penalty, coupling, friction, proxy), its own attachment springs and its
own offset of the device origin in the scene; before the one integrator step the
springs of all tools are merged into the simulation's Control (a node two tools
press gets k1 + k2 towards (k1 t1 + k2 t2) / (k1 + k2): the same force and
stiffness as the two springs), so the body feels both at once, and each tool gets
its own reply (proxy, force, contact model). A tool without a fresh input is
released: only its springs go.

In :attr:`Interaction.CONTACT` the tool position drives the proxy and the reply
is the proxy and the coupling force k (proxy - tool), both in the device frame; in
:attr:`Interaction.FORCE` the user's force pushes the node nearest the tool and the
reply is that node and the reaction. With ``reply_force='body_reaction'``
(:class:`ReplyForce`) a contact reply's force is instead each tool's springs' reaction
on the body after the step, and its proxy the tool point + force / k_c.
:meth:`Scene.refine` rebuilds simulation,
tools and anchors on a refined mesh keeping the state, within the scene's
:class:`RefineLimits`; :meth:`Scene.reset` puts the body back at rest;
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
import math
import time
from typing import Optional, Sequence

import numpy as np

from deformable_haptics_common.validation import check_choice, check_int, check_real, check_vector

from .anchors import FloatingAnchors
from .body import BodySpec, Shape, build_body
from .contact import ToolContact, nearest_node
from .contact_model import (ContactModel, LocalStiffness, build_contact_model,
                            contact_model_to_device, turned_stiffness)
from .friction import CoulombFriction
from .integrators import (POINT_CONTACT_KINDS, IntegratorKind, SemiImplicitEuler, StepStats,
                          explicit_substeps, make_integrator)
from .model import Control, Material, Model, build_model
from .refine import refine_model
from .simulation import Simulation, SimulationDiverged
from .transform import DeviceToScene

__all__ = ['Interaction', 'ReplyForce', 'ContactSprings', 'Shape', 'BodySpec', 'build_body',
           'StepReply', 'SceneCounters', 'Refinement', 'RefineLimits', 'StepWorkExceeded',
           'SceneTool', 'merge_attachments', 'tool_reaction', 'Scene']

MAX_CONTACT_ITERATIONS = 32
"""Most extra passes per step :class:`Scene` ``contact_iterations`` takes."""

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


class ContactSprings(enum.Enum):
    """How a tool's contact springs pull the touched nodes (:class:`Scene` ``contact_springs``)."""

    ISOTROPIC = 'isotropic'
    """Zero-rest-length springs to targets fixed for the step (the default): across the
    normal they hold each touched node where the step began, a damper of about
    k_p b dt per node (k_p the penalty, b the barycentric weight) that grows with the
    step: the liver's press-and-hold force at 1 kHz is 16 % off the same at 4 kHz
    (``benchmarks transparency --truth-substeps``). The damper also steadies a pressed
    tip (an on-axis cone apex stays within 5 degrees, ``test_contact_tip``)."""
    NORMAL = 'normal'
    """Each spring's target moves across the contact normal by the node's predicted
    motion over the step (its start-of-step velocity across the normal times dt), so a
    node sliding steadily under a frictionless tool is not held back and the force at
    the end of the step is along the normal. What is left is the node's change of
    velocity across the normal over the step, resisted as by an added mass of
    k_p b dt^2 across the normal (undamped): an on-axis cone apex pressed at 300 Hz
    then bends 16 degrees off the axis. The integrators' springs stay isotropic; a
    normal-only spring (k n n^T in the step's matrix) would remove both artefacts."""
    PENALTY = 'penalty'
    """No springs: each contact itself (:meth:`ToolContact.update` ``point_contacts``).
    Its penalty k_p pen(x) n pushes the touched triangle's nodes (by their barycentric
    weights b) at the configuration the step solves for, so the contact is implicit in
    one step, and its stiffness in the step's matrix is the penalty's own rank-one
    k_p b b^T (x) n n^T: along the normal only (also across it while friction sticks),
    and a far vertex of the triangle is not held to the contact's full penetration.
    Friction's force across the normal is a force fixed for the step. Frictionless, a
    pressed cone apex is free to bend off the tool's axis (31 degrees at 300 Hz, against
    4 with 'isotropic', whose springs glue it). With ``reply_force='body_reaction'`` and no
    friction the contact model's plane lies across the reaction (its normal the reaction's
    direction), so the bridge's local model renders the tissue's force across the
    god-object's normal too. The contacts are one-sided
    (:class:`~deformable_sim.model.Control`) and include the surface within
    :attr:`ToolContact.contact_margin_m` of the tool, counting once the step brings it
    in; where only those count, the body-reaction reply is in contact. Without them, a
    tool leaving a surface faster per step than the contact's depth F / k_p lost the
    contact every second or third step (a slide at 300 Hz). Measured (2026-12-17,
    ``benchmarks transparency --contact-springs penalty --truth-substeps 4``, scheme
    ``static_k_b0_penalty``, one body step per step): the liver's press-and-hold 3.3 %
    RMS off the 4 kHz truth, its slide 3.2 % (6.1 % before the contacts were one-sided
    with a margin), the sphere's 4.6 % and 14.6 % (13.5 %); a cone apex pressed with
    one-Newton ``implicit_euler`` takes 30 energy recoveries (4 with two iterations).
    Needs an integrator that takes point contacts
    (:data:`~deformable_sim.integrators.POINT_CONTACT_KINDS`)."""


class ReplyForce(enum.Enum):
    """What a contact reply's force is (:class:`Scene` ``reply_force``)."""

    PROXY = 'proxy'
    """k_c (proxy - tool), the god-object proxy solved against the surface before the
    body step: a moving tool's reply carries, on top of the tissue's force, about the
    penalty times its advance in one step (a numerical damper of ~k_pen h)."""
    BODY_REACTION = 'body_reaction'
    """The tool's contact springs' reaction on the body at the end of the step
    (:func:`tool_reaction`); the proxy is the tool point + force / k_c, so the reply is
    still k_c (proxy - tool) and the contact model's proxy is that proxy. A reaction that
    pulls the tool into the body (against the god-object's push; the body rebounding
    after a sudden press) is answered with no force: a contact does not pull. With
    friction the god-object's force across the reaction (friction's hold) is added."""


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


class SceneTool:
    """One tool of a :class:`Scene`: its contact, springs, transform and counters.

    Attributes:
        name: the tool's name (unique in its scene; the node's topic namespace).
        contact: its :class:`~deformable_sim.contact.ToolContact`.
        control: its own attachment springs or point contacts (only ``attach_*`` and
            ``contact_*`` used), merged into the simulation's Control before each step.
        scene_offset_m: where this tool's device origin sits relative to the scene's
            device-to-scene transform, in the scene [m], (3,).
        transform: the scene's transform moved by ``scene_offset_m``.
        replies, contact_replies: steps that answered this tool, of them in contact.
    """

    def __init__(self, name: str, contact: ToolContact, scene_offset_m=(0.0, 0.0, 0.0)):
        self.name = str(name)
        self.contact = contact
        self.control = Control(np.zeros((contact.model.particle_count, 3)))
        self.scene_offset_m = check_vector('scene_offset_m', scene_offset_m, (3,)).copy()
        self.transform = DeviceToScene()
        self.replies = self.contact_replies = 0
        self.stiffness: Optional[LocalStiffness] = None
        self.contact_input = None      # (ContactResult, scene device point) of this step

    def place(self, transform: DeviceToScene) -> None:
        """Use the scene's ``transform`` moved by this tool's offset."""
        self.transform = transform if not np.any(self.scene_offset_m) else DeviceToScene(
            transform.translation + self.scene_offset_m, transform.rotation_xyzw,
            transform.scale, transform.force_scale)

    def release(self) -> None:
        """No input this step: its springs go, its proxy history is forgotten."""
        if (self.control.attach_nodes.size or self.control.contact_nodes.shape[0]
                or self.contact.proxy is not None):
            self.control.clear_attachments()
            self.contact.reset()


def merge_attachments(controls, out: Control) -> None:
    """Set ``out``'s attachment springs to those of all ``controls`` acting together.

    Zero-rest-length springs on one node add up to one spring of stiffness sum k_i
    towards sum k_i t_i / sum k_i (the same force and the same stiffness), so a node
    two tools press is listed once. One control with springs is shared unchanged.

    Args:
        controls: the tools' controls (their ``attach_*`` and ``contact_*``).
        out: the simulation's control; its attachments and point contacts are replaced
            (cleared if none; point contacts are listed one after another).
    """
    _merge_contacts(controls, out)
    used = [c for c in controls if c.attach_nodes.size]
    if not used:
        out.clear_springs()
        return
    # The tools' springs were checked when they were set (Control.set_attachments) and are
    # only ever replaced, never written in place: they are taken as they are, not checked
    # and copied again every step.
    if len(used) == 1:
        c = used[0]
        out.attach_nodes, out.attach_target, out.attach_stiffness = (
            c.attach_nodes, c.attach_target, c.attach_stiffness)
        return
    nodes = np.concatenate([c.attach_nodes for c in used])
    k = np.concatenate([c.attach_stiffness for c in used])
    pull = np.concatenate([c.attach_target * c.attach_stiffness[:, None] for c in used])
    uniq, inv = np.unique(nodes, return_inverse=True)
    k_node = np.bincount(inv, weights=k)
    target = np.stack([np.bincount(inv, weights=pull[:, i]) for i in range(3)], axis=1)
    keep = k_node > 0
    out.attach_nodes, out.attach_target, out.attach_stiffness = (
        uniq[keep], np.ascontiguousarray(target[keep] / k_node[keep, None]), k_node[keep])


_CONTACT_FIELDS = ('contact_nodes', 'contact_weight', 'contact_normal', 'contact_stiffness',
                   'contact_tangential_stiffness', 'contact_target', 'contact_hold',
                   'contact_active_stiffness', 'contact_active_tangential_stiffness')


def _merge_contacts(controls, out: Control) -> None:
    """Set ``out``'s point contacts to all of ``controls``' (one list; they just add up)."""
    used = [c for c in controls if c.contact_nodes.shape[0]]
    if not used:
        out.clear_contacts()
        return
    for name in _CONTACT_FIELDS:
        setattr(out, name, getattr(used[0], name) if len(used) == 1
                else np.concatenate([getattr(c, name) for c in used]))


def _return_contacts_counted(controls, out: Control) -> None:
    """Copy which of ``out``'s point contacts counted in the step (their active k_n, k_t,
    :class:`~deformable_sim.model.Control`) back to the tools' controls they were merged
    from (one control is shared, not copied: nothing to do).
    """
    used = [c for c in controls if c.contact_nodes.shape[0]]
    if len(used) < 2:
        return
    start = 0
    for c in used:
        end = start + c.contact_nodes.shape[0]
        c.contact_active_stiffness[:] = out.contact_active_stiffness[start:end]
        c.contact_active_tangential_stiffness[:] = \
            out.contact_active_tangential_stiffness[start:end]
        start = end


def tool_reaction(control: Control, q: np.ndarray) -> np.ndarray:
    """The body's reaction on a tool [N] (3,): minus the forces its attachment springs
    (``sum k_i (target_i - q_i)``) and point contacts (:meth:`Control.contact_forces`) put
    on the body at positions ``q`` [m] (N, 3) (scene frame).

    ``control`` is one tool's own (:attr:`SceneTool.control`), so only its own count.
    """
    reaction = np.zeros(3)
    nodes = control.attach_nodes
    if nodes.size:
        reaction -= (control.attach_stiffness[:, None] * (control.attach_target - q[nodes])).sum(0)
    if control.contact_nodes.shape[0]:
        reaction -= control.contact_forces(q).sum(0)
    return reaction


def _horizon(value) -> Optional[float]:
    """``contact_stiffness_horizon_s`` checked: None, math.inf or a finite time > 0 [s]."""
    if value is None:
        return None
    if isinstance(value, (int, float, np.floating)) and not isinstance(value, bool) \
            and float(value) == math.inf:
        return math.inf
    return check_real('contact_stiffness_horizon_s (None: one step, math.inf: quasi-static)',
                      value, lo=0.0, lo_open=True)


def _friction_copy(friction):
    """A fresh CoulombFriction with ``friction``'s coefficients (None: None)."""
    return None if friction is None else CoulombFriction(friction.static, friction.kinetic)


class Scene:
    """One deformable body, its simulation, the tools and the device transform.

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
        tool_names: one name per tool (all with the radius, penalty and coupling
            above; :meth:`add_tool` adds others); default one tool named ''.
        tool_offsets_m: per tool, its device origin's offset in the scene from
            ``transform`` [m], (T, 3); default none.
        reply_force: contact mode, every tool: :class:`ReplyForce` (or its value):
            'proxy' (default) the god-object's k_c (proxy - tool) solved before the body
            step; 'body_reaction' the tool's springs' reaction on the body after the step,
            with the proxy at tool + force / k_c (in the reply and its contact model).
            Force mode's reply is the reaction to the user's force either way.
        contact_stiffness_horizon_s: the time [s] over which the contact model's tissue
            stiffness K_local acts (:class:`~deformable_sim.contact_model.LocalStiffness`):
            None (default) one simulator step, the backward-Euler matrix over ``dt``
            (mass / h^2 and damping / h included: the answer to a displacement within
            one step); ``math.inf`` the quasi-static stiffness (springs only), what the
            bridge's local model needs to predict the force along a hand's path over a
            reply's age of several ms (``benchmarks transparency``: the one-step K
            over-predicts it, most at a high step rate).
        contact_iterations: extra passes per step that make the contact implicit
            (default 0: none). Each pass steps the body from the same start into a
            scratch state and re-solves every tool's proxy and springs against that
            end configuration; the real step then runs with the last springs. The
            springs are otherwise set from the start-of-step surface, which, for a
            contact inside a triangle, holds every vertex of the triangle to the
            contact's full penetration (the penalty's per-vertex linearisation, not its
            rank-one Jacobian): at a coarse step the touched patch is driven too hard.
            Measured (2026-12-16, ``benchmarks transparency``'s liver press_hold at
            300 Hz against the same at 4 kHz, RMS of the tool reaction): 27.7 % with
            0 passes, 17.0 % with 2, 12.3 % with 4, 3.9 % with 8 (1 kHz with 0: 16.4 %).
            Each pass costs one more body step (not with ``compiled_bdf2``, whose
            history a trial step would move on).
        contact_springs: how the contact springs pull the touched nodes, every tool:
            :class:`ContactSprings` (or its value): 'isotropic' (default) springs to
            targets fixed for the step, which also drag the nodes across the normal;
            'normal' targets that follow each node's predicted motion across it;
            'penalty' no springs, each contact's own penalty, implicit and along the
            normal only (needs an integrator of ``POINT_CONTACT_KINDS``).

    Raises:
        ValueError: an argument the core refuses (the message names it).
    """

    def __init__(self, model: Model, *, integrator: str = 'compiled_implicit_euler',
                 integrator_options: Optional[dict] = None,
                 interaction: Interaction | str = Interaction.CONTACT, floating: bool = False,
                 transform: Optional[DeviceToScene] = None, tool_radius_m: float = 0.005,
                 contact_stiffness_n_per_m: float = 2000.0,
                 coupling_stiffness_n_per_m: float = 200.0,
                 refine_limits: Optional[RefineLimits] = None,
                 tool_names: Sequence[str] = ('',), tool_offsets_m=None,
                 reply_force: ReplyForce | str = ReplyForce.PROXY,
                 contact_stiffness_horizon_s: Optional[float] = None,
                 contact_springs: ContactSprings | str = ContactSprings.ISOTROPIC,
                 contact_iterations: int = 0):
        self.interaction = check_choice('interaction', interaction, Interaction)
        self.reply_force = check_choice('reply_force', reply_force, ReplyForce)
        self.contact_stiffness_horizon_s = _horizon(contact_stiffness_horizon_s)
        self.contact_springs = check_choice('contact_springs', contact_springs, ContactSprings)
        self.contact_iterations = check_int('contact_iterations', contact_iterations, lo=0,
                                            hi=MAX_CONTACT_ITERATIONS)
        self._trial = None                       # scratch State of the contact passes
        self.integrator_options = dict(integrator_options or {})
        self.sim = Simulation(model, make_integrator(integrator, model,
                                                     **self.integrator_options))
        if (self.contact_springs is ContactSprings.PENALTY
                and not self.sim.integrator.point_contacts):
            raise ValueError(
                f"contact_springs 'penalty' needs an integrator that takes point contacts "
                f'({", ".join(sorted(k.value for k in POINT_CONTACT_KINDS))}), got '
                f"{self.sim.integrator.name}; or use contact_springs 'isotropic'")
        if self.contact_iterations and self.sim.integrator.kind is IntegratorKind.COMPILED_BDF2:
            raise ValueError('contact_iterations > 0 needs a one-step integrator: '
                             "compiled_bdf2's history would move on with every trial step; "
                             'use compiled_implicit_euler, or contact_iterations 0')
        if floating and integrator == 'semi_implicit_euler':
            raise ValueError('floating anchors need integrator implicit_euler (the explicit '
                             'integrator would need them refitted at every substep)')
        self.anchors = FloatingAnchors(model) if floating else None
        self.transform = transform if transform is not None else DeviceToScene()
        names = [tool_names] if isinstance(tool_names, str) else list(tool_names)
        if not names:
            raise ValueError('tool_names must name at least one tool')
        offsets = (np.zeros((len(names), 3)) if tool_offsets_m is None
                   else np.asarray(tool_offsets_m, dtype=np.float64))
        if offsets.shape != (len(names), 3) or not np.all(np.isfinite(offsets)):
            raise ValueError(f'tool_offsets_m must be {len(names)} finite 3-vectors (one per '
                             f'tool name) [m], got shape {offsets.shape}')
        self.tools: list = []
        """The :class:`SceneTool` s, in the order :meth:`step_tools` takes inputs."""
        for name, offset in zip(names, offsets):
            self.add_tool(name, radius_m=tool_radius_m,
                          contact_stiffness_n_per_m=contact_stiffness_n_per_m,
                          coupling_stiffness_n_per_m=coupling_stiffness_n_per_m,
                          scene_offset_m=offset)
        self.last_proxy: Optional[np.ndarray] = None
        """The last proxy in the scene [m] (3,), kept after a release: where to refine."""
        self.counters = SceneCounters()
        self.refine_limits = refine_limits
        self._last_refine_s: Optional[float] = None
        self._cap_hits_told = 0

    def __str__(self) -> str:
        m = self.model
        return (f'{m.mesh.name}: {m.particle_count} nodes, scheme {m.scheme.value}, '
                f'{self.sim.integrator.name}, interaction {self.interaction.value}')

    @property
    def model(self) -> Model:
        """The body being simulated (replaced by :meth:`refine` and material changes)."""
        return self.sim.model

    @property
    def tool(self) -> ToolContact:
        """The first tool's contact (the only one of a one-tool scene)."""
        return self.tools[0].contact

    @tool.setter
    def tool(self, contact: ToolContact) -> None:
        self.tools[0].contact = contact

    def add_tool(self, name: str, *, radius_m: Optional[float] = None,
                 contact_stiffness_n_per_m: Optional[float] = None,
                 coupling_stiffness_n_per_m: Optional[float] = None,
                 scene_offset_m=(0.0, 0.0, 0.0)) -> SceneTool:
        """Add a tool; unset settings are the first tool's.

        Args:
            name: unique among the scene's tools.
            radius_m, contact_stiffness_n_per_m, coupling_stiffness_n_per_m: as
                :class:`~deformable_sim.contact.ToolContact` takes them.
            scene_offset_m: its device origin's offset from the scene transform [m], (3,).

        Raises:
            ValueError: a name already used, or a setting ToolContact refuses.
        """
        if any(t.name == name for t in self.tools):
            raise ValueError(f'tool name {name!r} is used twice; each tool needs its own name')
        first = self.tools[0].contact if self.tools else None
        contact = ToolContact(
            self.model, radius_m=radius_m if radius_m is not None else first.radius,
            contact_stiffness_n_per_m=(contact_stiffness_n_per_m if contact_stiffness_n_per_m
                                       is not None else first.k_contact),
            coupling_stiffness_n_per_m=(coupling_stiffness_n_per_m
                                        if coupling_stiffness_n_per_m is not None
                                        else first.k_coupling))
        if first is not None:
            contact.friction = _friction_copy(first.friction)
        tool = SceneTool(name, contact, scene_offset_m)
        tool.place(self.transform)
        self.tools.append(tool)
        return tool

    def tool_index(self, tool) -> int:
        """The index of ``tool`` (an index or a name) in :attr:`tools`.

        Raises:
            ValueError: no such tool.
        """
        if isinstance(tool, str):
            for i, t in enumerate(self.tools):
                if t.name == tool:
                    return i
            raise ValueError(f'no tool named {tool!r}; the tools are '
                             f'{[t.name for t in self.tools]}')
        index = int(tool)
        if not 0 <= index < len(self.tools):
            raise ValueError(f'tool index {index} out of range: {len(self.tools)} tools')
        return index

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
        if len(self.tools) != 1:
            raise ValueError(f'this scene has {len(self.tools)} tools: step them with '
                             'step_tools (one input pair per tool)')
        return self.step_tools(((tool_position_device, user_force_device),), dt)[0]

    def step_tools(self, inputs, dt: float) -> list:
        """Apply every tool's latest inputs, advance the body once by ``dt``, answer each.

        Args:
            inputs: one ``(tool_position_device, user_force_device)`` pair per tool, in
                the order of :attr:`tools`, each as :meth:`step` takes it (None: no
                fresh input; a tool without a position is released).
            dt: the step [s].

        Returns:
            One :class:`StepReply` per tool (in the device frame of that tool); ``stats``,
            ``problem`` and ``diverged`` are the one step's, on each.

        Raises:
            ValueError: not one input pair per tool.
        """
        inputs = list(inputs)
        if len(inputs) != len(self.tools):
            raise ValueError(f'step_tools takes one (position, force) pair per tool: '
                             f'{len(self.tools)} tools, {len(inputs)} pairs')
        t0 = time.perf_counter()
        replies = self._answer(inputs, dt)
        c = self.counters
        c.steps += 1
        c.step_start_s.append(t0)
        c.step_time_s.append(time.perf_counter() - t0)
        for tool, reply in zip(self.tools, replies):
            if reply.answered:
                c.replies += 1
                c.contact_replies += reply.in_contact
                tool.replies += 1
                tool.contact_replies += reply.in_contact
                c.peak_force_n = max(c.peak_force_n, float(np.linalg.norm(reply.force_device)))
        c.diverged_resets += replies[0].diverged
        return replies

    def _answer(self, inputs, dt: float) -> list:
        held = self._contact_history() if self.contact_iterations else None
        answers = self._apply_inputs(inputs, dt)
        if self.anchors is not None:
            self.anchors.update(self.sim.state.particle_q, self.sim.state.particle_qd, dt)
        if held is not None and any(a is not None and a[2] for a in answers):
            answers = self._implicit_contact(inputs, answers, held, dt)
        try:
            stats = self.sim.step(dt)
        except SimulationDiverged as exc:
            self.reset()
            problem = f'{exc}; the body was reset to rest'
            return [StepReply(problem=problem, diverged=True) for _ in self.tools]
        if self.interaction is Interaction.CONTACT and len(self.tools) > 1:
            _return_contacts_counted([t.control for t in self.tools], self.sim.control)
        return [self._reply(tool, answer, stats, dt)
                for tool, answer in zip(self.tools, answers)]

    def _reply(self, tool: SceneTool, answer, stats, dt: float) -> StepReply:
        if answer is None:
            return StepReply(stats=stats)
        proxy_scene, force_scene, in_contact = answer
        reaction_proxy = None
        if (not in_contact and self.reply_force is ReplyForce.BODY_REACTION
                and self.contact_springs is ContactSprings.PENALTY
                and tool.contact_input is not None
                and np.any(tool.control.contact_active_stiffness > 0.0)):
            # The god-object found no overlap at the start, but a point contact within the
            # margin counted in the step (the surface rose into the tool as it left): the
            # body pushes on the tool, and the reply says so.
            res, device = tool.contact_input
            tool.contact_input = (dataclasses.replace(res, in_contact=True), device)
            in_contact = True
        if (in_contact and tool.contact_input is not None
                and self.reply_force is ReplyForce.BODY_REACTION):
            res, device = tool.contact_input
            force_scene = tool_reaction(tool.control, self.sim.state.particle_q)
            # (A proxy at the device, touching only through the margin: no direction to
            # check; one-sided point contacts do not pull.)
            if float(force_scene @ (res.proxy - device)) < 0.0 \
                    and float(np.linalg.norm(res.proxy - device)) > 1e-12:
                # The springs pull the tool in (the body rebounding from a sudden press):
                # a contact cannot pull, the reply is no force.
                force_scene = np.zeros(3)
            size = float(np.linalg.norm(force_scene))
            if (tool.contact.friction is not None and size > 0.0
                    and self.contact_springs is not ContactSprings.PENALTY):
                # The springs push along the contact normals only: friction's tangential
                # force is the god-object's (as in the 'proxy' reply), added across n.
                n = force_scene / size
                held = res.force_n - float(res.force_n @ n) * n
                force_scene = force_scene + held
            proxy_scene = reaction_proxy = device + force_scene / tool.contact.k_coupling
        proxy = tool.transform.point_to_device(proxy_scene)
        force = tool.transform.force_to_device(force_scene)
        if not (np.all(np.isfinite(proxy)) and np.all(np.isfinite(force))):
            return StepReply(stats=stats, problem='non-finite proxy or force')
        return StepReply(proxy, force, in_contact, stats,
                         contact=self._contact_model(tool, dt, reaction_proxy))

    def _contact_model(self, tool: SceneTool, dt: float,
                       proxy_scene: Optional[np.ndarray] = None) -> Optional[ContactModel]:
        """The tool's contact model in the device frame; ``proxy_scene`` [m] (3,), if given,
        replaces the god-object's proxy (plane, normal and stiffness stay the god-object's;
        with point contacts and no friction the normal is the reaction's direction, so the
        model renders the reply's force at the reply's device point, its part across the
        god-object's normal included: the tissue's, with no springs' drag in it).
        """
        if tool.contact_input is None:
            return None
        res, device = tool.contact_input
        if tool.stiffness is None or tool.stiffness.model is not self.model:
            tool.stiffness = LocalStiffness(self.model)
        horizon = dt if self.contact_stiffness_horizon_s is None \
            else self.contact_stiffness_horizon_s
        model = build_contact_model(res, device, self.sim.state.particle_q, tool.control,
                                    tool.contact, tool.stiffness, horizon)
        if proxy_scene is not None and model.in_contact:
            model.proxy = np.array(proxy_scene, dtype=np.float64)
            pull = model.proxy - model.tool_position
            size = float(np.linalg.norm(pull))
            if (self.contact_springs is ContactSprings.PENALTY and tool.contact.friction is None
                    and size > 0.0):
                # Along the reaction's direction: its stiffness the tissue's normal one
                # (turned_stiffness from the surface's normal around the nearest node, not
                # the god-object's, which is the reaction itself when its proxy is at the
                # device), not the membrane's that a tilt would take in.
                n = pull / size
                model.tissue_stiffness_n_per_m = turned_stiffness(
                    model.tissue_stiffness_n_per_m,
                    tool.contact.vertex_normal(self.sim.state.particle_q, res.nearest_node), n)
                model.normal = n
                model.contact_point = model.proxy - tool.contact.radius * model.normal
        return contact_model_to_device(model, tool.transform)

    def set_friction(self, static: float, kinetic: float, tool=None) -> None:
        """Coulomb friction at the proxy (mu_s >= mu_k >= 0; 0, 0: frictionless).

        ``tool``: an index or name (see :meth:`tool_index`); None: every tool.
        """
        chosen = self.tools if tool is None else [self.tools[self.tool_index(tool)]]
        for t in chosen:
            t.contact.friction = (CoulombFriction(static, kinetic) if static or kinetic
                                  else None)

    def _contact_history(self) -> Optional[list]:
        """Each tool's proxy and friction state before this step's update (contact mode)."""
        if self.interaction is not Interaction.CONTACT:
            return None
        return [(None if t.contact.proxy is None else t.contact.proxy.copy(),
                 None if t.contact.friction is None else t.contact.friction.sticking)
                for t in self.tools]

    def _implicit_contact(self, inputs, answers, held, dt: float) -> list:
        """``contact_iterations`` passes: step into a scratch state, re-solve the contact
        against its end configuration (from the proxies and friction states ``held``).
        """
        if self._trial is None or self._trial.particle_q.shape != self.sim.state.particle_q.shape:
            self._trial = self.sim.state.copy()
        trial = self._trial
        for _ in range(self.contact_iterations):
            try:
                self.sim.integrator.step(self.sim.state, trial, dt, self.sim.control)
            except (ArithmeticError, RuntimeError):
                break                   # keep the last springs; the real step reports it
            if not math.isfinite(float(trial.particle_q.sum())):
                break
            for tool, (proxy, sticking) in zip(self.tools, held):
                tool.contact.proxy = None if proxy is None else proxy.copy()
                if tool.contact.friction is not None and sticking is not None:
                    tool.contact.friction.sticking = sticking
            answers = self._apply_inputs(inputs, dt, trial.particle_q)
        return answers

    def _apply_inputs(self, inputs, dt: float, geometry: Optional[np.ndarray] = None) -> list:
        """Set the control for the step of ``dt`` [s]; per tool (proxy, force, in_contact),
        scene, or None. ``geometry``: the body positions [m] (N, 3) the contact is solved
        against (default: the current state's; a contact pass's end configuration).
        """
        control = self.sim.control
        q = self.sim.state.particle_q if geometry is None else geometry
        qd = self.sim.state.particle_qd if (self.contact_springs is ContactSprings.NORMAL
                                            and geometry is None) else None
        answers = []
        if self.interaction is Interaction.CONTACT:
            for tool, (position_device, _) in zip(self.tools, inputs):
                tool.contact_input = None
                if position_device is None:
                    tool.release()           # no contact query, no force
                    answers.append(None)
                    continue
                device = tool.transform.point_to_scene(position_device)
                res = tool.contact.update(
                    device, q, tool.control, qd, dt,
                    point_contacts=self.contact_springs is ContactSprings.PENALTY)
                self.last_proxy = res.proxy
                tool.contact_input = (res, device)
                answers.append((res.proxy, res.force_n, res.in_contact))
            merge_attachments([t.control for t in self.tools], control)
            return answers
        if not control.empty:
            control.clear()
        for tool, (position_device, force_device) in zip(self.tools, inputs):
            if position_device is None or force_device is None:
                answers.append(None)
                continue
            device = tool.transform.point_to_scene(position_device)
            node = int(nearest_node(q, device))
            force = tool.transform.force_to_scene(force_device)
            control.add_force(node, force)
            answers.append((q[node].copy(), -force, True))
        return answers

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
        for tool in self.tools:
            tool.control.clear_attachments()
            tool.contact.reset()
        self.last_proxy = None
        if self.anchors is not None:
            self.anchors.reset()

    def _replace_model(self, model: Model, state) -> None:
        self.sim = self.sim.with_model(model, state)
        if self.anchors is not None:
            self.anchors = FloatingAnchors(model)
        for tool in self.tools:
            old = tool.contact
            tool.contact = self._new_tool(model, old.radius, old.k_contact, old)
            tool.contact.proxy = old.proxy
            tool.control = Control(np.zeros((model.particle_count, 3)))

    @staticmethod
    def _new_tool(model, radius_m, contact_stiffness_n_per_m, old: ToolContact) -> ToolContact:
        tool = ToolContact(model, radius_m=radius_m,
                           contact_stiffness_n_per_m=contact_stiffness_n_per_m,
                           coupling_stiffness_n_per_m=old.k_coupling)
        tool.friction = old.friction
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
            tool_radius_m, contact_stiffness_n_per_m: every tool's; each keeps its proxy.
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
        contacts = []
        for t in self.tools:
            radius = t.contact.radius if tool_radius_m is None else tool_radius_m
            k_contact = (t.contact.k_contact if contact_stiffness_n_per_m is None
                         else contact_stiffness_n_per_m)
            contacts.append(self._new_tool(self.model if new_model is None else new_model,
                                           radius, k_contact, t.contact))
        options = self._checked_options(integrator_options or {})
        if dt is not None:
            self.check_step_work(dt, new_model)
        # Everything is checked: apply.
        if refine_limits is not None:
            self.refine_limits = refine_limits
        if new_model is not None:
            self._replace_model(new_model, self.sim.state.copy())
        for t, contact in zip(self.tools, contacts):
            contact.proxy = t.contact.proxy
            t.contact = contact
        if options:
            self.integrator_options.update(options)
            self.sim.set_integrator_options(**options)
        if transform is not None:
            self.transform = transform
            self.sim.control.clear_attachments()
            for t in self.tools:
                t.place(transform)
                t.control.clear_attachments()
                t.contact.reset()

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

    def set_coupling_stiffness(self, stiffness_n_per_m: float, tool=None) -> None:
        """The coupling the haptic bridge renders [N/m] (> 0), from the next step on.

        ``tool``: an index or name (see :meth:`tool_index`); None: every tool.
        """
        chosen = self.tools if tool is None else [self.tools[self.tool_index(tool)]]
        k = check_real('coupling_stiffness_n_per_m', stiffness_n_per_m, lo=0.0, lo_open=True)
        for t in chosen:
            t.contact.set_coupling_stiffness(k)

    @property
    def coupling_stiffness_n_per_m(self) -> float:
        """The first tool's coupling stiffness, used by its proxy solve and reply [N/m]."""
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
                'refinements_refused': c.refinements_refused,
                **({'tools': {t.name: {'replies': t.replies,
                                       'contact_replies': t.contact_replies,
                                       'coupling_stiffness_n_per_m': t.contact.k_coupling}
                              for t in self.tools}} if len(self.tools) > 1 else {})}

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
               'reply_force': self.reply_force.value,
               'contact_springs': self.contact_springs.value,
               'contact_iterations': self.contact_iterations,
               'device_to_scene': self.transform.as_dict()}
        if len(self.tools) > 1:
            out['tools'] = {t.name: {'radius_m': t.contact.radius,
                                     'coupling_stiffness_n_per_m': t.contact.k_coupling,
                                     'scene_offset_m': t.scene_offset_m.tolist()}
                            for t in self.tools}
        # The running integrator's (recovery may have switched to another one).
        for name in ('newton_iterations', 'cg_tolerance', 'max_substeps'):
            if hasattr(self.sim.integrator, name):
                out[name] = getattr(self.sim.integrator, name)
        return out
