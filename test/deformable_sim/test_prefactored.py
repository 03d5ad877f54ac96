"""PrefactoredImplicitEuler against closed forms, ImplicitEuler's converged result and
invariants; bounds on work per step (substep cap, CG cap reported). No timing thresholds.
"""
import os
import warnings

import numpy as np
import pytest

from deformable_sim import Material, Scheme, build_model, load_mesh, shapes
from deformable_sim.contact import ToolContact
from deformable_sim.integrators import (CompiledImplicitEuler, ImplicitEuler, IntegratorKind,
                                        SemiImplicitEuler,
                                        SolverCapWarning, SubstepCapExceeded,
                                        default_integrator, make_integrator)
from deformable_sim.prefactored import (FactorKind, PrefactoredImplicitEuler,
                                        constant_part_matrix)
from deformable_sim.simulation import Simulation
from repo_paths import MESHES
from stepping import run_steps

pytest.importorskip('cholespy')

DATA = os.fspath(MESHES)
TIGHT = dict(newton_iterations=4, tolerance=1e-12, max_iterations=2000)


@pytest.fixture(scope='module')
def sphere():
    return shapes.irregular_sphere(2, 0.05)


def test_constant_part_is_the_rest_hessian_along_springs(sphere):
    """REST_HESSIAN P is A at rest; ISOTROPIC P agrees with it on rigid translations."""
    model = build_model(sphere, material=Material.tissue())
    integ = PrefactoredImplicitEuler(model, 1e-3)
    integ.work.qk[:] = model.particle_rest_q
    integ._hessian_blocks(integ.full_set, 1e-3, integ._inputs(None))
    x = np.random.default_rng(1).normal(size=(model.particle_count, 3))
    y = np.zeros_like(x)
    integ._matvec(integ.full_set, 0.0, x, y)
    p3 = constant_part_matrix(model, 1e-3, FactorKind.REST_HESSIAN)
    assert np.abs(p3 @ x.reshape(-1) - y.reshape(-1)).max() < 1e-12 * np.abs(y).max()
    p1 = constant_part_matrix(model, 1e-3, FactorKind.ISOTROPIC)
    ones = np.ones(model.particle_count)
    mass_part = model.particle_mass * (1 + 1e-3 * model.mass_damping_per_s) \
        + (1e-3 * model.stiffness_damping_s + 1e-6) * model.inner_stiffness
    assert np.allclose(p1 @ ones, mass_part, rtol=1e-10, atol=1e-18)


@pytest.mark.parametrize('kind', list(FactorKind))
def test_free_fall_is_half_g_t_squared(sphere, kind):
    mat = Material.paper(surface_modulus_pa=0.0, inner_modulus_pa=0.0, mass_damping_per_s=0.0,
                         stiffness_damping_s=0.0)
    model = build_model(sphere, material=mat)
    dt, steps = 1e-3, 100
    integ = PrefactoredImplicitEuler(model, dt, factor_kind=kind, **TIGHT)
    s = run_steps(integ, model, steps, dt)
    t = dt * steps
    drop = model.particle_rest_q[:, 2] - s.particle_q[:, 2]
    # Backward Euler: x_n = -g h^2 n (n + 1) / 2 exactly.
    assert np.allclose(drop, 9.81 * dt * dt * steps * (steps + 1) / 2, rtol=1e-9)
    assert drop.mean() == pytest.approx(0.5 * 9.81 * t * t, rel=0.02)


@pytest.mark.parametrize('scheme', [Scheme.A, Scheme.C])
def test_sag_equilibrium_equals_implicit_euler(sphere, scheme):
    model = build_model(sphere, scheme=scheme, material=Material.tissue())
    dt, steps = 5e-3, 300
    a = run_steps(PrefactoredImplicitEuler(model, dt, **TIGHT), model, steps, dt)
    b = run_steps(ImplicitEuler(model, newton_iterations=4, cg_tolerance=1e-12,
                                cg_max_iterations=5000), model, steps, dt)
    sag = np.abs(b.particle_q - model.particle_rest_q).max()
    assert sag > 1e-5
    assert np.abs(a.particle_q - b.particle_q).max() < 1e-8 * sag


def test_converged_trajectory_equals_implicit_euler_with_volume_term_and_fixed_nodes():
    phantom = shapes.breast_phantom(2)
    model = build_model(phantom.mesh, fixed_nodes=phantom.fixed,
                        material=Material.tissue(bulk_modulus_pa=2e4))
    ctl = model.control()
    ctl.set_force(phantom.apex, (0.0, 0.1, -1.0))
    dt = 2e-3
    a = run_steps(PrefactoredImplicitEuler(model, dt, **TIGHT), model, 40, dt, ctl)
    b = run_steps(ImplicitEuler(model, newton_iterations=4, cg_tolerance=1e-12,
                                cg_max_iterations=5000), model, 40, dt, ctl)
    disp = np.abs(b.particle_q - model.particle_rest_q).max()
    assert disp > 1e-4
    assert np.abs(a.particle_q - b.particle_q).max() < 1e-7 * disp
    assert np.all(a.particle_q[phantom.fixed] == model.particle_rest_q[phantom.fixed])


def test_contact_attachment_force_matches_implicit_euler(sphere):
    model = build_model(sphere, material=Material.tissue().with_gravity(False))
    top = int(np.argmax(model.particle_rest_q[:, 2]))
    dt = 2e-3
    results = []
    for integ in (PrefactoredImplicitEuler(model, dt, **TIGHT),
                  ImplicitEuler(model, newton_iterations=4, cg_tolerance=1e-12,
                                cg_max_iterations=5000)):
        tool = ToolContact(model, radius_m=0.008)
        ctl = model.control()
        s0, s1 = model.state(), model.state()
        forces = []
        for k in range(40):
            dev = model.particle_rest_q[top] + (0.0, 0.0, 0.008 - 0.004 * min(1.0, k / 20))
            res = tool.update(dev, s0.particle_q, ctl)
            forces.append(res.force_n.copy())
            integ.step(s0, s1, dt, ctl)
            s0, s1 = s1, s0
        results.append(np.array(forces))
    fa, fb = results
    assert np.abs(fb).max() > 0.1
    assert np.abs(fa - fb).max() < 1e-6 * np.abs(fb).max()


@pytest.mark.parametrize('bulk', [0.0, 2e4])
def test_damped_energy_never_rises(sphere, bulk):
    model = build_model(sphere, material=Material.tissue(bulk_modulus_pa=bulk)
                        .with_gravity(False))
    rng = np.random.default_rng(3)
    s0, s1 = model.state(), model.state()
    s0.particle_q += rng.normal(scale=2e-3, size=s0.particle_q.shape)
    integ = PrefactoredImplicitEuler(model, 5e-3, **TIGHT)
    energy = [model.energy(s0)['total']]
    for _ in range(40):
        integ.step(s0, s1, 5e-3)
        s0, s1 = s1, s0
        energy.append(model.energy(s0)['total'])
    energy = np.array(energy)
    assert energy[-1] < 0.5 * energy[0]
    assert np.all(np.diff(energy) <= 1e-9 * energy[0])


def test_rest_stays_at_rest(sphere):
    model = build_model(sphere, material=Material.tissue().with_gravity(False))
    integ = PrefactoredImplicitEuler(model, 1e-3)
    s = run_steps(integ, model, 20, 1e-3)
    assert np.abs(s.particle_q - model.particle_rest_q).max() < 1e-15
    assert np.abs(s.particle_qd).max() < 1e-12
    assert integ.stats.cg_capped == 0


def test_new_dt_refactors_and_prepare_reports_the_cost(sphere):
    model = build_model(sphere, material=Material.tissue())
    integ = PrefactoredImplicitEuler(model)
    assert integ.factor is None
    f1 = integ.prepare(1e-3)
    assert f1.factor_time_s > 0 and f1.dt == 1e-3
    assert integ.prepare(1e-3) is f1
    integ.step(model.state(), model.state(), 2e-3)
    assert integ.factor is not f1 and integ.factor.dt == 2e-3


@pytest.mark.parametrize('bulk', [0.0, 2e4])
def test_hot_path_allocates_nothing(bulk, traced_peak):
    """As the other integrators' allocation test: the traced peak over 50 steps stays far
    below one (N, 3) array.
    """
    model = build_model(shapes.icosphere(4, 0.05), material=Material.tissue(bulk_modulus_pa=bulk))
    one_array = model.particle_count * 3 * 8
    ctl = model.control()
    ctl.set_force(5, (0.0, 0.0, -0.2))
    ctl.set_attachments([7], [[0.0, 0.0, 0.049]], 100.0)
    integ = PrefactoredImplicitEuler(model, 1e-3)
    s0, s1 = model.state(), model.state()
    assert traced_peak(lambda: integ.step(s0, s1, 1e-3, ctl), 50) < one_array / 8
    sim = Simulation(model, PrefactoredImplicitEuler(model, 1e-3))
    sim.control.set_force(5, (0.0, 0.0, -0.2))
    assert traced_peak(lambda: sim.step(1e-3), 50) < one_array / 8


def test_pcg_cap_is_reported_and_warned(sphere):
    model = build_model(sphere, material=Material.tissue())
    ctl = model.control()
    ctl.set_force(0, (0.0, 0.0, -1.0))
    integ = PrefactoredImplicitEuler(model, 1e-2, tolerance=1e-12, max_iterations=1)
    with pytest.warns(SolverCapWarning, match='max_iterations=1'):
        stats = integ.step(model.state(), model.state(), 1e-2, ctl)
    assert stats.cg_capped == 1 and stats.cg_iterations == 1
    assert stats.cg_residual > 1e-12
    assert integ.capped_solves == 1
    sim = Simulation(model, integ)
    sim.control.set_force(0, (0.0, 0.0, -1.0))
    with warnings.catch_warnings():
        warnings.simplefilter('error')     # warned once per model: no second warning
        for _ in range(3):
            sim.step(1e-2)
    assert sim.health.capped_solves == 3
    assert sim.health.cg_residual > 1e-12


def test_implicit_euler_cg_cap_is_reported_and_warned(sphere):
    model = build_model(sphere, material=Material.tissue())
    ctl = model.control()
    ctl.set_force(0, (0.0, 0.0, -1.0))
    integ = ImplicitEuler(model, cg_tolerance=1e-12, cg_max_iterations=2)
    with pytest.warns(SolverCapWarning, match='cg_max_iterations=2'):
        stats = integ.step(model.state(), model.state(), 1e-2, ctl)
    assert stats.cg_capped == 1 and stats.cg_iterations == 2
    assert integ.capped_steps == 1
    ok = ImplicitEuler(model, cg_tolerance=1e-6, cg_max_iterations=500).step(
        model.state(), model.state(), 1e-2, ctl)
    assert ok.cg_capped == 0


def test_explicit_substep_cap_raises_before_stepping(sphere):
    model = build_model(sphere, material=Material.tissue())
    integ = SemiImplicitEuler(model, max_substeps=10)
    needed = SemiImplicitEuler(model, max_substeps=None).substeps_for(1e-2)
    assert needed > 10
    s0, s1 = model.state(), model.state()
    with pytest.raises(SubstepCapExceeded, match=f'need {needed} substeps') as info:
        integ.step(s0, s1, 1e-2)
    assert info.value.needed == needed and info.value.cap == 10
    assert s1.step_count == 0 and np.all(s1.particle_q == model.particle_rest_q)
    with pytest.raises(ValueError, match='max_substeps'):
        SemiImplicitEuler(model, substeps=20, max_substeps=10)
    with pytest.raises(ValueError, match='max_substeps'):
        SemiImplicitEuler(model, max_substeps=0)
    SemiImplicitEuler(model, max_substeps=None).step(s0, s1, 1e-2)   # no cap: runs


def test_simulation_default_is_implicit_and_recovery_respects_the_cap(sphere):
    model = build_model(sphere, material=Material.tissue())
    sim = Simulation(model)
    assert isinstance(sim.integrator, CompiledImplicitEuler)
    assert isinstance(default_integrator(model), CompiledImplicitEuler)
    assert isinstance(make_integrator('prefactored_implicit_euler', model, tolerance=1e-3),
                      PrefactoredImplicitEuler)
    assert isinstance(make_integrator(IntegratorKind.PREFACTORED_IMPLICIT_EULER, model),
                      PrefactoredImplicitEuler)
    with pytest.raises(ValueError, match='integrator'):
        make_integrator('nope', model)
    sim.step(1e-2)
    assert sim.health.integrator == 'compiled_implicit_euler'
    capped = Simulation(model, SemiImplicitEuler(model, substeps=1, max_substeps=3))
    plan = capped._retry_plan(1e-2)
    assert all(not isinstance(r, SemiImplicitEuler) for r, _ in plan)


@pytest.mark.skipif(not os.path.exists(os.path.join(DATA, 'liver-smooth.obj')),
                    reason='test/data/meshes/liver-smooth.obj not present')
def test_real_mesh_liver_matches_implicit_euler_and_explicit_would_exceed_the_cap():
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', UserWarning)       # not star-shaped: local centres
        mesh = load_mesh(os.path.join(DATA, 'liver-smooth.obj'), scale=0.01)
        model = build_model(mesh, material=Material.tissue())
    dt = 1e-3
    assert SemiImplicitEuler(model, max_substeps=None).substeps_for(3.3e-3) > 100
    top = int(np.argmax(model.particle_rest_q[:, 2]))
    ctl = model.control()
    ctl.set_force(top, (0.0, 0.0, -0.05))
    a = run_steps(PrefactoredImplicitEuler(model, dt, newton_iterations=2, tolerance=1e-11,
                                           max_iterations=3000), model, 15, dt, ctl)
    b = run_steps(ImplicitEuler(model, newton_iterations=2, cg_tolerance=1e-11,
                                cg_max_iterations=20000),
                  model, 15, dt, ctl)
    disp = np.abs(b.particle_q - model.particle_rest_q).max()
    assert disp > 1e-5
    assert np.abs(a.particle_q - b.particle_q).max() < 1e-6 * disp
