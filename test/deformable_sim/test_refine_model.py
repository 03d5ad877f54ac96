"""Property re-estimation and state transfer after refinement (refine_model)."""
import numpy as np
import pytest

from deformable_sim import shapes
from deformable_sim.integrators import ImplicitEuler
from deformable_sim.model import Material, Scheme, State, build_model
from deformable_sim.refine import refine_model

MATERIAL = Material.paper().with_gravity(False)


@pytest.fixture(scope='module')
def sphere():
    return shapes.irregular_sphere(3)


@pytest.fixture(scope='module')
def phantom():
    return shapes.breast_phantom(3)


def pressed(model, node, force, steps, integrator=None):
    """State after pressing ``node`` with ``force`` [N] for ``steps`` steps of 0.01 s."""
    integrator = integrator or ImplicitEuler(model)
    state = model.state()
    control = model.control()
    control.set_force(node, force)
    for _ in range(steps):
        integrator.step(state, state, 0.01, control)
    return state


def outward_node(mesh):
    return int(np.argmax(mesh.vertices[:, 0]))


@pytest.mark.parametrize('scheme', list(Scheme))
@pytest.mark.parametrize('method', ['midpoint', 'butterfly', 'loop'])
def test_total_mass_preserved_and_properties_re_estimated(sphere, scheme, method):
    model = build_model(sphere, scheme=scheme, material=MATERIAL)
    p = outward_node(sphere)
    new_model, new_state, r = refine_model(model, model.state(), centre=sphere.vertices[p],
                                           radius=0.015, method=method)
    assert r.new_vertex_count > 0
    assert new_model.particle_count == sphere.vertex_count + r.new_vertex_count
    assert new_model.particle_mass.sum() == pytest.approx(MATERIAL.mass_kg, rel=1e-12)
    assert np.all(new_model.particle_mass > 0) and np.all(new_model.inner_stiffness > 0)
    assert new_model.scheme is scheme
    # Re-estimated, not copied: the same scheme on the refined mesh directly.
    direct = build_model(r.mesh, scheme=scheme, material=MATERIAL, centre=model.centre)
    np.testing.assert_allclose(new_model.particle_mass, direct.particle_mass, rtol=1e-12)
    np.testing.assert_allclose(new_model.inner_stiffness, direct.inner_stiffness, rtol=1e-12)
    # Rest positions and anchors of new nodes come from the rest configuration.
    np.testing.assert_allclose(new_model.particle_rest_q, r.interpolate(model.particle_rest_q),
                               atol=1e-15)
    np.testing.assert_allclose(new_model.inner_anchor, new_model.particle_rest_q, atol=1e-15)
    np.testing.assert_allclose(new_state.particle_q, new_model.particle_rest_q, atol=1e-15)


def test_scheme_override(sphere):
    model = build_model(sphere, scheme=Scheme.A, material=MATERIAL)
    new_model, _, _ = refine_model(model, model.state(), centre=sphere.vertices[0], radius=0.01,
                                   scheme='C')
    assert new_model.scheme is Scheme.C


@pytest.mark.parametrize('scheme', [Scheme.B, Scheme.C, Scheme.C_BARYCENTRIC])
def test_mid_simulation_refinement_keeps_shape_and_bounds_kinetic_energy(sphere, scheme):
    model = build_model(sphere, scheme=scheme, material=MATERIAL)
    p = outward_node(sphere)
    state = pressed(model, p, [-3e-4, 0.0, 0.0], steps=25)
    ke0 = model.energy(state)['kinetic']
    assert ke0 > 0
    new_model, new_state, r = refine_model(model, state, centre=state.particle_q[p],
                                           radius=0.012, method='midpoint')
    n = model.particle_count
    # Old nodes keep their state bit for bit; position jump is exactly 0.
    assert np.array_equal(new_state.particle_q[:n], state.particle_q)
    assert np.array_equal(new_state.particle_qd[:n], state.particle_qd)
    ends = r.new_vertex_edges
    midpoints = 0.5 * (new_state.particle_q[ends[:, 0]] + new_state.particle_q[ends[:, 1]])
    np.testing.assert_allclose(new_state.particle_q[n:], midpoints, atol=1e-15)
    # Same deformed surface: volume identical.
    assert new_model.volume(new_state.particle_q) == pytest.approx(
        model.volume(state.particle_q), rel=1e-12)
    # Stated bound: the transfer conserves momentum, so kinetic energy can
    # only drop (an inelastic merge of the parents' velocities), and by at
    # most 3/8 (a single moving node: 1 - (1/4 + 3/8)); under a point press,
    # a peaked velocity field and so the worst case, we measure 7-37 %.
    ke1 = new_model.energy(new_state)['kinetic']
    assert 0.6 * ke0 <= ke1 <= ke0 * (1 + 1e-9)
    p0 = (model.particle_mass[:, None] * state.particle_qd).sum(axis=0)
    p1 = (new_model.particle_mass[:, None] * new_state.particle_qd).sum(axis=0)
    # Barycentric lumping is exactly consistent with midpoint interpolation
    # (W^T m_new = m_old); eq. 2's distance weights nearly so.
    tol = 1e-12 if scheme is Scheme.C_BARYCENTRIC else 1e-3
    assert np.linalg.norm(p1 - p0) <= tol * np.linalg.norm(p0)
    # No energy spike either: with eq. 3 stiffness (C, C_BARYCENTRIC) the
    # inner springs' energy is lumped consistently too and the total drops;
    # surface springs are split into consistent halves (+-5 %). Scheme B
    # re-spreads the *total* inner stiffness evenly, so the refined cap gets
    # stiffer per area and its inner energy rises (measured +100-220 %):
    # that is the scheme's flaw, not the transfer's.
    e0, e1 = model.energy(state), new_model.energy(new_state)
    assert abs(e1['surface'] - e0['surface']) <= 0.05 * e0['surface']
    if scheme is not Scheme.B:
        assert e1['total'] <= e0['total'] * (1 + 1e-9)


@pytest.mark.parametrize('scheme', list(Scheme))
def test_smooth_velocity_field_keeps_kinetic_energy(sphere, scheme):
    # A rigid rotation plus translation is linear in x, so interpolation is
    # exact; only the mass redistribution changes the energy (< 0.5 %).
    model = build_model(sphere, scheme=scheme, material=MATERIAL)
    q = model.particle_rest_q.copy()
    omega = np.array([0.3, -1.0, 0.5])
    qd = np.cross(omega, q - model.centre) + np.array([0.01, 0.0, 0.02])
    state = State(q, qd)
    ke0 = model.energy(state)['kinetic']
    new_model, new_state, _ = refine_model(model, state, centre=q[outward_node(sphere)],
                                           radius=0.015)
    expected = np.cross(omega, new_state.particle_q - model.centre) + np.array([0.01, 0.0, 0.02])
    np.testing.assert_allclose(new_state.particle_qd, expected, atol=1e-15)
    ke1 = new_model.energy(new_state)['kinetic']
    if scheme is Scheme.A:
        # A puts M/N on every node: the refined cap gains mass density, the
        # rest loses it; documented, bounded here only loosely.
        assert abs(ke1 - ke0) / ke0 < 0.2
    else:
        assert abs(ke1 - ke0) / ke0 < 0.005


def test_rest_stays_at_rest_after_refinement(sphere):
    model = build_model(sphere, scheme=Scheme.C, material=MATERIAL)
    new_model, state, _ = refine_model(model, model.state(), centre=sphere.vertices[3],
                                       radius=0.02, method='butterfly')
    integ = ImplicitEuler(new_model)
    for _ in range(5):
        integ.step(state, state, 0.01)
    assert np.max(np.abs(state.particle_q - new_model.particle_rest_q)) < 1e-12
    assert np.max(np.abs(state.particle_qd)) < 1e-10


@pytest.mark.parametrize('method', ['midpoint', 'butterfly'])
def test_fixed_base_stays_fixed_and_flat(phantom, method):
    model = build_model(phantom.mesh, scheme=Scheme.C, material=Material.paper(),
                        fixed_nodes=phantom.fixed)
    # A sphere around a rim node refines both the dome and the clamped base.
    rim = np.flatnonzero(phantom.fixed)[np.argmax(np.linalg.norm(
        phantom.mesh.vertices[phantom.fixed, :2], axis=1))]
    state = pressed(model, phantom.apex, [0.0, 0.0, -2e-4], steps=10)
    new_model, new_state, r = refine_model(model, state, centre=model.particle_rest_q[rim],
                                           radius=0.02, method=method)
    n = model.particle_count
    new_fixed = new_model.particle_fixed[n:]
    ends = r.new_vertex_edges
    ends_fixed = new_model.particle_fixed[ends[:, 0]] & new_model.particle_fixed[ends[:, 1]]
    assert np.array_equal(new_fixed, ends_fixed) and new_fixed.any()
    assert np.array_equal(new_model.particle_fixed[:n], model.particle_fixed)
    base = new_model.particle_rest_q[new_model.particle_fixed]
    assert np.max(np.abs(base[:, 2])) < 1e-15
    assert np.all(new_state.particle_qd[new_model.particle_fixed] == 0.0)
    np.testing.assert_allclose(new_state.particle_q[new_model.particle_fixed], base, atol=1e-15)


def test_select_on_deformed_or_rest(sphere):
    model = build_model(sphere, scheme=Scheme.C, material=MATERIAL)
    state = model.state()
    state.particle_q += np.array([1.0, 0.0, 0.0])     # the body moved away
    target = model.particle_rest_q[0]
    _, _, on_rest = refine_model(model, state, centre=target, radius=0.01, select_on='rest')
    _, _, on_deformed = refine_model(model, state, centre=target, radius=0.01)
    assert not on_rest.is_noop
    assert on_deformed.is_noop


def test_noop_returns_same_model_and_a_copy_of_the_state(sphere):
    model = build_model(sphere, scheme=Scheme.C, material=MATERIAL)
    state = model.state()
    new_model, new_state, r = refine_model(model, state, centre=[1.0, 1.0, 1.0], radius=0.01)
    assert r.is_noop and new_model is model
    assert new_state is not state and np.array_equal(new_state.particle_q, state.particle_q)


def test_repeated_refinement_mid_simulation(sphere):
    model = build_model(sphere, scheme=Scheme.C, material=MATERIAL)
    p = outward_node(sphere)
    integ = ImplicitEuler(model)
    state = model.state()
    for k in range(3):
        ctl = model.control()
        ctl.set_force(p, [-2e-4, 0.0, 0.0])
        for _ in range(10):
            integ.step(state, state, 0.01, ctl)
        v_before = model.volume(state.particle_q)
        ke_before = model.energy(state)['kinetic']
        model, state, r = refine_model(model, state, centre=state.particle_q[p], radius=0.01)
        integ = integ.with_model(model)          # same settings, bound to the refined body
        assert not r.is_noop
        assert model.volume(state.particle_q) == pytest.approx(v_before, rel=1e-12)
        assert 0.6 * ke_before <= model.energy(state)['kinetic'] <= ke_before * (1 + 1e-9)
        assert model.particle_mass.sum() == pytest.approx(MATERIAL.mass_kg, rel=1e-12)
    assert model.particle_count > sphere.vertex_count
    assert np.all(np.isfinite(state.particle_q))


@pytest.mark.parametrize('kwargs, exc, name', [
    (dict(radius=-1.0), ValueError, 'radius'),
    (dict(centre=[0.0, 0.0]), ValueError, 'centre'),
    (dict(method='nope'), ValueError, 'method'),
    (dict(select_on='tool'), ValueError, 'select_on'),
    (dict(scheme='Z'), ValueError, 'scheme'),
])
def test_bad_arguments(sphere, kwargs, exc, name):
    model = build_model(sphere, scheme=Scheme.C, material=MATERIAL)
    args = dict(centre=sphere.vertices[0], radius=0.01)
    args.update(kwargs)
    with pytest.raises(exc, match=name):
        refine_model(model, model.state(), **args)


def test_bad_model_or_state(sphere):
    model = build_model(sphere, scheme=Scheme.C, material=MATERIAL)
    with pytest.raises(TypeError, match='model'):
        refine_model(sphere, model.state(), centre=[0, 0, 0], radius=0.01)
    with pytest.raises(TypeError, match='state'):
        refine_model(model, model.particle_rest_q, centre=[0, 0, 0], radius=0.01)
    short = State(model.particle_rest_q[:-1].copy(), np.zeros((model.particle_count - 1, 3)))
    with pytest.raises(ValueError, match='state.particle_q'):
        refine_model(model, short, centre=[0, 0, 0], radius=0.01)
