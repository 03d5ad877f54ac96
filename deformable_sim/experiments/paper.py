"""The paper's gravity (Figures 7-8) and constant-nodal-force (Figure 9) experiments.

Shapes: an irregular sphere, an irregular ellipsoid and a breast-like
phantom (dome on a fixed chest-wall base). Parameter sets: the paper's
(50 g, E_surface 1 N/m^2, E_inner 10 N/m^2, dt 0.01 s) and a stiff
tissue-like set. Schemes A, B, C and C with barycentric (1/3) coefficients.

Each experiment writes DIR/results.json, DIR/report.md and PNG plots.
"""
from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np

from .. import shapes
from ..integrators import ImplicitEuler
from ..model import Material, Scheme, build_model
from ..simulation import Simulation
from .common import (Progress, finish_axes, inward_normal, save_figure, series_style, subplots,
                     write_outputs)

SCHEMES = [Scheme.A, Scheme.B, Scheme.C, Scheme.C_BARYCENTRIC]
SIZE_M = 0.1          # sphere radius / ellipsoid major semi-axis / phantom base radius


def material_sets():
    """The parameter sets: name -> (Material, force sweep [N], body size [m]).

    The paper gives its moduli without the size of its mesh. Its 50 g with
    E_inner 10 N/m^2 sag by g M / (4 pi R E_inner): 39 % of the radius on a
    10 cm body, 0.4 % on a 1 m one, so the paper set runs at both sizes.
    """
    return {
        'paper': (Material.paper(), [0.002, 0.005, 0.01, 0.02, 0.04], SIZE_M),
        'paper_1m': (Material.paper(), [0.002, 0.005, 0.01, 0.02, 0.04], 1.0),
        'tissue': (Material.tissue(), [0.1, 0.2, 0.5, 1.0, 2.0], SIZE_M),
    }


def scene_shapes(subdivisions: int, size_m: float = SIZE_M):
    """name -> (mesh, fixed mask or None, known centre or None, pressed node)."""
    sphere = shapes.irregular_sphere(subdivisions, size_m)
    ellipsoid = shapes.irregular_ellipsoid(subdivisions, (size_m, 0.75 * size_m, 0.6 * size_m))
    phantom = shapes.breast_phantom(subdivisions, size_m, 0.8 * size_m)
    # Press where the mesh is densest (the paper's "detail where contact is").
    top = int(np.argmax(sphere.vertices[:, 2]))
    tip = int(np.argmax(ellipsoid.vertices[:, 0]))
    return {
        'irregular_sphere': (sphere, None, np.zeros(3), top),
        'irregular_ellipsoid': (ellipsoid, None, np.zeros(3), tip),
        'breast_phantom': (phantom.mesh, phantom.fixed, None, phantom.apex),
    }


def _run(model, *, dt, duration, force_node=None, force=None):
    sim = Simulation(model, ImplicitEuler(model, newton_iterations=1))
    if force_node is not None:
        sim.control.set_force(force_node, force)
    steps = int(round(duration / dt))
    variation = np.empty(steps + 1)
    variation[0] = 0.0
    t0 = time.perf_counter()
    for k in range(steps):
        sim.step(dt)
        variation[k + 1] = sim.volume_variation_pct()
    wall = time.perf_counter() - t0
    return sim, variation, wall


def _meta(args) -> dict:
    import numba
    return {'python': platform.python_version(), 'numpy': np.__version__,
            'numba': numba.__version__, 'cpu_count': os.cpu_count(),
            'machine': platform.machine(), 'args': vars(args)}


def gravity(args) -> dict:
    """Figures 7-8: gravity on, volume variation over time."""
    results = {}
    series = {}
    sets = material_sets()
    progress = Progress('gravity', total=len(sets) * 3 * len(SCHEMES))
    for set_name, (material, _forces, size) in sets.items():
        material = material.with_gravity(True)
        for shape_name, (mesh, fixed, centre, _node) in scene_shapes(args.subdivisions,
                                                                      size).items():
            for scheme in SCHEMES:
                model = build_model(mesh, scheme=scheme, material=material, centre=centre,
                                    fixed_nodes=fixed)
                sim, var, wall = _run(model, dt=args.dt, duration=args.duration)
                d = sim.state.particle_q - model.particle_rest_q
                sag = float(-d[:, 2].mean())
                # Shape distortion: spread of the displacement field around its mean.
                distortion = float(np.sqrt(np.mean(np.sum((d - d.mean(axis=0)) ** 2, axis=1))))
                entry = {
                    'max_volume_variation_pct': float(np.max(np.abs(var))),
                    'final_volume_variation_pct': float(var[-1]),
                    'mean_sag_m': sag,
                    'distortion_rms_m': distortion,
                    'wall_time_s': wall,
                    'node_count': model.particle_count,
                    'recoveries': sim.health.recoveries,
                }
                results.setdefault(shape_name, {}).setdefault(set_name, {})[scheme.value] = entry
                series.setdefault(shape_name, {}).setdefault(set_name, {})[scheme.value] = var
                progress.done(f'{shape_name} {set_name} {scheme.value}',
                              note=f'max |dV| {entry["max_volume_variation_pct"]:.3g} %')
    return {'experiment': 'gravity', 'results': results}, series


FORCE_SCHEMES = [Scheme.A, Scheme.B, Scheme.C]    # C_barycentric equals C to 4 digits here


def _sparse_node(mesh, fixed) -> int:
    """The free node with the largest one-ring area (where the mesh is coarsest)."""
    v, f = mesh.vertices, mesh.faces
    area = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    ring = np.bincount(f.reshape(-1), weights=np.repeat(area, 3), minlength=v.shape[0])
    if fixed is not None:
        ring[fixed] = -1.0
        # Off the rim: a node next to the clamped base barely moves.
        for tri in f[np.any(fixed[f], axis=1)]:
            ring[tri] = -1.0
    return int(np.argmax(ring))


def _press_rows(model, node, direction, forces, args) -> dict:
    rows = {'node': node, 'forces_N': [], 'mean_volume_variation_pct': [],
            'equilibrium_volume_variation_pct': [], 'node_displacement_m': [],
            'volume_variation_pct_per_mm': []}
    for magnitude in forces:
        sim, var, _ = _run(model, dt=args.dt, duration=args.duration,
                           force_node=node, force=magnitude * direction)
        rows['forces_N'].append(magnitude)
        rows['mean_volume_variation_pct'].append(float(np.mean(np.abs(var[1:]))))
        rows['equilibrium_volume_variation_pct'].append(float(var[-1]))
        disp = float(np.linalg.norm(sim.state.particle_q[node] - model.particle_rest_q[node]))
        rows['node_displacement_m'].append(disp)
        # Volume change per unit indentation: separates "the node went further"
        # (softer there) from "the body lost more volume for the same dent".
        rows['volume_variation_pct_per_mm'].append(
            float(abs(var[-1]) / (1e3 * disp)) if disp > 0 else 0.0)
    return rows


def force(args) -> dict:
    """Figure 9: a constant inward force on one node, mean volume variation per force.

    Pressed where the mesh is densest (the primary rows) and where it is
    coarsest (``sparse_node``): the schemes rank differently at the two.
    """
    results = {}
    sets = material_sets()
    progress = Progress('force', total=len(sets) * 3 * len(FORCE_SCHEMES))
    for set_name, (material, forces, size) in sets.items():
        material = material.with_gravity(False)
        for shape_name, (mesh, fixed, centre, node) in scene_shapes(args.subdivisions,
                                                                     size).items():
            sparse = _sparse_node(mesh, fixed)
            for scheme in FORCE_SCHEMES:
                model = build_model(mesh, scheme=scheme, material=material, centre=centre,
                                    fixed_nodes=fixed)
                rows = _press_rows(model, node, inward_normal(mesh, node), forces, args)
                rows['sparse_node'] = _press_rows(model, sparse, inward_normal(mesh, sparse),
                                                  forces, args)
                results.setdefault(shape_name, {}).setdefault(set_name, {})[scheme.value] = rows
                progress.done(f'{shape_name} {set_name} {scheme.value}, '
                              f'{2 * len(forces)} presses')
    return {'experiment': 'force', 'results': results}, None


def _plot_gravity(series, out, dt):
    paths = []
    for set_name in material_sets():
        fig, axes = subplots(1, len(series), figsize=(5 * len(series), 3.8))
        for ax, (shape_name, per_set) in zip(axes[0], series.items()):
            for k, (scheme, var) in enumerate(per_set[set_name].items()):
                ax.plot(np.arange(var.shape[0]) * dt, var, label=scheme,
                        **series_style(k, points=var.shape[0]))
            finish_axes(ax, f'{shape_name} ({set_name})', 'time [s]', 'volume variation [%]')
        paths.append(save_figure(fig, out, f'gravity_volume_{set_name}.png'))
    return paths


def _plot_force(results, out):
    paths = []
    for set_name in material_sets():
        fig, axes = subplots(1, len(results), figsize=(5 * len(results), 4.0))
        for ax, (shape_name, per_set) in zip(axes[0], results.items()):
            for k, (scheme, rows) in enumerate(per_set[set_name].items()):
                # Scheme: colour, marker and width; node: solid (dense) or dotted (coarse).
                style = series_style(k)
                ax.plot(rows['forces_N'], rows['mean_volume_variation_pct'],
                        label=f'{scheme} dense node', **{**style, 'linestyle': '-'})
                ax.plot(rows['forces_N'], rows['sparse_node']['mean_volume_variation_pct'],
                        label=f'{scheme} coarse node',
                        **{**style, 'linestyle': ':', 'markerfacecolor': style['color']})
            finish_axes(ax, f'{shape_name} ({set_name})', 'force [N]',
                        'mean |volume variation| [%]', ncol=2, fontsize=7)
        paths.append(save_figure(fig, out, f'force_volume_{set_name}.png'))
    return paths


def _report_gravity(doc) -> str:
    lines = ['# Gravity experiment (paper Figures 7-8)', '',
             'Max |volume variation| over the run [%] (paper: about 0.03 % with scheme C).', '',
             '| shape | set | ' + ' | '.join(s.value for s in SCHEMES) + ' | C mean sag [m] |',
             '|---|---|' + '---|' * len(SCHEMES) + '---|']
    for shape_name, per_set in doc['results'].items():
        for set_name, per_scheme in per_set.items():
            cells = [f"{per_scheme[s.value]['max_volume_variation_pct']:.4f}" for s in SCHEMES]
            lines.append(f'| {shape_name} | {set_name} | ' + ' | '.join(cells)
                         + f" | {per_scheme['C']['mean_sag_m']:.4g} |")
    lines += ['', 'Shape distortion (RMS of displacement about its mean) [m]:', '',
              '| shape | set | ' + ' | '.join(s.value for s in SCHEMES) + ' |',
              '|---|---|' + '---|' * len(SCHEMES)]
    for shape_name, per_set in doc['results'].items():
        for set_name, per_scheme in per_set.items():
            cells = [f"{per_scheme[s.value]['distortion_rms_m']:.3g}" for s in SCHEMES]
            lines.append(f'| {shape_name} | {set_name} | ' + ' | '.join(cells) + ' |')
    return '\n'.join(lines) + '\n'


def _report_force(doc) -> str:
    lines = ['# Constant nodal force experiment (paper Figure 9)', '',
             'Mean |volume variation| over the run [%] per force (paper: C least of A, B, C), '
             'pressing the densest node and the coarsest node.', '']
    for shape_name, per_set in doc['results'].items():
        for set_name, per_scheme in per_set.items():
            forces = per_scheme['C']['forces_N']
            lines += [f'## {shape_name}, {set_name} set', '',
                      '| node | scheme | ' + ' | '.join(f'{f:g} N' for f in forces)
                      + ' | least at | displacement at max force [mm] |',
                      '|---|---|' + '---|' * len(forces) + '---|---|']
            for where in ('dense', 'sparse'):
                def rows_of(scheme):
                    r = per_scheme[scheme.value]
                    return r if where == 'dense' else r['sparse_node']
                for scheme in FORCE_SCHEMES:
                    rows = rows_of(scheme)
                    least = sum(1 for k in range(len(forces))
                                if rows['mean_volume_variation_pct'][k] <= min(
                                    rows_of(s)['mean_volume_variation_pct'][k]
                                    for s in FORCE_SCHEMES) + 1e-15)
                    cells = [f'{x:.4f}' for x in rows['mean_volume_variation_pct']]
                    lines.append(f'| {where} | {scheme.value} | ' + ' | '.join(cells)
                                 + f" | {least}/{len(forces)} | "
                                 f"{1e3 * rows['node_displacement_m'][-1]:.2f} |")
            lines.append('')
    return '\n'.join(lines) + '\n'


def main(name: str, argv=None) -> int:
    parser = argparse.ArgumentParser(prog=f'python -m deformable_sim.experiments {name}')
    parser.add_argument('--out', required=True, help='output directory')
    parser.add_argument('--subdivisions', type=int, default=3,
                        help='icosphere level of the shapes (3: 642 nodes)')
    parser.add_argument('--dt', type=float, default=0.01, help='time step [s] (paper: 0.01)')
    parser.add_argument('--duration', type=float, default=4.0 if name == 'gravity' else 2.0,
                        help='simulated time [s]')
    args = parser.parse_args(argv)
    if args.dt <= 0 or args.duration <= 0:
        parser.error('--dt and --duration must be positive')
    os.makedirs(args.out, exist_ok=True)
    t0 = time.perf_counter()
    if name == 'gravity':
        doc, series = gravity(args)
        doc['plots'] = _plot_gravity(series, args.out, args.dt)
        report = _report_gravity(doc)
    else:
        doc, _ = force(args)
        doc['plots'] = _plot_force(doc['results'], args.out)
        report = _report_force(doc)
    doc['meta'] = _meta(args)
    doc['wall_time_s'] = time.perf_counter() - t0
    write_outputs(args.out, doc, report)
    return 0
