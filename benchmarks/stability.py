"""``stability``: a stress map. Every run is stable, detected-and-recovered, refused, or failed.

Sweeps (one factor at a time around a base scene, plus a modulus x dt grid):
modulus 1 Pa..1 MPa, dt 0.1..33 ms, resolution 642..40962 nodes, node-density
ratio up to ~100x, force up to 100 N, sliver triangles, a tool jammed deep into
the surface, a tool moving at 1 m/s, noisy tool poses. Each run goes through
:class:`deformable_sim.simulation.Simulation` (detection, rollback, substepping,
switching integrator) and is classified:

* stable: no recovery, every state finite, energy bounded (the monitor's
  check), volume variation within the stated band;
* recovered: at least one step failed a check and was recovered;
* refused: the explicit integrator's substep cap (``max_substeps``) would
  bind, so it refuses the step up front with SubstepCapExceeded instead of
  running for minutes (use the implicit integrator there);
* failed: SimulationDiverged, a non-finite published state, or volume outside
  the band.
"""
from __future__ import annotations

import math

import numpy as np

from deformable_sim import Material, build_model, shapes, validate_surface
from deformable_sim.integrators import ImplicitEuler, SemiImplicitEuler, SubstepCapExceeded
from deformable_sim.simulation import Simulation, SimulationDiverged

from .common import BenchmarkOutput, md_table, parse_args, plt

VOLUME_BAND_PCT = 50.0     # |dV/V| allowed in a stable run (the stress scenes are violent)


def _sphere(level: int, warp: float = 1.0):
    if warp == 1.0:
        return shapes.icosphere(level, 0.05)
    return shapes.irregular_sphere(level, 0.05, warp=warp)


def _sliver_sphere(level: int, seed: int = 3):
    """An icosphere with some nodes slid along an edge until their triangles are slivers."""
    mesh = shapes.icosphere(level, 0.05)
    v = mesh.vertices.copy()
    rng = np.random.default_rng(seed)
    edges = mesh.edges()
    pick = rng.choice(edges.shape[0], size=max(4, edges.shape[0] // 50), replace=False)
    moved = set()
    for e in pick:
        a, b = edges[e]
        if a in moved or b in moved:
            continue
        v[a] = v[a] + 0.9 * (v[b] - v[a])       # 90 % of the way: triangles with 10 % edges
        moved.update((int(a), int(b)))
    v *= 0.05 / np.linalg.norm(v, axis=1, keepdims=True)
    return validate_surface(v, mesh.faces, name='sliver_sphere')


def _tool(model):
    from deformable_sim.contact import ToolContact
    return ToolContact(model, radius_m=0.005)


def run_case(case: dict, steps: int) -> dict:
    """Run one stress case; returns its classification and figures."""
    mat = Material.tissue(surface_modulus_pa=case.get('surface_pa', 500.0),
                          inner_modulus_pa=case.get('inner_pa', 3000.0),
                          bulk_modulus_pa=case.get('bulk_pa', 0.0)).with_gravity(
                              case.get('gravity', True))
    mesh = case['mesh']
    model = build_model(mesh, material=mat, centre=(0.0, 0.0, 0.0))
    integ = ImplicitEuler(model) if case['integrator'] == 'implicit' \
        else SemiImplicitEuler(model)
    sim = Simulation(model, integ, sleep=None)
    dt = case['dt']
    top = int(np.argmax(model.particle_rest_q[:, 2]))
    rng = np.random.default_rng(case.get('seed', 0))
    tool = _tool(model) if case.get('tool') else None
    out = {'status': 'stable', 'cause': '', 'recoveries': 0, 'max_abs_volume_pct': 0.0,
           'steps': steps}
    force = case.get('force_n', 0.0)
    if force:
        sim.control.set_force(top, (0.0, 0.0, -force))
    try:
        for k in range(steps):
            if tool is not None:
                t = k * dt
                z_top = 0.05
                kind = case['tool']
                if kind == 'jam':                       # device 2 cm inside, held
                    dev = np.array([0.0, 0.0, z_top + 0.005 - min(1.0, t / 0.02) * 0.025])
                elif kind == 'fast':                    # 1 m/s sweep through the body
                    dev = np.array([-0.5 * steps * dt + 1.0 * t, 0.0, 0.047])
                else:                                   # noisy poses around a press
                    dev = np.array([0.0, 0.0, z_top + 0.002 - 0.006]) \
                        + rng.normal(scale=case.get('noise_m', 0.002), size=3)
                tool.update(dev, sim.state.particle_q, sim.control)
            sim.step(dt)
            if not np.all(np.isfinite(sim.state.particle_q)):
                out.update(status='failed', cause='non-finite state published')
                break
            vol = abs(sim.volume_variation_pct())
            out['max_abs_volume_pct'] = max(out['max_abs_volume_pct'], vol)
    except SimulationDiverged as exc:
        out.update(status='failed', cause=f'diverged at step {exc.step}: {exc.cause}')
    except SubstepCapExceeded as exc:
        out.update(status='refused', cause=f'substep cap: {exc.needed} > {exc.cap}')
    out['recoveries'] = sim.health.recoveries
    out['recovery_causes'] = dict(sim.health.recovery_causes)
    out['switched_integrator'] = sim.health.switched_integrator
    if out['status'] == 'stable':
        if not math.isfinite(out['max_abs_volume_pct']) \
                or out['max_abs_volume_pct'] > VOLUME_BAND_PCT:
            out.update(status='failed', cause='volume outside band')
        elif sim.health.recoveries:
            out['status'] = 'recovered'
    return out


def cases(quick: bool) -> list[dict]:
    """The stress cases: (axis, value, integrator) around a base 642-node tissue sphere."""
    base_level = 2 if quick else 3
    base = dict(mesh=_sphere(base_level), dt=0.01, force_n=1.0)
    out = []
    integrators = ['explicit', 'implicit']
    mod_values = [1.0, 1e3, 1e6] if quick else [1.0, 1e2, 1e4, 1e6]
    dt_values = [1e-4, 0.033] if quick else [1e-4, 1e-3, 0.01, 0.033]
    for integ in integrators:
        for e in mod_values:
            for dt in dt_values:
                # No gravity and a press scaled with E: the same strain at every modulus,
                # so the sweep stresses the integration, not the material's strength.
                out.append(dict(base, axis='modulus x dt', value=f'E={e:g} Pa, dt={dt * 1e3:g} ms',
                                integrator=integ, surface_pa=e / 6.0, inner_pa=e, dt=dt,
                                gravity=False, force_n=1.0 * e / 3000.0))
        levels = [2, 3] if quick else [3, 4, 5, 6]
        for lvl in levels:
            out.append(dict(base, axis='resolution', value=f'{10 * 4 ** lvl + 2} nodes',
                            integrator=integ, mesh=_sphere(lvl)))
        for warp in ([3.2] if quick else [1.6, 2.2, 3.2]):
            m = _sphere(base_level, warp)
            out.append(dict(base, axis='density ratio',
                            value=f'{shapes.density_ratio(m):.0f}x', integrator=integ, mesh=m))
        for f in ([100.0] if quick else [10.0, 100.0]):
            out.append(dict(base, axis='force', value=f'{f:g} N on 1 MPa', integrator=integ,
                            force_n=f, surface_pa=1e6 / 6.0, inner_pa=1e6))
        out.append(dict(base, axis='force', value='100 N on 3 kPa tissue', integrator=integ,
                        force_n=100.0))
        # The same load with the volume-preservation term (bulk modulus 100 kPa): the
        # paper's model has no volume term and the ball collapses physically above.
        out.append(dict(base, axis='force', value='100 N on 3 kPa tissue, bulk 100 kPa',
                        integrator=integ, force_n=100.0, bulk_pa=1e5))
        out.append(dict(base, axis='slivers', value='2% edges collapsed to 10%',
                        integrator=integ, mesh=_sliver_sphere(base_level)))
        for tool in ('jam', 'fast', 'noisy'):
            out.append(dict(base, axis='tool', value={'jam': 'jammed 2 cm deep',
                                                      'fast': 'moving at 1 m/s',
                                                      'noisy': 'noisy poses (2 mm)'}[tool],
                            integrator=integ, tool=tool, force_n=0.0, dt=0.001))
    return out


def run(out: str, quick: bool) -> BenchmarkOutput:
    bo = BenchmarkOutput('stability', out, quick=quick)
    steps_default = 15 if quick else 60
    rows, records = [], []
    all_cases = cases(quick)
    progress = bo.progress(len(all_cases))
    for case in all_cases:
        steps = steps_default
        if case['dt'] < 1e-3:
            steps = max(steps, 10) if quick else 100
        if case['mesh'].vertex_count > 10242:
            steps = min(steps, 10)
        r = run_case(case, steps)
        rec = {'axis': case['axis'], 'value': case['value'], 'integrator': case['integrator'],
               'nodes': case['mesh'].vertex_count, 'dt_s': case['dt'], **r}
        records.append(rec)
        progress.done(f'{case["integrator"]} {case["axis"]} = {case["value"]}',
                      note=rec['status'])
        rows.append([rec['axis'], rec['value'], rec['integrator'], rec['nodes'], rec['dt_s'],
                     rec['status'], rec['recoveries'], rec['max_abs_volume_pct'], rec['cause']])
    counts = {s: sum(1 for r in records if r['status'] == s)
              for s in ('stable', 'recovered', 'refused', 'failed')}
    bo.results.update(runs=records, counts=counts, volume_band_pct=VOLUME_BAND_PCT)
    bo.md(f'Counts: stable {counts["stable"]}, detected-and-recovered {counts["recovered"]}, '
          f'refused (substep cap) {counts["refused"]}, failed {counts["failed"]} '
          f'(volume band {VOLUME_BAND_PCT:g} %).\n')
    bo.md(md_table(['axis', 'value', 'integrator', 'nodes', 'dt [s]', 'status', 'recoveries',
                    'max |dV/V| %', 'cause'], rows))
    pyplot = plt()
    fig, ax = pyplot.subplots(figsize=(8, 0.25 * len(records) + 1))
    colour = {'stable': 'tab:green', 'recovered': 'tab:orange', 'refused': 'tab:grey',
              'failed': 'tab:red'}
    for k, r in enumerate(records):
        ax.barh(k, 1, color=colour[r['status']])
        ax.text(0.02, k, f'{r["integrator"]}: {r["axis"]} = {r["value"]} ({r["status"]})',
                va='center', fontsize=6)
    ax.set_yticks([])
    ax.set_xticks([])
    ax.set_title('stress map (green stable, orange recovered, grey refused, red failed)')
    bo.figure(fig, 'stability_map.png')
    return bo


def main(argv=None) -> int:
    args = parse_args('stability', argv, __doc__.splitlines()[0])
    bo = run(args.out, args.quick)
    bo.write()
    print('\n'.join(bo.report))
    return 0
