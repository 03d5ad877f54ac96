"""The compiled step's preconditioners beyond block Jacobi: the two-level one
(``coarse_groups``: the node groups, the coarse (Galerkin) matrix against P^T A P formed
densely, its solve) and the strongly coupled pairs (``pair_threshold``: the pairs found,
their 6x6 blocks' factor and solve against dense algebra), and the step with each
against the block-Jacobi step: the same converged result, a closer one at a small budget
or fewer iterations to the tolerance, the RCM numbering to rounding, no allocation per
step. No timing thresholds.
"""
import dataclasses
import os
import warnings

import numpy as np
import pytest

from deformable_sim import Material, build_model, load_mesh, shapes
from deformable_sim import implicit_kernels as ik
from deformable_sim.integrators import CompiledImplicitEuler
from repo_paths import MESHES
from stepping import run_steps

LIVER = os.path.join(os.fspath(MESHES), 'liver-smooth.obj')


@pytest.fixture(scope='module')
def sphere():
    return shapes.irregular_sphere(2, 0.05)


def test_groups_split_the_free_nodes_evenly_and_leave_fixed_nodes_out(sphere):
    model = build_model(sphere, material=Material.tissue(), fixed_nodes=[0, 1, 2])
    free = np.setdiff1d(np.arange(model.particle_count), [0, 1, 2])
    label = ik.coordinate_groups(model.particle_rest_q, free, 7, model.particle_count)
    assert np.all(label[[0, 1, 2]] == -1)
    counts = np.bincount(label[free], minlength=7)
    assert counts.shape == (7,) and counts.max() - counts.min() <= 1
    # Each group is a compact region: its nodes' mean distance to the group's centroid is
    # well below the body's to its own (0.40-0.68 of it for 7 groups on this sphere).
    q = model.particle_rest_q
    body = np.linalg.norm(q[free] - q[free].mean(axis=0), axis=1).mean()
    for g in range(7):
        pts = q[label == g]
        assert np.linalg.norm(pts - pts.mean(axis=0), axis=1).mean() < 0.75 * body
    again = ik.coordinate_groups(model.particle_rest_q, free, 7, model.particle_count)
    assert np.array_equal(label, again)
    for bad in (0, free.shape[0] + 1):
        with pytest.raises(ValueError, match='coarse groups'):
            ik.coordinate_groups(model.particle_rest_q, free, bad, model.particle_count)


def test_coarse_matrix_is_the_galerkin_product_of_the_newton_system(sphere, press):
    """coarse_assemble's factor L gives L L^T = P^T A P, with A the step's own product
    applied column by column: fixed nodes, an attachment, two point contacts (one whose
    triangle spans groups) and the volume term.
    """
    model = build_model(sphere, material=Material.tissue(bulk_modulus_pa=2e4),
                        fixed_nodes=[0, 1, 2])
    ctl = press(model)
    top = int(np.argmax(model.particle_rest_q[:, 2]))
    ctl.set_attachments([top], model.particle_rest_q[top:top + 1] - [0.0, 0.0, 0.002], 500.0)
    integ = CompiledImplicitEuler(model, coarse_groups=6)
    s = run_steps(integ, model, 5, 1e-3, ctl)
    label = np.asarray(integ._coarse[0])
    tris = model.tri_indices
    spans = [t for t in range(tris.shape[0]) if len(set(label[tris[t]])) == 3]
    tri = np.asarray([tris[0], tris[spans[0]]])
    q = model.particle_rest_q
    ctl = dataclasses.replace(ctl)
    ctl.set_contacts(tri, [[0.2, 0.3, 0.5], [0.4, 0.4, 0.2]], [[0.0, 0.6, 0.8], [0.0, 0.0, 1.0]],
                     800.0, [[0.2, 0.3, 0.5] @ q[tri[0]], [0.4, 0.4, 0.2] @ q[tri[1]]],
                     tangential_stiffness=300.0)
    inputs = integ._inputs(ctl)
    a, h = integ.full_set, 1e-3
    ik._newton_system(s.particle_q, s.particle_qd, a.nodes, a.node_count, a.springs,
                      a.spring_count, integ._body, inputs, integ._volume, integ._work, h,
                      integ._spring_rows)
    kh2 = h * h * model.volume_stiffness
    contacts = inputs[6:11] + (h * h,)     # nodes, weights, normals, k_n, k_t
    ik.coarse_assemble(a.nodes, a.node_count, a.springs, a.spring_count, integ._work,
                       integ._volume_gradient, kh2, *contacts, integ._coarse)
    assert integ._coarse[4][0] == 1.0
    groups = int(label.max()) + 1
    n = model.particle_count
    prolong = np.zeros((3 * n, 3 * groups))
    for i in range(n):
        if label[i] >= 0:
            prolong[3 * i:3 * i + 3, 3 * label[i]:3 * label[i] + 3] = np.eye(3)
    product = np.zeros((3 * n, 3 * groups))
    z, p, y = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3))
    for col in range(3 * groups):
        z[:] = prolong[:, col].reshape(n, 3)
        ik._matvec_direction(a.nodes, a.node_count, a.springs, a.spring_count, integ._work,
                             integ._volume_gradient, kh2, *contacts, z, 0.0, p, y)
        product[:, col] = y.reshape(-1)
    galerkin = prolong.T @ product
    factor = np.tril(integ._coarse[1])
    assert np.abs(factor @ factor.T - galerkin).max() <= 1e-10 * np.abs(galerkin).max()


def test_coarse_solve_inverts_the_factor_and_adds_nothing_after_a_failed_factorization():
    rng = np.random.default_rng(3)
    x = rng.standard_normal((6, 6))
    m = x @ x.T + 6 * np.eye(6)
    none = np.zeros(0, dtype=np.int64)
    work = ik.coarse_work(np.array([0, 0, 1, 1]), 2, none, none)
    work.matrix[:] = m
    assert ik.cholesky_lower(work.matrix, 6)
    work.state[0] = 1.0
    work.rhs[:] = rng.standard_normal(6)
    rs = ik.coarse_solve(tuple(work))
    assert np.allclose(m @ work.sol, work.rhs, rtol=1e-12, atol=1e-12)
    assert rs == pytest.approx(float(work.rhs @ work.sol), rel=1e-12)
    work.matrix[:] = -m                      # not positive definite: the factorization fails
    assert not ik.cholesky_lower(work.matrix, 6)
    work.state[0] = 0.0
    assert ik.coarse_solve(tuple(work)) == 0.0 and not work.sol.any()


@pytest.fixture(scope='module')
def liver_pressed(press):
    """(model, control, state): the test liver pressed for 60 steps of 1 ms."""
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', UserWarning)       # not star-shaped: local centres
        model = build_model(load_mesh(LIVER, scale=0.01), material=Material.tissue())
    ctl = press(model)
    state = run_steps(CompiledImplicitEuler(model), model, 60, 1e-3, ctl)
    return model, ctl, state


def test_two_level_step_converges_to_the_block_jacobi_step_and_is_closer_on_a_budget(
        liver_pressed):
    """Converged, the preconditioner does not change the step; on a 2 x 4 PCG budget the
    two-level step's velocity change is nearer the converged one than the block-Jacobi
    step's (RMS over the nodes: 0.16 against 0.30 of the change itself, measured).
    """
    model, ctl, state = liver_pressed
    tight = dict(newton_iterations=4, cg_tolerance=1e-10, cg_max_iterations=2000)
    ref = run_steps(CompiledImplicitEuler(model, **tight), model, 1, 1e-3, ctl, state)
    two = run_steps(CompiledImplicitEuler(model, coarse_groups=16, **tight), model, 1, 1e-3, ctl,
                    state)
    move = np.abs(ref.particle_q - state.particle_q).max()
    assert move > 1e-6
    assert np.abs(two.particle_q - ref.particle_q).max() <= 1e-7 * move
    err = {}
    for groups in (0, 16):
        integ = CompiledImplicitEuler(model, cg_max_iterations=4, coarse_groups=groups,
                                      pair_threshold=0.0)
        out = run_steps(integ, model, 1, 1e-3, ctl, state)
        assert integ.stats.cg_iterations == 8
        err[groups] = np.sqrt(np.mean((out.particle_qd - ref.particle_qd) ** 2))
    change = np.sqrt(np.mean((ref.particle_qd - state.particle_qd) ** 2))
    assert err[0] > 0.1 * change                  # the budget leaves an error to remove
    assert err[16] < 0.8 * err[0]


def test_coarse_groups_option_round_trips_and_refuses_bad_values(sphere):
    model = build_model(sphere, material=Material.tissue())
    integ = CompiledImplicitEuler(model, coarse_groups=8)
    assert integ.options()['coarse_groups'] == 8
    assert integ.with_model(model).options()['coarse_groups'] == 8
    integ.set_options(coarse_groups=0)
    assert integ._coarse[0].shape == (0,)
    integ.set_options(coarse_groups=4)
    assert int(np.asarray(integ._coarse[0]).max()) == 3
    assert CompiledImplicitEuler(model).options()['coarse_groups'] == 0
    for bad in (-1, CompiledImplicitEuler.MAX_COARSE_GROUPS + 1):
        with pytest.raises(ValueError, match='coarse_groups'):
            CompiledImplicitEuler(model, coarse_groups=bad)
    with pytest.raises(TypeError, match='coarse_groups'):
        CompiledImplicitEuler(model, coarse_groups=2.5)


@pytest.mark.parametrize('node_order', ['model', 'rcm'])
def test_two_level_step_allocates_nothing(sphere, node_order, grown_bytes, press):
    model = build_model(sphere, material=Material.tissue(bulk_modulus_pa=1e4))
    integ = CompiledImplicitEuler(model, node_order=node_order, coarse_groups=8)
    control = press(model)
    q = model.particle_rest_q
    tri = model.tri_indices[:1]
    control.set_contacts(tri, [[0.2, 0.3, 0.5]], [[0.0, 0.0, 1.0]], 800.0,
                         [[0.2, 0.3, 0.5]] @ q[tri[0]] - [0.0, 0.0, 1e-3],
                         tangential_stiffness=200.0)
    assert grown_bytes(integ, model, control) < 1024


# --- strongly coupled pairs -------------------------------------------------------------

def _strengths(integ, h):
    """Each spring's strength (ik.strong_pairs's formula, computed here independently)."""
    sp = integ.springs
    body = integ.nodes
    coef = h * body.stiffness_damping + h * h
    n = body.mass.shape[0]
    diag = body.mass * (1.0 + h * body.mass_damping) + coef * body.inner_stiffness
    for s in range(sp.si.shape[0]):
        diag[sp.si[s]] += coef * sp.stiffness[s]
        diag[sp.sj[s]] += coef * sp.stiffness[s]
    assert diag.shape == (n,)
    return np.array([coef * sp.stiffness[s] / np.sqrt(diag[sp.si[s]] * diag[sp.sj[s]])
                     for s in range(sp.si.shape[0])])


def test_strong_pairs_take_the_strongest_free_springs_once_per_node(liver_pressed):
    model, _, _ = liver_pressed
    integ = CompiledImplicitEuler(model)
    h = 1e-3
    sp = integ.springs
    strength = _strengths(integ, h)
    free = np.arange(model.particle_count)[100:]          # the first 100 nodes held
    pairs = ik.strong_pairs(sp.si, sp.sj, sp.stiffness, integ.nodes.mass,
                            integ.nodes.inner_stiffness, free, h, integ.nodes.mass_damping,
                            integ.nodes.stiffness_damping, 0.3)
    assert pairs.shape[0] > 10
    ends = np.concatenate([sp.si[pairs], sp.sj[pairs]]).astype(np.int64)
    assert np.unique(ends).shape[0] == ends.shape[0]        # no node in two pairs
    assert ends.min() >= 100                                # held nodes are in none
    assert strength[pairs].min() > 0.3
    # The strongest spring between two free nodes is always taken.
    ok = (sp.si >= 100) & (sp.sj >= 100)
    assert int(np.flatnonzero(ok)[np.argmax(strength[ok])]) in pairs.tolist()
    assert strength.max() < 1.0


def test_pair_blocks_factor_and_solve_as_dense_algebra(liver_pressed):
    """pairs_factor's factor L of each pair block gives L L^T = [[D_i, -B], [-B, D_j]],
    and pairs_precondition overwrites the pairs' rows of z with that block's solution
    (the other rows untouched) and returns the change of r . z.
    """
    model, ctl, state = liver_pressed
    integ = CompiledImplicitEuler(model, pair_threshold=0.3)
    h = 1e-3
    a, w = integ.full_set, integ.work
    ik._newton_system(state.particle_q, state.particle_qd.copy(), a.nodes, a.node_count,
                      a.springs, a.spring_count, integ._body, integ._inputs(ctl),
                      integ._volume, integ._work, h, integ._spring_rows)
    pairs = integ._step_precond(h)[1]
    ik.pairs_factor(a.springs, integ._work, pairs)
    spring, factor = pairs
    assert spring.shape[0] > 10 and np.all(np.isfinite(factor[:, 0, 0]))
    rng = np.random.default_rng(5)
    r = rng.standard_normal(w.r.shape)
    z = rng.standard_normal(w.r.shape)
    z0 = z.copy()
    drz = ik.pairs_precondition(a.springs, pairs, r, z)
    sym = lambda d: np.array([[d[0], d[3], d[4]], [d[3], d[1], d[5]], [d[4], d[5], d[2]]])
    touched = np.zeros(model.particle_count, dtype=bool)
    for q, s in enumerate(spring):
        i, j = int(integ.springs.si[s]), int(integ.springs.sj[s])
        n0, n1, n2, tt, c = w.spring_blocks[s]
        nvec = np.array([n0, n1, n2])
        b = tt * np.eye(3) + c * np.outer(nvec, nvec)
        block = np.block([[sym(w.diag[i]), -b], [-b, sym(w.diag[j])]])
        low = np.tril(factor[q])
        assert np.abs(low @ low.T - block).max() <= 1e-10 * np.abs(block).max()
        want = np.linalg.solve(block, np.concatenate([r[i], r[j]]))
        got = np.concatenate([z[i], z[j]])
        assert np.abs(got - want).max() <= 1e-9 * np.abs(want).max()
        touched[[i, j]] = True
    assert np.array_equal(z[~touched], z0[~touched])
    assert drz == pytest.approx(float(np.sum(r[touched] * (z[touched] - z0[touched]))),
                                rel=1e-9)


def test_pairs_keep_the_converged_step_and_cut_the_iterations_to_the_tolerance(
        liver_pressed):
    """Converged, the pairs do not change the step; at the default budget they reach the
    PCG tolerance in fewer iterations (measured on this liver: 52 a step on average
    without, 35 with a threshold of 0.5 and 13 pairs, over 150 pressed steps).
    """
    model, ctl, state = liver_pressed
    tight = dict(newton_iterations=4, cg_tolerance=1e-10, cg_max_iterations=2000)
    ref = run_steps(CompiledImplicitEuler(model, **tight), model, 1, 1e-3, ctl, state)
    paired = run_steps(CompiledImplicitEuler(model, pair_threshold=0.5, **tight), model, 1, 1e-3,
                       ctl, state)
    move = np.abs(ref.particle_q - state.particle_q).max()
    assert np.abs(paired.particle_q - ref.particle_q).max() <= 1e-7 * move
    its = {}
    for threshold in (0.0, 0.5):
        integ = CompiledImplicitEuler(model, pair_threshold=threshold)
        s0, s1 = run_steps(integ, model, 0, 1e-3, ctl, state), model.state()
        its[threshold] = 0
        for _ in range(10):
            its[threshold] += integ.step(s0, s1, 1e-3, ctl).cg_iterations
            s0, s1 = s1, s0
    assert its[0.5] < 0.85 * its[0.0]


@pytest.mark.parametrize('case', ['two_level', 'paired'])
def test_preconditioned_rcm_order_steps_the_model_order_to_rounding(case, sphere, press,
                                                                     liver_pressed):
    """The step in its own (RCM) numbering with coarse groups (on a sphere with fixed
    nodes and the volume term) or pairs (on the pressed liver) gives the model order's.
    """
    opts = dict(newton_iterations=2, cg_tolerance=1e-6, cg_max_iterations=40)
    if case == 'two_level':
        model = build_model(sphere, material=Material.tissue(bulk_modulus_pa=2e4),
                            fixed_nodes=[0, 1, 2])
        ctl, state, steps = press(model), model.state(), 20
        opts.update(coarse_groups=5, pair_threshold=0.0)
    else:
        model, ctl, state = liver_pressed
        steps = 5
        opts.update(pair_threshold=0.3)
    rcm = CompiledImplicitEuler(model, node_order='rcm', **opts)
    plain = CompiledImplicitEuler(model, node_order='model', **opts)
    sa = run_steps(rcm, model, steps, 1e-3, ctl, state)
    sb = run_steps(plain, model, steps, 1e-3, ctl, state)
    if case == 'paired':
        assert rcm._pairs[0].shape == plain._pairs[0].shape
        assert plain._pairs[0].shape[0] > 10
    move = np.abs(sb.particle_q - state.particle_q).max()
    assert move > 1e-5
    assert np.abs(sa.particle_q - sb.particle_q).max() <= 1e-9 * move
    assert rcm.stats.cg_iterations == plain.stats.cg_iterations


def test_pair_threshold_option_round_trips_and_refuses_bad_values(sphere):
    model = build_model(sphere, material=Material.tissue())
    integ = CompiledImplicitEuler(model, pair_threshold=0.4)
    assert integ.options()['pair_threshold'] == 0.4
    assert integ.with_model(model).options()['pair_threshold'] == 0.4
    assert CompiledImplicitEuler(model).options()['pair_threshold'] == 0.5     # default
    for bad in (-0.1, 1.5, float('nan')):
        with pytest.raises(ValueError, match='pair_threshold'):
            CompiledImplicitEuler(model, pair_threshold=bad)


def test_paired_step_allocates_nothing_once_paired(liver_pressed, grown_bytes):
    model, ctl, _ = liver_pressed
    integ = CompiledImplicitEuler(model, pair_threshold=0.3, coarse_groups=4)
    assert grown_bytes(integ, model, ctl) < 1024


def test_pairs_are_not_found_again_while_the_step_varies_within_the_restep_band(
        liver_pressed, traced_peak):
    """Pose-stamped steps vary dt at every step: the pairs found at the first dt serve while
    dt stays within PAIR_RESTEP of it (no allocation), and are found again beyond.
    """
    model, ctl, state = liver_pressed
    integ = CompiledImplicitEuler(model)
    s0, s1 = model.state(), model.state()
    integ.step(s0, s1, 1e-3, ctl)
    found = integ._pairs
    dts = iter(np.tile([1e-3, 0.3e-3, 1.9e-3, 0.26e-3, 3.9e-3], 20).tolist())
    one_array = model.particle_count * 3 * 8          # finding pairs allocates several
    assert traced_peak(lambda: integ.step(s0, s1, next(dts), ctl), 50) < one_array / 8
    assert integ._pairs is found and integ._pairs_h == 1e-3
    integ.step(s0, s1, 5e-3, ctl)
    assert integ._pairs is not found and integ._pairs_h == 5e-3
