"""ActiveRegionCompiledImplicitEuler: the compiled backward-Euler step on the active region
only, against full integration; point contacts seed the region; settings round-trip; no
allocation per step. No timing thresholds.
"""
import numpy as np
import pytest

from deformable_sim import Material, build_model, shapes
from deformable_sim.active_region import ActiveRegionCompiledImplicitEuler, RegionPolicy
from deformable_sim.integrators import (POINT_CONTACT_KINDS, CompiledImplicitEuler,
                                        IntegratorKind, make_integrator)
from deformable_sim.step_clock import VARIABLE_DT_INTEGRATORS
from point_contact_samples import top_contact
from stepping import run_steps

#: Tight solves, so that full and region runs differ by what the region leaves out only.
TIGHT = dict(newton_iterations=4, cg_tolerance=1e-10, cg_max_iterations=500)


@pytest.fixture(scope='module')
def model():
    mat = Material.tissue(inner_modulus_pa=1e5, surface_modulus_pa=20.0, gravity_m_s2=(0, 0, 0))
    return build_model(shapes.icosphere(3, 0.05), material=mat, centre=(0, 0, 0))


def _contact_and_triangle(model):
    """:func:`top_contact`'s control (2000 N/m, 2 mm deep) and its triangle's nodes."""
    control = top_contact(model)
    return control, control.contact_nodes[0]


def test_a_local_press_matches_full_integration_and_freezes_the_far_side(model):
    node = int(np.argmax(model.particle_rest_q[:, 2]))
    ctl = model.control()
    ctl.set_force(node, (0.0, 0.0, -0.05))
    full = run_steps(CompiledImplicitEuler(model, **TIGHT), model, 40, 1e-3, ctl)
    region = ActiveRegionCompiledImplicitEuler(model, policy=RegionPolicy(relative=1e-4),
                                               **TIGHT)
    part = run_steps(region, model, 40, 1e-3, ctl)
    peak = np.abs(full.particle_q - model.particle_rest_q).max()
    assert peak > 1e-4
    assert np.abs(full.particle_q - part.particle_q).max() < 1e-3 * peak
    assert 0 < region.active_node_count < model.particle_count
    # What the region left out did not move at all.
    frozen = np.setdiff1d(np.arange(model.particle_count),
                          region.region.nodes[:region.active_node_count])
    assert frozen.size > 0
    np.testing.assert_array_equal(part.particle_q[frozen], model.particle_rest_q[frozen])
    np.testing.assert_array_equal(part.particle_qd[frozen], 0.0)


def test_a_point_contact_seeds_the_region_and_pushes_like_full_integration(model):
    control, tri = _contact_and_triangle(model)
    full = run_steps(CompiledImplicitEuler(model, **TIGHT), model, 20, 1e-3, control)
    region = ActiveRegionCompiledImplicitEuler(model, policy=RegionPolicy(relative=1e-4),
                                               **TIGHT)
    # The first step: the body is at rest with no force, so only the contact's triangle
    # (and its rings) can be active, and it must be.
    s = model.state()
    region.step(s, s, 1e-3, control)
    active = set(region.region.nodes[:region.active_node_count].tolist())
    assert set(tri.tolist()) <= active
    assert len(active) < model.particle_count
    part = run_steps(region.with_model(model), model, 20, 1e-3, control)
    push = np.abs(full.particle_q - model.particle_rest_q).max()
    assert push > 1e-5
    assert np.abs(full.particle_q - part.particle_q).max() < 1e-3 * push


def test_kind_options_and_round_trip(model):
    integ = make_integrator('active_region_compiled_implicit_euler', model,
                            policy=RegionPolicy(rings=3), cg_max_iterations=8,
                            warm_start='velocity_change')
    assert isinstance(integ, ActiveRegionCompiledImplicitEuler)
    assert integ.kind is IntegratorKind.ACTIVE_REGION_COMPILED_IMPLICIT_EULER
    assert integ.point_contacts and integ.kind in POINT_CONTACT_KINDS
    assert integ.kind.value in VARIABLE_DT_INTEGRATORS
    other = integ.with_model(model)
    assert other.options() == integ.options()
    assert other.policy.rings == 3 and other.cg_max_iterations == 8
    integ.set_options(policy=RegionPolicy(rings=1), newton_iterations=3)
    assert integ.policy.rings == 1 and integ.newton_iterations == 3
    assert integ.warm_start == 'velocity_change'
    with pytest.raises(TypeError, match='coarse_groups'):
        integ.set_options(coarse_groups=8)       # whole-body preconditioner parts only
    with pytest.raises(TypeError, match='RegionPolicy'):
        integ.set_options(policy={'rings': 2})
    with pytest.raises(ValueError, match='cg_max_iterations'):
        integ.set_options(cg_max_iterations=0)


def test_no_allocation_per_step(model, grown_bytes):
    control, _ = _contact_and_triangle(model)
    control.set_force(0, (0.0, 0.0, -0.01))
    integ = ActiveRegionCompiledImplicitEuler(model, warm_start='velocity_change')
    # Python's own churn (the region key, the stats) stays under a kilobyte; one (N, 3)
    # array per step would be 50 * 642 * 24 bytes.
    assert grown_bytes(integ, model, control) < 1024
