"""Tool contact: god-object proxy, reaction along the outward normal, growing with depth."""
import numpy as np
import pytest

from deformable_sim import Material, build_model, make_integrator, shapes
from deformable_sim import contact
from deformable_sim.contact import ToolContact
from deformable_sim.simulation import Simulation


@pytest.fixture(scope='module')
def model():
    mesh = shapes.irregular_sphere(3, 0.05)
    return build_model(mesh, material=Material.tissue(gravity_m_s2=(0, 0, 0)), centre=(0, 0, 0))


def _press(model, direction, depths, steps=60):
    sim = Simulation(model, make_integrator('implicit_euler', model))
    tool = ToolContact(model, radius_m=0.005)
    out = []
    for depth in depths:
        device = direction * (0.05 + 0.005 - depth)
        for _ in range(steps):
            res = tool.update(device, sim.state.particle_q, sim.control)
            sim.step(0.01)
        out.append(res)
    return sim, out


@pytest.mark.parametrize('direction', [(0, 0, 1.0), (1.0, 0, 0), (0.6, -0.48, 0.64)])
def test_reaction_along_outward_normal_and_growing_with_depth(model, direction):
    n = np.asarray(direction) / np.linalg.norm(direction)
    sim, results = _press(model, n, [-0.003, 0.003, 0.006, 0.01])
    assert not results[0].in_contact and np.all(results[0].force_n == 0)
    mags = [float(r.force_n @ n) for r in results[1:]]
    assert all(r.in_contact for r in results[1:])
    assert mags[0] > 0 and mags == sorted(mags)
    for r in results[1:]:
        cosine = r.force_n @ n / np.linalg.norm(r.force_n)
        assert cosine > 0.95
    # The pressed surface moved inward, the body stays finite.
    assert np.all(np.isfinite(sim.state.particle_q))


def test_proxy_stays_outside_when_device_is_deep(model):
    """A device 2 cm inside keeps the proxy near the surface on its entry side."""
    n = np.array([0.0, 0.0, 1.0])
    sim, results = _press(model, n, [0.0, 0.01, 0.02, 0.03], steps=40)
    last = results[-1]
    assert last.in_contact
    assert last.proxy[2] > 0.0                       # never popped through to the far side
    assert last.proxy[2] > (0.05 + 0.005 - 0.03)     # the proxy is above the device point
    assert last.depth_m > 0.001


def test_release_clears_contact(model):
    n = np.array([0.0, 0.0, 1.0])
    sim = Simulation(model, make_integrator('implicit_euler', model))
    tool = ToolContact(model, radius_m=0.005)
    for _ in range(30):
        tool.update(n * 0.048, sim.state.particle_q, sim.control)
        sim.step(0.01)
    assert sim.control.attach_nodes.size > 0
    res = tool.update(n * 0.08, sim.state.particle_q, sim.control)
    assert not res.in_contact and np.all(res.force_n == 0)
    assert sim.control.attach_nodes.size == 0
    assert np.allclose(res.proxy, n * 0.08)


def _closest_point(p, a, b, c):
    """The contact query's kernel: the closest point on abc to p and its barycentric weights."""
    w = np.zeros(3)
    contact._closest_point(np.asarray(p, float), a, b, c, w)
    return w[0] * a + w[1] * b + w[2] * c, w


def test_closest_point_on_triangle_regions():
    a, b, c = np.zeros(3), np.array([1.0, 0, 0]), np.array([0, 1.0, 0])
    pt, w = _closest_point([0.2, 0.2, 1.0], a, b, c)          # above the face
    assert np.allclose(pt, [0.2, 0.2, 0]) and np.isclose(w.sum(), 1)
    pt, w = _closest_point([-1, -1, 0], a, b, c)              # vertex region
    assert np.allclose(pt, a) and np.allclose(w, [1, 0, 0])
    pt, _ = _closest_point([1, 1, 0], a, b, c)                # edge region
    assert np.allclose(pt, [0.5, 0.5, 0])


@pytest.mark.parametrize('bad', [[np.nan, 0, 0], [0, 0], [np.inf, 0, 0]])
def test_bad_device_point_raises(model, bad):
    tool = ToolContact(model)
    with pytest.raises(ValueError, match='device_point'):
        tool.update(bad, model.particle_rest_q, model.control())


def test_bad_parameters_raise(model):
    with pytest.raises(ValueError, match='radius_m'):
        ToolContact(model, radius_m=0)
    with pytest.raises(ValueError, match='coupling_stiffness'):
        ToolContact(model, coupling_stiffness_n_per_m=float('nan'))
    tool = ToolContact(model)
    for bad in (0.0, -1.0, float('inf')):
        with pytest.raises(ValueError, match='coupling_stiffness'):
            tool.set_coupling_stiffness(bad)


def test_coupling_stiffness_sets_the_reaction_force(model):
    """The reaction on the tool is k_c (proxy - device), with the k_c last set."""
    sim = Simulation(model, make_integrator('implicit_euler', model))
    tool = ToolContact(model, coupling_stiffness_n_per_m=200.0)
    device = np.array([0.0, 0.0, 0.048])              # 7 mm into the top
    res = tool.update(device, sim.state.particle_q, sim.control)
    assert res.in_contact
    np.testing.assert_allclose(res.force_n, 200.0 * (res.proxy - device))
    tool.set_coupling_stiffness(800.0)
    res = tool.update(device, sim.state.particle_q, sim.control)
    np.testing.assert_allclose(res.force_n, 800.0 * (res.proxy - device))


def test_targets_follow_the_nodes_motion_across_the_normal_only_when_given_velocities(model):
    """With velocities and dt, each spring's target moves by dt times the node's velocity
    across its push direction: at the predicted end-of-step position q + dt v the spring
    pulls along the push only. Without them, the targets are the fixed ones.
    """
    q = model.particle_rest_q.copy()
    device = np.array([0.002, -0.001, 0.048])           # 7 mm into the top, off the pole
    fixed, moving = model.control(), model.control()
    ToolContact(model, radius_m=0.005).update(device, q, fixed)
    rng = np.random.default_rng(3)
    qd = rng.normal(scale=0.05, size=q.shape)            # [m/s]
    dt = 1.0 / 300.0
    ToolContact(model, radius_m=0.005).update(device, q, moving, qd, dt)
    nodes = fixed.attach_nodes
    assert nodes.size >= 3
    np.testing.assert_array_equal(moving.attach_nodes, nodes)
    np.testing.assert_array_equal(moving.attach_stiffness, fixed.attach_stiffness)
    push = fixed.attach_target - q[nodes]                # along each node's contact normal
    unit = push / np.linalg.norm(push, axis=1)[:, None]
    pull = moving.attach_target - (q[nodes] + dt * qd[nodes])
    across = pull - np.einsum('ij,ij->i', pull, unit)[:, None] * unit
    assert np.abs(across).max() < 1e-12 * np.abs(pull).max() + 1e-18
    moved = moving.attach_target - fixed.attach_target
    np.testing.assert_allclose(np.einsum('ij,ij->i', moved, unit), 0.0, atol=1e-15)
    assert np.linalg.norm(moved, axis=1).min() > 0.0     # every target did move across
    still = model.control()                              # no motion: the fixed targets
    ToolContact(model, radius_m=0.005).update(device, q, still, np.zeros_like(q), dt)
    np.testing.assert_array_equal(still.attach_target, fixed.attach_target)


def test_near_triangles_are_those_whose_first_vertex_is_within_reach(model):
    q = model.particle_rest_q
    tri = model.tri_indices
    centre = q[0] + np.array([0.0, 0.0, 0.004])
    for reach in (0.0, 0.004, 0.02, 1.0):
        out = np.full(tri.shape[0], -1, dtype=np.int64)
        count = contact._near_triangles(q, tri, centre, reach, out)
        want = np.flatnonzero(np.sum((q[tri[:, 0]] - centre) ** 2, axis=1) <= reach * reach)
        np.testing.assert_array_equal(out[:count], want)


@pytest.mark.parametrize('point_contacts', [False, True])
def test_an_updates_scan_list_changes_nothing(model, point_contacts):
    """Every update scans only the triangles near the proxy's start; the same updates with
    every query scanning all triangles give the same proxies, forces and contacts, bit for
    bit: a press, a slide, jumps across and through the body, a deforming surface.
    """
    rng = np.random.default_rng(4)
    q0 = model.particle_rest_q
    top = q0[np.argmax(q0[:, 2])]
    path = [top + [0.0, 0.0, 0.008 - 2e-4 * i] for i in range(60)]
    path += [top + [2e-4 * i, 1e-4 * i, -0.004] for i in range(60)]
    path += list(q0[rng.integers(0, len(q0), 30)] + 0.01 * rng.standard_normal((30, 3)))
    runs = []
    for scan_near in (True, False):
        tool = ToolContact(model, radius_m=0.005)
        scanned = []
        if scan_near:
            scan = tool._scan_near

            def recorded(q, device):
                scan(q, device)
                scanned.append(tool._near_count)
            tool._scan_near = recorded
        else:
            tool._scan_near = lambda q, device: None         # every query scans all
        control = model.control()
        run = []
        for k, device in enumerate(path):
            q = q0 + 3e-4 * np.sin(0.07 * k + 40.0 * q0)
            r = tool.update(np.asarray(device, float), q, control,
                            point_contacts=point_contacts)
            run.append((r.proxy, r.force_n, r.in_contact, r.triangles, control.attach_nodes,
                        control.attach_target, control.contact_nodes, control.contact_target,
                        control.contact_active_stiffness))
        runs.append(run)
        assert tool._near_reach < 0.0                 # no list is left for the next q
        if scan_near:                    # the press and slide scan under half (long edges)
            assert max(scanned[:120]) < 0.5 * model.tri_indices.shape[0], max(scanned)
    assert sum(r[2] for r in runs[0]) > 60
    for a, b in zip(*runs):
        for x, y in zip(a, b):
            np.testing.assert_array_equal(x, y)


def test_nearest_node_is_numpys_argmin_first_of_equals():
    rng = np.random.default_rng(6)
    q = rng.standard_normal((500, 3))
    q[40] = q[90]                                   # two equal nearest nodes
    for point in list(rng.standard_normal((20, 3))) + [q[90], q[40] + 1e-3]:
        want = int(np.argmin(np.sum((q - point) ** 2, axis=1)))
        assert contact.nearest_node(q, np.asarray(point, float)) == want
    assert contact.nearest_node(q, q[90].copy()) == 40


def test_proxy_newton_step_solves_the_coupling_and_penalty_system():
    rng = np.random.default_rng(8)
    for count in (0, 1, 3, 6):
        normal = rng.standard_normal((8, 3))
        normal /= np.linalg.norm(normal, axis=1)[:, None]
        pen = rng.uniform(0.0, 1e-3, 8)
        to_device = rng.standard_normal(3) * 1e-3
        k_c, k_p = 200.0, 2000.0
        grad = -k_c * to_device - k_p * (pen[:count, None] * normal[:count]).sum(0)
        hess = k_c * np.eye(3) + k_p * normal[:count].T @ normal[:count]
        step = contact._proxy_newton_step(*to_device, count, pen, normal, k_c, k_p)
        np.testing.assert_allclose(step, -np.linalg.solve(hess, grad), rtol=1e-12,
                                   atol=1e-18)
