"""``scaling``: step time against node count (642..163842) per integrator, with peers.

Ours: the explicit substep (semi-implicit Euler, FAST kernels), the implicit
step (dt 1 ms, tissue, CG tolerance 1e-3 and 1e-6) and the library default
CompiledImplicitEuler (dt 1 ms, 2 Newton x at most 50 PCG iterations, one
compiled call per step), PrefactoredImplicitEuler (the same backward Euler, PCG on
a prefactored sparse Cholesky of the constant part; its factorization time beside)
and CompiledBDF2 (second order, the compiled step from a shifted start). Each
implicit integrator's error: after ``ERROR_STEPS`` steps of the same 0.5 N press
from rest, the largest node distance from a converged run of its own time scheme
(backward Euler or BDF2: 4 Newton iterations, PCG to 1e-9), in % of the largest
displacement; up to ``--error-max-nodes`` nodes (the converged runs are the cost).
Peers, installed only for
benchmarks (``pip install .[peers]``), on the same icosphere meshes in the same
run: NVIDIA Newton's SolverSemiImplicit on warp's CPU device (surface springs
and gravity; Newton has no zero-rest-length anchor spring, its spring kernel
divides by the length), and MuJoCo's flex (a 2-D flexcomp of the same mesh).
A peer that does not install or run is reported with the reason instead.
"""
from __future__ import annotations

import argparse
import os
import tempfile
import time
import traceback


from deformable_haptics_common.plot_style import finish_axes, series_style, subplots
from deformable_haptics_common.progress import Progress
import numpy as np

from deformable_sim.bdf2 import CompiledBDF2
from deformable_sim.integrators import CompiledImplicitEuler, ImplicitEuler, SemiImplicitEuler
from deformable_sim.prefactored import PrefactoredImplicitEuler

from .common import BenchmarkOutput, md_table, time_call
from .scenes import icosphere_model, press_node


ERROR_STEPS = 20
"""Steps of the press (dt 1 ms) after which each implicit integrator's error is taken."""
ERROR_MAX_NODES = 40962
"""Default largest body whose errors are computed (the converged runs' cost)."""
CONVERGED = {'newton_iterations': 4, 'cg_tolerance': 1e-9, 'cg_max_iterations': 2000,
             'step_relative': False}
"""CompiledImplicitEuler / CompiledBDF2 options of the converged runs."""


def _press_control(model):
    """The Control of the 0.5 N press on the top node that every implicit row steps."""
    ctl = model.control()
    ctl.set_force(press_node(model), (0.0, 0.0, -0.5))
    return ctl


def _press_run(model, integ, steps: int) -> np.ndarray:
    """Positions [m] (N, 3) after ``steps`` steps of 1 ms of the 0.5 N press from rest."""
    ctl = _press_control(model)
    states = [model.state(), model.state()]
    for _ in range(steps):
        integ.step(states[0], states[1], 1e-3, ctl)
        states.reverse()
    return states[0].particle_q.copy()


def errors_pct(model, steps: int = ERROR_STEPS) -> dict:
    """Each implicit integrator's error after ``steps`` press steps [% of the largest
    displacement] against a converged run of its own time scheme.
    """
    q0 = model.particle_rest_q
    runs = {'implicit_tol0.001': ImplicitEuler(model, cg_tolerance=1e-3),
            'implicit_tol1e-06': ImplicitEuler(model, cg_tolerance=1e-6),
            'compiled': CompiledImplicitEuler(model),
            'prefactored': PrefactoredImplicitEuler(model, 1e-3),
            'bdf2': CompiledBDF2(model)}
    refs = {'backward_euler': _press_run(model, CompiledImplicitEuler(model, **CONVERGED), steps),
            'bdf2': _press_run(model, CompiledBDF2(model, **CONVERGED), steps)}
    out = {}
    for name, integ in runs.items():
        ref = refs['bdf2' if name == 'bdf2' else 'backward_euler']
        scale = float(np.linalg.norm(ref - q0, axis=1).max())
        q = _press_run(model, integ, steps)
        out[name] = 100.0 * float(np.linalg.norm(q - ref, axis=1).max()) / scale
    return out


def _timed(integ, model, repeats: int) -> dict:
    """ms per step (median, min) of ``integ`` stepping the press on, and its PCG count."""
    ctl = _press_control(model)
    states = [model.state(), model.state()]
    integ.step(states[0], states[1], 1e-3, ctl)

    def one():
        integ.step(states[0], states[1], 1e-3, ctl)
        states.reverse()
    t = time_call(one, repeats=repeats, warmup=1)
    return {'ms': 1e3 * t['median_s'], 'ms_min': 1e3 * t['min_s'],
            'cg_iterations': integ.stats.cg_iterations}


def ours(model, repeats: int, with_errors: bool = True) -> dict:
    h = 0.9 * model.stable_dt_explicit()
    sub = 10
    integ = SemiImplicitEuler(model, substeps=sub)
    s = model.state()
    integ.step(s, s, h * sub)
    t = time_call(lambda: integ.step(s, s, h * sub), repeats=repeats)
    out = {'explicit_ms_per_substep': 1e3 * t['median_s'] / sub,
           'explicit_ms_per_substep_min': 1e3 * t['min_s'] / sub}
    for tol in (1e-3, 1e-6):
        t = _timed(ImplicitEuler(model, cg_tolerance=tol), model, max(2, repeats // 2))
        out[f'implicit_ms_per_step_tol{tol:g}'] = t['ms']
        out[f'implicit_cg_iterations_tol{tol:g}'] = t['cg_iterations']
    t = _timed(CompiledImplicitEuler(model), model, repeats)
    out['compiled_ms_per_step'], out['compiled_ms_per_step_min'] = t['ms'], t['ms_min']
    out['compiled_cg_iterations'] = t['cg_iterations']
    pre = PrefactoredImplicitEuler(model)
    out['prefactored_factor_s'] = pre.prepare(1e-3).factor_time_s
    t = _timed(pre, model, repeats)
    out['prefactored_ms_per_step'], out['prefactored_ms_per_step_min'] = t['ms'], t['ms_min']
    out['prefactored_cg_iterations'] = t['cg_iterations']
    t = _timed(CompiledBDF2(model), model, repeats)
    out['bdf2_ms_per_step'], out['bdf2_ms_per_step_min'] = t['ms'], t['ms_min']
    out['error_pct'] = errors_pct(model) if with_errors else None
    return out


def newton_peer(model, repeats: int) -> dict:
    """Newton SolverSemiImplicit on warp's CPU device: ms per substep at our substep size."""
    import warp as wp
    import newton
    wp.config.quiet = True
    wp.init()
    t_build = time.perf_counter()
    builder = newton.ModelBuilder()
    q = model.particle_rest_q
    for i in range(model.particle_count):
        builder.add_particle(tuple(q[i]), (0.0, 0.0, 0.0), float(model.particle_mass[i]),
                             radius=1e-4)
    beta = model.stiffness_damping_s
    for (i, j), k in zip(model.spring_indices, model.spring_stiffness):
        builder.add_spring(int(i), int(j), float(k), float(beta * k), 0.0)
    nm = builder.finalize(device='cpu')
    solver = newton.solvers.SolverSemiImplicit(nm)
    build_s = time.perf_counter() - t_build
    s0, s1 = nm.state(), nm.state()
    ctl = nm.control()
    h = 0.9 * model.stable_dt_explicit()
    sub = 10

    def run():
        nonlocal s0, s1
        for _ in range(sub):
            s0.clear_forces()
            solver.step(s0, s1, ctl, None, h)
            s0, s1 = s1, s0
        wp.synchronize()
    t = time_call(run, repeats=repeats, warmup=2)
    return {'ms_per_substep': 1e3 * t['median_s'] / sub,
            'ms_per_substep_min': 1e3 * t['min_s'] / sub, 'build_s': build_s,
            'versions': {'warp': wp.__version__, 'newton': getattr(newton, '__version__', '?')}}


def mujoco_peer(model, repeats: int) -> dict:
    """MuJoCo flex (2-D flexcomp of the same triangles): ms per mj_step at our substep size.

    MuJoCo >= 4 takes a 2-D flex's stiffness as a membrane (<elasticity>): Young's modulus
    E_surface / thickness on a 1 mm sheet, so the membrane stiffness matches ours.
    """
    import mujoco
    h = 0.9 * model.stable_dt_explicit()
    t_build = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, 'body.obj')
        with open(path, 'w') as fh:
            for v in model.particle_rest_q:
                fh.write(f'v {v[0]:.9g} {v[1]:.9g} {v[2] + 0.2:.9g}\n')
            for f in model.tri_indices:
                fh.write(f'f {f[0] + 1} {f[1] + 1} {f[2] + 1}\n')
        xml = f"""<mujoco><option timestep="{h:.9g}" integrator="Euler"/>
<worldbody><flexcomp name="body" type="mesh" file="{path}" dim="2"
 mass="{model.material.mass_kg}" radius="0.0005">
<elasticity young="{model.material.surface_modulus_pa / 1e-3:.6g}" poisson="0.3"
 thickness="0.001" damping="0.001"/>
<contact selfcollide="none"/></flexcomp></worldbody></mujoco>"""
        m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    build_s = time.perf_counter() - t_build
    sub = 10

    def run():
        for _ in range(sub):
            mujoco.mj_step(m, d)
    t = time_call(run, repeats=repeats, warmup=1)
    return {'ms_per_substep': 1e3 * t['median_s'] / sub,
            'ms_per_substep_min': 1e3 * t['min_s'] / sub, 'build_s': build_s,
            'versions': {'mujoco': mujoco.__version__}}


def _try(fn, *args) -> dict:
    try:
        return {'ok': True, **fn(*args)}
    except Exception as exc:  # noqa: BLE001 - a peer failing must not stop the benchmark
        return {'ok': False, 'error': f'{type(exc).__name__}: {exc}'.splitlines()[0][:300],
                'trace_tail': traceback.format_exc().splitlines()[-3:]}


#: Largest size the peers run at (full mode); their model builds grow faster than linearly.
PEER_MAX_NODES = 40962


def run(out: str, quick: bool, peer_max_nodes: int | None = None,
        error_max_nodes: int = ERROR_MAX_NODES) -> BenchmarkOutput:
    bo = BenchmarkOutput('scaling', out, quick=quick)
    sizes = [642, 2562] if quick else [642, 2562, 10242, 40962, 163842]
    repeats = 3 if quick else 7
    res, rows = {}, []
    progress = Progress(bo.name, sum(sizes), cases=len(sizes))
    for n in sizes:
        model = icosphere_model(n, material='tissue', gravity=True)
        r = {'ours': ours(model, repeats, with_errors=n <= error_max_nodes)}
        peer_nodes_cap = 2562 if quick else (PEER_MAX_NODES if peer_max_nodes is None
                                             else peer_max_nodes)
        if n <= peer_nodes_cap:
            r['newton'] = _try(newton_peer, model, repeats)
            r['mujoco'] = _try(mujoco_peer, model, repeats)
        else:
            r['newton'] = r['mujoco'] = {'ok': False, 'error': 'skipped above '
                                         f'{peer_nodes_cap} nodes (build time)'}
        res[str(n)] = r
        _json_partial(bo, sizes, res)
        o = r['ours']['explicit_ms_per_substep']
        def ratio(peer):
            return r[peer]['ms_per_substep'] / o if r[peer].get('ok') else None
        progress.done(f'{n} nodes', work=n)
        err = r['ours']['error_pct'] or {}

        def cell(key, name):
            e = err.get(name)
            return f"{r['ours'][key]:.3g}" + (f' ({e:.2g} %)' if e is not None else '')
        rows.append([n, o, cell('compiled_ms_per_step', 'compiled'),
                     cell('prefactored_ms_per_step', 'prefactored'),
                     f"{r['ours']['prefactored_factor_s']:.3g}",
                     cell('bdf2_ms_per_step', 'bdf2'),
                     cell('implicit_ms_per_step_tol0.001', 'implicit_tol0.001'),
                     cell('implicit_ms_per_step_tol1e-06', 'implicit_tol1e-06'),
                     r['newton'].get('ms_per_substep') if r['newton'].get('ok') else
                     r['newton']['error'][:60], ratio('newton'),
                     r['mujoco'].get('ms_per_substep') if r['mujoco'].get('ok') else
                     r['mujoco']['error'][:60], ratio('mujoco')])
    bo.results.update(sizes=sizes, results=res, error_steps=ERROR_STEPS,
                      error_max_nodes=error_max_nodes, converged_options=CONVERGED)
    builds = [[n] + [f"{res[str(n)][p]['build_s']:.3g}" if res[str(n)][p].get('ok') else ''
                     for p in ('newton', 'mujoco')] for n in sizes]
    bo.md('## Step time vs nodes (tissue); peer ratio = peer ms / our explicit ms per substep\n')
    bo.md(f'Implicit cells: ms per step (median), in brackets the error after {ERROR_STEPS} '
          'press steps against a converged run of the same time scheme, % of the largest '
          f'displacement (not computed above {error_max_nodes} nodes).\n')
    bo.md(md_table(['nodes', 'ours explicit ms/substep', 'ours compiled implicit ms/step (2x50)',
                    'ours prefactored ms/step', 'prefactor [s]', 'ours compiled BDF2 ms/step',
                    'ours implicit ms/step (tol 1e-3)',
                    'ours implicit ms/step (tol 1e-6)', 'Newton CPU ms/substep',
                    'Newton / ours', 'MuJoCo flex ms/step', 'MuJoCo / ours'], rows))
    bo.md('Newton runs surface springs and gravity only (no anchor springs); MuJoCo flex '
          'models the membrane its own way (a 2-D elasticity membrane, Young modulus '
          'E_surface / 1 mm on a 1 mm sheet): '
          'the ratios compare cost per step on the same mesh, not identical physics.\n')
    bo.md('Peer model build time [s] (Newton: ModelBuilder to solver; MuJoCo: the flexcomp XML '
          'compiled to MjModel and MjData):\n')
    bo.md(md_table(['nodes', 'Newton build [s]', 'MuJoCo build [s]'], builds))
    fig, axes = subplots(figsize=(6.5, 4.2))
    ax = axes[0, 0]
    series = [('ours explicit / substep', [res[str(n)]['ours']['explicit_ms_per_substep']
                                           for n in sizes]),
              ('ours compiled implicit / step (2x50, default)',
               [res[str(n)]['ours']['compiled_ms_per_step'] for n in sizes]),
              ('ours prefactored implicit / step',
               [res[str(n)]['ours']['prefactored_ms_per_step'] for n in sizes]),
              ('ours implicit / step (tol 1e-3)',
               [res[str(n)]['ours']['implicit_ms_per_step_tol0.001'] for n in sizes])]
    for peer in ('newton', 'mujoco'):
        pts = [(n, res[str(n)][peer]['ms_per_substep']) for n in sizes
               if res[str(n)][peer].get('ok')]
        if pts:
            series.append((f'{peer} / substep', pts))
    for k, (label, ys) in enumerate(series):
        xs, ys = (zip(*ys) if ys and isinstance(ys[0], tuple) else (sizes, ys))
        ax.loglog(list(xs), list(ys), label=label, **series_style(k))
    finish_axes(ax, 'Step time vs nodes (tissue, icospheres)', 'nodes', 'ms')
    bo.figure(fig, 'scaling.png')
    return bo


def _json_partial(bo: BenchmarkOutput, sizes, res) -> None:
    """results.partial.json after every size: a stopped long run keeps its rows."""
    import json
    from .common import _json_default
    with open(os.path.join(bo.out, 'results.partial.json'), 'w') as fh:
        json.dump({'sizes': sizes, 'results': res}, fh, indent=1, default=_json_default)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog='python -m benchmarks scaling',
                                description=__doc__.splitlines()[0])
    p.add_argument('--out', required=True, help='output directory (created)')
    p.add_argument('--quick', action='store_true', help='CI-sized run (a few seconds)')
    p.add_argument('--peer-max-nodes', type=int, default=PEER_MAX_NODES,
                   help=f'largest size the peers run at (default {PEER_MAX_NODES})')
    p.add_argument('--error-max-nodes', type=int, default=ERROR_MAX_NODES,
                   help='largest size whose errors against converged runs are computed '
                        f'(default {ERROR_MAX_NODES})')
    args = p.parse_args(argv)
    if args.peer_max_nodes < 0:
        p.error(f'--peer-max-nodes must be >= 0, got {args.peer_max_nodes}')
    if args.error_max_nodes < 0:
        p.error(f'--error-max-nodes must be >= 0, got {args.error_max_nodes}')
    bo = run(args.out, args.quick, args.peer_max_nodes, args.error_max_nodes)
    bo.write()
    print('\n'.join(bo.report))
    return 0
