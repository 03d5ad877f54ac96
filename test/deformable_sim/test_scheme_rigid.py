"""Scheme C_RIGID: eq. 1-2 masses, K_i proportional to m_i, so gravity moves any body rigidly.

And schemes A, B, C are still eq. 1-3 as METHOD.md states them (checked against an
independent evaluation of the equations with the same per-triangle centres).
"""
import os
import warnings

import numpy as np
import pytest

from deformable_sim import Material, Scheme, build_model, load_mesh, shapes
from deformable_sim.local_centres import local_centres
from deformable_sim.model import estimate_properties, tetra_volumes
from deformable_sim.prefactored import PrefactoredImplicitEuler

LIVER = os.path.join(os.path.dirname(__file__), '..', 'data', 'meshes', 'liver-smooth.obj')
# The gravity runs: 0.6 s of backward Euler in 12 steps, after which liver-smooth hangs at
# its static sag (mean displacement g M / sum K_i to 1e-4; the test allows 1 %). The rigid
# translation and the kept volume hold at any dt: C_RIGID's uniform m/K is the property.
DT, STEPS = 0.05, 12


@pytest.fixture(scope='module')
def liver():
    return load_mesh(LIVER, scale=0.01)


@pytest.fixture(scope='module')
def liver_models(liver):
    """Schemes C and C_RIGID on liver-smooth with the tissue material (built once: the
    per-triangle centres of 4384 triangles take seconds).
    """
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', UserWarning)       # not star-shaped: local centres
        return {s: build_model(liver, scheme=s, material=Material.tissue())
                for s in (Scheme.C, Scheme.C_RIGID)}


def _gravity_run(model, steps):
    """Max |volume variation| [%] and max non-rigidity max_i |u_i - mean u| [m] over the run."""
    integ = PrefactoredImplicitEuler(model, DT, newton_iterations=2, tolerance=1e-10,
                                     max_iterations=2000)
    s0, s1 = model.state(), model.state()
    vmax, spread = 0.0, 0.0
    for _ in range(steps):
        integ.step(s0, s1, DT, None)
        s0, s1 = s1, s0
        vmax = max(vmax, abs(model.volume(s0.particle_q) / model.rest_volume - 1) * 100)
        u = s0.particle_q - model.particle_rest_q
        spread = max(spread, float(np.linalg.norm(u - u.mean(axis=0), axis=1).max()))
    return vmax, spread, s0.particle_q - model.particle_rest_q


def test_gravity_translates_the_liver_rigidly_and_keeps_its_volume(liver_models):
    models = liver_models
    rigid = models[Scheme.C_RIGID]
    assert rigid.negative_tetra_count > 0          # not star-shaped: per-triangle centres
    vmax, spread, u = _gravity_run(rigid, STEPS)
    assert vmax <= 0.01                            # the bound [%]
    assert vmax < 1e-6                             # in fact exact up to the solver's residual
    # Every node moves by the same vector, straight down, by g M / sum K_i at rest.
    sag = 9.81 * rigid.particle_mass.sum() / rigid.inner_stiffness.sum()
    assert spread < 1e-6 * sag
    np.testing.assert_allclose(u.mean(axis=0), [0.0, 0.0, -sag], rtol=0, atol=0.01 * sag)
    # Scheme C on the same mesh does not translate rigidly (what C_RIGID fixes).
    vmax_c, spread_c, _ = _gravity_run(models[Scheme.C], STEPS)
    assert vmax_c > 1e3 * vmax and vmax_c > 0.01
    assert spread_c > 0.1 * sag


def test_rigid_scheme_keeps_eq12_masses_and_eq3_total_with_uniform_ratio(liver_models):
    c, rigid = liver_models[Scheme.C], liver_models[Scheme.C_RIGID]
    np.testing.assert_array_equal(rigid.particle_mass, c.particle_mass)
    assert rigid.inner_stiffness.sum() == pytest.approx(c.inner_stiffness.sum(), rel=1e-12)
    ratio = rigid.particle_mass / rigid.inner_stiffness
    np.testing.assert_allclose(ratio, ratio[0], rtol=1e-12)
    spread_c = c.particle_mass / c.inner_stiffness
    assert spread_c.max() / spread_c.min() > 5       # C's ratio varies on a real mesh


@pytest.mark.parametrize('seed', [0, 1])
def test_rigid_scheme_equals_c_on_a_sphere_about_its_centre(seed):
    """On a (irregular) sphere the paper's C already has uniform m/K: C_RIGID is C."""
    mesh = shapes.irregular_sphere(3, 0.05, seed=seed)
    kw = dict(centre=np.zeros(3), total_mass_kg=0.2, inner_modulus_pa=3000.0)
    m_c, k_c = estimate_properties(mesh.vertices, mesh.faces, scheme='C', **kw)
    m_r, k_r = estimate_properties(mesh.vertices, mesh.faces, scheme='C_rigid', **kw)
    np.testing.assert_allclose(m_r, m_c, rtol=1e-12)
    np.testing.assert_allclose(k_r, k_c, rtol=1e-9)


def test_scheme_parses_by_name_and_value():
    assert Scheme.parse('C_rigid') is Scheme.C_RIGID
    assert Scheme.parse('c_rigid') is Scheme.C_RIGID


def _eq123(v, f, total_mass, modulus):
    """METHOD.md eq. 1-3 with one centre per triangle, written out independently."""
    centres, _ = local_centres(v, f)
    vt = tetra_volumes(v, f, centres)
    mass = np.zeros(v.shape[0])
    k = np.zeros(v.shape[0])
    for t, tri in enumerate(f):
        lens = np.linalg.norm(v[tri] - centres[t], axis=1)
        for i, node in enumerate(tri):
            mass[node] += (lens.sum() - lens[i]) / (2 * lens.sum()) * vt[t] / vt.sum() * total_mass
            k[node] += modulus * vt[t] / lens[i] ** 2
    return mass, k


def test_schemes_a_b_c_are_still_the_papers_equations(liver):
    v, f = liver.vertices, liver.faces
    kw = dict(centre=liver.centroid(), total_mass_kg=0.2, inner_modulus_pa=3000.0)
    mass, k = _eq123(v, f, 0.2, 3000.0)
    n = v.shape[0]
    expected = {Scheme.A: (np.full(n, 0.2 / n), np.full(n, k.mean())),
                Scheme.B: (mass, np.full(n, k.mean())),
                Scheme.C: (mass, k)}
    for scheme, (m_exp, k_exp) in expected.items():
        m_got, k_got = estimate_properties(v, f, scheme=scheme, **kw)
        np.testing.assert_allclose(m_got, m_exp, rtol=1e-10, err_msg=scheme.value)
        np.testing.assert_allclose(k_got, k_exp, rtol=1e-10, err_msg=scheme.value)
