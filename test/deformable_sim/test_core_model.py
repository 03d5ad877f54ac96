"""Physics core against closed forms and invariants (METHOD.md, issue 2)."""
import os

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings, strategies as st

from deformable_sim import (ImplicitEuler, Material, Scheme, SemiImplicitEuler, build_model,
                            estimate_properties, load_mesh, make_integrator, mesh_volume,
                            validate_surface)
from deformable_sim import kernels, shapes
from deformable_sim.model import tetra_volumes
from deformable_sim.simulation import Simulation, SimulationDiverged
from repo_paths import MESHES

COW = os.environ.get('DEFORMABLE_HAPTICS_COW', os.fspath(MESHES / 'cow.obj'))


@pytest.fixture(scope='module')
def sphere():
    return shapes.irregular_sphere(3, 0.05)


def test_irregular_sphere_density_varies_at_least_4x(sphere):
    assert shapes.density_ratio(sphere) >= 4.0
    assert np.allclose(np.linalg.norm(sphere.vertices, axis=1), 0.05)


@pytest.mark.parametrize('scheme', list(Scheme))
def test_masses_sum_to_total(sphere, scheme):
    model = build_model(sphere, scheme=scheme, material=Material.paper(), centre=(0, 0, 0))
    assert model.particle_mass.sum() == pytest.approx(0.05, rel=1e-12)
    assert np.all(model.particle_mass > 0)
    assert np.all(model.inner_stiffness > 0)


@pytest.mark.parametrize('scheme', list(Scheme))
def test_phantom_masses_sum_to_total(scheme):
    phantom = shapes.breast_phantom(3)
    model = build_model(phantom.mesh, scheme=scheme, fixed_nodes=phantom.fixed)
    assert model.particle_mass.sum() == pytest.approx(0.05, rel=1e-12)
    assert model.particle_fixed.sum() == phantom.fixed.sum() > 0


def test_distance_coefficients_sum_to_one_per_triangle():
    mesh = shapes.irregular_ellipsoid(3)
    c = mesh.centroid()
    dist = np.linalg.norm(mesh.vertices - c, axis=1)[mesh.faces]
    lt = dist.sum(axis=1, keepdims=True)
    coeff = (lt - dist) / (2 * lt)
    assert np.allclose(coeff.sum(axis=1), 1.0, atol=1e-14)
    assert np.all(coeff > 0)


def test_scheme_c_mass_over_stiffness_is_uniform_on_sphere(sphere):
    model = build_model(sphere, scheme=Scheme.C, centre=(0, 0, 0))
    ratio = model.particle_mass / model.inner_stiffness
    assert np.ptp(ratio) / ratio.mean() < 1e-12
    # B (irregular mass, uniform stiffness) is not uniform on an irregular mesh. A (both
    # uniform) is, trivially: under gravity alone A also translates rigidly.
    model_b = build_model(sphere, scheme=Scheme.B, centre=(0, 0, 0))
    ratio_b = model_b.particle_mass / model_b.inner_stiffness
    assert np.ptp(ratio_b) / ratio_b.mean() > 0.5


def test_gravity_sag_matches_closed_form_and_keeps_volume(sphere):
    material = Material.tissue(mass_damping_per_s=20.0)
    model = build_model(sphere, scheme=Scheme.C, material=material, centre=(0, 0, 0))
    sim = Simulation(model, ImplicitEuler(model, newton_iterations=2, cg_tolerance=1e-10))
    for _ in range(600):
        sim.step(0.005)
    d = sim.state.particle_q - model.particle_rest_q
    r, e, m, g = 0.05, material.inner_modulus_pa, material.mass_kg, 9.81
    exact_polyhedral = g * m * r ** 2 / (3 * e * model.rest_volume)
    sag = -d[:, 2]
    assert np.allclose(sag, exact_polyhedral, rtol=1e-4)
    assert np.abs(d[:, :2]).max() < 1e-6 * exact_polyhedral + 1e-12
    # The sphere formula g M / (4 pi R E), up to the polyhedral volume deficit.
    assert sag.mean() == pytest.approx(g * m / (4 * np.pi * r * e), rel=0.03)
    assert abs(sim.volume_variation_pct()) < 1e-6


def test_eq4_volume_equals_trimesh_on_cow():
    cow = load_mesh(COW)
    tm = trimesh.load_mesh(COW)
    assert cow.volume() == pytest.approx(tm.volume, rel=1e-9)
    assert mesh_volume(cow.vertices, cow.faces) == pytest.approx(abs(tm.volume), rel=1e-9)


def test_cow_is_not_star_shaped_but_builds_with_absolute_tetra_volumes():
    cow = load_mesh(COW)
    assert np.any(tetra_volumes(cow.vertices, cow.faces, cow.centroid()) < 0)
    with pytest.warns(UserWarning, match='not star-shaped'):
        model = build_model(cow)
    assert model.negative_tetra_count > 0
    assert model.particle_mass.sum() == pytest.approx(model.material.mass_kg)
    with pytest.raises(ValueError, match='not star-shaped'):
        build_model(cow, centre_mode='reject')


@pytest.mark.parametrize('kind, options', [('semi_implicit_euler', {}),
                                           ('implicit_euler', {'cg_tolerance': 1e-12})],
                         ids=['semi_implicit', 'implicit'])
def test_free_fall_is_half_g_t_squared(sphere, kind, options):
    material = Material.paper(inner_modulus_pa=0.0, mass_damping_per_s=0.0,
                              stiffness_damping_s=0.0)
    model = build_model(sphere, material=material, centre=(0, 0, 0))
    integrator = make_integrator(kind, model, **options)
    state, nxt = model.state(), model.state()
    h, steps = 1e-3, 300
    for _ in range(steps):
        integrator.step(state, nxt, h)
        state, nxt = nxt, state
    t = h * steps
    drop = -(state.particle_q - model.particle_rest_q)[:, 2]
    # First-order integrators: error bounded by g t h (exact: g h^2 n(n+-1)/2).
    assert np.allclose(drop, 0.5 * 9.81 * t * t, atol=9.81 * t * h)
    assert np.ptp(drop) < 1e-9       # rigid translation, no deformation
    assert state.time == pytest.approx(t)


def test_single_inner_spring_period():
    """With no surface springs every node is an independent oscillator of period 2 pi sqrt(m/K)."""
    mesh = shapes.irregular_sphere(2, 0.05)
    material = Material.paper(surface_modulus_pa=0.0, mass_damping_per_s=0.0,
                              stiffness_damping_s=0.0, gravity_m_s2=(0, 0, 0))
    model = build_model(mesh, scheme=Scheme.B, material=material)
    node = 5
    period = 2 * np.pi * np.sqrt(model.particle_mass[node] / model.inner_stiffness[node])
    state, nxt = model.state(), model.state()
    state.particle_q[node, 0] += 1e-3
    h = period / 2000
    integ = SemiImplicitEuler(model, substeps=1)
    xs = []
    for _ in range(5000):
        integ.step(state, nxt, h)
        state, nxt = nxt, state
        xs.append(state.particle_q[node, 0] - model.particle_rest_q[node, 0])
    xs = np.array(xs)
    up = np.flatnonzero((xs[:-1] < 0) & (xs[1:] >= 0))
    measured = np.mean(np.diff(up)) * h
    assert measured == pytest.approx(period, rel=1e-3)


@pytest.mark.parametrize('scheme', [Scheme.A, Scheme.C])
def test_damped_energy_never_rises(sphere, scheme):
    model = build_model(sphere, scheme=scheme, material=Material.tissue(gravity_m_s2=(0, 0, 0)))
    rng = np.random.default_rng(1)
    state, nxt = model.state(), model.state()
    state.particle_q += rng.normal(scale=1e-3, size=state.particle_q.shape)
    integ = ImplicitEuler(model, newton_iterations=3, cg_tolerance=1e-10)
    energy = [model.energy(state)['total']]
    for _ in range(200):
        integ.step(state, nxt, 1e-3)
        state, nxt = nxt, state
        energy.append(model.energy(state)['total'])
    energy = np.array(energy)
    assert np.all(np.diff(energy) <= 1e-12 * energy[0])
    assert energy[-1] < 0.5 * energy[0]


@pytest.mark.parametrize('kind', ['semi_implicit_euler', 'implicit_euler'],
                         ids=['semi_implicit', 'implicit'])
def test_rest_stays_at_rest(sphere, kind):
    model = build_model(sphere, material=Material.tissue(gravity_m_s2=(0, 0, 0)))
    integrator = make_integrator(kind, model)
    state, nxt = model.state(), model.state()
    for _ in range(50):
        integrator.step(state, nxt, 1e-3)
        state, nxt = nxt, state
    assert np.abs(state.particle_q - model.particle_rest_q).max() < 1e-14
    assert np.abs(state.particle_qd).max() < 1e-11


def test_fixed_nodes_do_not_move():
    phantom = shapes.breast_phantom(3)
    model = build_model(phantom.mesh, fixed_nodes=phantom.fixed, material=Material.tissue())
    for integ in (SemiImplicitEuler(model), ImplicitEuler(model)):
        sim = Simulation(model, integ)
        sim.control.set_force(phantom.apex, (0.0, 0.0, -0.5))
        for _ in range(20):
            sim.step(0.005)
        d = np.abs(sim.state.particle_q - model.particle_rest_q)
        assert d[phantom.fixed].max() == 0.0
        assert d[phantom.apex].max() > 1e-5


def test_spring_forces_are_equal_and_opposite(sphere):
    """Without anchors and gravity the internal forces sum to zero."""
    material = Material.paper(inner_modulus_pa=0.0, gravity_m_s2=(0, 0, 0))
    model = build_model(sphere, material=material)
    rng = np.random.default_rng(3)
    q = model.particle_rest_q + rng.normal(scale=2e-3, size=model.particle_rest_q.shape)
    qd = rng.normal(scale=0.1, size=q.shape)
    f = np.zeros_like(q)
    n = model.particle_count
    springs, _ = kernels.spring_arrays(model)
    # Spring damping beta = 0.01 s on, nodal (Rayleigh mass) damping and gravity off.
    body = kernels.node_arrays(model)._replace(damping=np.zeros(n), stiffness_damping=0.01,
                                               use_gravity=False)
    kernels.total_forces(q, qd, f, np.arange(n, dtype=springs.si.dtype), n, tuple(springs),
                         springs.si.shape[0], tuple(body), kernels.no_inputs(n),
                         np.zeros((5, kernels.SPRING_BLOCK)))
    assert np.abs(f.sum(axis=0)).max() < 1e-12 * np.abs(f).max() * len(f)


def test_explicit_auto_substeps_respect_stability_bound(sphere):
    model = build_model(sphere, material=Material.tissue())
    integ = SemiImplicitEuler(model)
    n = integ.substeps_for(0.01)
    assert 0.01 / n <= model.stable_dt_explicit()
    assert 0.01 / (n - 1) > 0.9 * model.stable_dt_explicit() if n > 1 else True


def test_blow_up_is_detected_and_recovered(sphere):
    model = build_model(sphere, material=Material.tissue())
    sim = Simulation(model, SemiImplicitEuler(model, substeps=1))
    sim.control.set_force(0, (0.0, 0.0, -1.0))
    for _ in range(50):
        sim.step(0.01)                          # far above the explicit limit
    assert sim.health.recoveries > 0
    assert 'recovered' in sim.health.last_recovery
    assert np.all(np.isfinite(sim.state.particle_q))


def test_unrecoverable_blow_up_raises_with_step_and_cause(sphere):
    model = build_model(sphere, material=Material.tissue())
    sim = Simulation(model, SemiImplicitEuler(model, substeps=1), max_recoveries_per_step=0)
    sim.control.set_force(0, (0.0, 0.0, -1.0))
    with pytest.raises(SimulationDiverged, match='diverged at step') as info:
        for _ in range(200):
            sim.step(0.01)
    assert info.value.cause in ('non-finite state', 'energy growth', 'runaway displacement')
    assert np.all(np.isfinite(sim.state.particle_q))    # last good state kept


@pytest.mark.parametrize('bad', [0.0, -1e-3, float('nan'), float('inf'), 'x', True])
def test_bad_dt_raises(sphere, bad):
    model = build_model(sphere)
    with pytest.raises(ValueError, match='dt'):
        SemiImplicitEuler(model).step(model.state(), model.state(), bad)


def test_bad_material_raises():
    with pytest.raises(ValueError, match='mass_kg'):
        Material(mass_kg=-1)
    with pytest.raises(ValueError, match='inner_modulus_pa'):
        Material(inner_modulus_pa=float('nan'))
    with pytest.raises(ValueError, match='scheme'):
        Scheme.parse('D')


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2 ** 16), amp=st.floats(0.0, 0.3),
       scheme=st.sampled_from(list(Scheme)))
def test_properties_on_random_star_shapes(seed, amp, scheme):
    base = shapes.icosphere(2, 1.0)
    rng = np.random.default_rng(seed)
    radial = 1.0 + amp * rng.uniform(-1, 1, size=base.vertex_count)
    mesh = validate_surface(base.vertices * radial[:, None], base.faces)
    mass, k = estimate_properties(mesh.vertices, mesh.faces, centre=np.zeros(3), scheme=scheme,
                                  total_mass_kg=2.0, inner_modulus_pa=5.0)
    assert mass.sum() == pytest.approx(2.0, rel=1e-12)
    assert np.all(mass > 0) and np.all(np.isfinite(k)) and np.all(k > 0)
    assert mesh.volume() == pytest.approx(trimesh.Trimesh(mesh.vertices, mesh.faces).volume,
                                          rel=1e-10)


def test_local_centres_reduce_to_the_sphere_centre():
    from deformable_sim.local_centres import local_centres
    mesh = shapes.irregular_sphere(3, 0.05)
    centres, thickness = local_centres(mesh.vertices, mesh.faces)
    # Centroids are not circumcentres: on coarse irregular triangles the ray misses the
    # centre by a few percent of R.
    assert np.abs(centres).max() < 0.1 * 0.05
    tri = mesh.vertices[mesh.faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    assert np.sum(area * thickness / 6) == pytest.approx(mesh.volume(), rel=0.02)
    mass, k = estimate_properties(mesh.vertices, mesh.faces, centre=np.zeros(3), scheme='C',
                                  total_mass_kg=1.0, inner_modulus_pa=1.0, centre_mode='local')
    ratio = mass / k
    assert mass.sum() == pytest.approx(1.0) and np.ptp(ratio) / ratio.mean() < 0.05


def test_cow_local_centres_lie_inside_and_give_positive_properties():
    from deformable_sim.local_centres import local_centres
    from deformable_sim.mesh import winding_number
    cow = load_mesh(COW)
    centres, thickness = local_centres(cow.vertices, cow.faces)
    assert np.all(thickness > 0)
    sample = centres[::50]
    inside = [winding_number(cow.vertices, cow.faces, c) > 0.5 for c in sample]
    assert np.mean(inside) > 0.95
    with pytest.warns(UserWarning, match='mid-thickness centre'):
        model = build_model(cow, scheme=Scheme.C)
    assert np.all(model.particle_mass > 0) and np.all(model.inner_stiffness > 0)


def test_integrators_are_bound_to_their_model(sphere):
    model = build_model(sphere)
    other = build_model(sphere, material=Material.tissue())
    integ = make_integrator('implicit_euler', model, cg_tolerance=1e-4)
    assert integ.model is model and integ.kind == 'implicit_euler'
    twin = integ.with_model(other)
    assert twin.model is other and twin.options() == integ.options()
    with pytest.raises(ValueError, match='bound to another model'):
        Simulation(other, integ)
    with pytest.raises(TypeError, match='no model argument'):
        integ.step(model, model.state(), model.state(), 1e-3)
    sim = Simulation(model, integ)
    sim.set_integrator_options(newton_iterations=2, substeps=7)   # substeps: not its option
    assert integ.newton_iterations == 2
    with pytest.raises(ValueError, match='cg_tolerance'):
        sim.set_integrator_options(cg_tolerance=2.0)
    assert sim.with_model(other).integrator.options() == integ.options()
