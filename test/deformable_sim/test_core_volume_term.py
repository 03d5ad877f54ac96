"""Volume preservation (bulk modulus) beyond the paper: a pressure that keeps V near V0."""
import numpy as np
import pytest

from deformable_sim import ImplicitEuler, Material, SemiImplicitEuler, build_model, shapes
from deformable_sim import kernels
from deformable_sim.simulation import Simulation


@pytest.fixture(scope='module')
def sphere():
    return shapes.irregular_sphere(3, 0.05)


def test_pressure_force_is_minus_the_energy_gradient(sphere):
    rng = np.random.default_rng(4)
    q = sphere.vertices + rng.normal(scale=1e-3, size=sphere.vertices.shape)
    kappa, v0 = 3e7, sphere.volume()
    f = np.zeros_like(q)
    g = np.zeros_like(q)
    kernels.volume_forces_add(q, f, (sphere.faces, kappa, v0, g))

    def energy(x):
        return 0.5 * kappa * (sphere.__class__(x, sphere.faces).volume() - v0) ** 2

    eps = 1e-7
    for node in (0, 17, 300):
        for c in range(3):
            qp, qm = q.copy(), q.copy()
            qp[node, c] += eps
            qm[node, c] -= eps
            fd = -(energy(qp) - energy(qm)) / (2 * eps)
            assert f[node, c] == pytest.approx(fd, rel=1e-5, abs=1e-12)
    assert np.abs(f.sum(axis=0)).max() < 1e-9 * np.abs(f).max()   # a pressure has no net force


@pytest.mark.parametrize('integrator', [ImplicitEuler, SemiImplicitEuler],
                         ids=['implicit', 'semi_implicit'])
def test_bulk_modulus_keeps_the_volume_under_a_point_force(sphere, integrator):
    results = {}
    for bulk in (0.0, 30000.0):
        material = Material.tissue(gravity_m_s2=(0, 0, 0), bulk_modulus_pa=bulk)
        model = build_model(sphere, material=material, centre=(0, 0, 0))
        sim = Simulation(model, integrator(model))
        top = int(np.argmax(sphere.vertices[:, 2]))
        sim.control.set_force(top, (0.0, 0.0, -3.0))
        steps = 60 if integrator is ImplicitEuler else 15
        late = []
        for k in range(steps):
            sim.step(0.01)
            if k >= steps // 2:
                late.append(abs(sim.volume_variation_pct()))
        assert np.all(np.isfinite(sim.state.particle_q))
        results[bulk] = float(np.mean(late))
    assert results[30000.0] < 0.2 * results[0.0]


def test_damped_energy_never_rises_with_the_volume_term(sphere):
    material = Material.tissue(gravity_m_s2=(0, 0, 0), bulk_modulus_pa=30000.0)
    model = build_model(sphere, material=material, centre=(0, 0, 0))
    rng = np.random.default_rng(9)
    state, nxt = model.state(), model.state()
    state.particle_q *= 1.02                                   # inflated: pressure pulls in
    state.particle_q += rng.normal(scale=2e-4, size=state.particle_q.shape)
    integ = ImplicitEuler(model, newton_iterations=3, cg_tolerance=1e-10)
    energy = [model.energy(state)['total']]
    for _ in range(100):
        integ.step(state, nxt, 1e-3)
        state, nxt = nxt, state
        energy.append(model.energy(state)['total'])
    energy = np.array(energy)
    assert np.all(np.diff(energy) <= 1e-9 * energy[0])
    assert model.energy(state)['volume'] < 0.1 * model.energy(model.state().__class__(
        model.particle_rest_q * 1.02, np.zeros_like(model.particle_rest_q)))['volume']


def test_bad_bulk_modulus_raises():
    with pytest.raises(ValueError, match='bulk_modulus_pa'):
        Material(bulk_modulus_pa=-1.0)
