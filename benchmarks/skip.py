"""``skip``: what a scene does not need costs nothing. Each item: speed-up and error.

1. zero terms not evaluated: gravity off (flag) and no external force (empty
   active list) against evaluating the same zero terms;
2. no tool, no contact query: the cost of one ToolContact.update that is skipped;
3. volume only when monitored: the cost of the eq. 4 volume per step;
4. mesh-state publishing only when subscribed: the cost of building the
   per-step TRIANGLE_LIST / point arrays that the node skips;
5. sleeping: a body at rest with unchanged input, Simulation.step asleep vs
   awake, and the wake on new input;
6. active region: a local press on a large mesh integrated only where the
   motion matters, against full integration (position error reported).
"""
from __future__ import annotations

import time

import numpy as np

from deformable_sim import Material, build_model, shapes
from deformable_sim.active_region import (ActiveRegionCompiledImplicitEuler,
                                          ActiveRegionImplicitEuler,
                                          ActiveRegionSemiImplicitEuler)
from deformable_sim.integrators import CompiledImplicitEuler, ImplicitEuler, SemiImplicitEuler
from deformable_sim.simulation import Simulation

from .common import BenchmarkOutput, finish_axes, md_table, parse_args, subplots, time_call
from .scenes import icosphere_model, press_node


def _zero_terms(n: int, repeats: int) -> list[dict]:
    model = icosphere_model(n, material='tissue', gravity=False)
    out = []
    sub = 10
    h = 0.9 * model.stable_dt_explicit()
    # Gravity: flag off (skipped) vs forced on with a zero vector (evaluated).
    skip_i, eval_i = SemiImplicitEuler(model, substeps=sub), SemiImplicitEuler(model, substeps=sub)
    s1, s2 = model.state(), model.state()
    skip_i.step(s1, s1, h * sub)
    eval_i.step(s2, s2, h * sub)
    # Evaluate m g with g = 0: the same kernels with the gravity flag forced on.
    eval_i._body = tuple(eval_i.nodes._replace(use_gravity=True))
    t_skip = time_call(lambda: skip_i.step(s1, s1, h * sub), repeats=repeats)
    t_eval = time_call(lambda: eval_i.step(s2, s2, h * sub), repeats=repeats)
    out.append({'item': 'gravity term (g = 0)', 'skipped_ms': 1e3 * t_skip['median_s'],
                'evaluated_ms': 1e3 * t_eval['median_s'],
                'error_m': float(np.abs(s1.particle_q - s2.particle_q).max())})
    # External force: empty active list vs a zero force array scanned in full.
    full = model.control()
    full.active = None
    s3 = model.state()
    eval2 = SemiImplicitEuler(model, substeps=sub)
    eval2.step(s3, s3, h * sub, full)
    t_eval2 = time_call(lambda: eval2.step(s3, s3, h * sub, full), repeats=repeats)
    out.append({'item': 'external force (none)', 'skipped_ms': 1e3 * t_skip['median_s'],
                'evaluated_ms': 1e3 * t_eval2['median_s'],
                'error_m': float(np.abs(s1.particle_q - s3.particle_q).max())})
    return out


def _tool_volume_publish(n: int, repeats: int) -> list[dict]:
    model = icosphere_model(n, material='tissue', gravity=False)
    q = model.state().particle_q
    out = []
    try:
        from deformable_sim.contact import ToolContact
        tool = ToolContact(model, radius_m=0.005)
        ctl = model.control()
        far = np.array([0.0, 0.0, 0.2])
        t = time_call(lambda: tool.update(far, q, ctl), repeats=repeats)
        out.append({'item': 'contact query (no tool)', 'skipped_ms': 0.0,
                    'evaluated_ms': 1e3 * t['median_s'], 'error_m': 0.0})
    except ImportError as exc:       # contact.py is the lead's
        out.append({'item': f'contact query: unavailable ({exc})', 'skipped_ms': 0.0,
                    'evaluated_ms': None, 'error_m': 0.0})
    t = time_call(lambda: model.volume(q), repeats=repeats)
    out.append({'item': 'volume (not monitored)', 'skipped_ms': 0.0,
                'evaluated_ms': 1e3 * t['median_s'], 'error_m': 0.0})
    tri = model.tri_indices
    t = time_call(lambda: (q[tri.reshape(-1)].astype(np.float32), q.astype(np.float32)),
                  repeats=repeats)
    out.append({'item': 'mesh-state arrays (no subscriber)', 'skipped_ms': 0.0,
                'evaluated_ms': 1e3 * t['median_s'], 'error_m': 0.0})
    return out


def _sleep(n: int, steps: int) -> dict:
    model = icosphere_model(n, material='tissue', gravity=True)
    dt = 1e-3
    awake = Simulation(model, ImplicitEuler(model, cg_tolerance=1e-6), sleep=None)
    asleep = Simulation(model, ImplicitEuler(model, cg_tolerance=1e-6))
    # Settle both under gravity until the sleeper sleeps.
    for k in range(3000):
        awake.step(dt)
        asleep.step(dt)
        if asleep.sleeping:
            break
    settle_steps = k + 1
    t_awake = time_call(lambda: awake.step(dt), repeats=steps)
    t_asleep = time_call(lambda: asleep.step(dt), repeats=steps)
    err = float(np.abs(awake.state.particle_q - asleep.state.particle_q).max())
    sag = float(np.abs(awake.state.particle_q - model.particle_rest_q).max())
    # Wake on input.
    asleep.control.set_force(press_node(model), (0.0, 0.0, -0.1))
    asleep.step(dt)
    woke = not asleep.sleeping and asleep.health.substeps > 0
    return {'item': 'sleep (at rest, unchanged input)', 'nodes': n,
            'steps_to_sleep': settle_steps, 'awake_ms': 1e3 * t_awake['median_s'],
            'asleep_ms': 1e3 * t_asleep['median_s'],
            'speedup': t_awake['median_s'] / max(t_asleep['median_s'], 1e-12),
            'error_m': err, 'error_rel_peak': err / max(sag, 1e-30), 'woke_on_input': woke}


def _active_region(n: int, steps: int, material: str) -> list[dict]:
    if material == 'local':
        # Stiff inner volume, soft membrane: a press stays local (decay length ~ mm).
        mat = Material.tissue(inner_modulus_pa=1e5, surface_modulus_pa=20.0).with_gravity(False)
    else:
        mat = Material.tissue().with_gravity(False)
    model = build_model(shapes.icosphere(shapes.subdivisions_for(n), 0.05), material=mat,
                        centre=(0.0, 0.0, 0.0))
    node = press_node(model)
    out = []
    for full, region, dt in ((ImplicitEuler(model), ActiveRegionImplicitEuler(model), 1e-3),
                             (CompiledImplicitEuler(model),
                              ActiveRegionCompiledImplicitEuler(model), 1e-3),
                             (SemiImplicitEuler(model), ActiveRegionSemiImplicitEuler(model),
                              1e-3)):
        res = {}
        for integ in (full, region):
            ctl = model.control()
            ctl.set_force(node, (0.0, 0.0, -0.05))
            s0, s1 = model.state(), model.state()
            integ.step(s0, s1, dt, ctl)       # warm-up (JIT)
            s0, s1 = model.state(), model.state()
            if hasattr(integ, 'reset_region'):
                integ.reset_region()
            t0 = time.perf_counter()
            counts = []
            for _ in range(steps):
                integ.step(s0, s1, dt, ctl)
                s0, s1 = s1, s0
                counts.append(getattr(integ, 'active_node_count', n))
            res[integ is region] = (time.perf_counter() - t0, s0.particle_q.copy(), counts)
        (t_full, q_full, _), (t_reg, q_reg, counts) = res[False], res[True]
        peak = float(np.abs(q_full - model.particle_rest_q).max())
        err = float(np.abs(q_full - q_reg).max())
        rms = float(np.sqrt(np.mean(np.sum((q_full - q_reg) ** 2, axis=1))))
        out.append({'item': f'active region ({full.name}, {material} material)', 'nodes': n,
                    'steps': steps, 'full_ms_per_step': 1e3 * t_full / steps,
                    'region_ms_per_step': 1e3 * t_reg / steps, 'speedup': t_full / t_reg,
                    'mean_active_nodes': float(np.mean(counts)),
                    'max_error_rel_peak': err / max(peak, 1e-30),
                    'rms_error_rel_peak': rms / max(peak, 1e-30), 'peak_displacement_m': peak})
    return out


def run(out: str, quick: bool) -> BenchmarkOutput:
    bo = BenchmarkOutput('skip', out, quick=quick)
    n = 642 if quick else 10242
    repeats = 3 if quick else 9
    progress = bo.progress(5)
    zero = _zero_terms(n, repeats)
    progress.done(f'zero terms, {n} nodes')
    zero += _tool_volume_publish(n, repeats)
    progress.done(f'tool, volume, publish, {n} nodes')
    sleep = _sleep(162 if quick else 2562, 20 if quick else 200)
    progress.done('sleep')
    steps = 20 if quick else 100
    region = _active_region(642 if quick else 10242, steps, 'local')
    progress.done('active region, local press')
    region += _active_region(642 if quick else 10242, steps, 'tissue')
    progress.done('active region, tissue')
    bo.results.update(zero_terms=zero, sleep=sleep, active_region=region, nodes=n)
    bo.md(f'## Zero terms and per-step extras ({n} nodes), ms per call\n')
    bo.md(md_table(['item', 'skipped ms', 'evaluated ms', 'saved ms', 'error [m]'],
                   [[z['item'], z['skipped_ms'], z['evaluated_ms'],
                     (z['evaluated_ms'] - z['skipped_ms']) if z['evaluated_ms'] is not None
                     else None, z['error_m']] for z in zero]))
    bo.md('Gravity / external-force rows time a 10-substep explicit step with the term '
          'skipped vs evaluated as zeros; the others are the cost of work the node skips.\n')
    bo.md(f'## Sleep ({sleep["nodes"]} nodes, implicit, dt 1 ms, settled under gravity)\n')
    bo.md(md_table(['awake ms/step', 'asleep ms/step', 'speed-up', 'max error [m]',
                    'error / sag', 'steps to sleep', 'woke on input'],
                   [[sleep['awake_ms'], sleep['asleep_ms'], sleep['speedup'], sleep['error_m'],
                     sleep['error_rel_peak'], sleep['steps_to_sleep'], sleep['woke_on_input']]]))
    bo.md('## Active region: local 0.05 N press, against full integration\n')
    bo.md(md_table(['item', 'nodes', 'full ms/step', 'region ms/step', 'speed-up',
                    'mean active nodes', 'max err / peak', 'rms err / peak'],
                   [[r['item'], r['nodes'], r['full_ms_per_step'], r['region_ms_per_step'],
                     r['speedup'], r['mean_active_nodes'], r['max_error_rel_peak'],
                     r['rms_error_rel_peak']] for r in region]))
    bo.md('With the tissue-like set the membrane is stiff against the inner springs '
          '(decay length sqrt(3 R E_s / E_in) ~ 16 cm > the body), so a press moves the '
          'whole body and the region grows to all nodes; with a stiff inner volume and a '
          'soft membrane the motion stays local.\n')
    fig, axes = subplots(1, 1, figsize=(8, 3.8))
    ax = axes[0][0]
    labels = [z['item'] for z in zero if z['evaluated_ms'] is not None] + \
        ['sleep'] + [r['item'] for r in region]
    values = [z['evaluated_ms'] - z['skipped_ms'] for z in zero if z['evaluated_ms'] is not None]
    speed = [max(sleep['speedup'], 1e-3)] + [r['speedup'] for r in region]
    ax.barh(range(len(speed)), speed, color=['C0' if s >= 1 else 'C3' for s in speed])
    ax.axvline(1.0, color='k', lw=1, ls='--')
    ax.set_yticks(range(len(speed)))
    ax.set_yticklabels(labels[len(values):], fontsize=8)
    ax.set_xscale('log')
    finish_axes(ax, f'what skipping saves ({n} nodes; sleep {sleep["nodes"]}): speed-up, '
                'left of the dashed line slower', 'speed-up (x)', '', legend=False)
    bo.figure(fig, 'skip_speedups.png')
    return bo


def main(argv=None) -> int:
    args = parse_args('skip', argv, __doc__.splitlines()[0])
    bo = run(args.out, args.quick)
    bo.write()
    print('\n'.join(bo.report))
    return 0
