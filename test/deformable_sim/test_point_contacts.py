"""Point (penalty) contacts: Control.contact_*, their force and rank-one stiffness in the
integrators, and Scene contact_springs='penalty'. No timing thresholds.
"""
import math

import numpy as np
import pytest

from deformable_sim import kernels
from deformable_sim import implicit_kernels as ik
from deformable_sim.contact_model import turned_stiffness
from deformable_sim.integrators import (POINT_CONTACT_KINDS, CompiledImplicitEuler,
                                        ImplicitEuler, SemiImplicitEuler, make_integrator)
from deformable_sim.model import Control, Material, State
from deformable_sim.scene import BodySpec, ContactSprings, Scene, build_body, tool_reaction
from point_contact_samples import top_contact as _top_contact

RADIUS = 0.05
DT = 1.0 / 300.0


@pytest.fixture(scope='module')
def model():
    return build_body(BodySpec(subdivisions=2, size_m=RADIUS),
                      Material.tissue(gravity_m_s2=(0.0, 0.0, 0.0)))


def test_the_contact_force_is_the_penalty_on_the_contact_point(model):
    control = _top_contact(model, k=1500.0, depth=0.002, hold=(0.01, -0.02, 0.0))
    q = model.particle_rest_q.copy()
    f = np.zeros_like(q)
    kernels.input_forces_add(q, f, kernels.inputs_from_control(
        control, kernels.no_inputs(model.particle_count)))
    tri, w = control.contact_nodes[0], control.contact_weight[0]
    on_point = np.array([0.01, -0.02, -1500.0 * 0.002])       # hold - k pen n
    np.testing.assert_allclose(f[tri], w[:, None] * on_point[None, :], rtol=1e-12, atol=1e-15)
    assert np.count_nonzero(np.abs(f).sum(1)) == 3
    np.testing.assert_allclose(control.contact_forces(q), on_point[None, :], rtol=1e-12)
    # The force is minus the gradient of 1/2 k pen^2 - hold . x_c: linear in x.
    moved = q.copy()
    moved[tri[2], 2] += 1e-4
    np.testing.assert_allclose(control.contact_forces(moved)[0, 2],
                               -1500.0 * (0.002 + 0.5 * 1e-4), rtol=1e-12)
    # Across the normal only with k_t: a sideways move of the contact point is held back.
    sideways = q.copy()
    sideways[tri, 0] += 1e-4
    np.testing.assert_allclose(control.contact_forces(sideways)[0], on_point, rtol=1e-12)
    held = _top_contact(model, k=1500.0, depth=0.002, k_t=700.0)
    np.testing.assert_allclose(held.contact_forces(sideways)[0],
                               [-700.0 * 1e-4, 0.0, -1500.0 * 0.002], rtol=1e-12, atol=1e-15)


def test_the_step_matrix_carries_the_contacts_rank_one_stiffness(model):
    """The Newton matrix with a contact is the one without it plus
    h^2 (w w^T) x (k_t I + (k_n - k_t) n n^T), in the block product (sym_matvec), the
    diagonal blocks and the Laplacian-form product.
    """
    integ = CompiledImplicitEuler(model)
    a, w, h = integ.full_set, integ.work, DT
    state = State(model.particle_rest_q.copy(), np.zeros((model.particle_count, 3)))
    normal = np.array([0.0, 0.6, 0.8])
    control = _top_contact(model, k=3000.0, k_t=400.0)
    control.contact_normal = normal[None, :].copy()
    rng = np.random.default_rng(3)
    x = np.zeros((model.particle_count, 3))
    x[a.nodes] = rng.standard_normal((a.node_count, 3))
    products = []
    for ctl in (None, control):
        inputs = integ._inputs(ctl)
        ik._newton_system(state.particle_q, state.particle_qd, a.nodes, a.node_count,
                          a.springs, a.spring_count, integ._body, inputs, integ._volume,
                          integ._work, h, integ._spring_rows)
        contacts = inputs[6:11] + (h * h,)
        y = np.zeros_like(x)
        ik.sym_matvec(a.nodes, a.node_count, a.springs, a.spring_count, integ._work,
                      integ._volume_gradient, 0.0, *contacts, x, y)
        w.z[:] = x
        y2 = np.zeros_like(x)
        ik._matvec_direction(a.nodes, a.node_count, a.springs, a.spring_count, integ._work,
                             integ._volume_gradient, 0.0, *contacts, w.z, 0.0, w.p, y2)
        np.testing.assert_allclose(y2, y, rtol=0, atol=1e-12 * np.abs(y).max())
        products.append((y, w.diag.copy()))
    tri, wt = control.contact_nodes[0], control.contact_weight[0]
    block = 400.0 * np.eye(3) + (3000.0 - 400.0) * np.outer(normal, normal)
    extra = np.zeros_like(x)
    extra[tri] = h * h * wt[:, None] * (block @ (wt @ x[tri]))[None, :]
    np.testing.assert_allclose(products[1][0] - products[0][0], extra, rtol=0,
                               atol=1e-12 * np.abs(products[0][0]).max())
    for k, node in enumerate(tri):
        d = h * h * wt[k] ** 2 * block
        got = products[1][1][node] - products[0][1][node]
        np.testing.assert_allclose(got, [d[0, 0], d[1, 1], d[2, 2], d[0, 1], d[0, 2], d[1, 2]],
                                   rtol=1e-9, atol=1e-18)


@pytest.mark.parametrize('integrator', [
    lambda m: CompiledImplicitEuler(m, newton_iterations=8, cg_tolerance=1e-12,
                                    cg_max_iterations=2000, node_order='model'),
    lambda m: CompiledImplicitEuler(m, newton_iterations=8, cg_tolerance=1e-12,
                                    cg_max_iterations=2000, node_order='rcm'),
    lambda m: ImplicitEuler(m, newton_iterations=8, cg_tolerance=1e-12,
                            cg_max_iterations=2000),
], ids=['compiled', 'compiled_rcm', 'implicit_euler'])
def test_one_step_solves_the_contact_at_its_end_configuration(model, integrator):
    """A stiff contact (10 kN/m on light nodes, 3 mm deep: the step moves the top by
    3.5 mm): the step's velocities satisfy backward Euler with the contact's force at the
    end positions (the springs' nonlinearity takes Newton iterations: 1.2e-3 of the push
    left after 2, 5e-6 after 6).
    """
    integ = integrator(model)
    control = _top_contact(model, k=1e4, depth=0.003)
    start = State(model.particle_rest_q.copy(), np.zeros((model.particle_count, 3)))
    end = State(start.particle_q.copy(), start.particle_qd.copy())
    integ.step(start, end, DT, control)
    f = np.zeros_like(end.particle_q)
    kernels.total_forces(end.particle_q, end.particle_qd, f, integ.full_set.nodes,
                         integ.full_set.node_count, integ.full_set.springs,
                         integ.full_set.spring_count, integ._body,
                         integ._inputs(control), integ._scratch)
    m = model.particle_mass[:, None]
    residual = m * (end.particle_qd - start.particle_qd) - DT * f
    push = DT * np.abs(control.contact_forces(start.particle_q)).max()
    assert np.abs(end.particle_q - start.particle_q).max() > 1e-5      # it moved
    assert np.abs(residual).max() < 1e-5 * push


def test_compiled_and_launch_integrators_agree_with_a_contact(model):
    control = _top_contact(model, k=2000.0, depth=0.002, hold=(0.05, 0.0, 0.0), k_t=500.0)
    runs = []
    for integ in (CompiledImplicitEuler(model, step_relative=False, node_order='rcm',
                                        pair_threshold=0.0),           # block Jacobi
                  ImplicitEuler(model, newton_iterations=2, cg_tolerance=1e-3,
                                cg_max_iterations=50)):
        s = State(model.particle_rest_q.copy(), np.zeros((model.particle_count, 3)))
        for _ in range(5):
            integ.step(s, s, DT, control)
        runs.append((s.particle_q.copy(), integ.stats.external_work_j))
    disp = np.abs(runs[1][0] - model.particle_rest_q).max()
    assert disp > 1e-5
    assert np.abs(runs[0][0] - runs[1][0]).max() <= 1e-9 * disp
    assert runs[0][1] == pytest.approx(runs[1][1], rel=1e-6)


def test_integrators_without_contact_stiffness_refuse_a_contact(model):
    control = _top_contact(model)
    s = State(model.particle_rest_q.copy(), np.zeros((model.particle_count, 3)))
    for kind in ('prefactored_implicit_euler', 'active_region_implicit_euler',
                 'active_region_semi_implicit_euler'):
        integ = make_integrator(kind, model)
        assert not integ.point_contacts
        with pytest.raises(ValueError, match=f'{kind} does not take point contacts.*'
                                             'compiled_implicit_euler'):
            integ.step(s, State(s.particle_q.copy(), s.particle_qd.copy()), DT, control)
    assert {k.value for k in POINT_CONTACT_KINDS} >= {'compiled_implicit_euler',
                                                       'implicit_euler', 'semi_implicit_euler',
                                                       'compiled_bdf2'}


def test_the_explicit_substep_bound_counts_the_contact(model):
    integ = SemiImplicitEuler(model, max_substeps=None)
    free = integ.substeps_for(DT, Control(np.zeros((model.particle_count, 3))))
    stiff = integ.substeps_for(DT, _top_contact(model, k=1e5))
    assert stiff > free


@pytest.mark.parametrize('change, message', [
    (dict(weights=np.zeros((2, 3))), 'weights must have shape'),
    (dict(normals=[[0.0, 0.0, 2.0]]), 'unit vectors'),
    (dict(nodes=[[0, 1, 10 ** 6]]), 'out of range'),
    (dict(targets=[[0.0, np.nan, 0.0]]), 'targets must be finite'),
    (dict(stiffness=-1.0), 'stiffness must be >= 0'),
    (dict(tangential_stiffness=[1.0, 2.0]), 'tangential_stiffness must have shape'),
])
def test_set_contacts_refuses_bad_input_and_keeps_what_it_had(model, change, message):
    control = _top_contact(model)
    before = control.contact_target.copy()
    args = dict(nodes=control.contact_nodes, weights=control.contact_weight,
                normals=control.contact_normal, stiffness=1.0, targets=[[0.0, 0.0, 0.0]])
    args.update(change)
    with pytest.raises(ValueError, match=message):
        control.set_contacts(**args)
    np.testing.assert_array_equal(control.contact_target, before)


# --- Scene contact_springs='penalty' -------------------------------------------------------

def test_a_penalty_contact_is_the_coupling_force_where_it_was_set(model):
    """The body's total force at the positions the contact was solved on is the
    coupling's k_c (device - proxy), also while friction holds the proxy off the normal;
    the tool's reaction is its opposite, and the contacts are along their normals.
    """
    scene = Scene(model, coupling_stiffness_n_per_m=2000.0, contact_springs='penalty')
    scene.set_friction(0.8, 0.6)
    device = np.array([0.0, 0.0, RADIUS + 0.002])
    for k in range(23):
        device = device + (np.array([0.0, 0.0, -1e-4]) if k < 20 else np.array([5e-5, 0, 0]))
        q = scene.sim.state.particle_q.copy()
        reply = scene.step(device, None, DT)
        tool = scene.tools[0]
        assert tool.control.attach_nodes.size == 0
    assert reply.in_contact and tool.contact.friction.sticking
    # Sticking: the contact points are held across the normal too.
    np.testing.assert_array_equal(tool.control.contact_tangential_stiffness,
                                  tool.control.contact_stiffness)
    np.testing.assert_allclose(tool.control.contact_forces(q).sum(0), -reply.force_device,
                               rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(tool_reaction(tool.control, q), reply.force_device, rtol=1e-9,
                               atol=1e-12)
    across = reply.force_device - (reply.force_device @ tool.control.contact_normal[0]) \
        * tool.control.contact_normal[0]
    assert np.linalg.norm(across) > 0.05 * np.linalg.norm(reply.force_device)   # the hold
    assert scene.describe()['contact_springs'] == 'penalty'


def test_a_penalty_scene_refuses_an_integrator_without_contact_stiffness(model):
    with pytest.raises(ValueError, match="contact_springs 'penalty' needs.*prefactored"):
        Scene(model, integrator='prefactored_implicit_euler', contact_springs='penalty')
    assert ContactSprings('penalty') is ContactSprings.PENALTY


def test_two_tools_penalty_contacts_add_up_and_each_feels_its_own(model):
    scene = Scene(model, tool_names=('a', 'b'), coupling_stiffness_n_per_m=1e4,
                  contact_springs='penalty')
    left = np.array([-(RADIUS + 0.003), 0.0, 0.0])
    for _ in range(20):
        replies = scene.step_tools([(left, None), (-left, None)], DT)
    a, b = scene.tools
    assert a.control.contact_nodes.shape[0] and b.control.contact_nodes.shape[0]
    merged = scene.sim.control
    assert merged.contact_nodes.shape[0] == (a.control.contact_nodes.shape[0]
                                             + b.control.contact_nodes.shape[0])
    assert replies[0].force_device[0] < 0.0 < replies[1].force_device[0]
    assert not merged.contact_tangential_stiffness.any()         # frictionless: normal only


def test_a_penalty_body_reaction_models_the_contact_along_the_reaction(model):
    """With point contacts (no springs' drag in the reaction) and no friction, the reply's
    contact model lies along the reaction: the local model's force at the answered device
    point, k_c depth n, is the reply's whole force, its part across the god-object's normal
    included. With friction the plane stays the god-object's (the friction cone's).
    """
    device = np.array([0.012, 0.0, RADIUS + 0.001])           # off the pole: a slanted press
    replies = {}
    for friction in (False, True):
        scene = Scene(model, coupling_stiffness_n_per_m=1e5, contact_springs='penalty',
                      reply_force='body_reaction')
        if friction:
            scene.set_friction(0.5, 0.4)
        for _ in range(30):
            reply = scene.step(device, None, DT)
        replies[friction] = reply
    reply = replies[False]
    assert reply.in_contact
    force = reply.force_device
    cm = reply.contact
    np.testing.assert_allclose(cm.normal, force / np.linalg.norm(force), rtol=1e-9)
    depth = float(cm.normal @ (cm.proxy - cm.tool_position))
    np.testing.assert_allclose(cm.coupling_stiffness_n_per_m * depth * cm.normal, force,
                               rtol=1e-9)
    held = replies[True]
    along = held.force_device / np.linalg.norm(held.force_device)
    assert not np.allclose(held.contact.normal, along, atol=1e-6)


def test_a_turned_contact_plane_keeps_the_tissues_normal_stiffness_not_its_membranes():
    """Turned from the surface normal n_s to the reaction's n, the stiffness along n is the
    tissue's answer along n to a press along n_s (n^T K n_s / n . n_s), not n^T K n, which
    takes in the membrane's in-plane stiffness a frictionless contact does not feel; the
    rest of K is kept.
    """
    n_s = np.array([0.0, 0.0, 1.0])
    k = np.diag([300.0, 250.0, 7.0])                  # in-plane stiff, soft along n_s
    k[0, 2] = k[2, 0] = 2.0
    tilt = math.radians(17.0)
    n = np.array([math.sin(tilt), 0.0, math.cos(tilt)])
    turned = turned_stiffness(k, n_s, n)
    assert float(n @ k @ n) > 30.0                     # what the tilt would render
    assert float(n @ turned @ n) == pytest.approx(float(n @ k @ n_s) / math.cos(tilt),
                                                  rel=1e-12)
    assert float(n @ turned @ n) == pytest.approx(7.0 + math.tan(tilt) * 2.0, rel=1e-12)
    across = np.eye(3) - np.outer(n, n)
    np.testing.assert_allclose(across @ turned @ across, across @ k @ across, atol=1e-12)
    np.testing.assert_allclose(across @ turned @ n, across @ k @ n, atol=1e-12)
    np.testing.assert_allclose(turned, turned.T, atol=1e-12)
    np.testing.assert_allclose(turned_stiffness(k, n_s, n_s), k, atol=1e-12)   # not turned
    # A negative answer (a strongly coupled K) falls back to the surface's normal one.
    k[0, 2] = k[2, 0] = -100.0
    assert float(n @ turned_stiffness(k, n_s, n) @ n) == pytest.approx(7.0, rel=1e-12)


def test_the_penalty_reaction_model_carries_the_turned_stiffness(model):
    """The body-reaction reply with point contacts and no friction: its model's K is the
    god-object's turned from the surface's normal (around the node nearest the tool) to
    the reaction's direction.
    """
    device = np.array([0.012, 0.0, RADIUS + 0.001])
    scene = Scene(model, coupling_stiffness_n_per_m=1e5, contact_springs='penalty',
                  reply_force='body_reaction')
    for _ in range(30):
        reply = scene.step(device, None, DT)
    tool = scene.tools[0]
    god = scene._contact_model(tool, DT)   # the god-object's plane and stiffness
    surface = tool.contact.vertex_normal(scene.sim.state.particle_q,
                                         tool.contact_input[0].nearest_node)
    assert float(surface @ god.normal) > 0.9
    np.testing.assert_allclose(
        reply.contact.tissue_stiffness_n_per_m,
        turned_stiffness(god.tissue_stiffness_n_per_m, surface, reply.contact.normal),
        rtol=1e-9, atol=1e-9)


def test_a_reaction_along_the_surface_is_not_rendered_with_the_membranes_stiffness(
        model, monkeypatch):
    """A reaction turned nearly into the surface (a slide's contact leaving: the body's
    drag on the tool) gets a plane across the slide; along it the model's stiffness is the
    tissue's answer to a press along the surface's normal (the pseudonormal at the node
    nearest the tool), not the membrane's in-plane stiffness, also when the god-object's
    own normal is that reaction (its proxy at the device, touching through the margin: it
    falls back to the contacts' push). With the membrane's the 1 kHz model rendered 0.13 N
    against a 2 mN truth on the liver at 100 Hz (benchmarks transparency).
    """
    import deformable_sim.scene as scene_module
    top = np.array([0.0, 0.0, RADIUS + 0.005 - 0.001])
    scene = Scene(model, coupling_stiffness_n_per_m=1e5, contact_springs='penalty',
                  reply_force='body_reaction')
    for _ in range(30):
        scene.step(top, None, DT)
    tool = scene.tools[0]
    god = scene._contact_model(tool, DT)
    along = np.array([1.0, 0.0, 0.05]) / np.linalg.norm([1.0, 0.0, 0.05])
    build = scene_module.build_contact_model

    def pushed_sideways(*args):
        out = build(*args)
        out.normal = along.copy()        # the god-object's fallback: the push's direction
        return out
    monkeypatch.setattr(scene_module, 'build_contact_model', pushed_sideways)
    sideways = scene._contact_model(tool, DT, tool.contact_input[1] + 1e-5 * along)
    np.testing.assert_allclose(sideways.normal, along, atol=1e-12)
    membrane = float(along @ god.tissue_stiffness_n_per_m @ along)
    felt = float(along @ sideways.tissue_stiffness_n_per_m @ along)
    normal = float(god.normal @ god.tissue_stiffness_n_per_m @ god.normal)
    assert membrane > 5.0 * normal              # the membrane is stiff along the surface
    assert 0.0 < felt < 0.5 * membrane


# --- one-sided contacts -----------------------------------------------------------------

@pytest.mark.parametrize('kind', POINT_CONTACT_KINDS)
def test_a_contact_outside_the_tool_does_not_pull_the_body(model, kind):
    """A contact whose point is outside the tool (its target 1 mm out of the body) counts
    for nothing: no force, the body stays at rest, where a two-sided spring would pull it
    out by about a millimetre.
    """
    control = _top_contact(model, k=2000.0, depth=-0.001, k_t=500.0)
    integ = make_integrator(kind, model)
    s = State(model.particle_rest_q.copy(), np.zeros((model.particle_count, 3)))
    for _ in range(3):
        integ.step(s, s, DT, control)
    assert np.abs(s.particle_q - model.particle_rest_q).max() < 1e-12
    np.testing.assert_array_equal(control.contact_active_stiffness, [0.0])
    np.testing.assert_array_equal(control.contact_forces(s.particle_q), [[0.0, 0.0, 0.0]])


@pytest.mark.parametrize('kind', ['implicit_euler', 'compiled_implicit_euler'])
def test_a_contact_the_step_brings_in_counts_from_its_newton_iterate_on(model, kind):
    """The body moves up at 0.3 m/s into a contact 0.2 mm above it: outside at the start,
    inside at the first iterate (1 mm up in the step), so the step counts it and the
    contact point ends within the contact's own depth F / k_n of the tool, not 0.8 mm in.
    """
    control = _top_contact(model, k=2000.0, depth=-0.0002)
    tri, w = control.contact_nodes[0], control.contact_weight[0]
    integ = make_integrator(kind, model)
    qd = np.zeros((model.particle_count, 3))
    qd[:, 2] = 0.3
    s = State(model.particle_rest_q.copy(), qd)
    integ.step(s, s, DT, control)
    np.testing.assert_array_equal(control.contact_active_stiffness, [2000.0])
    inside = float(w @ s.particle_q[tri, 2] - control.contact_target[0, 2])
    force = -control.contact_forces(s.particle_q)[0, 2]
    assert force > 0.0 and inside == pytest.approx(force / 2000.0, rel=1e-9)
    assert inside < 0.2e-3


def test_a_contact_that_pressed_at_the_start_counts_through_the_step(model):
    """Within a step the counted set only grows: a contact pressed at the start and left
    within the step still holds its spring (Newton cannot flip it off and on), and the
    next step's start, outside, drops it.
    """
    control = _top_contact(model, k=2000.0, depth=1e-5)
    integ = CompiledImplicitEuler(model)
    qd = np.zeros((model.particle_count, 3))
    qd[:, 2] = -0.3                                 # away from the tool, 1 mm a step
    s = State(model.particle_rest_q.copy(), qd)
    integ.step(s, s, DT, control)
    np.testing.assert_array_equal(control.contact_active_stiffness, [2000.0])
    tri, w = control.contact_nodes[0], control.contact_weight[0]
    assert float(w @ s.particle_q[tri, 2]) < control.contact_target[0, 2]   # now outside
    integ.step(s, s, DT, control)
    np.testing.assert_array_equal(control.contact_active_stiffness, [0.0])


def test_a_tool_just_off_the_surface_sets_contacts_that_do_not_count_yet(model):
    """A tool 0.1 mm above the surface touches nothing (no god-object contact, no force
    in the reply), but the body gets contacts within the margin that do not count until
    a step brings the surface in; a tool a radius away sets none.
    """
    scene = Scene(model, coupling_stiffness_n_per_m=2000.0, contact_springs='penalty')
    tool = scene.tools[0]
    top = model.particle_rest_q[:, 2].max()
    reply = scene.step(np.array([0.0, 0.0, top + tool.contact.radius + 1e-4]), None, DT)
    assert not reply.in_contact
    assert tool.contact.contact_margin_m == pytest.approx(0.1 * tool.contact.radius)
    assert tool.control.contact_nodes.shape[0] >= 1
    np.testing.assert_array_equal(tool.control.contact_active_stiffness, 0.0)
    assert np.abs(scene.sim.state.particle_q - model.particle_rest_q).max() < 1e-12
    far = scene.step(np.array([0.0, 0.0, top + 2.0 * tool.contact.radius]), None, DT)
    assert not far.in_contact and tool.control.contact_nodes.shape[0] == 0


def _slide_reactions(springs):
    """Normal tool reactions [N] of a 300 Hz slide on the 642-node 5 cm sphere: the tool
    (5 mm, held at the device, coupling 1e6 N/m) pressed 2 mm into the top over 0.3 s,
    then moved 10 mm along a tangent at 1 cm/s, the surface falling away under it; with
    the replies' in_contact, and how many steps the god-object itself touched nothing.
    """
    body = build_body(BodySpec(subdivisions=3, size_m=0.05),
                      Material.tissue(gravity_m_s2=(0.0, 0.0, 0.0)))
    top = int(np.argmax(body.particle_rest_q[:, 2]))
    point = body.particle_rest_q[top]
    scene = Scene(body, tool_radius_m=0.005, coupling_stiffness_n_per_m=1e6,
                  contact_springs=springs, reply_force='body_reaction', integrator_options={
                      'newton_iterations': 4, 'cg_tolerance': 1e-10,
                      'cg_max_iterations': 2000, 'step_relative': False})
    out, touching, untouched = [], [], 0
    for k in range(1, int(1.05 * 300) + 1):
        t = k / 300.0
        depth = -0.001 + 0.003 * min(t / 0.3, 1.0)
        along = 0.01 * min(max(t - 0.55, 0.0) / 0.5, 1.0)
        reply = scene.step(point + np.array([along, 0.0, 0.005 - depth]), None, 1.0 / 300.0)
        if 0.6 < t < 1.0:
            out.append(tool_reaction(scene.tools[0].control, scene.sim.state.particle_q)[2])
            touching.append(reply.in_contact)
            untouched += scene.tools[0].contact_input[0].triangles.size == 0
    return np.array(out), np.array(touching), untouched


def test_a_slide_at_300_hz_keeps_its_point_contact():
    """The slide on the sphere's flank: the tool leaves along the normal faster per step
    than the contact's depth F / k_n. Contacts set only where the tool overlaps at the
    start were lost every second or third step (measured: the force 0, then the body free
    and pushed back from 0.15 mm inside, up to 30 mN against 6-16 mN around it, 17 mN
    off its running mean); with the features within the margin as one-sided contacts
    the force never drops to zero and stays within half its running mean, and the
    body-reaction reply stays in contact where the god-object alone touches nothing.
    """
    force, touching, untouched = _slide_reactions('penalty')
    assert force.min() > 0.0 and touching.all()
    assert untouched > 0                  # the case the margin is for did occur
    smooth = np.convolve(force, np.ones(9) / 9.0, mode='valid')
    assert np.abs(force[4:-4] - smooth).max() < 0.5 * smooth.min()


def test_the_surface_normal_at_a_node_is_its_triangles_angle_weighted_outward_normal(
        model):
    scene = Scene(model)
    q, tri = model.particle_rest_q, model.tri_indices
    centre = q.mean(axis=0)
    for node in (0, int(np.argmax(q[:, 2])), model.particle_count - 1):
        expected = np.zeros(3)
        for face in tri[np.any(tri == node, axis=1)]:
            k = int(np.flatnonzero(face == node)[0])
            a, b, c = q[face[k]], q[face[(k + 1) % 3]], q[face[(k + 2) % 3]]
            u, w = b - a, c - a
            angle = math.acos(float(u @ w) / (np.linalg.norm(u) * np.linalg.norm(w)))
            f = np.cross(q[face[1]] - q[face[0]], q[face[2]] - q[face[0]])
            expected += angle * f / np.linalg.norm(f)
        expected /= np.linalg.norm(expected)
        n = scene.tools[0].contact.vertex_normal(q, node)
        np.testing.assert_allclose(n, expected, atol=1e-12)
        assert float(n @ (q[node] - centre)) > 0.0            # outward
