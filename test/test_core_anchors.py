"""Floating anchors: the body moves and turns as a whole, deformation is still resisted."""
import numpy as np
import pytest

from deformable_sim import ImplicitEuler, Material, SemiImplicitEuler, build_model, shapes
from deformable_sim.anchors import FloatingAnchors


@pytest.fixture
def sphere():
    return shapes.irregular_sphere(3, 0.05)


def test_free_fall_with_inner_springs_is_rigid(sphere):
    material = Material.tissue(mass_damping_per_s=0.0, stiffness_damping_s=0.0)
    model = build_model(sphere, material=material, centre=(0, 0, 0))
    anchors = FloatingAnchors(model)
    integ = ImplicitEuler(cg_tolerance=1e-12)
    state, nxt = model.state(), model.state()
    h, steps = 1e-3, 200
    for _ in range(steps):
        anchors.update(state.particle_q, state.particle_qd, h)
        integ.step(model, state, nxt, h)
        state, nxt = nxt, state
    t = h * steps
    drop = -(state.particle_q - model.particle_rest_q)[:, 2]
    assert np.allclose(drop, 0.5 * 9.81 * t * t, atol=9.81 * t * h)
    assert np.ptp(drop) < 1e-6 * 0.05


@pytest.mark.parametrize('integrator, lead', [(ImplicitEuler(cg_tolerance=1e-10), 1.0),
                                               (SemiImplicitEuler(substeps=1), 0.0)],
                         ids=['implicit', 'semi_implicit'])
def test_spin_and_drift_are_not_resisted(sphere, integrator, lead):
    material = Material.tissue(mass_damping_per_s=0.0, stiffness_damping_s=0.0,
                               gravity_m_s2=(0, 0, 0))
    model = build_model(sphere, material=material, centre=(0, 0, 0))
    anchors = FloatingAnchors(model)
    state, nxt = model.state(), model.state()
    omega = np.array([0.0, 0.0, 2.0])                           # rad/s about z
    state.particle_qd[:] = np.cross(omega, state.particle_q) + (0.1, 0.0, 0.0)
    ke0 = model.energy(state)['kinetic']
    h = 1e-3 if lead else 0.5 * model.stable_dt_explicit()
    steps = int(round(0.1 / h))
    for _ in range(steps):
        anchors.update(state.particle_q, state.particle_qd, lead * h)
        integrator.step(model, state, nxt, h)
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
