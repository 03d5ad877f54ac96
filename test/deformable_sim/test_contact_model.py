"""deformable_sim.contact_model and friction: the reply's local model, stick and slip."""
import numpy as np
import pytest

from deformable_sim.contact_model import LocalStiffness, _trailing_inverse
from deformable_sim.friction import CoulombFriction
from deformable_sim.model import Material
from deformable_sim.scene import BodySpec, Scene, build_body

DT = 1.0 / 300.0
RADIUS = 0.05
OPTIONS = {'newton_iterations': 1, 'cg_tolerance': 1e-3}


@pytest.fixture(scope='module')
def model():
    return build_body(BodySpec(subdivisions=2, size_m=RADIUS),
                      Material.tissue(gravity_m_s2=(0.0, 0.0, 0.0)))


def _scene(model, **kwargs):
    model.inner_anchor[:] = model.particle_rest_q
    return Scene(model, integrator='implicit_euler', integrator_options=OPTIONS,
                 coupling_stiffness_n_per_m=200.0, **kwargs)


def _top(model):
    return float(model.particle_rest_q[:, 2].max())


def _press(scene, device, steps):
    for _ in range(steps):
        reply = scene.step(device, None, DT)
    return reply


def test_reply_carries_the_contact_plane_and_a_symmetric_positive_stiffness(model):
    scene = _scene(model)
    free = scene.step(np.array([0.0, 0.0, _top(model) + 0.02]), None, DT)
    assert free.contact is not None and not free.contact.in_contact
    np.testing.assert_array_equal(free.contact.proxy, free.proxy_device)
    reply = _press(scene, np.array([0.0, 0.0, _top(model) + 0.005 - 0.003]), 30)
    c = reply.contact
    assert c.in_contact and reply.in_contact
    np.testing.assert_allclose(c.proxy, reply.proxy_device)
    assert np.linalg.norm(c.normal) == pytest.approx(1.0)
    assert c.normal[2] > 0.9                       # the top of the sphere faces +z
    # The force is along the normal (the god-object at rest) ...
    force = reply.force_device
    np.testing.assert_allclose(force / np.linalg.norm(force), c.normal, atol=1e-9)
    # ... the contact point lies one tool radius under the proxy, on the surface side.
    np.testing.assert_allclose(c.contact_point, c.proxy - 0.005 * c.normal)
    k = c.tissue_stiffness_n_per_m
    np.testing.assert_allclose(k, k.T)
    assert np.all(np.linalg.eigvalsh(k) > 0.0)
    assert c.coupling_stiffness_n_per_m == 200.0


def test_local_region_stiffness_approaches_the_whole_body_solve(model):
    """Two rings are within 5 % of the solve on (nearly) the whole body, and stiffer."""
    scene = _scene(model)
    _press(scene, np.array([0.0, 0.0, _top(model) + 0.005 - 0.003]), 20)
    control, q = scene.sim.control, scene.sim.state.particle_q
    nodes, k_node = control.attach_nodes, control.attach_stiffness
    normal = scene.step(np.array([0.0, 0.0, _top(model) + 0.002]), None, DT).contact.normal
    nodes, k_node = control.attach_nodes, control.attach_stiffness
    near = LocalStiffness(model, rings=2).stiffness(q, nodes, k_node, normal, np.inf, DT)
    whole = LocalStiffness(model, rings=50, max_nodes=model.particle_count).stiffness(
        q, nodes, k_node, normal, np.inf, DT)
    kn_near, kn_whole = normal @ near @ normal, normal @ whole @ normal
    assert kn_whole <= kn_near <= 1.05 * kn_whole


def test_compliance_is_the_solvers_one_step_response(model):
    """A small force on a node for one backward-Euler step moves it by C f (the whole-body
    solve), to 1 %: the local model's stiffness is the solver's own (linear regime; at mm
    displacements the surface's geometric nonlinearity takes over).
    """
    from deformable_sim.integrators import ImplicitEuler
    from deformable_sim.simulation import Simulation
    model.inner_anchor[:] = model.particle_rest_q
    sim = Simulation(model, ImplicitEuler(model, newton_iterations=4, cg_tolerance=1e-12))
    q0 = sim.state.particle_q.copy()
    node = int(np.argmax(q0[:, 2]))
    force = np.array([2e-5, -1e-5, -1e-4])
    sim.control.set_force(node, force)
    sim.step(DT)
    moved = sim.state.particle_q[node] - q0[node]
    whole = LocalStiffness(model, rings=50, max_nodes=model.particle_count)
    predicted = whole.compliance(q0, np.array([node]), np.array([1.0]), DT) @ force
    np.testing.assert_allclose(moved, predicted, rtol=0.01, atol=1e-3 * np.abs(predicted).max())


def test_friction_cone_sticks_below_mu_s_and_slips_at_mu_k():
    friction = CoulombFriction(static=0.5, kinetic=0.3)
    device = np.zeros(3)
    free = np.array([0.0, 0.0, 0.002])        # F_n = k 2 mm = 0.4 N with k = 200
    k = 200.0
    fn = k * 0.002
    held = np.array([0.0009, 0.0, 0.002])     # k |u| = 0.18 N < 0.2 N: sticks
    p = friction.constrain(free, held, device, k)
    np.testing.assert_allclose(p, held)
    assert friction.sticking
    far = np.array([0.0011, 0.0, 0.002])      # 0.22 N > 0.2 N: slips to mu_k F_n
    p = friction.constrain(free, far, device, k)
    assert not friction.sticking
    assert k * (p - free)[0] == pytest.approx(0.3 * fn)
    assert p[2] == pytest.approx(0.002)
    # Sliding, it sticks again once inside the kinetic cone.
    p = friction.constrain(free, np.array([0.0005, 0.0, 0.002]), device, k)
    assert friction.sticking


def test_friction_coefficients_are_checked_by_name():
    with pytest.raises(ValueError, match='friction_kinetic.*must not exceed'):
        CoulombFriction(static=0.2, kinetic=0.5)
    with pytest.raises(ValueError, match='contact.friction_static'):
        CoulombFriction(static=-1.0)


def test_scene_with_friction_holds_the_proxy_on_a_small_slide(model):
    """0.5 mm sideways after a press: with mu_s = 0.8 the proxy holds its place and the
    tangential force grows by about k 0.5 mm; frictionless the proxy follows the device.
    """
    top = _top(model)
    results = {}
    for mu in (0.0, 0.8):
        scene = _scene(model)
        scene.set_friction(mu, 0.5 * mu)
        x = np.array([0.0, 0.0, top + 0.005 - 0.004])
        r = _press(scene, x, 30)
        start, f_start = r.proxy_device.copy(), r.force_device.copy()
        r = _press(scene, x + np.array([0.0005, 0.0, 0.0]), 5)
        results[mu] = (r.proxy_device - start, r.force_device - f_start, r.contact.sticking)
    moved_free, pull_free, stick_free = results[0.0]
    moved_stick, pull_stick, stick = results[0.8]
    assert not stick_free and stick
    assert abs(moved_stick[0]) < 5e-5                 # the proxy held its place
    assert moved_free[0] > 3e-4                       # frictionless: it followed
    assert -pull_stick[0] == pytest.approx(200.0 * 0.0005, rel=0.2)
    assert abs(pull_free[0]) < 0.3 * abs(pull_stick[0])


def test_a_local_solve_on_a_non_finite_body_is_refused_with_the_reason(model):
    q = model.particle_rest_q.copy()
    node = int(np.argmax(q[:, 2]))
    stiffness = LocalStiffness(model)
    ok = stiffness.compliance(q, np.array([node]), np.array([1.0]), DT)
    assert np.all(np.isfinite(ok)) and np.all(np.linalg.eigvalsh(ok) > 0.0)
    q[node, 0] = np.nan
    with pytest.raises(ValueError, match='not positive definite.*non-finite position'):
        LocalStiffness(model).compliance(q, np.array([node]), np.array([1.0]), DT)


@pytest.mark.parametrize('n, m', [(1, 1), (7, 3), (60, 12), (192, 48), (9, 9)])
def test_trailing_inverse_is_the_trailing_block_of_the_inverse(n, m):
    rng = np.random.default_rng(n + m)
    b = rng.standard_normal((n, n))
    a = b @ b.T + n * np.eye(n)
    work = np.full((n + 2, n + 2), np.nan)     # larger than needed, the rest left alone
    work[:n, :n] = a
    g, w = np.full((m + 1, m + 1), np.nan), np.zeros((m + 1, m + 1))
    assert _trailing_inverse(work, n, m, g, w)
    np.testing.assert_allclose(g[:m, :m], np.linalg.inv(a)[n - m:, n - m:], rtol=1e-10,
                               atol=1e-12 / n)
    assert np.isnan(g[m, m])


def test_trailing_inverse_refuses_an_indefinite_or_non_finite_matrix():
    a = np.diag([1.0, -1.0, 2.0])
    assert not _trailing_inverse(a.copy(), 3, 1, np.zeros((1, 1)), np.zeros((1, 1)))
    a = np.eye(3)
    a[2, 1] = np.nan
    assert not _trailing_inverse(a, 3, 2, np.zeros((2, 2)), np.zeros((2, 2)))
