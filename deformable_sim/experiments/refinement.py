"""The paper's re-estimation-after-refinement experiment (Figure 6), both ways.

For each shape (the irregular sphere and the breast-like phantom of
:func:`deformable_sim.experiments.paper.scene_shapes`), each estimation
scheme and each force amount, the same constant force is imposed on the
same node of the coarse mesh and of the mesh refined around that node
(:func:`deformable_sim.refine.refine_region`, midpoint split by default, so
both meshes describe exactly the same body), with properties re-estimated
on the refined mesh. The pressed node's displacement u(t) = x(t) - X is
recorded in both; the deviation is e(t) = |u_refined(t) - u_coarse(t)| over
the run, and we report its mean and standard deviation (the paper's two
numbers), plus the deviation at the end of the run (the static part).

Two load modes:
    * ``node``: the whole force on the single pressed node (the paper's way);
    * ``patch``: the same total force as a uniform pressure over the part of
      the surface within ``patch_radius`` of the pressed node, lumped to the
      nodes with the linear shape functions (f_i = F * integral(phi_i) /
      patch area, by quadrature at the same absolute resolution on both
      meshes). This load does not depend on the mesh density, so it isolates
      the property re-estimation from the load discretisation.

Run: ``python -m deformable_sim.experiments refinement --out DIR [--quick]``.
Writes DIR/results.json, DIR/report.md and PNG plots (deviation vs force,
one curve per scheme; displacement curves for one force).
"""
from __future__ import annotations

import argparse
import os
import platform
import time
from dataclasses import dataclass

import numpy as np

from ..integrators import ImplicitEuler
from ..mesh import SurfaceMesh
from ..model import Material, Scheme, build_model
from ..refine import RefinementMethod, faces_touching_ball, refine_region
from .common import (Progress, finish_axes, inward_normal, save_figure, series_style, subplots,
                     write_outputs)

__all__ = ['SCHEMES', 'MODES', 'Scene', 'scenes', 'patch_loads', 'node_response',
           'deviation_stats', 'run_experiment', 'main']

SCHEMES = [Scheme.A, Scheme.B, Scheme.C, Scheme.C_BARYCENTRIC]
MODES = ('node', 'patch')
PAPER_SCHEMES = (Scheme.A, Scheme.B, Scheme.C)
DEFAULT_FORCES_N = (0.00025, 0.0005, 0.001, 0.002, 0.004)


@dataclass(frozen=True)
class Scene:
    """One body of the experiment.

    Attributes:
        name: shape name.
        mesh: coarse rest mesh.
        fixed: fixed-node mask (N,) bool, or None.
        centre: object centre [m] (3,), or None for the volume centroid.
        node: index of the pressed node.
        direction: unit force direction (the inward normal at the node), (3,).
        edge_length: mean length [m] of the edges at the pressed node.
    """

    name: str
    mesh: SurfaceMesh
    fixed: np.ndarray | None
    centre: np.ndarray | None
    node: int
    direction: np.ndarray
    edge_length: float


def scenes(subdivisions: int, names=('irregular_sphere', 'breast_phantom')) -> list[Scene]:
    """The shapes of the project's paper experiments, pressed where they are densest."""
    from .paper import scene_shapes
    table = scene_shapes(subdivisions)
    out = []
    for name in names:
        if name not in table:
            raise ValueError(f'shape must be one of {sorted(table)}, got {name!r}')
        mesh, fixed, centre, node = table[name]
        e = mesh.edges()
        inc = e[np.any(e == node, axis=1)]
        h = float(np.linalg.norm(mesh.vertices[inc[:, 1]] - mesh.vertices[inc[:, 0]],
                                 axis=1).mean())
        out.append(Scene(name, mesh, fixed, None if centre is None else np.asarray(centre),
                         int(node), inward_normal(mesh, node), h))
    return out


def _barycentric_samples(n: int) -> np.ndarray:
    """Centroids of the n^2 congruent sub-triangles, as barycentric coords (n^2, 3)."""
    pts = []
    for i in range(n):
        for j in range(n - i):
            pts.append(((i + 1 / 3) / n, (j + 1 / 3) / n))          # upward
            if i + j < n - 1:
                pts.append(((i + 2 / 3) / n, (j + 2 / 3) / n))      # downward
    a = np.asarray(pts)
    return np.column_stack([1.0 - a.sum(axis=1), a[:, 0], a[:, 1]])


def patch_loads(mesh: SurfaceMesh, *, centre, radius: float, force_n,
                resolution: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """A total force spread as uniform pressure over the surface inside a ball.

    The pressure is lumped to nodes with the linear shape functions,
    f_i = F * int_patch(phi_i dA) / area(patch), integrated with sample
    points at spacing ``radius / resolution`` whatever the mesh, so a coarse
    and a refined mesh of the same surface get the same load.

    Args:
        mesh: the surface.
        centre: patch centre [m], shape (3,).
        radius: patch radius [m] (Euclidean ball around ``centre``).
        force_n: total force [N], shape (3,).
        resolution: samples per patch radius.

    Returns:
        (node indices (K,), nodal forces [N] (K, 3)); forces sum to ``force_n``.
    """
    v, f = mesh.vertices, mesh.faces
    c = np.asarray(centre, dtype=np.float64)
    force = np.asarray(force_n, dtype=np.float64)
    hit = np.flatnonzero(faces_touching_ball(v, f, c, radius))
    weight = np.zeros(v.shape[0])
    spacing = radius / resolution
    cache = {}
    for t in hit:
        tri = v[f[t]]
        longest = max(np.linalg.norm(tri[k] - tri[(k + 1) % 3]) for k in range(3))
        n = max(2, int(np.ceil(longest / spacing)))
        if n not in cache:
            cache[n] = _barycentric_samples(n)
        lam = cache[n]
        x = lam @ tri
        inside = np.linalg.norm(x - c, axis=1) <= radius
        area = 0.5 * np.linalg.norm(np.cross(tri[1] - tri[0], tri[2] - tri[0]))
        np.add.at(weight, f[t], area / lam.shape[0] * lam[inside].sum(axis=0))
    nodes = np.flatnonzero(weight > 0)
    if nodes.size == 0:
        raise ValueError('the patch covers no surface; increase patch radius')
    share = weight[nodes] / weight[nodes].sum()
    return nodes, share[:, None] * force[None, :]


def node_response(model, *, nodes, forces, watch: int, dt: float, steps: int) -> np.ndarray:
    """Displacement [m] of node ``watch`` under constant nodal forces, shape (steps + 1, 3)."""
    integrator = ImplicitEuler(model, newton_iterations=1)
    state = model.state()
    control = model.control()
    control.set_force(nodes, forces)
    out = np.zeros((steps + 1, 3))
    rest = model.particle_rest_q[watch].copy()
    for k in range(steps):
        integrator.step(state, state, dt, control)
        out[k + 1] = state.particle_q[watch] - rest
    if not np.all(np.isfinite(out)):
        raise FloatingPointError('the simulation diverged')
    return out


def deviation_stats(u_coarse: np.ndarray, u_fine: np.ndarray, *, late_from: int = 0) -> dict:
    """Statistics [m] of e(t) = |u_fine - u_coarse| over the samples t > 0.

    Returns mean, std, final value, and the std over samples ``late_from``
    onwards (the run without its start transient).
    """
    if u_coarse.shape != u_fine.shape or u_coarse.shape[0] < 2:
        raise ValueError('u_coarse and u_fine must have the same shape (steps + 1, 3), steps >= 1')
    e = np.linalg.norm(u_fine[1:] - u_coarse[1:], axis=1)
    late = e[max(0, late_from - 1):]
    return {'mean': float(e.mean()), 'std': float(e.std()), 'final': float(e[-1]),
            'std_late': float(late.std())}


def run_experiment(args) -> tuple[dict, dict]:
    """Run every shape x mode x scheme x force; returns (document, curves for plots)."""
    material = Material.paper().with_gravity(False)
    method = RefinementMethod(args.method)
    steps = int(round(args.duration / args.dt))
    schemes = [Scheme.parse(s) for s in args.schemes]
    doc = {'experiment': 'refinement', 'paper_claim': (
        'Arnab & Raja 2007, Figure 6: scheme C has the smallest standard deviation and mean of '
        'the difference between the coarse and refined displacement curves of the pressed node'),
        'setup': {}, 'results': {}, 'diagnostics': {}}
    curves = {}
    mid = len(args.forces) // 2
    # "Late" statistics skip the first 10 % of the run (the start transient).
    late_from = max(1, int(round(0.1 * steps)))
    # Progress in runs of ``steps`` steps: 2 meshes per force per case, and the
    # diagnostics' 2 variants x 2 meshes per scheme and mode.
    case_runs = 2 * len(args.forces)
    diagnostic_runs = 0 if args.no_diagnostics else 4 * len(schemes) * len(args.modes)
    progress = Progress('refinement', cases=len(args.shapes) * (
        len(args.modes) * len(schemes) + (0 if args.no_diagnostics else 1)),
        total=len(args.shapes) * (len(args.modes) * len(schemes) * case_runs + diagnostic_runs))
    for scene in scenes(args.subdivisions, args.shapes):
        refine_radius = args.refine_radius * scene.edge_length
        patch_radius = args.patch_radius * scene.edge_length
        refined = refine_region(scene.mesh, centre=scene.mesh.vertices[scene.node],
                                radius=refine_radius, method=method, levels=args.levels)
        fine_mesh = refined.mesh
        fine_fixed = None
        if scene.fixed is not None:
            fine_fixed = np.concatenate([scene.fixed, np.zeros(refined.new_vertex_count, bool)])
            for k, (a, b) in enumerate(refined.new_vertex_edges):
                fine_fixed[refined.old_vertex_count + k] = fine_fixed[a] and fine_fixed[b]
        meshes = {'coarse': (scene.mesh, scene.fixed), 'refined': (fine_mesh, fine_fixed)}
        loads = {}
        for label, (mesh, _) in meshes.items():
            x0 = mesh.vertices[scene.node]
            loads[label, 'node'] = (np.array([scene.node]), scene.direction[None, :])
            loads[label, 'patch'] = patch_loads(mesh, centre=x0, radius=patch_radius,
                                                force_n=scene.direction)
        doc['setup'][scene.name] = {
            'pressed_node': scene.node,
            'force_direction': scene.direction.tolist(),
            'coarse_nodes': scene.mesh.vertex_count,
            'refined_nodes': fine_mesh.vertex_count,
            'nodes_added': refined.new_vertex_count,
            'local_edge_length_m': scene.edge_length,
            'refine_radius_m': refine_radius,
            'patch_radius_m': patch_radius,
            'patch_nodes_coarse': int(loads['coarse', 'patch'][0].size),
            'patch_nodes_refined': int(loads['refined', 'patch'][0].size),
            'volume_change_rel': float(fine_mesh.volume() / scene.mesh.volume() - 1.0),
        }
        for mode in args.modes:
            for scheme in schemes:
                models = {label: build_model(mesh, scheme=scheme, material=material,
                                             centre=scene.centre, fixed_nodes=fixed)
                          for label, (mesh, fixed) in meshes.items()}
                rows = {'forces_N': [], 'std_deviation_m': [], 'mean_deviation_m': [],
                        'final_deviation_m': [], 'std_deviation_late_m': [],
                        'final_displacement_coarse_m': [],
                        'final_displacement_refined_m': []}
                for k, magnitude in enumerate(args.forces):
                    u = {}
                    for label, model in models.items():
                        nodes, unit = loads[label, mode]
                        u[label] = node_response(model, nodes=nodes, forces=magnitude * unit,
                                                 watch=scene.node, dt=args.dt, steps=steps)
                    stats = deviation_stats(u['coarse'], u['refined'], late_from=late_from)
                    rows['forces_N'].append(float(magnitude))
                    rows['std_deviation_m'].append(stats['std'])
                    rows['mean_deviation_m'].append(stats['mean'])
                    rows['final_deviation_m'].append(stats['final'])
                    rows['std_deviation_late_m'].append(stats['std_late'])
                    rows['final_displacement_coarse_m'].append(float(np.linalg.norm(
                        u['coarse'][-1])))
                    rows['final_displacement_refined_m'].append(float(np.linalg.norm(
                        u['refined'][-1])))
                    if k == mid:
                        curves[scene.name, mode, scheme.value] = (magnitude, u['coarse'],
                                                                  u['refined'])
                doc['results'].setdefault(scene.name, {}).setdefault(mode, {})[scheme.value] = rows
                progress.done(f'{scene.name} {mode} {scheme.value}', work=case_runs,
                              note=f'{len(args.forces)} forces')
        if not args.no_diagnostics:
            doc['diagnostics'][scene.name] = _diagnose(args, scene, meshes, loads, schemes,
                                                       steps, material, args.forces[mid])
            progress.done(f'{scene.name} diagnostics', work=diagnostic_runs)
    doc['verdict'] = verdict(doc['results'])
    return doc, curves


def _diagnose(args, scene, meshes, loads, schemes, steps, material, force):
    """Where the deviation comes from: static refined/coarse displacement ratios.

    Once with the full material and once with the surface springs switched
    off (inner springs only, small force so the response is linear): a ratio
    of 1 means the re-estimated model responds exactly as the coarse one.
    """
    from dataclasses import replace
    variants = {'full': (material, force),
                'inner_springs_only': (replace(material, surface_modulus_pa=0.0), 1e-5)}
    out = {}
    for variant, (mat, magnitude) in variants.items():
        for scheme in schemes:
            models = {label: build_model(mesh, scheme=scheme, material=mat, centre=scene.centre,
                                         fixed_nodes=fixed)
                      for label, (mesh, fixed) in meshes.items()}
            for mode in args.modes:
                final = {}
                for label, model in models.items():
                    nodes, unit = loads[label, mode]
                    u = node_response(model, nodes=nodes, forces=magnitude * unit,
                                      watch=scene.node, dt=args.dt, steps=steps)
                    final[label] = float(np.linalg.norm(u[-1]))
                out.setdefault(variant, {}).setdefault(mode, {})[scheme.value] = {
                    'force_N': magnitude, 'coarse_m': final['coarse'],
                    'refined_m': final['refined'], 'ratio': final['refined'] / final['coarse']}
    return out


def _least_counts(per_scheme: dict, key: str, among) -> dict:
    names = [s.value for s in among if s.value in per_scheme]
    forces = per_scheme[names[0]]['forces_N']
    wins = dict.fromkeys(names, 0)
    for k in range(len(forces)):
        best = min(names, key=lambda s: per_scheme[s][key][k])
        wins[best] += 1
    return wins


def verdict(results: dict) -> dict:
    """Per shape and mode: at how many forces each scheme has the least mean / std.

    Counted among the paper's A, B, C (the claim) and among all schemes run.
    """
    out = {}
    for shape, per_mode in results.items():
        for mode, per_scheme in per_mode.items():
            entry = {}
            for label, among in (('paper_schemes', PAPER_SCHEMES), ('all_schemes', list(Scheme))):
                for key in ('mean_deviation_m', 'std_deviation_m'):
                    entry[f'least_{key}_{label}'] = _least_counts(per_scheme, key, among)
            paper = [s.value for s in PAPER_SCHEMES if s.value in per_scheme]
            n = len(per_scheme[paper[0]]['forces_N'])
            entry['claim_holds'] = bool(
                'C' in per_scheme
                and entry['least_mean_deviation_m_paper_schemes'].get('C') == n
                and entry['least_std_deviation_m_paper_schemes'].get('C') == n)
            out.setdefault(shape, {})[mode] = entry
    return out


def _plot(doc, curves, out) -> list[str]:
    paths = []
    for shape, per_mode in doc['results'].items():
        fig, axes = subplots(len(per_mode), 2, figsize=(10, 3.6 * len(per_mode)))
        for row, (mode, per_scheme) in zip(axes, per_mode.items()):
            for ax, key, title in ((row[0], 'mean_deviation_m', 'mean'),
                                   (row[1], 'std_deviation_m', 'standard deviation')):
                for k, (scheme, rows) in enumerate(per_scheme.items()):
                    ax.plot(rows['forces_N'], 1e3 * np.asarray(rows[key]), label=scheme,
                            **series_style(k))
                finish_axes(ax, f'{shape}, {mode} load: {title} of deviation', 'force [N]',
                            'deviation [mm]')
        paths.append(save_figure(fig, out, f'refinement_deviation_{shape}.png'))
    # Displacement curves (middle force) to show what the numbers summarise.
    shapes_ = list(doc['results'])
    if curves:
        fig, axes = subplots(len(shapes_), 2, figsize=(10, 4.0 * len(shapes_)))
        for r, shape in enumerate(shapes_):
            for c, mode in enumerate(MODES):
                ax = axes[r][c]
                for k, scheme in enumerate(doc['results'][shape].get(mode, {})):
                    if (shape, mode, scheme) not in curves:
                        continue
                    magnitude, uc, uf = curves[shape, mode, scheme]
                    t = np.arange(uc.shape[0]) * doc['meta']['args']['dt']
                    # Scheme: colour, marker, width; coarse solid, refined dotted.
                    style = series_style(k, points=t.size)
                    ax.plot(t, 1e3 * np.linalg.norm(uc, axis=1), label=f'{scheme} coarse',
                            **{**style, 'linestyle': '-'})
                    ax.plot(t, 1e3 * np.linalg.norm(uf, axis=1), label=f'{scheme} refined',
                            **{**style, 'linestyle': ':', 'markerfacecolor': style['color']})
                    ax.set_title(f'{shape}, {mode} load, {magnitude:g} N')
                if not ax.lines:
                    ax.set_visible(False)       # mode not run
                    continue
                finish_axes(ax, ax.get_title(), 'time [s]', '|displacement| [mm]', fontsize=7,
                            ncol=2)
        paths.append(save_figure(fig, out, 'refinement_curves.png'))
    return paths


def _report(doc) -> str:
    lines = ['# Re-estimation after local refinement (paper Figure 6)', '',
             f"Paper's claim: {doc['paper_claim']}.", '',
             'Deviation e(t) = |u_refined(t) - u_coarse(t)| of the pressed node over the run; '
             'cells are mean / standard deviation of e(t) in mm. "least" counts the forces at '
             "which a scheme has the least value among the paper's A, B, C.", '']
    for shape, per_mode in doc['results'].items():
        s = doc['setup'][shape]
        lines += [f'## {shape}', '',
                  f"{s['coarse_nodes']} -> {s['refined_nodes']} nodes (refined within "
                  f"{1e3 * s['refine_radius_m']:.1f} mm of node {s['pressed_node']}; local edge "
                  f"{1e3 * s['local_edge_length_m']:.1f} mm); patch radius "
                  f"{1e3 * s['patch_radius_m']:.1f} mm over {s['patch_nodes_coarse']} coarse / "
                  f"{s['patch_nodes_refined']} refined nodes; volume change "
                  f"{s['volume_change_rel']:.1e}.", '']
        for mode, per_scheme in per_mode.items():
            v = doc['verdict'][shape][mode]
            forces = next(iter(per_scheme.values()))['forces_N']
            lines += [f'### {mode} load', '',
                      '| scheme | ' + ' | '.join(f'{1e3 * f:g} mN' for f in forces)
                      + ' | least mean | least std |',
                      '|---|' + '---|' * len(forces) + '---|---|']
            for scheme, rows in per_scheme.items():
                cells = [f'{1e3 * m:.3f} / {1e3 * d:.3f}'
                         for m, d in zip(rows['mean_deviation_m'], rows['std_deviation_m'])]
                lm = v['least_mean_deviation_m_paper_schemes'].get(scheme, '-')
                ls = v['least_std_deviation_m_paper_schemes'].get(scheme, '-')
                lines.append(f'| {scheme} | ' + ' | '.join(cells) + f' | {lm} | {ls} |')
            lines += ['', 'Standard deviation without the start transient (first 10 % of the run) '
                      '[mm]:', '',
                      '| scheme | ' + ' | '.join(f'{1e3 * f:g} mN' for f in forces) + ' |',
                      '|---|' + '---|' * len(forces)]
            for scheme, rows in per_scheme.items():
                cells = [f'{1e3 * d:.3f}' for d in rows['std_deviation_late_m']]
                lines.append(f'| {scheme} | ' + ' | '.join(cells) + ' |')
            lines += ['', 'Final displacement coarse -> refined [mm] (static part):', '',
                      '| scheme | ' + ' | '.join(f'{1e3 * f:g} mN' for f in forces) + ' |',
                      '|---|' + '---|' * len(forces)]
            for scheme, rows in per_scheme.items():
                cells = [f'{1e3 * a:.2f} -> {1e3 * b:.2f}' for a, b in
                         zip(rows['final_displacement_coarse_m'],
                             rows['final_displacement_refined_m'])]
                lines.append(f'| {scheme} | ' + ' | '.join(cells) + ' |')
            lines += ['', f"Claim (C least in both mean and std at every force, among A, B, C): "
                      f"**{'holds' if v['claim_holds'] else 'does not hold'}**.", '']
        diag = doc.get('diagnostics', {}).get(shape)
        if diag:
            first_mode = next(iter(diag['full'].values()))
            names = list(first_mode)
            lines += ['### Where the deviation comes from', '',
                      'Static displacement ratio refined / coarse at the end of the run (1 = the '
                      're-estimated model responds exactly as the coarse one). "full": the '
                      'material above at the middle force; "inner springs only": surface '
                      'modulus 0, 1e-5 N (linear).', '',
                      '| variant | mode | ' + ' | '.join(names) + ' |',
                      '|---|---|' + '---|' * len(names)]
            for variant, per_mode in diag.items():
                for mode, per_scheme in per_mode.items():
                    cells = [f"{row['ratio']:.4f}" for row in per_scheme.values()]
                    lines.append(f'| {variant} | {mode} | ' + ' | '.join(cells) + ' |')
            lines.append('')
    return '\n'.join(lines) + '\n'


def _meta(args) -> dict:
    import numba
    return {'python': platform.python_version(), 'numpy': np.__version__,
            'numba': numba.__version__, 'cpu_count': os.cpu_count(),
            'machine': platform.machine(), 'args': vars(args)}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='python -m deformable_sim.experiments refinement',
        description='Figure 6: pressed-node response before and after local refinement.')
    parser.add_argument('--out', required=True, help='output directory')
    parser.add_argument('--quick', action='store_true',
                        help='small meshes and a short run (for tests): subdivisions 2, 0.4 s')
    parser.add_argument('--subdivisions', type=int, default=None,
                        help='icosphere level of the shapes (default 3: 642 nodes; quick 2)')
    parser.add_argument('--dt', type=float, default=0.01, help='time step [s] (paper: 0.01)')
    parser.add_argument('--duration', type=float, default=None,
                        help='simulated time per run [s] (default 3.0; quick 0.4)')
    parser.add_argument('--forces', type=float, nargs='+', default=list(DEFAULT_FORCES_N),
                        help='force amounts [N] (at least 5 for the report)')
    parser.add_argument('--shapes', nargs='+', default=['irregular_sphere', 'breast_phantom'],
                        help='irregular_sphere, irregular_ellipsoid, breast_phantom')
    parser.add_argument('--modes', nargs='+', default=list(MODES), choices=MODES)
    parser.add_argument('--schemes', nargs='+', default=[s.value for s in SCHEMES],
                        help='estimation schemes (A B C C_barycentric)')
    parser.add_argument('--method', default='midpoint',
                        choices=[m.value for m in RefinementMethod], help='node placement')
    parser.add_argument('--levels', type=int, default=1, help='refinement passes')
    parser.add_argument('--refine-radius', type=float, default=2.5,
                        help='radius of refinement, in local edge lengths at the pressed node')
    parser.add_argument('--no-diagnostics', action='store_true',
                        help='skip the static refined/coarse ratio diagnostics')
    parser.add_argument('--patch-radius', type=float, default=1.5,
                        help='contact-patch radius, in local edge lengths (must be less than '
                             '--refine-radius so the whole patch is refined)')
    return parser


def main(argv=None) -> int:
    """Entry point; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.subdivisions is None:
        args.subdivisions = 2 if args.quick else 3
    if args.duration is None:
        args.duration = 0.4 if args.quick else 3.0
    if args.dt <= 0 or args.duration <= 0 or args.duration < args.dt:
        parser.error('--dt and --duration must be positive, with duration >= dt')
    if any(not np.isfinite(f) or f <= 0 for f in args.forces):
        parser.error('--forces must be positive numbers [N]')
    if args.levels < 1:
        parser.error('--levels must be >= 1')
    if not 0 < args.patch_radius <= args.refine_radius:
        parser.error('--patch-radius must be positive and at most --refine-radius')
    try:
        for s in args.schemes:
            Scheme.parse(s)
    except ValueError as exc:
        parser.error(str(exc))
    os.makedirs(args.out, exist_ok=True)
    t0 = time.perf_counter()
    doc, curves = run_experiment(args)
    doc['meta'] = _meta(args)
    doc['plots'] = _plot(doc, curves, args.out)
    doc['wall_time_s'] = time.perf_counter() - t0
    report = _report(doc)
    write_outputs(args.out, doc, report)
    return 0


if __name__ == '__main__':
    import sys
    sys.exit(main())
