"""Floating anchors: the body moves and turns as a whole, deformation is still resisted."""
import os

import numpy as np
import pytest

from deformable_sim import Material, build_model, load_mesh, make_integrator, shapes
from deformable_sim.anchors import FloatingAnchors
from repo_paths import MESHES


@pytest.fixture
def sphere():
    return shapes.irregular_sphere(3, 0.05)


def test_free_fall_with_inner_springs_is_rigid(sphere):
    material = Material.tissue(mass_damping_per_s=0.0, stiffness_damping_s=0.0)
    model = build_model(sphere, material=material, centre=(0, 0, 0))
    anchors = FloatingAnchors(model)
    integ = make_integrator('implicit_euler', model, cg_tolerance=1e-12)
    state, nxt = model.state(), model.state()
    h, steps = 1e-3, 200
    for _ in range(steps):
        anchors.update(state.particle_q, state.particle_qd, h)
        integ.step(state, nxt, h)
        state, nxt = nxt, state
    t = h * steps
    drop = -(state.particle_q - model.particle_rest_q)[:, 2]
    assert np.allclose(drop, 0.5 * 9.81 * t * t, atol=9.81 * t * h)
    assert np.ptp(drop) < 1e-6 * 0.05


@pytest.mark.parametrize('kind, options, lead', [
    ('implicit_euler', {'cg_tolerance': 1e-10}, 1.0),
    ('semi_implicit_euler', {'substeps': 1}, 0.0)], ids=['implicit', 'semi_implicit'])
def test_spin_and_drift_are_not_resisted(sphere, kind, options, lead):
    material = Material.tissue(mass_damping_per_s=0.0, stiffness_damping_s=0.0,
                               gravity_m_s2=(0, 0, 0))
    model = build_model(sphere, material=material, centre=(0, 0, 0))
    integrator = make_integrator(kind, model, **options)
    anchors = FloatingAnchors(model)
    state, nxt = model.state(), model.state()
    omega = np.array([0.0, 0.0, 2.0])                           # rad/s about z
    state.particle_qd[:] = np.cross(omega, state.particle_q) + (0.1, 0.0, 0.0)
    ke0 = model.energy(state)['kinetic']
    h = 1e-3 if lead else 0.5 * model.stable_dt_explicit()
    steps = int(round(0.1 / h))
    for _ in range(steps):
        anchors.update(state.particle_q, state.particle_qd, lead * h)
        integrator.step(state, nxt, h)
        state, nxt = nxt, state
    t = steps * h
    angle = np.arctan2(anchors.rotation[1, 0], anchors.rotation[0, 0])
    assert angle == pytest.approx(2.0 * t, rel=0.02)            # turned by omega t
    assert anchors.centre[0] == pytest.approx(0.1 * t, rel=0.02)
    assert model.energy(state)['kinetic'] == pytest.approx(ke0, rel=0.02)


def test_deformation_is_still_resisted(sphere):
    model = build_model(sphere, material=Material.tissue(gravity_m_s2=(0, 0, 0)),
                        centre=(0, 0, 0))
    anchors = FloatingAnchors(model)
    q = model.particle_rest_q.copy()
    q[:, 2] *= 0.9                                              # squash by 10 %
    anchors.update(q)
    stretch = np.linalg.norm(q - model.inner_anchor, axis=1)
    assert stretch.max() > 1e-3                                 # anchors do not follow a squash


def test_fixed_nodes_are_refused():
    phantom = shapes.breast_phantom(2)
    model = build_model(phantom.mesh, fixed_nodes=phantom.fixed)
    with pytest.raises(ValueError, match='fixed nodes'):
        FloatingAnchors(model)


LIVER = os.fspath(MESHES / 'liver-smooth.obj')


@pytest.fixture(scope='module')
def free_liver():
    """The smooth liver with scheme C: per-triangle centres, so m_i / K_i varies 5-11x."""
    mesh = load_mesh(LIVER, scale=0.01)
    material = Material.tissue(mass_damping_per_s=0.0, stiffness_damping_s=0.0,
                               gravity_m_s2=(0, 0, 0))
    with pytest.warns(UserWarning, match='mid-thickness centre'):
        model = build_model(mesh, scheme='C', material=material)
    ratio = model.particle_mass / model.inner_stiffness
    assert ratio.max() > 2 * ratio.min()          # where a mass-weighted fit made momentum
    return model


def _momenta(model, state):
    m = model.particle_mass
    c = m @ state.particle_q / m.sum()
    p = m @ state.particle_qd
    ang = np.sum(np.cross(state.particle_q - c, m[:, None] * state.particle_qd), axis=0)
    return p, ang


def test_anchor_forces_have_no_net_force_or_torque(free_liver):
    model = free_liver
    anchors = FloatingAnchors(model)
    rng = np.random.default_rng(0)
    q = model.particle_rest_q * (1.1, 0.95, 0.85) + 0.002 * rng.standard_normal(
        model.particle_rest_q.shape)                                   # deformed, shifted
    anchors.update(q)
    force = model.inner_stiffness[:, None] * (model.inner_anchor - q)
    scale = np.sum(np.linalg.norm(force, axis=1))
    assert np.linalg.norm(force.sum(axis=0)) < 1e-12 * scale
    com = model.particle_mass @ q / model.particle_mass.sum()
    torque = np.sum(np.cross(q - com, force), axis=0)
    assert np.linalg.norm(torque) < 1e-12 * scale * np.ptp(q, axis=0).max()


def test_free_body_keeps_linear_and_angular_momentum(free_liver):
    """Released from a squash with spin and drift: momentum stays at round-off."""
    model = free_liver
    anchors = FloatingAnchors(model)
    integrator = make_integrator('semi_implicit_euler', model, substeps=1)
    h = 0.5 * model.stable_dt_explicit()
    state, nxt = model.state(), model.state()
    com0 = model.particle_mass @ model.particle_rest_q / model.particle_mass.sum()
    state.particle_q[:] = com0 + (model.particle_rest_q - com0) * (1.0, 1.0, 0.9)
    state.particle_qd[:] = np.cross((0.0, 0.0, 1.0), state.particle_q - com0) + (0.05, 0, 0)
    p0, ang0 = _momenta(model, state)
    size = np.linalg.norm(p0) + np.linalg.norm(ang0) / 0.1            # liver about 0.1 m
    for _ in range(1000):
        anchors.update(state.particle_q)                               # the substep's positions
        integrator.step(state, nxt, h)
        state, nxt = nxt, state
    p, ang = _momenta(model, state)
    assert np.linalg.norm(state.particle_q - model.inner_anchor) > 1e-4   # it deformed
    assert np.linalg.norm(p - p0) < 1e-10 * size
    assert np.linalg.norm(ang - ang0) < 1e-10 * size * 0.1
