"""Tool contact at sharp tips and thin parts: one contact per touched feature, no spikes.

The press tests run the node's defaults (r = 5 mm, penalty 2000 N/m, coupling 200 N/m,
implicit Euler at 300 Hz) through :func:`benchmarks.contact_tip.press_tip`: 5 mm past
first touch along the tip's rest normal at 2 cm/s, then held.
"""
import numpy as np
import pytest
import trimesh

from benchmarks.contact_tip import DEPTH_M, DT_S, SPEED_M_S, press_tip, tip_model
from deformable_sim import Material, build_model, validate_surface
from deformable_sim.contact import ToolContact

K_COUPLING = 200.0


def _query(tool, q, p):
    count, clearance = tool._query(q, np.asarray(p, dtype=float))
    return (count, clearance, tool._hit_pen[:count].copy(), tool._hit_normal[:count].copy(),
            tool._hit_tri[:count].copy())


@pytest.fixture(scope='module')
def cone():
    model, apex, _ = tip_model('cone')
    return model, apex


@pytest.fixture(scope='module')
def slab():
    """A thin plate, 4 cm x 4 cm x 1 mm, centred at the origin."""
    box = trimesh.creation.box(extents=(0.04, 0.04, 0.001))
    mesh = validate_surface(box.vertices, box.faces, name='slab')
    return build_model(mesh, material=Material.tissue(gravity_m_s2=(0, 0, 0)),
                       centre=(0.0, 0.0, 0.0))


def test_a_tip_touched_by_many_triangles_is_one_contact(cone):
    model, apex = cone
    tool = ToolContact(model, radius_m=0.005)
    q = model.particle_rest_q
    p = q[apex] + np.array([0.0003, 0.0, 0.004])      # in the apex's vertex region
    count, clearance, pen, normal, _ = _query(tool, q, p)
    assert count == 1
    d = p - q[apex]
    np.testing.assert_allclose(pen, [0.005 - np.linalg.norm(d)], rtol=1e-9)
    np.testing.assert_allclose(normal[0], d / np.linalg.norm(d), atol=1e-9)
    assert clearance == pytest.approx(np.linalg.norm(d) - 0.005, rel=1e-9)


def test_the_far_side_of_a_thin_part_pushes_the_proxy_away_not_through(slab):
    """3.8 mm above a 1 mm plate the 5 mm tool overlaps both faces: each pushes the proxy
    up, away from the point it touches (the bottom face, which the proxy is 'behind',
    used to count as a penetration of r + distance along its normal, pushing down).
    """
    tool = ToolContact(slab, radius_m=0.005)
    q = slab.particle_rest_q
    p = np.array([0.003, -0.002, 0.0005 + 0.0038])
    count, clearance, pen, normal, _ = _query(tool, q, p)
    assert count == 2
    np.testing.assert_allclose(np.sort(pen), [0.0002, 0.0012], rtol=1e-9)
    np.testing.assert_allclose(normal, [[0.0, 0.0, 1.0]] * 2, atol=1e-12)
    assert clearance == pytest.approx(0.0038 - 0.005, rel=1e-9)
    # A device pushed 8 mm into (and through) the plate keeps the proxy on top.
    tool.proxy = p.copy()
    res = tool.update(np.array([0.003, -0.002, -0.004]), q, slab.control())
    assert res.in_contact and res.proxy[2] > 0.0005 + 0.004
    assert res.force_n[2] > 0 and abs(res.force_n[0]) + abs(res.force_n[1]) < 1e-9


def test_penalty_force_is_continuous_across_edges_and_the_apex(cone):
    """Sweeping a proxy over the apex and the cone's flank (across vertex, edge and face
    regions), the penalty force sum k_p pen n changes by small steps only.
    """
    model, apex = cone
    tool = ToolContact(model, radius_m=0.005)
    q = model.particle_rest_q
    xs = np.linspace(-0.006, 0.006, 241)               # 50 um steps
    forces = []
    for x in xs:
        count, _, pen, normal, _ = _query(tool, q, q[apex] + np.array([x, 0.0007, 0.0045]))
        forces.append(2000.0 * (pen[:, None] * normal).sum(0) if count else np.zeros(3))
    forces = np.array(forces)
    assert np.linalg.norm(forces, axis=1).max() > 0.5      # the sweep does press
    jumps = np.linalg.norm(np.diff(forces, axis=0), axis=1)
    assert jumps.max() < 0.05 * np.linalg.norm(forces, axis=1).max()


def _check_press(res, max_angle_deg):
    bound = K_COUPLING * DEPTH_M                    # the proxy held where it first touched
    assert 0.05 < res['peak_force_n'] <= 1.05 * bound
    # Smooth: per step, at most about what the device's own motion adds to k_c |p - d|.
    per_step = K_COUPLING * SPEED_M_S * DT_S
    assert res['max_force_jump_n'] < 3 * per_step
    assert res['recoveries'] == 0
    assert res['lost_contact_steps'] == 0           # never slid off or lost the surface
    assert res['max_angle_deg'] < max_angle_deg
    assert res['final_angle_deg'] < max_angle_deg


@pytest.mark.parametrize('case, max_angle_deg', [('cone', 5.0), ('cone-off-axis', 35.0)])
def test_press_on_a_cone_apex_is_bounded_smooth_and_normal(case, max_angle_deg):
    model, tip, offset = tip_model(case)
    _check_press(press_tip(model, tip, offset, hold_s=0.3), max_angle_deg)


@pytest.mark.slow
def test_press_on_the_cow_snout_tip_is_bounded_smooth_and_normal():
    """The issue's case: the snout of the 5 cm cow, as wide as the tool, scheme C."""
    model, tip, offset = tip_model('cow-5cm')
    _check_press(press_tip(model, tip, offset, hold_s=0.3), 25.0)
