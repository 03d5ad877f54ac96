"""The simulator node's parameters as data, and the core objects they build.

:data:`PARAMETERS` is the schema (``{name: Param}``, see
:mod:`deformable_haptics_ros.node_parameters`); ``config/simulator.yaml`` lists the
same names with the same defaults. The ``*_from`` functions turn the checked
``{name: value}`` dict into the core's objects: the body, the material, the
transform and the :class:`~deformable_sim.scene.Scene`. A live parameter
(``live=True``) is applied by the node's set callback; every other one builds
the body, the integrator or the topic contract with the bridge once, so it is
read-only: restart the node to change it.

Work per step is bounded by the parameters' ranges: the explicit integrator takes
at most ``max_substeps`` substeps, and a configuration that would need more
(``material.*``, ``rate_hz``) is refused, at start (exit 2) and by a live set, with
a message naming the parameters and the rate that would keep within the cap
(:func:`step_work_refusal`). :data:`PEER_TOPICS` and :func:`peer_warnings` are what
the node says about other publishers on its topics.

``tools.*`` sets the tools one simulator serves (:func:`tools_from`): one per name in
``tools.names``, each with its own topic set (``<name>/haptic/*``, the unnamed tool ''
the node's own ``haptic/*``), device frame and offset in the scene. The default, one
unnamed tool, is the one-tool contract exactly.
"""
from __future__ import annotations

import enum
import math

from dataclasses import dataclass

import numpy as np

from deformable_haptics_ros import contract
from deformable_haptics_ros.node_parameters import Param
from deformable_haptics_ros.tf_frames import FRAME_PARAMETERS
from deformable_sim.mesh import MeshError, Parts, Repair
from deformable_sim.model import Material, Scheme
from deformable_sim.scene import (BodySpec, ContactSprings, Interaction, RefineLimits,
                                  ReplyForce, Scene, Shape, StepWorkExceeded, build_body)
from deformable_sim.step_clock import StepTime, check_step_time
from deformable_sim.transform import DeviceToScene

__all__ = ['NodeIntegrator', 'PARAMETERS', 'LIVE_PARAMETERS', 'IGNORED_PARAMETERS',
           'declare_ignored', 'scene_changes', 'material_from', 'transform_from',
           'integrator_options_from', 'refine_limits_from', 'step_work_refusal', 'scene_from',
           'configure_scene', 'PEER_TOPICS', 'peer_topics', 'peer_warnings', 'ToolSpec',
           'tools_from']

PEER_TOPICS = (contract.TOPIC_POSE, contract.TOPIC_PROXY, contract.TOPIC_FEEDBACK)
"""Topics with one publisher each when one bridge and one simulator talk (per tool:
:func:`peer_topics`). ``count_publishers`` counts the whole graph on both backends (the
simulator's own reply publishers included), so a second bridge or a second simulator
shows as 2."""


def peer_topics(tool_names) -> tuple:
    """:data:`PEER_TOPICS` of every tool (``<name>/haptic/pose`` ...), in tool order."""
    return tuple(contract.tool_topic(name, topic) for name in tool_names
                 for topic in PEER_TOPICS)


@dataclass(frozen=True)
class ToolSpec:
    """One tool of the node: its name, the frame of its topics, its offset in the scene [m]."""

    name: str
    device_frame: str
    scene_offset_m: tuple

    def topic(self, topic: str) -> str:
        """``topic`` (a relative ``haptic/*`` name) in this tool's topic set."""
        return contract.tool_topic(self.name, topic)


def tools_from(p: dict) -> list:
    """The :class:`ToolSpec` s of the ``tools.*`` parameters.

    Raises:
        ValueError: a bad or repeated name, or a ``tools.device_frames`` or
            ``tools.scene_offsets_m`` whose length does not match ``tools.names``
            (the message names the parameter and what to write).
    """
    names = [str(n) for n in p['tools.names']]
    if not names:
        raise ValueError('parameter "tools.names" is empty: name at least one tool, or [\'\'] '
                         "for one tool on the node's own haptic/* topics")
    for name in names:
        if name and not contract.TOOL_NAME.match(name):
            raise ValueError(f'parameter "tools.names": {name!r} is not a tool name: use ROS '
                             'name tokens (a letter or _, then letters, digits or _, tokens '
                             "joined by '/'), no leading or trailing '/', or '' for the "
                             "node's own haptic/* topics")
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise ValueError(f'parameter "tools.names": {repeated} given more than once; each '
                         'tool needs its own name (its own topic set)')
    frames = [str(f) for f in p['tools.device_frames']]
    if frames == ['']:
        frames = [''] * len(names)
    if len(frames) != len(names):
        raise ValueError(f'parameter "tools.device_frames" has {len(frames)} entries for '
                         f"{len(names)} tools in tools.names: give one frame per tool ('': "
                         "device_frame), or leave it at its default ['']")
    offsets = np.asarray(p['tools.scene_offsets_m'], dtype=np.float64).reshape(-1)
    if offsets.size == 3 and not np.any(offsets):
        offsets = np.zeros(3 * len(names))
    if offsets.size != 3 * len(names) or not np.all(np.isfinite(offsets)):
        raise ValueError(f'parameter "tools.scene_offsets_m" has {offsets.size} numbers for '
                         f'{len(names)} tools in tools.names: give x, y, z [m] per tool '
                         f'({3 * len(names)} finite numbers), or three zeros for none')
    return [ToolSpec(name, frame or p['device_frame'],
                     tuple(float(x) for x in offsets[3 * i:3 * i + 3]))
            for i, (name, frame) in enumerate(zip(names, frames))]


class ContactModelStiffness(enum.Enum):
    """The tissue stiffness a reply's contact model carries (Scene
    ``contact_stiffness_horizon_s``).
    """

    ONE_STEP = 'one_step'
    """The backward-Euler matrix over one simulator step (horizon None)."""
    QUASI_STATIC = 'quasi_static'
    """The springs only (horizon math.inf)."""

    @property
    def horizon_s(self):
        """The Scene's ``contact_stiffness_horizon_s``: None or math.inf."""
        return None if self is ContactModelStiffness.ONE_STEP else math.inf


class WarmStart(enum.Enum):
    """The compiled integrators' first-solve starts (their ``warm_start``)."""

    CORRECTION = 'correction'
    VELOCITY_CHANGE = 'velocity_change'


class NodeIntegrator(enum.Enum):
    """The integrators the node offers (values: names :func:`make_integrator` takes)."""

    COMPILED_IMPLICIT_EULER = 'compiled_implicit_euler'
    COMPILED_BDF2 = 'compiled_bdf2'
    ACTIVE_REGION_COMPILED_IMPLICIT_EULER = 'active_region_compiled_implicit_euler'
    IMPLICIT_EULER = 'implicit_euler'
    SEMI_IMPLICIT_EULER = 'semi_implicit_euler'


PARAMETERS = {
    'mesh': Param('', 'mesh file (OBJ/STL/PLY/OFF); empty: the generated shape below'),
    'mesh_scale': Param(1.0, 'file units to metres', lo=1e-6, hi=1e3),
    'mesh_repair': Param('basic', 'how much loading may repair the mesh file (none: validate '
                         'only; basic: weld, drop degenerate and duplicate faces, fix the '
                         'winding; close: also fill holes, cut non-manifold edges, handle parts)',
                         choices=Repair),
    'mesh_parts': Param('largest', 'mesh_repair close with several parts: keep the largest, '
                        'merge open parts, or reject', choices=Parts),
    'shape': Param('irregular_sphere', 'generated shape when mesh is empty', choices=Shape),
    'subdivisions': Param(3, 'icosphere level of the generated shape (3: 642 nodes)',
                          lo=1, hi=7),
    'size_m': Param(0.05, 'generated shape radius / base radius [m]', lo=1e-3, hi=10.0),
    'scheme': Param('C', 'property estimation scheme', choices=Scheme),
    'material.mass_kg': Param(0.2, 'total mass M [kg]', live=True, lo=1e-6, hi=1e3),
    'material.surface_modulus_pa': Param(500.0, 'surface modulus E_surface [N/m^2]', live=True,
                                         lo=0.0, hi=1e9),
    'material.inner_modulus_pa': Param(3000.0, 'inner elasticity E_inner [N/m^2]', live=True,
                                       lo=0.0, hi=1e9),
    'material.mass_damping_per_s': Param(6.0, 'Rayleigh alpha [1/s]', live=True, lo=0.0,
                                         hi=1e4),
    'material.stiffness_damping_s': Param(0.001, 'Rayleigh beta [s]', live=True, lo=0.0,
                                          hi=1.0),
    'material.gravity': Param(False, 'apply gravity (-9.81 m/s^2 along scene z)', live=True),
    'material.bulk_modulus_pa': Param(
        0.0, "volume preservation: bulk modulus [Pa], 0 = off (the paper's model); tissue is "
        'nearly incompressible', live=True, lo=0.0, hi=1e9),
    'integrator': Param('compiled_implicit_euler', 'integrator (compiled_implicit_euler: '
                        'backward Euler in one compiled call per step, faster than '
                        'implicit_euler at equal settings: benchmarks real_meshes; '
                        'compiled_bdf2: second-order BDF2 on the same step, about half '
                        "backward Euler's error on the liver at 1 ms at the same cost, its "
                        'first step and any step after a state or rate change backward '
                        'Euler; not with tool.contact_iterations > 0; '
                        'active_region_compiled_implicit_euler: the compiled step on the '
                        'nodes that move or touch the tool, and their neighbours, only (the '
                        'rest do not move), for a local touch on a large mesh that starts at '
                        'rest: benchmarks real_meshes, skip)',
                        choices=NodeIntegrator),
    'max_substeps': Param(100, 'semi_implicit_euler: most substeps per step, a bound on its '
                          'work (a material and rate_hz that need more are refused; 642 nodes: '
                          'about 45 us a substep)', lo=1, hi=10_000),
    'newton_iterations': Param(2, 'Newton iterations per implicit step (1: linearised '
                               'backward Euler, about 1 % off the converged step on a real '
                               'mesh)', live=True, lo=1, hi=20),
    'cg_max_iterations': Param(50, 'the compiled integrators: PCG iterations per Newton '
                               'iteration at most (a bound on its work per step)', lo=1,
                               hi=10_000),
    'coarse_groups': Param(0, 'compiled_implicit_euler / compiled_bdf2: node groups of the '
                           'two-level PCG preconditioner (0: block Jacobi alone; on the '
                           '2,194-node liver at 1 kHz, 8 groups with newton_iterations 1, '
                           'cg_max_iterations 10 and warm_start velocity_change step in '
                           '0.89 ms, 0.91 % off the converged step: benchmarks real_meshes)',
                           lo=0, hi=64),
    'pair_threshold': Param(0.5, 'compiled_implicit_euler / compiled_bdf2: springs stronger '
                            "than this at rest (their axial stiffness over their nodes' "
                            'diagonals) have their two nodes solved together in the '
                            'preconditioner (0: none; on the liver at the default budget '
                            '57 -> 40 PCG iterations a step)', lo=0.0, hi=1.0),
    'warm_start': Param('correction', 'the compiled integrators: where the '
                        "first Newton solve starts (correction: the last step's last "
                        "correction; velocity_change: the last step's whole velocity "
                        'change, fewer iterations at a small budget on real meshes: '
                        'benchmarks real_meshes)', choices=WarmStart),
    'cg_tolerance': Param(1e-3, 'relative CG residual of the implicit solve (tighter buys no '
                          'accuracy: benchmarks work_precision)', live=True, lo=1e-12, hi=0.1),
    'rate_hz': Param(300.0, 'simulation steps per second (dt = 1 / rate_hz)', live=True,
                     lo=1.0, hi=5000.0),
    'step_time': Param('auto', 'how long each body step is (fixed: 1 / rate_hz; '
                       "pose_stamps: the time between the stamps of the first tool's poses "
                       'the steps answer, within [0.25, 2] / rate_hz, so the body keeps the '
                       "device's time when poses arrive with jitter: on the 300 Hz liver "
                       'slide the replies are 2.1 % RMS off a 4 kHz truth, 3.6 % with '
                       'fixed (benchmarks transparency); backward-Euler integrators only; '
                       'auto: pose_stamps with those, fixed with the others)',
                       choices=StepTime),
    'mesh_rate_hz': Param(20.0, 'mesh-state publishing rate when subscribed [Hz]', live=True,
                          lo=0.1, hi=1000.0),
    'diagnostics_rate_hz': Param(1.0, 'diagnostics rate [Hz]', live=True, lo=0.01, hi=100.0),
    'scene_frame': Param(contract.SCENE_FRAME, 'frame of the mesh topics', live=True),
    'device_frame': Param(contract.DEVICE_FRAME,
                          'frame of haptic/pose, haptic/wrench and the replies'),
    'device_to_scene.translation': Param([0.0, 0.0, 0.0], 'device origin in the scene [m]',
                                         live=True, length=3),
    'device_to_scene.rotation_xyzw': Param([0.0, 0.0, 0.0, 1.0], 'device-to-scene rotation',
                                           live=True, length=4),
    'device_to_scene.scale': Param(1.0, 'scene metres per device metre', live=True, lo=1e-4,
                                   hi=1e4),
    'device_to_scene.force_scale': Param(1.0, 'device newtons per scene newton', live=True,
                                         lo=0.0, hi=1e3),
    'floating': Param(False, 'anchors follow the body (it may move and turn as a whole); '
                      'needs implicit_euler and no fixed base'),
    'tools.names': Param(
        [''], 'the tools this simulator serves, one topic set each: <name>/haptic/pose ... '
        "<name>/haptic/contact (a bridge in namespace /<name> matches); '': the node's own "
        'haptic/* (the default: one tool); names are ROS name tokens, each used once'),
    'tools.device_frames': Param(
        [''], "frame of each tool's haptic/* topics, one per tool in tools.names; '' (or the "
        'default, one empty entry, for every tool): device_frame'),
    'tools.scene_offsets_m': Param(
        [0.0, 0.0, 0.0], "each tool's device origin in the scene relative to "
        'device_to_scene.translation, x y z per tool in tools.names order [m]; the default, '
        'three zeros: no offset for any tool'),
    'interaction': Param('contact', 'how the device acts (contact: the pose drives a tool; '
                         'force: the wrench pushes the nearest node)', choices=Interaction),
    'tool.radius_m': Param(0.005, 'tool sphere radius [m]', live=True, lo=1e-5, hi=1.0),
    'tool.contact_stiffness_n_per_m': Param(2000.0, 'contact penalty per triangle [N/m]',
                                            live=True, lo=1e-3, hi=1e7),
    'tool.solve_coupling_n_per_m': Param(
        0.0, 'the coupling k_c the simulator solves its proxy with [N/m]: 0 (the contract): '
        'the k the bridge announces on haptic/coupling; > 0: this k_c, announcements are '
        'not solved with, and haptic/contact carries it as the k_c of the reply (a stiff '
        'k_c, e.g. 5000 with tool.reply_force body_reaction, keeps the device within a '
        'fraction of a mm of the proxy: benchmarks transparency). The bridge renders it '
        'through its local model (coupling.local_model, on by default); a bridge with it '
        'off renders k (proxy - device) with its own k, k / k_c of the reply force, nearly '
        'none, and reads a proxy within coupling.free_space_tolerance_m as free space',
        lo=0.0, hi=1e6),
    'tool.reply_force': Param(
        'proxy', "what a contact reply's force is: proxy: k_c (proxy - tool) with the "
        'god-object proxy solved before the body step (a moving tool adds about the '
        "penalty x dt of damping); body_reaction: the contact springs' reaction on the body "
        'at the end of the step, the proxy at tool + force / k_c', choices=ReplyForce),
    'tool.contact_springs': Param(
        'isotropic', 'how the contact springs pull the touched nodes: isotropic: to targets '
        'fixed for the step, which also holds the nodes back across the contact normal '
        '(a drag of about penalty x dt that grows with the step); normal: the targets follow '
        "each node's predicted motion across the normal (a frictionless slide is not held "
        'back: benchmarks transparency --contact-springs); penalty: no springs, each '
        "contact's own penalty, implicit in the step and along the normal only (at 300 Hz "
        'a press on the sphere 12 % RMS off the same at 4 kHz, against 45 % isotropic)',
        choices=ContactSprings),
    'tool.contact_model_stiffness': Param(
        'one_step', "the tissue stiffness K_local in each reply's contact model "
        '(haptic/contact): one_step: the backward-Euler matrix over one step (mass and '
        "damping included); quasi_static: the springs only, what the bridge's local model "
        "needs to predict the force along the hand's path over a reply's age of several ms "
        '(benchmarks transparency)', choices=ContactModelStiffness),
    'tool.contact_iterations': Param(
        0, 'extra body steps per step that re-solve the contact against the end '
        'configuration (implicit contact: at 300 Hz the liver press is 27.7 % RMS off the '
        'same at 4 kHz with 0, 3.9 % with 8); each costs one more body step, so the rate '
        'must allow it (0: none)', lo=0, hi=32),
    'tool.lead_s': Param(
        0.0, 'answer each pose at the point the hand will be this long after its stamp, '
        'predicted from the last two poses (deformable_sim.step_clock.PosePredictor): a '
        "reply is felt 3-7 ms after its pose left, and the body's state then is what the "
        'hand feels; 0.004 with the transparent profile (benchmarks transparency: the '
        "642-node sphere's slide 6.4 -> 4.4 % RMS off its 4 kHz truth) [s] (0: the pose's "
        'own point)', live=True, lo=0.0, hi=0.05),
    'contact.friction_static': Param(0.0, 'static Coulomb friction mu_s at the proxy (0: '
                                     'frictionless)', lo=0.0, hi=10.0),
    'contact.friction_kinetic': Param(0.0, 'kinetic Coulomb friction mu_k at the proxy, at '
                                      'most mu_s', lo=0.0, hi=10.0),
    'input.max_age_s': Param(0.5, 'inputs older than this are dropped as stale [s]',
                             live=True, lo=1e-3, hi=60.0),
    'input.timeout_s': Param(0.1, 'no fresh pose for this long: tool released [s]', live=True,
                             lo=1e-3, hi=60.0),
    'input.workspace_radius_m': Param(2.0, 'device poses farther from the device origin are '
                                      'dropped', live=True, lo=1e-3, hi=100.0),
    'input.max_force_n': Param(50.0, 'wrenches above this magnitude are dropped [N]',
                               live=True, lo=1e-3, hi=1e4),
    'input.max_rate_hz': Param(5000.0, 'messages beyond this rate per topic are dropped',
                               live=True, lo=1.0, hi=1e6),
    'refine.radius_m': Param(0.01, 'radius of a run-time refinement around the tool [m]',
                             live=True, lo=1e-5, hi=10.0),
    'refine.max_nodes': Param(2562, 'a refinement that would leave more nodes is refused',
                              live=True, lo=4, hi=200_000),
    'refine.min_interval_s': Param(1.0, 'a refinement sooner than this after the previous '
                                   'one is refused [s]', live=True, lo=0.0, hi=3600.0),
    'summary_path': Param('', 'write a JSON summary here on exit (empty: none)', live=True),
    **FRAME_PARAMETERS,     # tf.* and markers.*: /tf_static, /tf, RViz markers (tf_frames.py)
}

LIVE_PARAMETERS = frozenset(name for name, spec in PARAMETERS.items() if spec.live)
"""The parameters a set at run time applies; all others are read-only."""

IGNORED_PARAMETERS = {
    'tool.coupling_stiffness_n_per_m': Param(
        0.0, "deprecated and ignored: the coupling is the bridge's coupling.stiffness_n_per_m, "
        'announced on haptic/coupling; goes in the next release'),
}
"""Declared for one release so old parameter files still load; a value set is warned about."""


def declare_ignored(node) -> None:
    """Declare :data:`IGNORED_PARAMETERS` on ``node``; warn about each one given a value."""
    for name, spec in IGNORED_PARAMETERS.items():
        node.declare_parameter(name, spec.default, spec.descriptor())
        if node.get_parameter(name).value != spec.default:
            node.get_logger().warning(
                f"parameter {name!r} is ignored: the coupling is the bridge's "
                f'coupling.stiffness_n_per_m, announced on {contract.TOPIC_COUPLING}')


def scene_changes(p: dict, names: set) -> dict:
    """Keyword arguments of :meth:`Scene.configure` for a set of the parameters ``names``.

    Raises:
        ValueError: a material or transform the core refuses (naming the parameter group).
    """
    def touched(prefix):
        return any(n.startswith(prefix) for n in names)

    def checked(prefix, build):
        try:
            return build()
        except (TypeError, ValueError) as exc:
            raise ValueError(f'parameter "{prefix}": {exc}') from None

    changes = {'dt': 1.0 / p['rate_hz']}     # checked against the explicit substep cap
    if touched('refine.'):
        changes['refine_limits'] = refine_limits_from(p)
    if touched('material.'):
        changes['material'] = checked('material', lambda: material_from(p))
    if touched('device_to_scene.'):
        changes['transform'] = checked('device_to_scene', lambda: transform_from(p))
    if touched('tool.'):
        changes.update(tool_radius_m=p['tool.radius_m'],
                       contact_stiffness_n_per_m=p['tool.contact_stiffness_n_per_m'])
    if names & {'newton_iterations', 'cg_tolerance'}:
        changes['integrator_options'] = {'newton_iterations': p['newton_iterations'],
                                         'cg_tolerance': p['cg_tolerance']}
    return changes


def peer_warnings(publishers: dict) -> list:
    """What to warn about in ``{topic: publisher count}`` of :data:`PEER_TOPICS`."""
    return [f'{n} publishers on {topic}: ' + (
        'more than one bridge sends poses, but one simulator serves one tool on one topic '
        'set (several bridges: one name each in tools.names)'
        if topic.endswith(contract.TOPIC_POSE) else
        'another simulator answers too, and a bridge renders both')
        for topic, n in publishers.items() if n > 1]


def configure_scene(scene: Scene, p: dict, names: set) -> None:
    """Apply the parameters ``names`` of ``p`` to ``scene``, all of them or none.

    Raises:
        ValueError: what the core refuses, naming the parameters (a material or rate
            that needs more explicit substeps than max_substeps: :func:`step_work_refusal`).
    """
    try:
        scene.configure(**scene_changes(p, names))
    except StepWorkExceeded as exc:
        raise ValueError(step_work_refusal(exc, p)) from None


def material_from(p: dict) -> Material:
    """The Material of the ``material.*`` parameters."""
    return Material(mass_kg=p['material.mass_kg'],
                    surface_modulus_pa=p['material.surface_modulus_pa'],
                    inner_modulus_pa=p['material.inner_modulus_pa'],
                    mass_damping_per_s=p['material.mass_damping_per_s'],
                    stiffness_damping_s=p['material.stiffness_damping_s'],
                    gravity_m_s2=(0.0, 0.0, -9.81 if p['material.gravity'] else 0.0),
                    bulk_modulus_pa=p['material.bulk_modulus_pa'])


def transform_from(p: dict) -> DeviceToScene:
    """The DeviceToScene of the ``device_to_scene.*`` parameters."""
    return DeviceToScene(p['device_to_scene.translation'], p['device_to_scene.rotation_xyzw'],
                         p['device_to_scene.scale'], p['device_to_scene.force_scale'])


def integrator_options_from(p: dict) -> dict:
    """The integrator's options (the implicit one's Newton iterations and CG tolerance)."""
    kind = NodeIntegrator(p['integrator'])
    if kind in (NodeIntegrator.COMPILED_IMPLICIT_EULER, NodeIntegrator.COMPILED_BDF2):
        return {'newton_iterations': p['newton_iterations'], 'cg_tolerance': p['cg_tolerance'],
                'cg_max_iterations': p['cg_max_iterations'],
                'coarse_groups': p['coarse_groups'], 'pair_threshold': p['pair_threshold'],
                'warm_start': WarmStart(p['warm_start']).value}
    if kind is NodeIntegrator.ACTIVE_REGION_COMPILED_IMPLICIT_EULER:
        return {'newton_iterations': p['newton_iterations'], 'cg_tolerance': p['cg_tolerance'],
                'cg_max_iterations': p['cg_max_iterations'],
                'warm_start': WarmStart(p['warm_start']).value}
    if kind is NodeIntegrator.IMPLICIT_EULER:
        return {'newton_iterations': p['newton_iterations'], 'cg_tolerance': p['cg_tolerance']}
    return {'max_substeps': p['max_substeps']}


def refine_limits_from(p: dict) -> RefineLimits:
    """The RefineLimits of the ``refine.*`` parameters."""
    return RefineLimits(max_nodes=p['refine.max_nodes'],
                        min_interval_s=p['refine.min_interval_s'])


def step_work_refusal(exc: StepWorkExceeded, p: dict) -> str:
    """Why a configuration is refused, naming the parameters that set the explicit work."""
    fix = (f'rate_hz >= {exc.min_rate_hz:.4g}, ' if exc.min_rate_hz <= PARAMETERS['rate_hz'].hi
           else '')
    return (f'parameters "integrator" = semi_implicit_euler, "rate_hz" = {p["rate_hz"]:g}, '
            f'"max_substeps" = {p["max_substeps"]} and "material.*" (mass_kg = '
            f'{p["material.mass_kg"]:g}, surface_modulus_pa = '
            f'{p["material.surface_modulus_pa"]:g}, inner_modulus_pa = '
            f'{p["material.inner_modulus_pa"]:g}): {exc}. Use {fix}'
            'integrator:=compiled_implicit_euler (or implicit_euler), '
            'a heavier or softer material, or a larger max_substeps')


def step_time_from(p: dict) -> StepTime:
    """The node's step_time for its integrator (auto resolved; pose_stamps refused with an
    integrator that keeps a fixed dt).
    """
    return check_step_time(p['step_time'], NodeIntegrator(p['integrator']).value)


def scene_from(p: dict) -> Scene:
    """The Scene the parameters describe, with the default coupling until one is announced
    (or ``tool.solve_coupling_n_per_m`` when > 0: the simulator's own, announcements ignored).

    Raises:
        MeshError, ValueError: a mesh or value the core refuses; the message names the
            parameter (``"mesh"``, ``"floating"``, ``device_to_scene.*``, ``tools.*`` ...).
    """
    tools = tools_from(p)
    spec = BodySpec(mesh_path=p['mesh'], mesh_scale=p['mesh_scale'], shape=p['shape'],
                    subdivisions=p['subdivisions'], size_m=p['size_m'], scheme=p['scheme'],
                    mesh_repair=Repair(p['mesh_repair']), mesh_parts=Parts(p['mesh_parts']))
    try:
        model = build_body(spec, material_from(p))
    except MeshError as exc:
        raise MeshError(f'parameter "mesh": {exc}') from None
    kind = NodeIntegrator(p['integrator']).value
    try:
        step_time_from(p)
    except ValueError as exc:
        raise ValueError(f'parameter "step_time": {exc}') from None
    transform = transform_from(p)
    try:
        scene = Scene(model, integrator=kind, integrator_options=integrator_options_from(p),
                     interaction=p['interaction'], floating=p['floating'], transform=transform,
                     tool_radius_m=p['tool.radius_m'],
                     contact_stiffness_n_per_m=p['tool.contact_stiffness_n_per_m'],
                     coupling_stiffness_n_per_m=(p['tool.solve_coupling_n_per_m'] or
                                                 contract.DEFAULT_COUPLING_STIFFNESS_N_PER_M),
                     reply_force=p['tool.reply_force'],
                     contact_springs=p['tool.contact_springs'],
                     contact_iterations=p['tool.contact_iterations'],
                     contact_stiffness_horizon_s=ContactModelStiffness(
                         p['tool.contact_model_stiffness']).horizon_s,
                     refine_limits=refine_limits_from(p),
                     tool_names=[t.name for t in tools],
                     tool_offsets_m=[t.scene_offset_m for t in tools])
    except ValueError as exc:
        if p['floating']:          # what the core refuses beyond the declared ranges
            raise ValueError(f'parameter "floating": {exc}') from None
        raise
    scene.set_friction(p['contact.friction_static'], p['contact.friction_kinetic'])  # names them
    try:
        scene.check_step_work(1.0 / p['rate_hz'])
    except StepWorkExceeded as exc:
        raise ValueError(step_work_refusal(exc, p)) from None
    return scene
