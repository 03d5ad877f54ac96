"""CompiledBDF2: second-order convergence (backward Euler first order), the first step and
every history restart equal a backward-Euler step, fixed nodes, rest, a stiff contact at
a large step, no allocation per step. No timing thresholds.
"""

import numpy as np
import pytest

from deformable_sim import Material, build_model, shapes
from deformable_sim.bdf2 import CompiledBDF2
from deformable_sim.integrators import CompiledImplicitEuler, IntegratorKind, make_integrator
from deformable_sim.scene import Scene
from deformable_sim.simulation import SleepPolicy, Simulation
from stepping import run_steps

#: Newton and PCG converged far below the time error, so only the scheme's error is seen.
TIGHT = dict(newton_iterations=8, cg_tolerance=1e-11, cg_max_iterations=1000,
             step_relative=False)


@pytest.fixture(scope='module')
def sphere():
    return shapes.irregular_sphere(2, 0.05)          # 162 nodes


@pytest.fixture(scope='module')
def tissue(sphere):
    return build_model(sphere, material=Material.tissue())


@pytest.fixture(scope='module')
def weightless(sphere):
    return build_model(sphere, material=Material.tissue().with_gravity(False))


def _top(model):
    return int(np.argmax(model.particle_rest_q[:, 2]))


def _press(model, force_n=0.5):
    ctl = model.control()
    ctl.set_force(_top(model), (0.0, 0.0, -force_n))
    return ctl


def _observed_orders(kind, model, ctl, dts, ref):
    peak = float(np.abs(ref - model.particle_rest_q).max())
    errs = []
    for dt in dts:
        q = run_steps(make_integrator(kind, model, **TIGHT), model, int(round(0.02 / dt)), dt,
                      ctl).particle_q
        errs.append(np.sqrt(np.mean(np.sum((q - ref) ** 2, axis=1))) / peak)
    errs = np.array(errs)
    return np.log2(errs[:-1] / errs[1:]), errs


def test_second_order_against_first_order(tissue):
    """A 0.5 N press on the tissue sphere, positions at 20 ms against BDF2 at dt/64 of 2 ms:
    BDF2's error falls ~4x per halving of dt, backward Euler's ~2x (measured 2026-12-16:
    BDF2 1.03e-2, 2.80e-3, 7.66e-4, 1.98e-4 at 2, 1, 0.5, 0.25 ms, order 1.87-1.95;
    backward Euler 2.37e-2, 1.44e-2, 8.11e-3, 4.31e-3, order 0.72-0.91).
    """
    ctl = _press(tissue)
    ref_dt = 2e-3 / 64
    ref = run_steps(CompiledBDF2(tissue, **TIGHT), tissue, int(round(0.02 / ref_dt)), ref_dt,
                    ctl).particle_q
    dts = (1e-3, 5e-4, 2.5e-4)
    bdf2, bdf2_err = _observed_orders('compiled_bdf2', tissue, ctl, dts, ref)
    be, be_err = _observed_orders('compiled_implicit_euler', tissue, ctl, dts, ref)
    assert np.all(bdf2 > 1.7), (bdf2, bdf2_err)
    assert np.all(be < 1.3) and np.all(be > 0.6), (be, be_err)
    assert np.all(bdf2_err < be_err)


def test_first_step_is_backward_euler(tissue):
    ctl = _press(tissue)
    s_in = run_steps(CompiledImplicitEuler(tissue), tissue, 3, 1e-3, ctl)   # a moving state
    bdf2, be = CompiledBDF2(tissue, **TIGHT), CompiledImplicitEuler(tissue, **TIGHT)
    a, b = tissue.state(), tissue.state()
    sa = bdf2.step(s_in, a, 1e-3, ctl)
    assert bdf2.last_scheme == 'backward_euler'
    work_a = sa.external_work_j
    sb = be.step(s_in, b, 1e-3, ctl)
    np.testing.assert_array_equal(a.particle_q, b.particle_q)
    np.testing.assert_array_equal(a.particle_qd, b.particle_qd)
    assert work_a == sb.external_work_j
    assert (a.time, a.step_count) == (b.time, b.step_count) == (s_in.time + 1e-3, 4)


def test_bdf2_steps_advance_time_and_work_by_dt(tissue):
    """Time and step_count advance by dt and 1 (not by h' = 2 dt / 3); the input work is
    h P at the end state, as backward Euler's.
    """
    ctl = _press(tissue)
    integ = CompiledBDF2(tissue, **TIGHT)
    s0, s1 = tissue.state(), tissue.state()
    for k in range(4):
        stats = integ.step(s0, s1, 1e-3, ctl)
        s0, s1 = s1, s0
        assert s0.step_count == k + 1 and s0.time == pytest.approx((k + 1) * 1e-3, abs=1e-15)
    assert integ.last_scheme == 'bdf2' and integ.bdf2_steps == 3 and integ.history_starts == 1
    top = _top(tissue)
    power = float(ctl.particle_f[top] @ s0.particle_qd[top])
    assert stats.external_work_j == pytest.approx(1e-3 * power, rel=1e-9)


def _started(model, ctl, dt, steps=3):
    """A CompiledBDF2 with a history, and the state it produced last."""
    integ = CompiledBDF2(model, **TIGHT)
    return integ, run_steps(integ, model, steps, dt, ctl)


def _backward_euler_from(model, state, dt, ctl):
    out = model.state()
    CompiledImplicitEuler(model, **TIGHT).step(state, out, dt, ctl)
    return out


@pytest.mark.parametrize('change', ['dt', 'positions', 'velocities', 'time', 'step_count',
                                    'reset'])
def test_history_restarts(tissue, change):
    """A step whose history is not valid is backward Euler from the state handed in."""
    ctl = _press(tissue)
    dt = 1e-3
    integ, s = _started(tissue, ctl, dt)
    s = s.copy()               # another object with equal contents keeps the history
    assert integ.history_valid(s, dt)
    if change == 'dt':
        dt = 5e-4
    elif change == 'positions':
        s.particle_q[0, 0] += 1e-9
    elif change == 'velocities':
        s.particle_qd[5, 2] = 0.0
    elif change == 'time':
        s.time += 1e-3
    elif change == 'step_count':
        s.step_count += 1
    else:
        integ.reset_history()
    expected = _backward_euler_from(tissue, s, dt, ctl)
    out = tissue.state()
    integ.step(s, out, dt, ctl)
    assert integ.last_scheme == 'backward_euler' and integ.history_starts == 2
    np.testing.assert_allclose(out.particle_q, expected.particle_q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(out.particle_qd, expected.particle_qd, rtol=0, atol=1e-9)
    nxt = tissue.state()
    integ.step(out, nxt, dt, ctl)
    assert integ.last_scheme == 'bdf2'


def test_equal_copy_keeps_history_and_in_place_step(tissue):
    """state_in may be state_out; a bitwise-equal state continues the history."""
    ctl = _press(tissue)
    a, sa = _started(tissue, ctl, 1e-3)
    b, sb = _started(tissue, ctl, 1e-3)
    out = tissue.state()
    a.step(sa, out, 1e-3, ctl)
    b.step(sb, sb, 1e-3, ctl)            # in place
    assert a.last_scheme == b.last_scheme == 'bdf2'
    np.testing.assert_array_equal(out.particle_q, sb.particle_q)
    np.testing.assert_array_equal(out.particle_qd, sb.particle_qd)


def test_new_model_and_options(sphere, tissue):
    integ, s = _started(tissue, _press(tissue), 1e-3)
    integ.set_options(cg_max_iterations=900)       # the equations do not change: kept
    assert integ.history_valid(s, 1e-3) and integ.cg_max_iterations == 900
    other = integ.with_model(build_model(sphere, material=Material.paper()))
    assert isinstance(other, CompiledBDF2) and other.options() == integ.options()
    assert other.last_scheme == '' and not other.history_valid(s, 1e-3)
    made = make_integrator(IntegratorKind.COMPILED_BDF2, tissue, cg_max_iterations=7)
    assert isinstance(made, CompiledBDF2) and made.cg_max_iterations == 7
    assert made.name == 'compiled_bdf2'


def test_fixed_nodes_stay(sphere):
    fixed = np.arange(0, 162, 9)
    model = build_model(sphere, material=Material.tissue().with_gravity(True),
                        fixed_nodes=fixed)
    integ = CompiledBDF2(model)
    s = run_steps(integ, model, 40, 1.0 / 300.0)
    assert integ.bdf2_steps == 39
    np.testing.assert_array_equal(s.particle_q[fixed], model.particle_rest_q[fixed])
    np.testing.assert_array_equal(s.particle_qd[fixed], 0.0)
    free = np.setdiff1d(np.arange(162), fixed)
    assert np.abs(s.particle_q[free] - model.particle_rest_q[free]).max() > 1e-5   # sagged


def test_rest_stays_at_rest(weightless):
    integ = CompiledBDF2(weightless)
    s = run_steps(integ, weightless, 50, 1.0 / 300.0)
    assert integ.last_scheme == 'bdf2'
    assert np.abs(s.particle_q - weightless.particle_rest_q).max() < 1e-12
    assert np.abs(s.particle_qd).max() < 1e-10


def test_stiff_contact_at_large_step_is_stable(weightless):
    """Attachment springs of 1e6 N/m on the top nodes press 5 mm in over 0.1 s at
    dt = 1/300 s, hold, then release: the Simulation's energy monitor never fires (no
    recovery), nothing runs away, and the body rings down after the release.
    """
    dt = 1.0 / 300.0
    sim = Simulation(weightless, CompiledBDF2(weightless), sleep=None)
    top = _top(weightless)
    q_rest = weightless.particle_rest_q
    near = np.argsort(np.linalg.norm(q_rest - q_rest[top], axis=1))[:7]
    rest = q_rest[near]
    kinetic = []
    for k in range(150):
        depth = 0.005 * min(1.0, k / 30.0)
        if k < 90:
            sim.control.set_attachments(near, rest - [0.0, 0.0, depth], 1e6)
        else:
            sim.control.clear_attachments()
        sim.step(dt)
        kinetic.append(sim.health.energy['kinetic'])
        assert np.all(np.isfinite(sim.state.particle_q))
    assert sim.health.recoveries == 0 and sim.integrator.name == 'compiled_bdf2'
    assert sim.integrator.bdf2_steps == 149
    assert np.abs(sim.state.particle_q - weightless.particle_rest_q).max() < 0.01
    assert kinetic[-1] < 1e-2 * max(kinetic)


def test_no_allocation_per_step(tissue, grown_bytes):
    integ = CompiledBDF2(tissue)
    grown = grown_bytes(integ, tissue, _press(tissue))
    assert integ.bdf2_steps == 52
    # One (N, 3) array per step would be 50 * 162 * 24 bytes; Python's float churn < 1 kB.
    assert grown < 1024


def test_scene_selects_it_by_name_and_keeps_the_history(sphere):
    """Scene's ping-pong states and floating anchors leave the history valid: every
    step after the first is BDF2.
    """
    # A fresh model (floating anchors move its anchors), weightless (a floating body falls).
    model = build_model(sphere, material=Material.tissue().with_gravity(False))
    scene = Scene(model, integrator='compiled_bdf2', floating=True)
    top = model.particle_rest_q[:, 2].max()
    contacts = 0
    for k in range(60):
        reply = scene.step(np.array([0.0, 0.0, top + 0.003 - 0.0002 * k]), None, 1.0 / 300.0)
        contacts += reply.in_contact
    integ = scene.sim.integrator
    assert isinstance(integ, CompiledBDF2) and contacts > 30
    assert integ.bdf2_steps == 59 and integ.history_starts == 1
    assert scene.sim.health.recoveries == 0


def test_a_slept_clock_restarts_the_history(weightless):
    """While a Simulation sleeps its clock advances without the integrator: the step
    after waking is backward Euler.
    """
    sim = Simulation(weightless, CompiledBDF2(weightless), sleep=SleepPolicy(after_steps=5))
    for _ in range(20):
        sim.step(1e-3)
    assert sim.health.slept_steps > 0 and sim.integrator.last_scheme == 'bdf2'
    sim.control.set_force(_top(weightless), (0.0, 0.0, -0.1))
    sim.step(1e-3)
    assert sim.integrator.last_scheme == 'backward_euler'
    sim.step(1e-3)
    assert sim.integrator.last_scheme == 'bdf2'


def test_refinement_starts_a_new_history(sphere):
    """Refinement rebuilds the model (more nodes): the new integrator's first step is
    backward Euler, the next BDF2.
    """
    model = build_model(sphere, material=Material.tissue())
    scene = Scene(model, integrator='compiled_bdf2')
    top = model.particle_rest_q[:, 2].max()
    for k in range(10):
        scene.step(np.array([0.0, 0.0, top + 0.003 - 0.0004 * k]), None, 1.0 / 300.0)
    old = scene.sim.integrator
    scene.refine(0.02, centre=(0.0, 0.0, top))
    new = scene.sim.integrator
    assert isinstance(new, CompiledBDF2) and new is not old
    assert new.model.particle_count > old.model.particle_count
    schemes = []
    for z in (top - 0.001, top - 0.0012):
        scene.step(np.array([0.0, 0.0, z]), None, 1.0 / 300.0)
        schemes.append(new.last_scheme)
    assert schemes == ['backward_euler', 'bdf2']


def test_node_renumbering_of_the_base_step_changes_nothing(sphere):
    """The base step may run in its own node numbering (node_order='rcm'): the shift works
    on the state in the model's numbering, so both orders agree to rounding (fixed nodes,
    press, gravity).
    """
    fixed = np.arange(0, 162, 9)
    model = build_model(sphere, material=Material.tissue(), fixed_nodes=fixed)
    ctl = _press(model)
    out = [run_steps(CompiledBDF2(model, node_order=order, **TIGHT), model, 10, 1.0 / 300.0, ctl)
           for order in ('model', 'rcm')]
    np.testing.assert_allclose(out[0].particle_q, out[1].particle_q, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(out[1].particle_q[fixed], model.particle_rest_q[fixed])
