"""CompiledImplicitEuler (the whole backward-Euler step in one compiled call) against
ImplicitEuler's launches and a converged reference; contact attachments in the
prefactored integrator without refactoring; no allocation per step. No timing thresholds.
"""
import dataclasses
import os
import warnings

import numpy as np
import pytest

from deformable_sim import Material, build_model, load_mesh, shapes
from deformable_sim.integrators import (CompiledImplicitEuler, ImplicitEuler, IntegratorKind,
                                        default_integrator, make_integrator)
from repo_paths import MESHES
from stepping import run_steps

LIVER = os.path.join(os.fspath(MESHES), 'liver-smooth.obj')


@pytest.fixture(scope='module')
def sphere():
    return shapes.irregular_sphere(2, 0.05)


@pytest.fixture(scope='module')
def liver_model():
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', UserWarning)       # not star-shaped: local centres
        mesh = load_mesh(LIVER, scale=0.01)
        return build_model(mesh, material=Material.tissue())


@pytest.mark.parametrize('bulk, fixed', [(0.0, None), (2e4, None), (0.0, [0, 1, 2])])
def test_fused_step_equals_implicit_euler_launches(sphere, bulk, fixed, press):
    """Same settings, same iterates: the fused force terms and PCG are ImplicitEuler's."""
    mat = Material.tissue(bulk_modulus_pa=bulk)
    model = build_model(sphere, material=mat, fixed_nodes=fixed)
    ctl = press(model)
    top = int(np.argmax(model.particle_rest_q[:, 2]))
    ctl.set_attachments([top], model.particle_rest_q[top:top + 1] - [0.0, 0.0, 0.002], 500.0)
    opts = dict(newton_iterations=2, cg_tolerance=1e-6, cg_max_iterations=40)
    a = CompiledImplicitEuler(model, step_relative=False, pair_threshold=0.0,  # block Jacobi
                              **opts)
    b = ImplicitEuler(model, **opts)
    sa, sb = run_steps(a, model, 20, 1e-3, ctl), run_steps(b, model, 20, 1e-3, ctl)
    disp = np.abs(sb.particle_q - model.particle_rest_q).max()
    assert disp > 1e-5
    assert np.abs(sa.particle_q - sb.particle_q).max() <= 1e-9 * disp
    assert np.abs(sa.particle_qd - sb.particle_qd).max() <= 1e-7 * np.abs(sb.particle_qd).max()
    assert a.stats.newton_iterations == b.stats.newton_iterations
    assert a.stats.cg_iterations == b.stats.cg_iterations
    assert a.stats.external_work_j == pytest.approx(b.stats.external_work_j, rel=1e-6)
    if fixed:
        assert np.all(sa.particle_q[fixed] == model.particle_rest_q[fixed])


def _pressed_case(sphere, press):
    """(model, control, integrator, state) after 5 pressed steps of 1 ms: fixed nodes, an
    attachment and the volume term, the cases the kernel's product and build must cover.
    """
    model = build_model(sphere, material=Material.tissue(bulk_modulus_pa=2e4),
                        fixed_nodes=[0, 1, 2])
    ctl = press(model)
    top = int(np.argmax(model.particle_rest_q[:, 2]))
    ctl.set_attachments([top], model.particle_rest_q[top:top + 1] - [0.0, 0.0, 0.002], 500.0)
    integ = CompiledImplicitEuler(model)
    return model, ctl, integ, run_steps(integ, model, 5, 1e-3, ctl)


def test_laplacian_product_equals_the_block_product(sphere, press):
    """The step's product (one block per spring, p . A p summed in its passes) is sym_matvec's
    on the diagonal blocks of the same Newton system, with fixed nodes, an attachment, a
    point contact and the volume term.
    """
    from deformable_sim import implicit_kernels as ik
    model, ctl, integ, s = _pressed_case(sphere, press)
    a, w, h = integ.full_set, integ.work, 1e-3
    tri = model.tri_indices[:1]
    ctl = dataclasses.replace(ctl)
    ctl.set_contacts(tri, [[0.2, 0.3, 0.5]], [[0.0, 0.6, 0.8]], 800.0, [[0.0, 0.0, 0.049]],
                     tangential_stiffness=300.0)
    inputs = integ._inputs(ctl)
    bnorm = ik._newton_system(s.particle_q, s.particle_qd, a.nodes, a.node_count, a.springs,
                              a.spring_count, integ._body, inputs, integ._volume, integ._work, h,
                              integ._spring_rows)
    assert bnorm == pytest.approx(np.linalg.norm(w.rhs[a.nodes]), rel=1e-12)
    kh2 = h * h * model.volume_stiffness
    p = np.zeros_like(w.p)
    p[a.nodes] = np.random.default_rng(1).standard_normal((a.node_count, 3))
    expected = np.zeros_like(p)
    contacts = inputs[6:11] + (h * h,)
    ik.sym_matvec(a.nodes, a.node_count, a.springs, a.spring_count, integ._work,
                  integ._volume_gradient, kh2, *contacts, p, expected)
    w.z[:] = p
    y = np.zeros_like(p)
    pap = ik._matvec_direction(a.nodes, a.node_count, a.springs, a.spring_count, integ._work,
                               integ._volume_gradient, kh2, *contacts, w.z, 0.0, w.p, y)
    rows = a.nodes[:a.node_count]
    scale = np.abs(expected[rows]).max()
    assert np.abs(y[rows] - expected[rows]).max() <= 1e-12 * scale
    assert pap == pytest.approx(float(np.sum(p[rows] * expected[rows])), rel=1e-10)


def test_free_fall_is_backward_euler_exactly(sphere):
    mat = Material.paper(surface_modulus_pa=0.0, inner_modulus_pa=0.0, mass_damping_per_s=0.0,
                         stiffness_damping_s=0.0)
    model = build_model(sphere, material=mat)
    dt, steps = 1e-3, 50
    s = run_steps(CompiledImplicitEuler(model), model, steps, dt)
    drop = model.particle_rest_q[:, 2] - s.particle_q[:, 2]
    assert np.allclose(drop, 9.81 * dt * dt * steps * (steps + 1) / 2, rtol=1e-9)
    assert s.step_count == steps and s.time == pytest.approx(steps * dt)


@pytest.mark.skipif(not os.path.exists(LIVER), reason='test/data/meshes/liver-smooth.obj absent')
def test_liver_converges_to_the_reference_and_defaults_stay_within_one_percent(liver_model, press):
    model = liver_model
    dt, steps = 1e-3, 30
    ctl = press(model)
    ref = run_steps(ImplicitEuler(model, newton_iterations=4, cg_tolerance=1e-10,
                                  cg_max_iterations=20000), model, steps, dt, ctl)
    peak = np.abs(ref.particle_q - model.particle_rest_q).max()
    assert peak > 1e-4
    tight = run_steps(CompiledImplicitEuler(model, newton_iterations=4, cg_tolerance=1e-10,
                                            cg_max_iterations=20000), model, steps, dt, ctl)
    assert np.abs(tight.particle_q - ref.particle_q).max() < 1e-6 * peak
    fast = run_steps(CompiledImplicitEuler(model), model, steps, dt, ctl)
    rms = np.sqrt(np.mean(np.sum((fast.particle_q - ref.particle_q) ** 2, axis=1)))
    assert rms < 0.01 * peak


def test_work_per_step_is_bounded_and_counted(sphere, press):
    model = build_model(sphere, material=Material.tissue())
    integ = CompiledImplicitEuler(model, newton_iterations=3, cg_tolerance=1e-12,
                                  cg_max_iterations=4)
    with warnings.catch_warnings():
        warnings.simplefilter('error')          # the cap is the budget: no warning
        run_steps(integ, model, 5, 1e-2, press(model))
    assert integ.stats.newton_iterations <= 3
    assert integ.stats.cg_iterations <= 12
    assert integ.stats.cg_capped >= 1 and integ.capped_steps >= 1


@pytest.mark.parametrize('warm_start, node_order, contact', [
    ('correction', 'auto', False), ('velocity_change', 'rcm', False), ('correction', 'rcm', True),
    ('correction', 'model', True)])
def test_no_allocation_per_step(sphere, warm_start, node_order, contact, grown_bytes, press):
    model = build_model(sphere, material=Material.tissue(bulk_modulus_pa=1e4))
    integ = CompiledImplicitEuler(model, warm_start=warm_start, node_order=node_order)
    control = press(model)
    if contact:                          # a point contact on top of the attachment
        q = model.particle_rest_q
        tri = model.tri_indices[:1]
        control.set_contacts(tri, [[0.2, 0.3, 0.5]], [[0.0, 0.0, 1.0]], 800.0,
                             [[0.2, 0.3, 0.5]] @ q[tri[0]] - [0.0, 0.0, 1e-3],
                             tangential_stiffness=200.0)
    grown = grown_bytes(integ, model, control)
    # Python's own small-object churn (floats, the stats) stays under a kilobyte; one (N, 3)
    # array per step would be 50 * 642 * 24 bytes.
    assert grown < 1024


def test_kind_and_default(sphere):
    model = build_model(sphere, material=Material.tissue())
    assert isinstance(default_integrator(model), CompiledImplicitEuler)
    integ = make_integrator(IntegratorKind.COMPILED_IMPLICIT_EULER, model, cg_max_iterations=5)
    assert isinstance(integ, CompiledImplicitEuler) and integ.cg_max_iterations == 5
    assert integ.name == 'compiled_implicit_euler'
    other = integ.with_model(build_model(sphere, material=Material.paper()))
    assert isinstance(other, CompiledImplicitEuler) and other.options() == integ.options()
    assert integ.options()['step_relative'] is True
    with pytest.raises(ValueError, match='cg_max_iterations'):
        CompiledImplicitEuler(model, cg_max_iterations=0)


def test_prefactored_contact_without_refactoring_equals_a_refactor(sphere):
    """Attachments left to the PCG give what a factor that includes them gives."""
    pytest.importorskip('cholespy')
    from deformable_sim.prefactored import ConstantPartFactor, PrefactoredImplicitEuler
    model = build_model(sphere, material=Material.tissue())
    dt = 1e-3
    top = int(np.argmax(model.particle_rest_q[:, 2]))
    near = np.argsort(np.linalg.norm(model.particle_rest_q - model.particle_rest_q[top],
                                     axis=1))[:4]
    ctl = model.control()
    k = np.full(4, 2000.0)
    ctl.set_attachments(near, model.particle_rest_q[near] - [0.0, 0.0, 0.003], k)
    opts = dict(newton_iterations=3, tolerance=1e-12, max_iterations=2000)
    kept = PrefactoredImplicitEuler(model, dt, **opts)
    refactored = PrefactoredImplicitEuler(model, dt, **opts)
    refactored.factor = ConstantPartFactor(model, dt, attachments=(near, k))
    a = run_steps(kept, model, 20, dt, ctl)
    b = run_steps(refactored, model, 20, dt, ctl)
    assert kept.factor.dt == dt and kept.factor.nnz == refactored.factor.nnz
    disp = np.abs(b.particle_q - model.particle_rest_q).max()
    assert disp > 1e-4
    assert np.abs(a.particle_q - b.particle_q).max() < 1e-8 * disp


def test_step_relative_stops_later_solves_sooner_at_the_same_solution(sphere, press):
    model = build_model(sphere, material=Material.tissue())
    ctl = press(model)
    runs = {}
    for rel in (True, False):
        integ = CompiledImplicitEuler(model, newton_iterations=3, cg_tolerance=1e-5,
                                      cg_max_iterations=500, step_relative=rel)
        s0, s1 = model.state(), model.state()
        its = 0
        for _ in range(10):
            its += integ.step(s0, s1, 1e-3, ctl).cg_iterations
            s0, s1 = s1, s0
        runs[rel] = (s0.particle_q.copy(), its)
    disp = np.abs(runs[False][0] - model.particle_rest_q).max()
    assert runs[True][1] < runs[False][1]
    assert np.abs(runs[True][0] - runs[False][0]).max() < 1e-3 * disp


def test_grouped_spring_rows_build_the_flat_loops_system(sphere, press):
    """The build's row loop (springs grouped by first node) gives the flat loop's system to
    rounding, with fixed nodes, an attachment and the volume term.
    """
    from deformable_sim import implicit_kernels as ik
    model, ctl, integ, s = _pressed_case(sphere, press)
    a, w, h = integ.full_set, integ.work, 1e-3
    inputs = integ._inputs(ctl)
    built = {}
    for label, rows in (('rows', integ._spring_rows), ('flat', np.zeros(0, dtype=np.int64))):
        bnorm = ik._newton_system(s.particle_q, s.particle_qd, a.nodes, a.node_count,
                                  a.springs, a.spring_count, integ._body, inputs,
                                  integ._volume, integ._work, h, rows)
        built[label] = (bnorm, w.f.copy(), w.rhs.copy(), w.diag.copy(), w.dinv.copy(),
                        w.spring_blocks.copy(), w.base.copy())
    rows = a.nodes[:a.node_count]
    assert built['rows'][0] == pytest.approx(built['flat'][0], rel=1e-12)
    for got, want in zip(built['rows'][1:], built['flat'][1:]):
        if want.ndim == 2 and want.shape[0] == model.particle_count:
            got, want = got[rows], want[rows]
        assert np.abs(got - want).max() <= 1e-12 * np.abs(want).max()
    with pytest.raises(ValueError, match='sorted'):
        ik.spring_rows(np.array([2, 1, 0]), 3)


def test_velocity_change_warm_start_reaches_the_same_solution_in_fewer_iterations(sphere, press):
    model = build_model(sphere, material=Material.tissue())
    ctl = press(model)
    runs = {}
    for warm in ('correction', 'velocity_change'):
        tight = CompiledImplicitEuler(model, newton_iterations=3, cg_tolerance=1e-10,
                                      cg_max_iterations=1000, warm_start=warm)
        loose = CompiledImplicitEuler(model, warm_start=warm)
        its = 0
        s0, s1 = model.state(), model.state()
        for _ in range(20):
            its += loose.step(s0, s1, 1e-3, ctl).cg_iterations
            s0, s1 = s1, s0
        runs[warm] = (run_steps(tight, model, 20, 1e-3, ctl).particle_q, its)
    disp = np.abs(runs['correction'][0] - model.particle_rest_q).max()
    assert disp > 1e-5
    assert np.abs(runs['velocity_change'][0] - runs['correction'][0]).max() < 1e-6 * disp
    assert runs['velocity_change'][1] < runs['correction'][1]
    integ = CompiledImplicitEuler(model, warm_start='velocity_change')
    assert integ.with_model(model).options()['warm_start'] == 'velocity_change'
    with pytest.raises(ValueError, match='warm_start'):
        CompiledImplicitEuler(model, warm_start='previous')


@pytest.mark.parametrize('force_all', [False, True])
def test_rcm_node_order_steps_the_model_order_to_rounding(sphere, force_all, press):
    """The step in its own (reverse Cuthill-McKee) node numbering gives the model-order step:
    fixed nodes, a press (listed rows or every row), two attachments and the volume term.
    """
    model = build_model(sphere, material=Material.tissue(bulk_modulus_pa=2e4),
                        fixed_nodes=[0, 1, 2])
    ctl = press(model)
    if force_all:
        ctl.set_force(np.arange(model.particle_count), (0.0, 0.0, -0.01))
    order = np.argsort(model.particle_rest_q[:, 2])
    ctl.set_attachments(order[-2:], model.particle_rest_q[order[-2:]] - [0.0, 0.0, 0.002],
                        500.0)
    opts = dict(newton_iterations=2, cg_tolerance=1e-6, cg_max_iterations=40)
    rcm = CompiledImplicitEuler(model, node_order='rcm', **opts)
    plain = CompiledImplicitEuler(model, node_order='model', **opts)
    assert rcm._order is not None and plain._order is None
    assert CompiledImplicitEuler(model)._order is None      # 'auto': too few nodes to pay
    assert sorted(rcm._order.tolist()) == list(range(model.particle_count))
    sa, sb = run_steps(rcm, model, 20, 1e-3, ctl), run_steps(plain, model, 20, 1e-3, ctl)
    disp = np.abs(sb.particle_q - model.particle_rest_q).max()
    assert disp > 1e-5
    assert np.abs(sa.particle_q - sb.particle_q).max() <= 1e-9 * disp
    assert np.abs(sa.particle_qd - sb.particle_qd).max() <= 1e-7 * np.abs(sb.particle_qd).max()
    assert np.all(sa.particle_q[[0, 1, 2]] == model.particle_rest_q[[0, 1, 2]])
    assert rcm.stats.external_work_j == pytest.approx(plain.stats.external_work_j, rel=1e-6)
    plain.set_options(node_order='rcm')
    assert plain._order is not None
    with pytest.raises(ValueError, match='node_order'):
        CompiledImplicitEuler(model, node_order='random')
