"""The simulator's integrator and mesh-repair parameters: defaults, validation, what they build."""
import math
import os

import numpy as np
import pytest

from deformable_haptics_ros.node_parameters import check_value
from deformable_haptics_ros.simulator_parameters import (PARAMETERS, NodeIntegrator,
                                                         integrator_options_from, scene_from)
from deformable_sim.active_region import ActiveRegionCompiledImplicitEuler
from deformable_sim.bdf2 import CompiledBDF2
from deformable_sim.integrators import CompiledImplicitEuler, ImplicitEuler
from deformable_sim.mesh import MeshError, Parts, Repair
from deformable_sim.scene import ContactSprings
from repo_paths import MESHES


def _params(**overrides):
    p = {name: spec.default for name, spec in PARAMETERS.items()}
    p.update(overrides)
    return p


def test_defaults_are_the_compiled_integrator_with_bounded_work():
    assert PARAMETERS['integrator'].default == NodeIntegrator.COMPILED_IMPLICIT_EULER.value
    scene = scene_from(_params(subdivisions=1))
    integ = scene.sim.integrator
    assert isinstance(integ, CompiledImplicitEuler)
    assert integ.newton_iterations == PARAMETERS['newton_iterations'].default == 2
    assert integ.cg_max_iterations == PARAMETERS['cg_max_iterations'].default
    reply = scene.step(np.zeros(3), None, 1.0 / 300.0)
    assert np.all(np.isfinite(reply.proxy_device))


def test_integrator_options_per_kind():
    p = _params(cg_max_iterations=7, newton_iterations=3, cg_tolerance=1e-4)
    assert integrator_options_from(p) == {'newton_iterations': 3, 'cg_tolerance': 1e-4,
                                          'cg_max_iterations': 7, 'coarse_groups': 0,
                                          'pair_threshold': 0.5, 'warm_start': 'correction'}
    p['integrator'] = 'implicit_euler'
    assert integrator_options_from(p) == {'newton_iterations': 3, 'cg_tolerance': 1e-4}
    scene = scene_from(_params(integrator='implicit_euler', subdivisions=1))
    assert type(scene.sim.integrator) is ImplicitEuler


def test_compiled_bdf2_is_offered_with_the_compiled_options():
    p = _params(integrator='compiled_bdf2', subdivisions=1, cg_max_iterations=9,
                coarse_groups=4, pair_threshold=0.3, warm_start='velocity_change')
    assert integrator_options_from(p) == {'newton_iterations': 2, 'cg_tolerance': 1e-3,
                                          'cg_max_iterations': 9, 'coarse_groups': 4,
                                          'pair_threshold': 0.3,
                                          'warm_start': 'velocity_change'}
    scene = scene_from(p)
    assert type(scene.sim.integrator) is CompiledBDF2
    assert scene.sim.integrator.cg_max_iterations == 9
    options = scene.sim.integrator.options()
    assert (options['coarse_groups'], options['pair_threshold'], options['warm_start']) == (
        4, 0.3, 'velocity_change')
    for _ in range(3):
        scene.step(np.zeros(3), None, 1.0 / 300.0)
    assert scene.sim.integrator.last_scheme == 'bdf2'
    with pytest.raises(ValueError, match='contact_iterations'):
        scene_from({**p, 'tool.contact_iterations': 2})


def test_the_active_region_integrator_is_offered_with_its_options():
    p = _params(integrator='active_region_compiled_implicit_euler', subdivisions=2,
                cg_max_iterations=8, warm_start='velocity_change', coarse_groups=4)
    # No coarse groups or pairs: the region's step is block-Jacobi PCG.
    assert integrator_options_from(p) == {'newton_iterations': 2, 'cg_tolerance': 1e-3,
                                          'cg_max_iterations': 8,
                                          'warm_start': 'velocity_change'}
    scene = scene_from(p)
    integ = scene.sim.integrator
    assert type(integ) is ActiveRegionCompiledImplicitEuler
    assert (integ.cg_max_iterations, integ.warm_start) == (8, 'velocity_change')
    n = scene.model.particle_count
    for _ in range(3):
        reply = scene.step(np.array([0.0, 0.0, 0.05]), None, 1.0 / 300.0)   # into the top
    assert reply.in_contact
    assert 0 < integ.active_node_count < n          # the touch, not the whole body


def test_contact_springs_and_contact_model_stiffness_reach_the_scene():
    scene = scene_from(_params(subdivisions=1))
    assert scene.contact_springs is ContactSprings.ISOTROPIC
    assert scene.contact_stiffness_horizon_s is None             # one step
    scene = scene_from(_params(subdivisions=1, **{'tool.contact_springs': 'normal',
                                                  'tool.contact_model_stiffness': 'quasi_static'}))
    assert scene.contact_springs is ContactSprings.NORMAL
    assert scene.contact_stiffness_horizon_s == math.inf
    assert scene.contact_iterations == 0
    assert scene_from(_params(subdivisions=1, **{'tool.contact_iterations': 3})
                      ).contact_iterations == 3
    reply = scene.step(np.array([0.0, 0.0, 0.05]), None, 1.0 / 300.0)   # 5 mm into the top
    assert reply.in_contact and reply.contact is not None


@pytest.mark.parametrize('integrator', ['compiled_implicit_euler', 'compiled_bdf2',
                                        'active_region_compiled_implicit_euler',
                                        'implicit_euler', 'semi_implicit_euler'])
def test_penalty_contacts_reach_the_scene_with_every_node_integrator(integrator):
    scene = scene_from(_params(subdivisions=1, integrator=integrator,
                               **{'tool.contact_springs': 'penalty'}))
    assert scene.contact_springs is ContactSprings.PENALTY
    for _ in range(3):
        reply = scene.step(np.array([0.0, 0.0, 0.05]), None, 1.0 / 300.0)
    assert reply.in_contact and reply.contact is not None
    assert reply.contact.tissue_stiffness_n_per_m[2, 2] > 0.0
    control = scene.tools[0].control
    assert control.contact_nodes.shape[0] and control.attach_nodes.size == 0
    assert reply.force_device[2] > 0.0                      # pushed out of the top


@pytest.mark.parametrize('name, bad', [('mesh_repair', 'fix_everything'), ('mesh_parts', 'all'),
                                       ('integrator', 'prefactored'),
                                       ('tool.contact_springs', 'sideways'),
                                       ('tool.contact_model_stiffness', 'soft')])
def test_bad_choices_name_the_parameter(name, bad):
    with pytest.raises(ValueError, match=name):
        check_value(name, PARAMETERS[name], bad)


def test_choices_and_ranges():
    assert set(PARAMETERS['mesh_repair'].choices) == set(Repair)
    assert set(PARAMETERS['mesh_parts'].choices) == set(Parts)
    assert check_value('mesh_repair', PARAMETERS['mesh_repair'], 'close') is Repair.CLOSE
    assert check_value('mesh_parts', PARAMETERS['mesh_parts'], 'merge') is Parts.MERGE
    spec = PARAMETERS['cg_max_iterations']
    assert spec.lo == 1 and spec.hi >= 10 and not spec.live


def test_mesh_repair_reaches_the_loader(tmp_path):
    """A cube with a duplicated face: 'none' refuses it naming the parameter, 'basic' loads."""
    v = [(x, y, z) for x in (0, 1) for y in (0, 1) for z in (0, 1)]
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    lines = [f'v {a} {b} {c}' for a, b, c in v]
    lines += [f'f {q[0] + 1} {q[1] + 1} {q[2] + 1} {q[3] + 1}' for q in quads]
    lines.append(lines[-1])                     # the last quad twice: duplicate faces
    path = tmp_path / 'cube.obj'
    path.write_text('\n'.join(lines) + '\n')
    with pytest.raises(MeshError, match='parameter "mesh"'):
        scene_from(_params(mesh=str(path), mesh_scale=0.05, mesh_repair='none'))
    scene = scene_from(_params(mesh=str(path), mesh_scale=0.05, mesh_repair='basic'))
    assert scene.model.particle_count == 8


@pytest.mark.skipif(not os.path.exists(os.path.join(os.fspath(MESHES), 'liver-smooth.obj')),
                    reason='test/data/meshes/liver-smooth.obj absent')
def test_real_mesh_builds_with_the_node_defaults():
    scene = scene_from(_params(mesh=os.path.join(os.fspath(MESHES), 'liver-smooth.obj'),
                               mesh_scale=0.01, rate_hz=1000.0))
    assert scene.model.particle_count == 2194
    stats = scene.sim.step(1e-3)
    assert stats.newton_iterations <= 2
    assert stats.cg_iterations <= 2 * PARAMETERS['cg_max_iterations'].default
