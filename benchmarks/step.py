"""``step``: step time per integrator and kernel on icospheres of 642..40962 nodes.

Explicit (semi-implicit Euler): time per substep, substeps amortised in one
``step`` call (and, separately, one substep per call, which adds the Python
call overhead). Implicit (backward Euler): time per step at dt = 1 ms with the
tissue-like material and a 0.5 N press, with its CG iterations. Each figure for
the product's kernels ("fast") and the first kernels ("reference", kept as a
baseline in :mod:`benchmarks.reference_integrators`).
"""
from __future__ import annotations

import numpy as np

from deformable_sim.integrators import ImplicitEuler, SemiImplicitEuler

from .common import (BenchmarkOutput, finish_axes, md_table, parse_args, series_style, subplots,
                     time_call)
from .reference_integrators import ReferenceImplicitEuler, ReferenceSemiImplicitEuler
from .scenes import icosphere_model, press_node

#: kernel generation -> (explicit, implicit) integrator class.
KERNELS = {'fast': (SemiImplicitEuler, ImplicitEuler),
           'reference': (ReferenceSemiImplicitEuler, ReferenceImplicitEuler)}

# Figures from the issues, measured on the development machine (one core).
REFERENCE_FIGURES = {
    'plain_numba_explicit_ms_per_substep': {'2562': 0.08, '10242': 0.35},
    'newton_cpu_semi_implicit_ms_per_substep': {'2562': 0.15, '10242': 0.48},
    'memory_floor_ms_per_substep': {'10242': 0.1},
    'lead_kernel_ms_per_substep': {'2562': 0.073, '10242': 0.30},
    'lead_implicit_ms_per_step_10242_dt1ms_tissue': 28.0,
}


def explicit_times(model, kernel: str, *, substeps: int, repeats: int) -> dict:
    """ms per substep, amortised over ``substeps`` substeps per call, and with 1 per call."""
    h = 0.9 * model.stable_dt_explicit()
    ctl = model.control()
    ctl.set_force(press_node(model), (0.0, 0.0, -0.5))
    explicit = KERNELS[kernel][0]
    integ = explicit(model, substeps=substeps)
    state, nxt = model.state(), model.state()
    integ.step(state, nxt, h * substeps, ctl)           # JIT warm-up
    t_multi = time_call(lambda: integ.step(nxt, nxt, h * substeps, ctl), repeats=repeats)
    single = explicit(model, substeps=1)
    single.step(state, nxt, h, ctl)
    calls = max(10, substeps)

    def run_single():
        for _ in range(calls):
            single.step(nxt, nxt, h, ctl)
    t_single = time_call(run_single, repeats=repeats)
    return {'ms_per_substep': 1e3 * t_multi['median_s'] / substeps,
            'ms_per_substep_min': 1e3 * t_multi['min_s'] / substeps,
            'ms_per_call_one_substep': 1e3 * t_single['median_s'] / calls,
            'substep_s': h}


def implicit_times(model, kernel: str, *, dt: float, tol: float, repeats: int) -> dict:
    """ms per backward-Euler step (consecutive steps of a press, warm start as in use)."""
    ctl = model.control()
    ctl.set_force(press_node(model), (0.0, 0.0, -0.5))
    integ = KERNELS[kernel][1](model, cg_tolerance=tol)
    states = [model.state(), model.state()]
    for _ in range(3):
        integ.step(states[0], states[1], dt, ctl)
        states.reverse()
    its = []

    def one():
        integ.step(states[0], states[1], dt, ctl)
        states.reverse()
        its.append(integ.stats.cg_iterations)
    t = time_call(one, repeats=repeats, warmup=0)
    return {'ms_per_step': 1e3 * t['median_s'], 'ms_per_step_min': 1e3 * t['min_s'],
            'cg_iterations_mean': float(np.mean(its)), 'dt_s': dt, 'cg_tolerance': tol}


def run(out: str, quick: bool) -> BenchmarkOutput:
    bo = BenchmarkOutput('step', out, quick=quick)
    sizes = [642, 2562] if quick else [642, 2562, 10242, 40962]
    repeats = 3 if quick else 9
    rows_e, rows_i = [], []
    results = {'explicit': {}, 'implicit': {}, 'reference_figures': REFERENCE_FIGURES,
               'material': 'tissue', 'sizes': sizes}
    # Work per size ~ node count: the ETA follows the sizes left, not the count.
    progress = bo.progress(sum(sizes), cases=len(sizes))
    for n in sizes:
        model = icosphere_model(n, material='tissue')
        substeps = 50 if n <= 2562 else (20 if n <= 10242 else 10)
        e = {}
        for kernel in KERNELS:
            e[kernel] = explicit_times(model, kernel, substeps=substeps, repeats=repeats)
        results['explicit'][str(n)] = e
        rows_e.append([n, model.spring_count, e['fast']['ms_per_substep'],
                       e['fast']['ms_per_substep_min'], e['reference']['ms_per_substep'],
                       e['fast']['ms_per_call_one_substep'],
                       e['reference']['ms_per_substep'] / e['fast']['ms_per_substep']])
        imp = {}
        tols = [1e-6] if quick else [1e-6, 1e-3]
        for kernel in KERNELS:
            for tol in tols:
                if kernel == 'reference' and tol != 1e-6:
                    continue
                key = f'{kernel}_tol{tol:g}'
                imp[key] = implicit_times(model, kernel, dt=1e-3, tol=tol,
                                          repeats=max(3, repeats // (1 if n <= 10242 else 3)))
                rows_i.append([n, kernel, tol, imp[key]['ms_per_step'],
                               imp[key]['ms_per_step_min'], imp[key]['cg_iterations_mean']])
        results['implicit'][str(n)] = imp
        progress.done(f'{n} nodes', work=n,
                      note=f'explicit {e["fast"]["ms_per_substep"]:.3g} ms/substep')
    bo.results.update(results)
    bo.md('## Explicit (semi-implicit Euler), tissue material, ms per substep\n')
    bo.md('Substeps amortised in one call; "1/call" is one substep per `step` call '
          '(Python overhead included).\n')
    bo.md(md_table(['nodes', 'springs', 'fast median', 'fast min', 'reference median',
                    'fast 1/call', 'speed-up'], rows_e))
    bo.md('Reference figures (issue 2/6, one core): plain numba loop 0.08 ms (2562) and '
          '0.35 ms (10242); Newton CPU 0.15 / 0.48 ms; memory floor at 10242 ~0.1 ms; '
          'goal: within 2x of the floor (<= 0.2 ms at 10242) and >= 2x faster than Newton.\n')
    bo.md('## Implicit (backward Euler, 1 Newton iteration), dt = 1 ms, tissue, 0.5 N press\n')
    bo.md(md_table(['nodes', 'kernel', 'CG tol', 'ms/step median', 'ms/step min',
                    'CG iterations'], rows_i))
    fig, axes = subplots(1, 2, figsize=(10, 4))
    ax = axes[0]
    ns = np.array(sizes)
    for k, kernel in enumerate(('fast', 'reference')):
        ax[0].loglog(ns, [results['explicit'][str(n)][kernel]['ms_per_substep'] for n in sizes],
                     label=f'{kernel} kernel', **series_style(k))
        ax[1].loglog(ns, [results['implicit'][str(n)][f'{kernel}_tol1e-06']['ms_per_step']
                          for n in sizes], label=f'{kernel}, tol 1e-6', **series_style(k))
    if not quick:
        ax[1].loglog(ns, [results['implicit'][str(n)]['fast_tol0.001']['ms_per_step']
                          for n in sizes], label='fast, tol 1e-3', **series_style(2))
    ax[0].loglog([2562, 10242], [0.08, 0.35], 'k^', label='plain numba (issue)')
    ax[0].loglog([2562, 10242], [0.15, 0.48], 'kv', label='Newton CPU (issue)')
    ax[0].loglog([10242], [0.1], 'kx', label='memory floor (issue)')
    finish_axes(ax[0], 'explicit substep', 'nodes', 'ms per substep', fontsize=7)
    finish_axes(ax[1], 'implicit step, dt 1 ms', 'nodes', 'ms per step', fontsize=7)
    bo.figure(fig, 'step_times.png')
    return bo


def main(argv=None) -> int:
    args = parse_args('step', argv, __doc__.splitlines()[0])
    bo = run(args.out, args.quick)
    bo.write()
    print('\n'.join(bo.report))
    print(f'wrote {args.out}/results.json, report.md')
    return 0
