"""``work_precision``: run time against error for every integrator setting; the Pareto front.

Scenarios: gravity settle and a constant-force press on the irregular sphere
and the breast-like phantom, with the paper's parameters and the stiff
tissue-like set, a moving-tool contact, and (full runs) a press on the real liver
(``test/data/meshes/liver-smooth.obj``, 2,194 nodes, over 50 ms: its explicit reference
costs 2.5 s of wall time per simulated millisecond). Reference: semi-implicit Euler
at a tenth of its stable step (backward Euler is first order and damps, so at
any affordable dt it is a worse reference); its convergence is shown by the
difference to the same reference at a fifth of the stable step. Inputs (press,
tool pose) change at the 1 ms outer step in the reference and every run at
dt <= 1 ms. Errors at common sample times: node
position RMS error relative to the peak displacement, volume error (points
of percent), pressed-node displacement error relative to its peak.
Settings: semi-implicit Euler, ImplicitEuler over dt x CG tolerance x Newton
iterations, and CompiledImplicitEuler (the library default) and CompiledBDF2 (the
same step from BDF2's shifted start: second order) over dt x Newton iterations x
PCG cap per Newton iteration, and at two small budgets with the two-level
preconditioner (1 x 10 with 8 groups, 2 x 5 with 16, velocity-change warm start), in
the same run. The report's front table says per
scenario which kinds are on the Pareto front and whether an implicit setting
dominates the explicit one (as fast or faster and as accurate or more).

Full run 2026-12-16 (out/b_wp, load ~3-4 on 2 cores): the explicit integrator stays
on every front and no implicit setting dominates it; at dt = 1 ms with 2 x 50
iterations CompiledBDF2 is 0.05-1.2 % off where CompiledImplicitEuler is 0.52-9.6 %
in the gravity and press scenarios other than sphere/tissue/press (2.0 against
2.3 %); some BDF2 setting is below 1 % in 7 of the 9 scenarios (a backward-Euler
one in 3), and BDF2 at dt = 1 ms is more accurate
than the explicit integrator in the four paper scenarios at 2-5x its cost; on the
two tissue gravity scenarios and phantom/tissue/press it is under 1 % at 0.45-0.50
wall s per simulated s, a third to a sixth of the explicit integrator's cost at 7-10x
its error. The moving tool is 3.1 % off with either.

The liver (full run 2026-12-17, AMD EPYC, load below 1; the whole run took 7 min): eq. 1-2's light
nodes put its stable explicit step at 0.38 us, so semi-implicit Euler needs 2,899 substeps
a millisecond and costs 273 wall s per simulated s (0.034 % RMS error); every implicit
setting at dt = 1 ms runs at 0.6-21 wall s per simulated s and is 2.1-9.6 % off (the
backward-Euler and BDF2 settings alike: the press's onset in the first 50 ms), so the
explicit integrator is still on the front, as its accurate end at 13 to 430 times the
cost, and no implicit setting dominates it there either; at the node's 300 Hz only the
implicit settings run in real time.
"""
from __future__ import annotations

import os
import time
import warnings

import numpy as np

from deformable_haptics_common.plot_style import finish_axes, series_style, subplots
from deformable_haptics_common.progress import Progress
from deformable_sim import Material, build_model, load_mesh, shapes
from deformable_sim.integrators import SemiImplicitEuler, make_integrator

from .common import BenchmarkOutput, md_table, parse_args


REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
LIVER = os.path.join(REPO, 'test', 'data', 'meshes', 'liver-smooth.obj')
#: The liver scenario's simulated time [s]: its reference takes 26,090 explicit substeps a
#: millisecond (2.5 s of wall time each, measured 2026-12-17), so it is shorter than the
#: generated bodies' 0.2 s.
LIVER_DURATION_S = 0.05


def _liver_scenario() -> dict:
    """The real liver (2,194 nodes, in cm, scaled by 0.01), tissue, a press at its top node."""
    mesh = load_mesh(LIVER, scale=0.01)
    return dict(name='liver/tissue/press', mesh=mesh, fixed=None,
                node=int(np.argmax(mesh.vertices[:, 2])), material='tissue', kind='press',
                duration=LIVER_DURATION_S)


def _scenarios(quick: bool) -> list[dict]:
    level = 2 if quick else 3
    sphere = shapes.irregular_sphere(level, 0.05)
    phantom = shapes.breast_phantom(level)
    out = []
    bodies = [('sphere', sphere, None, int(np.argmax(sphere.vertices[:, 2])))]
    if not quick:
        bodies.append(('phantom', phantom.mesh, phantom.fixed, phantom.apex))
    materials = ['tissue'] if quick else ['paper', 'tissue']
    for body, mesh, fixed, top in bodies:
        for mat in materials:
            for kind in (['press'] if quick else ['gravity', 'press']):
                out.append(dict(name=f'{body}/{mat}/{kind}', mesh=mesh, fixed=fixed, node=top,
                                material=mat, kind=kind))
    out.append(dict(name='sphere/tissue/moving tool', mesh=sphere, fixed=None,
                    node=int(np.argmax(sphere.vertices[:, 2])), material='tissue', kind='tool'))
    if not quick:
        out.append(_liver_scenario())
    return out


def _build(sc):
    mat = {'paper': Material.paper, 'tissue': Material.tissue}[sc['material']]()
    mat = mat.with_gravity(sc['kind'] == 'gravity')
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', UserWarning)     # the liver: local centres
        return build_model(sc['mesh'], material=mat, fixed_nodes=sc['fixed'])


def _simulate(model, sc, integ, dt: float, duration: float, sample_dt: float):
    """Positions at the sample times, and the wall time [s] (set-up excluded)."""
    ctl = model.control()
    force = 0.5 if sc['material'] == 'tissue' else 0.01
    if sc['kind'] == 'press':
        ctl.set_force(sc['node'], (0.0, 0.0, -force))
    tool = None
    if sc['kind'] == 'tool':
        from deformable_sim.contact import ToolContact
        tool = ToolContact(model, radius_m=0.006)
    top = model.particle_rest_q[sc['node']]
    s0, s1 = model.state(), model.state()
    steps = int(round(duration / dt))
    every = int(round(sample_dt / dt))
    samples = []
    t0 = time.perf_counter()
    for k in range(steps):
        if tool is not None:
            t = k * dt
            # Press 4 mm in over 50 ms, then slide sideways at 0.1 m/s.
            dev = top + np.array([0.1 * max(0.0, t - 0.05), 0.0,
                                  0.006 - 0.004 * min(1.0, t / 0.05)])
            tool.update(dev, s0.particle_q, ctl)
        integ.step(s0, s1, dt, ctl)
        s0, s1 = s1, s0
        if (k + 1) % every == 0:
            samples.append(s0.particle_q.copy())
    wall = time.perf_counter() - t0
    return np.array(samples), wall


def _errors(model, sc, q, q_ref) -> dict:
    disp_ref = q_ref - model.particle_rest_q[None]
    peak = max(float(np.abs(disp_ref).max()), 1e-30)
    rms = float(np.sqrt(np.mean(np.sum((q - q_ref) ** 2, axis=2), axis=1)).max()) / peak
    node = sc['node']
    node_peak = max(float(np.linalg.norm(disp_ref[:, node], axis=1).max()), 1e-30)
    node_err = float(np.linalg.norm(q[:, node] - q_ref[:, node], axis=1).max()) / node_peak
    v = np.array([model.volume(x) for x in q])
    v_ref = np.array([model.volume(x) for x in q_ref])
    vol = float(np.abs(v - v_ref).max() / model.rest_volume * 100.0)
    return {'rms_error_rel_peak': rms, 'node_error_rel_peak': node_err,
            'volume_error_pct_points': vol, 'peak_displacement_m': peak}


def _settings(quick: bool):
    dts = [1e-3, 1e-2] if quick else [1e-3, 3.3e-3, 1e-2]
    tols = [1e-6, 1e-2] if quick else [1e-8, 1e-6, 1e-4, 1e-3, 1e-2, 1e-1]
    newtons = [1] if quick else [1, 2]
    out = [('semi_implicit_euler', {'substeps': 'auto'}, 1e-3)]
    for dt in dts:
        for tol in tols:
            for nw in newtons:
                out.append(('implicit_euler', {'cg_tolerance': tol, 'newton_iterations': nw}, dt))
    budgets = [(2, 50)] if quick else [(1, 5), (1, 10), (1, 50), (2, 5), (2, 10), (2, 20),
                                       (2, 50), (3, 50)]
    # The two-level preconditioner at the small budgets it is for (real_meshes: 1 x 10
    # with 8 groups steps the liver at 1 kHz within 1 %).
    two_level = [] if quick else [(1, 10, 8), (2, 5, 16)]
    for kind in ('compiled_implicit_euler', 'compiled_bdf2'):
        for dt in dts:
            for nw, cap in budgets:
                out.append((kind, {'newton_iterations': nw, 'cg_tolerance': 1e-3,
                                   'cg_max_iterations': cap}, dt))
            for nw, cap, groups in two_level:
                out.append((kind, {'newton_iterations': nw, 'cg_tolerance': 1e-3,
                                   'cg_max_iterations': cap, 'coarse_groups': groups,
                                   'warm_start': 'velocity_change'}, dt))
    return out


IMPLICIT_KINDS = ('implicit_euler', 'compiled_implicit_euler', 'compiled_bdf2')
"""The implicit integrators of the sweep (the explicit one is semi_implicit_euler)."""


def front_summary(runs: list[dict]) -> dict:
    """Per scenario: the kinds on the front, the explicit run, and the implicit runs that
    dominate it (wall time and RMS error both at most the explicit one's).
    """
    ok = [r for r in runs if r['rms_error_rel_peak'] is not None]
    explicit = [r for r in ok if r['integrator'] == 'semi_implicit_euler']
    sie = min(explicit, key=lambda r: r['rms_error_rel_peak']) if explicit else None
    out = {'front_kinds': sorted({r['integrator'] for r in ok if r['pareto']}),
           'explicit_on_front': bool(sie and sie['pareto'])}
    if sie is not None:
        dom = [r for r in ok if r['integrator'] in IMPLICIT_KINDS
               and r['wall_s_per_sim_s'] <= sie['wall_s_per_sim_s']
               and r['rms_error_rel_peak'] <= sie['rms_error_rel_peak']]
        out['explicit'] = {'wall_s_per_sim_s': sie['wall_s_per_sim_s'],
                           'rms_error_rel_peak': sie['rms_error_rel_peak']}
        out['dominating_explicit'] = [_label(r) for r in
                                      sorted(dom, key=lambda r: r['wall_s_per_sim_s'])]
    for kind in IMPLICIT_KINDS:
        mine = [r for r in ok if r['integrator'] == kind]
        if mine:
            best = min(mine, key=lambda r: r['rms_error_rel_peak'])
            out[f'best_{kind}'] = {'setting': _label(best),
                                   'rms_error_rel_peak': best['rms_error_rel_peak'],
                                   'wall_s_per_sim_s': best['wall_s_per_sim_s']}
    return out


def _label(r: dict) -> str:
    """Short name of a run: kind, dt, and its Newton x PCG budget or CG tolerance."""
    short = {'semi_implicit_euler': 'SIE', 'implicit_euler': 'IE',
             'compiled_implicit_euler': 'CIE', 'compiled_bdf2': 'BDF2'}[r['integrator']]
    o = r['options']
    if 'cg_max_iterations' in o:
        budget = f' {o["newton_iterations"]}x{o["cg_max_iterations"]}'
        if o.get('coarse_groups'):
            budget += f' g{o["coarse_groups"]}'
    elif 'cg_tolerance' in o:
        budget = f' {o["newton_iterations"]}x tol{o["cg_tolerance"]:g}'
    else:
        budget = ''
    return f'{short}{budget} dt{r["dt_s"] * 1e3:g}'



def pareto(points: list[tuple[float, float]]) -> list[int]:
    """Indices of the points not dominated in (time, error), both minimised."""
    idx = sorted(range(len(points)), key=lambda i: (points[i][0], points[i][1]))
    front, best = [], float('inf')
    for i in idx:
        if points[i][1] < best:
            front.append(i)
            best = points[i][1]
    return front


def run(out: str, quick: bool) -> BenchmarkOutput:
    bo = BenchmarkOutput('work_precision', out, quick=quick)
    duration = 0.05 if quick else 0.2
    sample_dt = 0.01
    ref_dt = 1e-3
    results = []
    rows = []
    scen = _scenarios(quick)
    fig, axes = subplots(1, len(scen), figsize=(4 * len(scen), 3.8))
    progress = Progress(bo.name, len(scen))
    for ax, sc in zip(axes[0], scen):
        model = _build(sc)
        sim_s = sc.get('duration', duration)
        q_ref, _ = _simulate(model, sc, SemiImplicitEuler(model, safety=0.1, max_substeps=None),
                             ref_dt, sim_s, sample_dt)
        q_ref2, _ = _simulate(model, sc, SemiImplicitEuler(model, safety=0.2, max_substeps=None),
                              ref_dt, sim_s, sample_dt)
        conv = _errors(model, sc, q_ref2, q_ref)
        runs = []
        for name, opts, dt in _settings(quick):
            integ = make_integrator(name, model, **opts)
            with warnings.catch_warnings():
                warnings.simplefilter('ignore')     # capped solves: the error shows them
                # Warm-up (JIT) outside the timed run.
                _simulate(model, sc, integ, dt, 2 * sample_dt, sample_dt)
                q, wall = _simulate(model, sc, integ, dt, sim_s, sample_dt)
            if not np.all(np.isfinite(q)):
                err = {'rms_error_rel_peak': None, 'node_error_rel_peak': None,
                       'volume_error_pct_points': None}
            else:
                err = _errors(model, sc, q, q_ref)
            runs.append({'integrator': name, 'options': opts, 'dt_s': dt,
                         'wall_s_per_sim_s': wall / sim_s, **err})
        ok = [i for i, r in enumerate(runs) if r['rms_error_rel_peak'] is not None]
        front = [ok[i] for i in pareto([(runs[i]['wall_s_per_sim_s'],
                                         runs[i]['rms_error_rel_peak']) for i in ok])]
        for i, r in enumerate(runs):
            r['pareto'] = i in front
        results.append({'scenario': sc['name'], 'nodes': model.particle_count,
                        'duration_s': sim_s,
                        'reference': {'integrator': 'semi_implicit_euler',
                                      'substep_s': 0.1 * model.stable_dt_explicit(),
                                      'dt_s': ref_dt, 'convergence_vs_2dt': conv},
                        'runs': runs, 'front': front_summary(runs)})
        for r in runs:
            rows.append([sc['name'], r['integrator'], r['dt_s'],
                         r['options'].get('cg_tolerance', ''),
                         r['options'].get('newton_iterations', ''),
                         r['options'].get('cg_max_iterations', ''),
                         r['options'].get('coarse_groups', ''), r['wall_s_per_sim_s'],
                         r['rms_error_rel_peak'], r['node_error_rel_peak'],
                         r['volume_error_pct_points'], '*' if r['pareto'] else ''])
        kinds = sorted({runs[i]['integrator'] for i in ok})
        for k, kind in enumerate(kinds):
            pts = [i for i in ok if runs[i]['integrator'] == kind]
            style = {**series_style(k), 'linestyle': 'none'}
            ax.loglog([runs[i]['wall_s_per_sim_s'] for i in pts],
                      [max(runs[i]['rms_error_rel_peak'], 1e-16) for i in pts], label=kind,
                      **style)
        fx = [runs[i]['wall_s_per_sim_s'] for i in front]
        fy = [max(runs[i]['rms_error_rel_peak'], 1e-16) for i in front]
        ax.loglog(fx, fy, 'k-', lw=1, label='Pareto front')
        finish_axes(ax, sc['name'], 'wall s per simulated s', 'RMS err / peak', fontsize=6)
        front_kinds = sorted({runs[i]['integrator'] for i in front})
        progress.done(sc['name'], note='front: ' + ', '.join(front_kinds))
    bo.figure(fig, 'work_precision.png')
    # Recommendation: the cheapest Pareto setting under 1 % error in every scenario.
    rec = _recommend(results)
    bo.results.update(scenarios=results, recommendation=rec, duration_s=duration,
                      sample_dt_s=sample_dt)
    bo.md('## Reference convergence (substep 0.1 vs 0.2 of the stable step)\n')
    bo.md(md_table(['scenario', 'nodes', 'ref substep', 'RMS diff / peak', 'node diff / peak'],
                   [[r['scenario'], r['nodes'], r['reference']['substep_s'],
                     r['reference']['convergence_vs_2dt']['rms_error_rel_peak'],
                     r['reference']['convergence_vs_2dt']['node_error_rel_peak']]
                    for r in results]))
    bo.md('## Runs (* = on the Pareto front of wall time vs RMS error)\n')
    bo.md(md_table(['scenario', 'integrator', 'dt', 'CG tol', 'Newton', 'PCG cap',
                    'coarse groups', 'wall s / sim s',
                    'RMS err / peak', 'node err / peak', 'volume err [pct-pt]', 'front'], rows))
    bo.md('## Fronts (implicit settings that dominate the explicit one: as fast or faster '
          'and as accurate or more)\n')
    front_rows = []
    for r in results:
        f = r['front']
        bests = [f[f'best_{k}'] for k in IMPLICIT_KINDS if f'best_{k}' in f]
        best = [f'{b["setting"]}: {b["rms_error_rel_peak"]:.3g}' for b in bests]
        front_rows.append([r['scenario'], ', '.join(f['front_kinds']),
                           'yes' if f['explicit_on_front'] else 'no',
                           f.get('explicit', {}).get('rms_error_rel_peak', ''),
                           ', '.join(f.get('dominating_explicit', [])[:4]) or 'none',
                           '; '.join(best)])
    bo.md(md_table(['scenario', 'kinds on the front', 'SIE on the front', 'SIE RMS err',
                    'implicit dominating SIE (cheapest 4)', 'most accurate per implicit kind'],
                   front_rows))
    bo.md(f'## Recommendation\n\n{rec["text"]}\n')
    return bo


def _recommend(results: list[dict]) -> dict:
    """Cheapest setting (any integrator) whose worst RMS error over the scenarios is < 1 %,
    and the cheapest implicit one, with their worst errors.
    """
    keyed = {}
    for sc in results:
        for r in sc['runs']:
            key = (r['integrator'], r['dt_s'], r['options'].get('cg_tolerance'),
                   r['options'].get('newton_iterations'), r['options'].get('cg_max_iterations'),
                   r['options'].get('coarse_groups'))
            e = r['rms_error_rel_peak']
            worst, cost = keyed.get(key, (0.0, 0.0))
            keyed[key] = (max(worst, e if e is not None else float('inf')),
                          cost + r['wall_s_per_sim_s'])

    def describe(key, worst, cost):
        name, dt, tol, newton, cap, groups = key
        opts = "substeps='auto'" if name == 'semi_implicit_euler' \
            else f'newton_iterations={newton}, cg_tolerance={tol:g}' + (
                f', cg_max_iterations={cap}' if cap is not None else '') + (
                f", coarse_groups={groups}, warm_start='velocity_change'" if groups else '')
        return {'integrator': name, 'dt_s': dt, 'cg_tolerance': tol,
                'newton_iterations': newton, 'worst_rms_error_rel_peak': worst,
                'total_wall_s_per_sim_s': cost,
                'text': f'{name}({opts}) at dt = {dt * 1e3:g} ms: worst RMS error '
                        f'{100 * worst:.3g} % of peak displacement over the scenarios, '
                        f'summed cost {cost:.3g} wall s per simulated s.'}
    good = sorted((cost, key, worst) for key, (worst, cost) in keyed.items() if worst < 0.01)
    implicit = sorted((worst, cost, key) for key, (worst, cost) in keyed.items()
                      if key[0] in IMPLICIT_KINDS)
    out = {'best_under_1pct': describe(good[0][1], good[0][2], good[0][0]) if good else None,
           'most_accurate_implicit': describe(implicit[0][2], implicit[0][0], implicit[0][1])
           if implicit else None}
    parts = []
    if out['best_under_1pct']:
        parts.append('Cheapest setting under 1 % in every scenario: '
                     + out['best_under_1pct']['text'])
    else:
        parts.append('No setting stays under 1 % RMS error in every scenario.')
    if out['most_accurate_implicit']:
        parts.append('Most accurate implicit setting: ' + out['most_accurate_implicit']['text']
                     + ' Backward Euler is first order and damps the transient, so its error '
                     'is set by dt, not by the CG tolerance; BDF2 is second order.')
    out['text'] = ' '.join(parts)
    return out


def main(argv=None) -> int:
    args = parse_args('work_precision', argv, __doc__.splitlines()[0])
    bo = run(args.out, args.quick)
    bo.write()
    print('\n'.join(bo.report))
    return 0
