"""``real_meshes``: real organ and scan meshes at haptic rates, per scheme and integrator.

Per mesh (the livers in cm, scaled by 0.01; the armadillo scaled to 15 cm;
a 40,962-node icosphere) and scheme (every member of ``Scheme``): nodes, model
build time, step time (min, median, p99) per integrator at the mesh's target
rate, error against a converged reference, and max |volume variation| under
gravity and under a press. Tissue material, gravity on. The press: 0.5 N down,
spread over the 10 nodes nearest the top node, from rest with gravity.
Integrators: the library and node default ``CompiledImplicitEuler`` (2 Newton x
at most 50 PCG iterations, one compiled call per step), a 2 x 10 budget and the
cheapest budget measured within 1 % on the smooth liver at dt 1 ms (2 x 7 with the
last step's velocity change as the first solve's start, ``warm_start``), two
budgets with the two-level preconditioner (``coarse_groups``: 2 x 5 with 16 node
groups, measured 0.68 % off on that liver, and 2 x 8 with 64 groups, 0.98 % on the
armadillo), one Newton iteration of 10 two-level PCG iterations with 8 groups
(measured 0.91 % off on that liver: below the 1.09 % of an exactly solved single
Newton iteration, because the truncated solve's error partly cancels the
linearisation's, so its margin to 1 % is thin), the
previous node setting (ImplicitEuler, 1 Newton, tolerance 1e-3) and the previous
library default (PrefactoredImplicitEuler, tolerance 1e-4). Step times on a
shared machine are noisy: the min is what a quiet core gives, the median what
the run got (the load average is in the header).

Reference: backward Euler at the same dt converged to a relative residual of
1e-10 with 4 Newton iterations (PrefactoredImplicitEuler; its converged
result is ImplicitEuler's). The explicit reference of ``work_precision``
(semi-implicit Euler at a tenth of the stable step) would need 1e5-1e6
substeps per millisecond on these meshes. The error is therefore the solver
error of each setting at its dt (RMS node error over the samples, relative
to the peak displacement), not backward Euler's time-discretisation error.

Settled press (the target meshes, scheme C): the same press from the body at rest
under gravity (8 converged backward-Euler steps of 0.5 s), as a scene that starts from
equilibrium, stepped by the default integrator on the whole body and by
``ActiveRegionCompiledImplicitEuler`` (the same step on the nodes that move, and their
neighbours), against the converged whole-body step from the same state.

Build time is the second of two builds in the process (the first, with numba's
JIT and cache load, is the "first build" column). The build case
``liver-smooth-x64`` (full runs or ``--mesh``) times what the issue's 268k-triangle
model needs, without stepping: the smooth liver midpoint-subdivided three times
(280,576 triangles, 140,290 nodes, not star-shaped), written to an OBJ and read
back (``load_mesh``: parse, weld, validate) and built per scheme.

Meshes are read from ``--meshes`` (default ``../shared/data/meshes``
relative to the repository); missing files are skipped with a message.
"""
from __future__ import annotations

import argparse
import os
import tempfile
import time
import warnings

import numpy as np

from deformable_haptics_common.progress import Progress
from deformable_sim import Material, Scheme, build_model, load_mesh, shapes
from deformable_sim.active_region import ActiveRegionCompiledImplicitEuler
from deformable_sim.integrators import CompiledImplicitEuler, ImplicitEuler
from deformable_sim.prefactored import PrefactoredImplicitEuler

from .common import BenchmarkOutput, md_table

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DEFAULT_MESHES = os.path.normpath(os.path.join(REPO, '..', 'shared', 'data', 'meshes'))

#: (name, file or None for the icosphere, scale or target size, rate [Hz], target step [s])
MESHES = [
    ('liver', 'liver.obj', ('scale', 0.01), 1000.0, 1e-3),
    ('liver-smooth', 'liver-smooth.obj', ('scale', 0.01), 1000.0, 1e-3),
    ('liver-smoothUV', 'liver-smoothUV.obj', ('scale', 0.01), 1000.0, 1e-3),
    ('armadillo', 'armadillo-simplified.obj', ('size', 0.15), 300.0, 1 / 300),
    ('icosphere-40962', None, None, 100.0, 1e-2),
]


#: Build-only cases: (name, file, scale, midpoint subdivisions); 3 on the smooth liver gives
#: 280,576 triangles (the issue's target: a 268k-triangle model built in under 20 s).
BUILD_CASES = [('liver-smooth-x64', 'liver-smooth.obj', 0.01, 3)]

#: Build-case budget [s]: load (validation) plus build.
BUILD_BUDGET_S = 20.0

#: Above this many nodes a run takes fewer steps and skips the slowest settings.
LARGE = 20000


def _integrators(model, dt):
    """(label, integrator) per setting; the prefactored one is factored here (untimed)."""
    out = [('Compiled 2x50 (default)', CompiledImplicitEuler(model)),
           ('Compiled 2x10', CompiledImplicitEuler(model, cg_max_iterations=10)),
           ('Compiled 2x7 velocity-change warm start',
            CompiledImplicitEuler(model, cg_max_iterations=7, warm_start='velocity_change')),
           ('Compiled 2x5 two-level (16 groups), velocity-change warm start',
            CompiledImplicitEuler(model, cg_max_iterations=5, warm_start='velocity_change',
                                  coarse_groups=16)),
           ('Compiled 2x8 two-level (64 groups), velocity-change warm start',
            CompiledImplicitEuler(model, cg_max_iterations=8, warm_start='velocity_change',
                                  coarse_groups=64)),
           ('Compiled 1x10 two-level (8 groups), velocity-change warm start',
            CompiledImplicitEuler(model, newton_iterations=1, cg_max_iterations=10,
                                  warm_start='velocity_change', coarse_groups=8)),
           ('ImplicitEuler 1x tol 1e-3 (old node)', ImplicitEuler(model, cg_tolerance=1e-3))]
    if model.particle_count <= LARGE:
        out.append(('Prefactored 1x tol 1e-4 (old library default)',
                    PrefactoredImplicitEuler(model, dt, tolerance=1e-4)))
    return out


def _load(meshes_dir, name, filename, sizing):
    if filename is None:
        return shapes.icosphere(6, 0.05)
    path = os.path.join(meshes_dir, filename)
    if not os.path.exists(path):
        return None
    kind, value = sizing
    if kind == 'scale':
        return load_mesh(path, scale=value)
    probe = load_mesh(path)
    extent = float(np.ptp(probe.vertices, axis=0).max())
    return load_mesh(path, scale=value / extent)


def _press_control(model, force_n: float = 0.5, nodes: int = 10):
    """A control pressing ``force_n`` [N] down (-z), spread over the ``nodes`` nodes nearest
    the model's top node (also the physics-core tests' ``press`` fixture).
    """
    top = int(np.argmax(model.particle_rest_q[:, 2]))
    near = np.argsort(np.linalg.norm(model.particle_rest_q - model.particle_rest_q[top],
                                     axis=1))[:nodes]
    ctl = model.control()
    ctl.set_force(near, (0.0, 0.0, -force_n / nodes))
    return ctl


def _run(model, integ, dt, steps, ctl, sample_every, start_q=None):
    """Per-step wall times [s], sampled positions, max |volume variation| [%], capped
    solves and the most active nodes (an active-region integrator's; else all), from rest
    at the rest shape or at ``start_q`` [m] (N, 3).
    """
    s0, s1 = model.state(), model.state()
    if start_q is not None:
        s0.particle_q[:] = start_q
    if hasattr(integ, 'reset_region'):
        integ.reset_region()
    times = np.zeros(steps)
    samples = []
    vmax = 0.0
    capped = 0
    most = 0
    for k in range(steps):
        t0 = time.perf_counter()
        stats = integ.step(s0, s1, dt, ctl)
        times[k] = time.perf_counter() - t0
        capped += stats.cg_capped
        s0, s1 = s1, s0
        most = max(most, getattr(integ, 'active_node_count', model.particle_count))
        if (k + 1) % sample_every == 0:
            samples.append(s0.particle_q.copy())
            vmax = max(vmax, abs(model.volume(s0.particle_q) / model.rest_volume - 1) * 100)
    return times, np.array(samples), vmax, capped, most


def _error(model, q, q_ref, base=None):
    """Max over the samples of the RMS node error [m] over the peak displacement of q_ref
    from ``base`` [m] (N, 3) (default: the rest shape).
    """
    base = model.particle_rest_q if base is None else base
    peak = max(float(np.abs(q_ref - base[None]).max()), 1e-30)
    return float(np.sqrt(np.mean(np.sum((q - q_ref) ** 2, axis=2), axis=1)).max()) / peak


def run(out: str, quick: bool, meshes_dir: str, only=None, schemes=None,
        steps_override: int | None = None) -> BenchmarkOutput:
    bo = BenchmarkOutput('real_meshes', out, quick=quick)
    bo.results['meshes_dir'] = meshes_dir
    selected = [m for m in MESHES if m[0] == 'liver-smooth'] if quick else MESHES
    build_cases = [] if quick else BUILD_CASES
    if only:
        selected = [m for m in MESHES if m[0] in only]
        build_cases = [c for c in BUILD_CASES if c[0] in only]
    if schemes:
        schemes = [Scheme.parse(x) for x in schemes]
    else:
        schemes = [Scheme.C] if quick else list(Scheme)
    rows, results, skipped = [], [], []
    cases = (len(selected) + len(build_cases)) * len(schemes)
    progress = Progress(bo.name, cases, cases=cases)
    for name, filename, sizing, rate, dt in selected:
        with warnings.catch_warnings():
            warnings.simplefilter('ignore', UserWarning)      # not star-shaped: local centres
            mesh = _load(meshes_dir, name, filename, sizing)
        if mesh is None:
            skipped.append(f'{name}: {os.path.join(meshes_dir, filename)} not found, skipped')
            for _ in schemes:
                progress.done(f'{name}: skipped')
            continue
        steps = 30 if quick else (20 if mesh.vertex_count > LARGE else 150)
        steps = steps_override or steps
        sample_every = 10
        for scheme in schemes:
            first_build_s, build_s, model = _timed_builds(mesh, scheme)
            press = _press_control(model)
            ref = PrefactoredImplicitEuler(model, dt, newton_iterations=4, tolerance=1e-10,
                                           max_iterations=5000)
            with warnings.catch_warnings():
                warnings.simplefilter('ignore')      # a capped reference is in the table
                _, q_ref, v_press_ref, ref_capped, _ = _run(model, ref, dt, steps, press,
                                                            sample_every)
            entry = {'mesh': name, 'scheme': scheme.value, 'nodes': model.particle_count,
                     'build_s': build_s, 'first_build_s': first_build_s, 'dt_s': dt,
                     'rate_hz': rate, 'steps': steps,
                     'reference_volume_press_pct': v_press_ref,
                     'reference_capped_solves': int(ref_capped), 'integrators': []}
            for label, integ in _integrators(model, dt):
                factor_s = integ.factor.factor_time_s if hasattr(integ, 'factor') else 0.0
                with warnings.catch_warnings():
                    warnings.simplefilter('ignore')  # capped solves are counted in the table
                    _run(model, integ, dt, 3, press, 1)             # JIT, warm start
                    times, q, v_press, capped, _ = _run(model, integ, dt, steps, press,
                                                        sample_every)
                    _, _, v_grav, _, _ = _run(model, integ, dt, steps, None, sample_every)
                t = times[3:]
                r = {'integrator': label, 'factor_s': factor_s,
                     'step_min_s': float(np.min(t)), 'step_median_s': float(np.median(t)),
                     'step_p99_s': float(np.percentile(t, 99)),
                     'error_rel_peak': _error(model, q, q_ref), 'volume_gravity_pct': v_grav,
                     'volume_press_pct': v_press, 'capped_solves': int(capped)}
                entry['integrators'].append(r)
                rows.append([name, scheme.value, model.particle_count, build_s, first_build_s,
                             f'{rate:g}',
                             label, factor_s * 1e3, r['step_min_s'] * 1e3,
                             r['step_median_s'] * 1e3, r['step_p99_s'] * 1e3,
                             100 * r['error_rel_peak'], v_grav, v_press, int(capped)])
            if name in TARGETS and scheme is Scheme.C:
                entry['settled'] = _settled_press(model, dt, steps, sample_every)
            results.append(entry)
            progress.done(f'{name} {scheme.value}')
            bo.results['runs'] = results
            _json_partial(bo)
    builds = []
    for case in build_cases:
        builds += _build_case(meshes_dir, case, schemes, skipped, progress)
        bo.results['builds'] = builds
        _json_partial(bo)
    bo.results['runs'] = results
    bo.results['builds'] = builds
    bo.results['skipped'] = skipped
    bo.md(__doc__.split('\n\n', 1)[1])
    if skipped:
        bo.md('Skipped: ' + '; '.join(skipped) + '\n')
    bo.md(md_table(['mesh', 'scheme', 'nodes', 'build [s]', 'first build [s]', 'rate [Hz]',
                    'integrator',
                    'factor [ms]', 'step min [ms]', 'step median [ms]', 'step p99 [ms]',
                    'error [% of peak]', 'max |dV| gravity [%]', 'max |dV| press [%]',
                    'capped solves'], rows))
    if builds:
        bo.md('## Build case (load = read, weld and validate the OBJ; no stepping)\n')
        bo.md(md_table(['case', 'triangles', 'nodes', 'scheme', 'load [s]', 'build [s]',
                        'load + build [s]', f'under {BUILD_BUDGET_S:g} s'],
                       [[b['case'], b['triangles'], b['nodes'], b['scheme'], b['load_s'],
                         b['build_s'], b['load_s'] + b['build_s'],
                         'yes' if b['load_s'] + b['build_s'] < BUILD_BUDGET_S else 'no']
                        for b in builds]))
    bo.md(_targets(results))
    bo.md(_settled(results))
    bo.md(_rigid_gravity(results))
    return bo


def _timed_builds(mesh, scheme):
    """(first build [s], second build [s], model): the first includes numba's JIT and cache
    load, the second is the build itself.
    """
    times = []
    for _ in range(2):
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter('ignore', UserWarning)      # not star-shaped: local centres
            model = build_model(mesh, scheme=scheme, material=Material.tissue())
        times.append(time.perf_counter() - t0)
    return times[0], times[1], model


def _build_case(meshes_dir, case, schemes, skipped, progress) -> list[dict]:
    """One build-only case per scheme: load (parse, weld, validate) and build times [s]."""
    import trimesh
    name, filename, scale, levels = case
    path = os.path.join(meshes_dir, filename)
    if not os.path.exists(path):
        skipped.append(f'{name}: {path} not found, skipped')
        for _ in schemes:
            progress.done(f'{name}: skipped')
        return []
    base = load_mesh(path, scale=scale)
    v, f = base.vertices, base.faces
    for _ in range(levels):
        v, f = trimesh.remesh.subdivide(v, f)
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', UserWarning)
        build_model(base, scheme=Scheme.C, material=Material.tissue())   # JIT, untimed
    out = []
    with tempfile.TemporaryDirectory() as tmp:
        obj = os.path.join(tmp, f'{name}.obj')
        with open(obj, 'w') as fh:
            fh.write(''.join(f'v {a:.9g} {b:.9g} {c:.9g}\n' for a, b, c in v))
            fh.write(''.join(f'f {a + 1} {b + 1} {c + 1}\n' for a, b, c in f))
        for scheme in schemes:
            t0 = time.perf_counter()
            mesh = load_mesh(obj)
            load_s = time.perf_counter() - t0
            t0 = time.perf_counter()
            with warnings.catch_warnings():
                warnings.simplefilter('ignore', UserWarning)
                model = build_model(mesh, scheme=scheme, material=Material.tissue())
            out.append({'case': name, 'triangles': int(mesh.face_count),
                        'nodes': model.particle_count, 'scheme': scheme.value,
                        'load_s': load_s, 'build_s': time.perf_counter() - t0})
            progress.done(f'{name} {scheme.value} (build only)')
            del model, mesh
    return out


#: Meshes whose volume under gravity scheme C_rigid must keep within RIGID_GRAVITY_PCT.
RIGID_MESHES = ('liver', 'liver-smooth', 'liver-smoothUV', 'armadillo')
RIGID_GRAVITY_PCT = 0.01


def _rigid_gravity(results: list) -> str:
    """Per real mesh, scheme C_rigid: max |volume variation| under gravity per integrator."""
    rows = [[e['mesh'], e['nodes'], r['integrator'], r['volume_gravity_pct'],
             'yes' if r['volume_gravity_pct'] <= RIGID_GRAVITY_PCT else 'no']
            for e in results if e['mesh'] in RIGID_MESHES and e['scheme'] == Scheme.C_RIGID.value
            for r in e['integrators']]
    if not rows:
        return ''
    return (f'## Gravity with C_rigid (target: max |dV| <= {RIGID_GRAVITY_PCT:g} %)\n\n'
            + md_table(['mesh', 'nodes', 'integrator', 'max |dV| gravity [%]', 'met'], rows))


#: The issue's targets: mesh -> step time budget [s] at its rate, error bound (of peak).
TARGETS = {'liver-smooth': (1e-3, 0.01), 'armadillo': (1 / 300, 0.01),
           'icosphere-40962': (1e-2, 0.01)}


def _targets(results: list) -> str:
    """Per target mesh and scheme C: the default integrator's min / median step against the
    budget and its error against the bound, and the fastest setting (by median) within the
    error bound.
    """
    rows = []
    for entry in results:
        goal = TARGETS.get(entry['mesh'])
        if goal is None or entry['scheme'] != Scheme.C.value:
            continue
        within = [r for r in entry['integrators'] if r['error_rel_peak'] < goal[1]]
        best = min(within, key=lambda r: r['step_median_s']) if within else None
        for which, r in (('default', entry['integrators'][0]), ('fastest within the bound', best)):
            if r is None:
                rows.append([entry['mesh'], entry['nodes'], f"{entry['rate_hz']:g}",
                             goal[0] * 1e3, which, 'none within the bound', '', '', '', 'no'])
                continue
            met = ('yes' if r['step_median_s'] < goal[0] and r['error_rel_peak'] < goal[1]
                   else ('min only' if r['step_min_s'] < goal[0]
                         and r['error_rel_peak'] < goal[1] else 'no'))
            rows.append([entry['mesh'], entry['nodes'], f"{entry['rate_hz']:g}", goal[0] * 1e3,
                         which, r['integrator'], r['step_min_s'] * 1e3,
                         r['step_median_s'] * 1e3, 100 * r['error_rel_peak'], met])
    if not rows:
        return ''
    return ('## Targets (scheme C)\n\n'
            + md_table(['mesh', 'nodes', 'rate [Hz]', 'budget [ms]', 'row', 'integrator',
                        'step min [ms]', 'step median [ms]', 'error [% of peak]', 'met'],
                       rows))


def _settle(model):
    """The model at rest under gravity [m], (N, 3): 8 converged backward-Euler steps of 0.5 s
    from the rest shape (velocities below 1e-12 m/s on the meshes here).
    """
    integ = PrefactoredImplicitEuler(model, 0.5, newton_iterations=6, tolerance=1e-12,
                                     max_iterations=5000)
    s0, s1 = model.state(), model.state()
    with warnings.catch_warnings():
        warnings.simplefilter('ignore')
        for _ in range(8):
            integ.step(s0, s1, 0.5)
            s0, s1 = s1, s0
    return s0.particle_q.copy()


def _settled_press(model, dt, steps, sample_every) -> dict:
    """The press from a body settled under gravity (a scene that starts from equilibrium, as
    the active region assumes): the default integrator on the whole body and on the active
    region, against the converged whole-body step from the same state.
    """
    settled = _settle(model)
    press = _press_control(model)
    ref = PrefactoredImplicitEuler(model, dt, newton_iterations=4, tolerance=1e-10,
                                   max_iterations=5000)
    with warnings.catch_warnings():
        warnings.simplefilter('ignore')
        q_ref = _run(model, ref, dt, steps, press, sample_every, settled)[1]
    peak = max(float(np.abs(q_ref - settled[None]).max()), 1e-30)
    out = {'peak_displacement_m': peak, 'integrators': []}
    for label, integ in (
            ('Compiled 2x50 (default), whole body', CompiledImplicitEuler(model)),
            ('Active region, compiled 2x50', ActiveRegionCompiledImplicitEuler(model)),
            ('Active region, compiled 2x8 velocity-change warm start',
             ActiveRegionCompiledImplicitEuler(model, cg_max_iterations=8,
                                               warm_start='velocity_change'))):
        with warnings.catch_warnings():
            warnings.simplefilter('ignore')
            _run(model, integ, dt, 3, press, 1, settled)             # JIT, warm start
            times, q, _, _, most = _run(model, integ, dt, steps, press, sample_every,
                                        settled)
        t = times[3:]
        out['integrators'].append({'integrator': label, 'step_min_s': float(np.min(t)),
                                   'step_median_s': float(np.median(t)),
                                   'error_rel_peak': _error(model, q, q_ref, settled),
                                   'most_active_nodes': int(most)})
    return out


def _settled(results: list) -> str:
    """The settled-press table: whole body against the active region, per target mesh."""
    rows = []
    for e in results:
        if 'settled' not in e:
            continue
        budget = TARGETS[e['mesh']][0]
        for r in e['settled']['integrators']:
            rows.append([e['mesh'], e['nodes'], f"{e['rate_hz']:g}", budget * 1e3,
                         r['integrator'], r['most_active_nodes'], r['step_min_s'] * 1e3,
                         r['step_median_s'] * 1e3, 100 * r['error_rel_peak'],
                         'yes' if r['step_median_s'] < budget else 'no'])
    if not rows:
        return ''
    return ('## Settled body, local press (scheme C): whole body against the active region\n\n'
            'The same press from the body at rest under gravity; error against the converged '
            'whole-body step from that state (RMS over all nodes, of the peak displacement).\n\n'
            + md_table(['mesh', 'nodes', 'rate [Hz]', 'budget [ms]', 'integrator',
                        'most active nodes', 'step min [ms]', 'step median [ms]',
                        'error [% of peak]', 'median within budget'], rows))


def _json_partial(bo: BenchmarkOutput) -> None:
    """results.json after every mesh and scheme, so a long run that is stopped keeps its rows."""
    import json
    from .common import _json_default
    with open(os.path.join(bo.out, 'results.partial.json'), 'w') as fh:
        json.dump(bo.results, fh, indent=1, default=_json_default)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog='python -m benchmarks real_meshes',
                                description=__doc__.splitlines()[0])
    p.add_argument('--out', required=True, help='output directory (created)')
    p.add_argument('--quick', action='store_true', help='liver-smooth, scheme C, 30 steps')
    p.add_argument('--meshes', default=DEFAULT_MESHES,
                   help=f'folder with the real meshes (default {DEFAULT_MESHES})')
    p.add_argument('--mesh', action='append',
                   choices=[m[0] for m in MESHES] + [c[0] for c in BUILD_CASES],
                   help='run only this mesh (repeatable)')
    p.add_argument('--scheme', action='append', choices=[s.value for s in Scheme],
                   help='run only this scheme (repeatable)')
    p.add_argument('--steps', type=int, default=None,
                   help='steps per run (default 150; 20 above 20k nodes; 30 quick)')
    args = p.parse_args(argv)
    if args.steps is not None and args.steps < 13:
        p.error(f'--steps must be at least 13 (samples every 10 steps, 3 warm-up), '
                f'got {args.steps}')
    if not os.path.isdir(args.meshes):
        print(f'real_meshes: mesh folder {args.meshes} not found; only the generated '
              'icosphere runs (pass --meshes DIR)')
    bo = run(args.out, args.quick, args.meshes, args.mesh, args.scheme, args.steps)
    bo.write()
    print('\n'.join(bo.report))
    return 0
