"""``schemes``: estimation schemes A, B, C and C_rigid side by side on real meshes.

Per mesh (the three SOFA livers in cm, scaled by 0.01; the armadillo scaled to
15 cm; an irregular sphere as the paper's control) and scheme: how mass and
inner stiffness are distributed (spread of m_i, K_i and m_i / K_i, as max/min
and as the 95th/5th percentile ratio), max |volume variation| under gravity and
how rigidly the body moves, and a press: force-displacement and volume.

Tissue material (``Material.tissue``: 200 g, E_surface 500 Pa, E_inner 3 kPa).
Both runs use backward Euler (``PrefactoredImplicitEuler``, one Newton
iteration, relative residual 1e-7) at dt = 10 ms from rest for 1 s, volume
sampled every step:

- gravity: -9.81 z, no press. ``non-rigid`` is max_i |u_i - mean u| / |mean u|
  at the end (u: node displacement): 0 for a rigid translation.
- press: gravity off, a force F down (-z) spread over the 10 nodes nearest the
  top node, F = 0.1 and 0.5 N; the top node's displacement along -z after 1 s
  and max |volume variation| over the run.

Meshes outside the repository are read from ``--meshes`` (default
``../shared/data/meshes`` relative to the repository); a missing one is skipped
with a message. ``--quick``: the coarse liver (from test/data) and the sphere, one
press force, 30 steps.
"""
from __future__ import annotations

import argparse
import csv
import os
import warnings

import numpy as np

from deformable_sim import Material, Scheme, build_model, load_mesh, shapes
from deformable_sim.prefactored import PrefactoredImplicitEuler

from .common import BenchmarkOutput, md_table, plt

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DEFAULT_MESHES = os.path.normpath(os.path.join(REPO, '..', 'shared', 'data', 'meshes'))
TEST_MESHES = os.path.join(REPO, 'test', 'data', 'meshes')

SCHEMES = (Scheme.A, Scheme.B, Scheme.C, Scheme.C_RIGID)

#: (name, file or None for the sphere, folder: 'test' or 'shared', sizing)
MESHES = [
    ('irregular-sphere', None, None, None),
    ('liver', 'liver.obj', 'test', ('scale', 0.01)),
    ('liver-smooth', 'liver-smooth.obj', 'test', ('scale', 0.01)),
    ('liver-smoothUV', 'liver-smoothUV.obj', 'shared', ('scale', 0.01)),
    ('armadillo', 'armadillo-simplified.obj', 'shared', ('size', 0.15)),
]
QUICK_MESHES = ('irregular-sphere', 'liver')

DT_S = 0.01
PRESS_NODES = 10


def _load(meshes_dir, filename, folder, sizing):
    """The mesh, or None when its file is missing."""
    if filename is None:
        return shapes.irregular_sphere(3, 0.05)
    path = os.path.join(TEST_MESHES if folder == 'test' else meshes_dir, filename)
    if not os.path.exists(path):
        return None
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', UserWarning)
        kind, value = sizing
        if kind == 'scale':
            return load_mesh(path, scale=value)
        extent = float(np.ptp(load_mesh(path).vertices, axis=0).max())
        return load_mesh(path, scale=value / extent)


def _spread(x: np.ndarray) -> tuple[float, float]:
    """(max/min, p95/p5) of a positive array."""
    return float(x.max() / x.min()), float(np.percentile(x, 95) / np.percentile(x, 5))


def _integrator(model):
    return PrefactoredImplicitEuler(model, DT_S, newton_iterations=1, tolerance=1e-7,
                                    max_iterations=2000)


def _gravity(model, steps: int) -> dict:
    integ = _integrator(model)
    s0, s1 = model.state(), model.state()
    vmax = 0.0
    for _ in range(steps):
        integ.step(s0, s1, DT_S, None)
        s0, s1 = s1, s0
        vmax = max(vmax, abs(model.volume(s0.particle_q) / model.rest_volume - 1.0) * 100.0)
    u = s0.particle_q - model.particle_rest_q
    mean = u.mean(axis=0)
    spread = float(np.linalg.norm(u - mean, axis=1).max())
    return {'max_abs_volume_variation_pct': vmax, 'mean_sag_m': float(-mean[2]),
            'non_rigid': spread / max(float(np.linalg.norm(mean)), 1e-30)}


def _press_nodes(model) -> tuple[int, np.ndarray]:
    q = model.particle_rest_q
    top = int(np.argmax(q[:, 2]))
    near = np.argsort(np.linalg.norm(q - q[top], axis=1))[:PRESS_NODES]
    return top, near


def _press(model, force_n: float, steps: int) -> dict:
    top, near = _press_nodes(model)
    integ = _integrator(model)
    ctl = model.control()
    ctl.set_force(near, (0.0, 0.0, -force_n / PRESS_NODES))
    s0, s1 = model.state(), model.state()
    vmax = 0.0
    for _ in range(steps):
        integ.step(s0, s1, DT_S, ctl)
        s0, s1 = s1, s0
        vmax = max(vmax, abs(model.volume(s0.particle_q) / model.rest_volume - 1.0) * 100.0)
    depth = float(model.particle_rest_q[top, 2] - s0.particle_q[top, 2])
    return {'force_n': force_n, 'top_displacement_m': depth,
            'stiffness_n_per_m': force_n / depth if depth > 0 else None,
            'max_abs_volume_variation_pct': vmax,
            'final_volume_variation_pct': (model.volume(s0.particle_q) / model.rest_volume
                                           - 1.0) * 100.0}


def _distribution(model, reference_k) -> dict:
    m, k = model.particle_mass, model.inner_stiffness
    mk = m / k
    out = {}
    for key, x in (('mass', m), ('stiffness', k), ('mass_over_stiffness', mk)):
        out[f'{key}_max_over_min'], out[f'{key}_p95_over_p5'] = _spread(x)
    out['total_inner_stiffness_n_per_m'] = float(k.sum())
    ratio = k / reference_k
    out['stiffness_over_c_p5'] = float(np.percentile(ratio, 5))
    out['stiffness_over_c_p95'] = float(np.percentile(ratio, 95))
    out['press_node_stiffness_n_per_m'] = float(k[_press_nodes(model)[1]].sum())
    return out


def run(out: str, quick: bool, meshes_dir: str, only=None) -> BenchmarkOutput:
    bo = BenchmarkOutput('schemes', out, quick=quick)
    bo.results['meshes_dir'] = meshes_dir
    forces = (0.5,) if quick else (0.1, 0.5)
    steps = 30 if quick else 100
    names = only or (QUICK_MESHES if quick else [m[0] for m in MESHES])
    material = Material.tissue()
    runs, skipped = [], []
    progress = bo.progress(len(names) * len(SCHEMES))
    for name, filename, folder, sizing in MESHES:
        if name not in names:
            continue
        mesh = _load(meshes_dir, filename, folder, sizing)
        if mesh is None:
            skipped.append(f'{name}: {os.path.join(meshes_dir, filename)} not found, skipped')
            progress.done(f'{name} (skipped)', work=len(SCHEMES))
            continue
        centre = (0.0, 0.0, 0.0) if filename is None else None
        with warnings.catch_warnings():
            warnings.simplefilter('ignore', UserWarning)      # not star-shaped: local centres
            models = {s: build_model(mesh, scheme=s, material=material, centre=centre)
                      for s in SCHEMES}
        k_c = models[Scheme.C].inner_stiffness
        for scheme, model in models.items():
            entry = {'mesh': name, 'scheme': scheme.value, 'nodes': model.particle_count,
                     'local_centres': model.negative_tetra_count > 0,
                     **_distribution(model, k_c), 'gravity': _gravity(model, steps)}
            with warnings.catch_warnings():
                warnings.simplefilter('ignore', UserWarning)
                free = build_model(mesh, scheme=scheme, material=material.with_gravity(False),
                                   centre=centre)
            entry['press'] = [_press(free, f, steps) for f in forces]
            runs.append(entry)
            _partial(bo, runs)
            progress.done(f'{name} {scheme.value}',
                          note=f"gravity {entry['gravity']['max_abs_volume_variation_pct']:.2g} %")
    bo.results.update(runs=runs, skipped=skipped, forces_n=list(forces), steps=steps,
                      dt_s=DT_S)
    _report(bo, runs, skipped, forces)
    _csv(bo, runs)
    _figure(bo, runs, forces)
    return bo


def _partial(bo, runs) -> None:
    """results.partial.json after every mesh and scheme: a stopped run keeps its rows."""
    import json
    from .common import _json_default
    with open(os.path.join(bo.out, 'results.partial.json'), 'w') as fh:
        json.dump({'runs': runs}, fh, indent=1, default=_json_default)


def _report(bo, runs, skipped, forces) -> None:
    bo.md(__doc__.split('\n\n', 1)[1])
    if skipped:
        bo.md('Skipped: ' + '; '.join(skipped) + '\n')
    bo.md('## Gravity and press: max |volume variation| [%]\n')
    bo.md(md_table(['mesh', 'nodes', 'scheme', 'gravity max |dV| [%]', 'non-rigid',
                    'mean sag [mm]'] + [f'press {f:g} N max |dV| [%]' for f in forces],
                   [[r['mesh'], r['nodes'], r['scheme'],
                     r['gravity']['max_abs_volume_variation_pct'], r['gravity']['non_rigid'],
                     1e3 * r['gravity']['mean_sag_m']]
                    + [p['max_abs_volume_variation_pct'] for p in r['press']] for r in runs]))
    bo.md('## Press: top-node displacement [mm] (force-displacement)\n')
    bo.md(md_table(['mesh', 'scheme'] + [f'{f:g} N' for f in forces]
                   + [f'F / x at {forces[-1]:g} N [N/m]'],
                   [[r['mesh'], r['scheme']] + [1e3 * p['top_displacement_m'] for p in r['press']]
                    + [r['press'][-1]['stiffness_n_per_m']] for r in runs]))
    bo.md('## Distributions: spread as max/min (p95/p5)\n')

    def both(r, key):
        return f"{r[key + '_max_over_min']:.4g} ({r[key + '_p95_over_p5']:.3g})"
    bo.md(md_table(['mesh', 'scheme', 'local centres', 'm_i', 'K_i', 'm_i / K_i',
                    'sum K_i [N/m]', 'K_i / K_i(C) p5..p95', 'K of the pressed nodes [N/m]'],
                   [[r['mesh'], r['scheme'], r['local_centres'], both(r, 'mass'),
                     both(r, 'stiffness'), both(r, 'mass_over_stiffness'),
                     r['total_inner_stiffness_n_per_m'],
                     f"{r['stiffness_over_c_p5']:.3g}..{r['stiffness_over_c_p95']:.3g}",
                     r['press_node_stiffness_n_per_m']] for r in runs]))


def _csv(bo, runs) -> None:
    path = os.path.join(bo.out, 'schemes.csv')
    with open(path, 'w', newline='') as fh:
        w = csv.writer(fh)
        w.writerow(['mesh', 'nodes', 'scheme', 'gravity_max_abs_dv_pct', 'gravity_non_rigid',
                    'gravity_mean_sag_m', 'press_force_n', 'press_top_displacement_m',
                    'press_max_abs_dv_pct', 'mass_max_over_min', 'stiffness_max_over_min',
                    'mass_over_stiffness_max_over_min'])
        for r in runs:
            g = r['gravity']
            for p in r['press']:
                w.writerow([r['mesh'], r['nodes'], r['scheme'],
                            g['max_abs_volume_variation_pct'], g['non_rigid'], g['mean_sag_m'],
                            p['force_n'], p['top_displacement_m'],
                            p['max_abs_volume_variation_pct'], r['mass_max_over_min'],
                            r['stiffness_max_over_min'], r['mass_over_stiffness_max_over_min']])
    bo.results['csv'] = 'schemes.csv'


def _figure(bo, runs, forces) -> None:
    pyplot = plt()
    meshes = list(dict.fromkeys(r['mesh'] for r in runs))
    fig, (ax1, ax2) = pyplot.subplots(1, 2, figsize=(11, 4))
    width = 0.8 / len(SCHEMES)
    for k, scheme in enumerate(SCHEMES):
        vals = [next((max(r['gravity']['max_abs_volume_variation_pct'], 1e-12) for r in runs
                      if r['mesh'] == m and r['scheme'] == scheme.value), np.nan)
                for m in meshes]
        ax1.bar(np.arange(len(meshes)) + k * width, vals, width, label=scheme.value)
    ax1.axhline(0.01, color='k', lw=0.8, ls='--', label='0.01 % target')
    ax1.set_yscale('log')
    ax1.set_xticks(np.arange(len(meshes)) + 0.4 - width / 2)
    ax1.set_xticklabels(meshes, rotation=20, fontsize=7)
    ax1.set_ylabel('max |volume variation| under gravity [%]')
    ax1.legend(fontsize=7)
    for r in runs:
        if r['mesh'] == meshes[-1]:
            ax2.plot([0.0] + [1e3 * p['top_displacement_m'] for p in r['press']],
                     [0.0] + [p['force_n'] for p in r['press']], 'o-', label=r['scheme'])
    ax2.set_xlabel('top-node displacement [mm]')
    ax2.set_ylabel('press force [N]')
    ax2.set_title(f'press on {meshes[-1]}', fontsize=9)
    ax2.legend(fontsize=7)
    bo.figure(fig, 'schemes.png')


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog='python -m benchmarks schemes',
                                description=__doc__.splitlines()[0])
    p.add_argument('--out', required=True, help='output directory (created)')
    p.add_argument('--quick', action='store_true',
                   help='liver-smooth and the sphere, one press force, 60 steps')
    p.add_argument('--meshes', default=DEFAULT_MESHES,
                   help=f'folder of the meshes outside the repository (default {DEFAULT_MESHES})')
    p.add_argument('--mesh', action='append', choices=[m[0] for m in MESHES],
                   help='run only this mesh (repeatable)')
    args = p.parse_args(argv)
    if not os.path.isdir(args.meshes):
        print(f'schemes: mesh folder {args.meshes} not found; the meshes in test/data and '
              'the sphere run (pass --meshes DIR)')
    bo = run(args.out, args.quick, args.meshes, args.mesh)
    bo.write()
    print('\n'.join(bo.report))
    return 0
