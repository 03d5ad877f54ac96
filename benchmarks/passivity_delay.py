"""Passivity under delay: the energy a hand-held device injects when replies are late.

``python -m benchmarks passivity_delay --out DIR [--quick]``

A hand holding the stylus (:mod:`benchmarks.hand_model`: device and hand mass, the
grip's stiffness and damping, pulling towards a reference press) presses a body
through the in-process co-simulation of :mod:`benchmarks.teleop_cosim`
(:class:`~haptic_bridge.servo_core.ServoCore` at 1 kHz with its defaults: coupling
k = 200 N/m, b = 0.5 N s/m, the local contact model; the Scene at 300 Hz), with the
replies delayed by 0, 10, 25, 50 or 100 ms plus a uniform jitter of 0 or 20 ms
(seeded; jittered replies overtake each other and the last to arrive wins, as in the
bridge). The press: the reference starts 3 mm above the contact, goes 15 mm in at
3 cm/s, holds 1 s, comes back out and rests 0.5 s.

Four schemes, everything else equal (the first three differ in the servo only):

- ``off``: no passivity controller and the windowed injection bound at the widest
  its fixed range allows (1 W): the passivity layer as far off as the bridge can set it;
- ``window``: the windowed bound alone at its default 0.05 W (the scheme before the
  passivity controller);
- ``tdpa``: the default: the time-domain passivity controller
  (:mod:`haptic_bridge.passivity`, Hannaford and Ryu 2002) on top of the 0.05 W window;
- ``transparent``: the transparent profile (config/transparent_*.yaml, the scheme
  ``static_k_b0_penalty_lead`` of :mod:`benchmarks.transparency`): no virtual-coupling
  damper, the simulator solving with its own k_c = 1e5 N/m and answering with the
  body's reaction, point contacts, pose-stamped steps, each answering the point 4 ms
  ahead of its pose (``tool.lead_s``), the servo blending to a reply in 3 ms; controller
  and window as ``tdpa``.

Two grips: ``relaxed`` (300 N/m, 2 N s/m, the hand model's default) and ``loose``
(100 N/m, 0.5 N s/m: a hand barely holding the stylus, the hard case).

Per run: the net energy the device injected into the hand over the whole press,
``sum F_i . (x_{i+1} - x_i)`` (the passivity observer's figure, exact for a force held
over each period; > 0: the device gave the hand more than it took), its largest
running value, the peak force, the RMS of the stylus velocity over the settled hold
(the second half of the hold: an oscillation the hand cannot damp shows here), the
force reversals the limiter counted, and the ticks the controller acted on. The
bodies: the sphere (642 nodes; quick: 162) and, when ``../shared/data/meshes/liver.obj``
is there, the liver (181 nodes) for the 0, 50 +- 20 and 100 +- 20 ms cases.

``--quick``: the 162-node sphere, the loose grip, 50 +- 20 ms, schemes ``off``,
``tdpa`` and ``transparent``, a shorter press (10 mm at 5 cm/s, 0.4 s hold).

The simulator steps as the node does by default (``STEP_TIME``: step_time auto, each
step the time between the stamps of the poses it answers). Measured 2026-12-17, the
full run (3.6 min) beside the same with a fixed dt: ``tdpa`` injects at most -0.237 mJ
over a press in any case (fixed dt: -0.238), its running energy never above 0 in
either; ``off`` at most 75.2 mJ (fixed: 84.6 mJ), the loose grip at 50 +- 20 ms on the
sphere. The ``transparent`` profile (same day, the full run 4.5 min): at most +0.006 mJ
net over a press and +0.023 mJ running (the liver, loose grip, 100 and 50 +- 20 ms), force at
the device's clamp, so the controller keeps it to about zero. Held with the relaxed grip
it does not settle on the sphere with 50 ms of reply delay: 37.7 / 42.4 mm/s RMS in the
hold (jitter 0 / 20 ms), 8.8 / 2.8 mm/s at 100 ms, where ``tdpa`` with the default
damper holds 0.9-2.6 mm/s; on the liver 1.7 and 1.2 mm/s (``tdpa`` 3.8 and 0.5). With the
loose grip both oscillate from 50 ms (45-73 mm/s). The profile is for a low-latency link.
With the lead and the 3 ms blend (the profile since, same command, 3.5 min; rerun
after the side-contact fix of :mod:`benchmarks.transparency`): at most +0.0094 mJ net
over a press and +0.0095 mJ running (the liver, loose grip, 100 +- 20 ms), every case to
25 ms below zero; with the relaxed grip the sphere's hold 0.04-0.42 mm/s RMS up to
25 ms, 21.9 / 51.1 mm/s at 50 ms (jitter 0 / 20 ms) and 40.3 / 14.6 mm/s at 100 ms, the
liver 1.75 and 1.48 mm/s (50 and 100 +- 20 ms); the loose grip on the sphere 2.2-3.9
mm/s to 10 ms without jitter, 15-67 mm/s beyond. ``tdpa`` in the same run: at most
-0.237 mJ, its running energy never above 0; ``off`` up to 75.2 mJ.
"""
from __future__ import annotations

import dataclasses
import os
import warnings

import numpy as np

from benchmarks.hand_model import HandDevice, HandParameters, press_reference
from benchmarks.teleop_cosim import CosimConfig, DelayConfig, TeleopCosim
from benchmarks.transparency import SCHEMES as TRANSPARENCY_SCHEMES
from deformable_sim.mesh import load_mesh
from deformable_sim.model import Material, build_model
from deformable_sim.scene import Scene
from deformable_sim import shapes
from deformable_sim.step_clock import StepTime
from haptic_bridge.servo_core import ServoConfig

from .common import BenchmarkOutput, md_table, parse_args, series_style, subplots, finish_axes

__all__ = ['PressCase', 'run_case', 'run', 'main', 'SCHEMES', 'GRIPS']

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
LIVER = os.path.normpath(os.path.join(REPO, '..', 'shared', 'data', 'meshes', 'liver.obj'))
PERIOD_S = 1e-3
TOOL_RADIUS_M = 0.005
STEP_TIME = StepTime.AUTO
"""The simulator's step_time: the node's default (pose stamps with backward Euler)."""

SCHEMES = {
    'off': dict(passivity_controller=False, max_injected_power_w=1.0),
    'window': dict(passivity_controller=False),
    'tdpa': dict(),
    'transparent': None,
}
"""Scheme name -> ServoConfig fields that differ from the defaults; None: the transparent
profile (config/transparent_*.yaml), both nodes' settings as
:data:`benchmarks.transparency.SCHEMES`' ``static_k_b0_penalty_lead``."""

PROFILE_SCHEME = 'static_k_b0_penalty_lead'
"""The transparency scheme the ``transparent`` profile is (test_profiles.py ties them)."""


def _profile():
    """(ServoConfig, simulator coupling [N/m], Scene options, step_time, lead [s]) of
    the profile.
    """
    _, _, servo, k_sim, reply, options = next(s for s in TRANSPARENCY_SCHEMES
                                              if s[0] == PROFILE_SCHEME)
    options = dict(options)
    step_time, lead_s = options.pop('step_time'), options.pop('lead_s', 0.0)
    return servo, k_sim, dict(options, reply_force=reply), step_time, lead_s

GRIPS = {
    'relaxed': HandParameters(),
    'loose': HandParameters(grip_stiffness_n_per_m=100.0, grip_damping_ns_per_m=0.5),
}
"""Grip name -> the hand's parameters."""

DELAYS_MS = (0.0, 10.0, 25.0, 50.0, 100.0)
JITTERS_MS = (0.0, 20.0)


@dataclasses.dataclass(frozen=True)
class PressCase:
    """One press: delay, jitter, scheme, grip and the trajectory's shape.

    Attributes:
        delay_s, jitter_s: reply latency and uniform jitter [s].
        scheme: a key of :data:`SCHEMES`.
        grip: a key of :data:`GRIPS`.
        depth_m: reference travel past the first contact [m].
        speed_m_per_s: reference speed in and out [m/s].
        hold_s: hold time [s].
        approach_m: reference start above the first contact [m].
        rest_s: time after the release [s].
    """

    delay_s: float
    jitter_s: float
    scheme: str
    grip: str
    depth_m: float = 0.015
    speed_m_per_s: float = 0.03
    hold_s: float = 1.0
    approach_m: float = 0.003
    rest_s: float = 0.5


def _sphere(subdivisions: int):
    return build_model(shapes.irregular_sphere(subdivisions, 0.05),
                       material=Material.tissue(gravity_m_s2=(0.0, 0.0, 0.0)))


def _liver():
    if not os.path.exists(LIVER):
        return None
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', UserWarning)
        mesh = load_mesh(LIVER, scale=0.01)
    return build_model(mesh, material=Material.tissue(gravity_m_s2=(0.0, 0.0, 0.0)))


def run_case(model, case: PressCase) -> dict:
    """One press through the co-simulation; the figures of the module docstring.

    Args:
        model: the body (a :class:`~deformable_sim.model.Model`, no gravity).
        case: what to run.

    Returns:
        A JSON-friendly dict: the case, the energies [J], peak force [N], hold
        velocity RMS [m/s], reversals and controller ticks, and the per-tick traces
        ``time_s``, ``force_z_n``, ``energy_j`` (running), ``position_z_m`` (numpy).
    """
    top = model.particle_rest_q[int(np.argmax(model.particle_rest_q[:, 2]))]
    contact_z = float(top[2]) + TOOL_RADIUS_M
    start = np.array([top[0], top[1], contact_z + case.approach_m])
    reference = press_reference(start, (0.0, 0.0, -1.0),
                                depth_m=case.approach_m + case.depth_m,
                                speed_m_per_s=case.speed_m_per_s, hold_s=case.hold_s)
    hand = HandDevice(reference, GRIPS[case.grip])
    if SCHEMES[case.scheme] is None:
        servo, k_sim, options, step_time, lead_s = _profile()
    else:
        servo, k_sim, options, step_time, lead_s = (ServoConfig(**SCHEMES[case.scheme]), None,
                                                    {}, STEP_TIME, 0.0)
    scene = Scene(model, tool_radius_m=TOOL_RADIUS_M, **options)
    config = CosimConfig(servo=servo,
                         reply_delay=DelayConfig(latency_s=case.delay_s, jitter_s=case.jitter_s),
                         step_time=step_time, lead_s=lead_s)
    cosim = TeleopCosim(scene, hand, config, sim_coupling_n_per_m=k_sim)
    ticks = int(round((reference.duration_s + case.rest_s) / PERIOD_S))
    record = cosim.run(ticks)
    force, position = record.force_n, record.position_m
    works = np.einsum('ij,ij->i', force[:-1], np.diff(position, axis=0))
    running = np.concatenate([[0.0], np.cumsum(works)])
    in_s = 0.2 + (case.approach_m + case.depth_m) / case.speed_m_per_s
    settled = (record.time_s >= in_s + 0.5 * case.hold_s) & (record.time_s < in_s + case.hold_s)
    v_hold = record.velocity_m_s[settled]
    limiter = cosim.core.safety.limiter
    return {
        'delay_ms': case.delay_s * 1e3, 'jitter_ms': case.jitter_s * 1e3,
        'scheme': case.scheme, 'grip': case.grip,
        'injected_energy_j': float(running[-1]),
        'observer_injected_energy_j': limiter.injected_energy_j,
        'max_running_energy_j': float(running.max()),
        'peak_force_n': float(np.linalg.norm(force, axis=1).max()),
        'hold_velocity_rms_m_s': float(np.sqrt(np.mean(np.sum(v_hold ** 2, axis=1))))
        if v_hold.size else float('nan'),
        'force_reversals': limiter.reversal_count + limiter.reversal_blocked_ticks,
        'passivity_limited_ticks': limiter.passivity_limited_ticks,
        'energy_limited_ticks': limiter.energy_limited_ticks,
        'replies_reordered': record.replies_reordered,
        'ticks': ticks,
        'time_s': record.time_s, 'force_z_n': force[:, 2], 'energy_j': running,
        'position_z_m': position[:, 2] - contact_z,
    }


_TRACES = ('time_s', 'force_z_n', 'energy_j', 'position_z_m')


def _plan(quick: bool) -> list:
    """(body, [PressCase]) to run."""
    if quick:
        shape = dict(depth_m=0.01, speed_m_per_s=0.05, hold_s=0.4, rest_s=0.2)
        cases = [PressCase(d, j, s, 'loose', **shape)
                 for d, j in ((0.05, 0.02),) for s in ('off', 'tdpa', 'transparent')]
        return [('sphere-162', cases)]
    sphere = [PressCase(d / 1e3, j / 1e3, s, g) for g in GRIPS for d in DELAYS_MS
              for j in JITTERS_MS for s in SCHEMES]
    liver = [PressCase(d / 1e3, j / 1e3, s, g) for g in GRIPS
             for d, j in ((0.0, 0.0), (50.0, 20.0), (100.0, 20.0)) for s in SCHEMES]
    return [('sphere-642', sphere), ('liver', liver)]


def run(out: str, quick: bool) -> BenchmarkOutput:
    """Run the plan; results.json, report.md and the figures in ``out``."""
    bo = BenchmarkOutput('passivity_delay', out, quick=quick)
    plan = _plan(quick)
    progress = bo.progress(sum(len(c) for _, c in plan))
    runs, skipped = [], []
    for body, cases in plan:
        if body == 'liver':
            model = _liver()
            if model is None:
                skipped.append(f'liver: {LIVER} is missing; the liver cases were skipped')
                for case in cases:
                    progress.done('liver (skipped)')
                continue
        else:
            model = _sphere(2 if body == 'sphere-162' else 3)
        for case in cases:
            result = run_case(model, case)
            result['body'] = body
            runs.append(result)
            progress.done(f'{body} {case.grip} {result["delay_ms"]:.0f}+-'
                          f'{result["jitter_ms"]:.0f} ms {case.scheme}',
                          note=f'{result["injected_energy_j"] * 1e3:.3g} mJ')
    bo.results['runs'] = [{k: v for k, v in r.items() if k not in _TRACES} for r in runs]
    bo.results['skipped'] = skipped
    bo.results['servo'] = {'stiffness_n_per_m': 200.0, 'damping_ns_per_m': 0.5,
                           'local_model': True, 'schemes': SCHEMES}
    bo.results['grips'] = {k: dataclasses.asdict(v) for k, v in GRIPS.items()}
    _report(bo, runs, skipped)
    _figures(bo, runs)
    bo.write()
    return bo


def _report(bo, runs, skipped) -> None:
    bo.md('Net energy the device injected into the hand over the press (the passivity '
          "observer's figure, sum F . dx; > 0: the device gave the hand more than it "
          'took), its largest running value, peak force, stylus velocity RMS over the '
          'settled hold, force reversals, ticks the passivity controller shortened the '
          'force. Replies delayed by the latency plus U(0, jitter). Schemes: `off` = no '
          'controller, window bound 1 W (its widest); `window` = the 0.05 W window alone; '
          '`tdpa` = the default (controller + window); `transparent` = the transparent '
          'profile (config/transparent_*.yaml: no coupling damper, the simulator solving '
          'with its own 1e5 N/m and answering with the body reaction, point contacts, '
          'pose-stamped steps, each answering the point 4 ms ahead of its pose, a 3 ms '
          'blend to each reply; the controller and window on).\n')
    rows = [[r['body'], r['grip'], r['delay_ms'], r['jitter_ms'], r['scheme'],
             r['injected_energy_j'] * 1e3, r['max_running_energy_j'] * 1e3, r['peak_force_n'],
             r['hold_velocity_rms_m_s'] * 1e3, r['force_reversals'],
             r['passivity_limited_ticks']] for r in runs]
    bo.md(md_table(['body', 'grip', 'delay [ms]', 'jitter [ms]', 'scheme', 'injected [mJ]',
                    'max running [mJ]', 'peak |F| [N]', 'hold v RMS [mm/s]', 'reversals',
                    'controller ticks'], rows))
    for line in skipped:
        bo.md(f'\n{line}.\n')


def _figures(bo, runs) -> None:
    if not runs:
        return
    bodies = list(dict.fromkeys(r['body'] for r in runs))
    grips = list(dict.fromkeys(r['grip'] for r in runs))
    fig, axes = subplots(len(bodies), len(grips), figsize=(5.2 * len(grips),
                                                            3.8 * len(bodies)))
    for (i, body), (j, grip) in ((b, g) for b in enumerate(bodies) for g in enumerate(grips)):
        ax = axes[i, j]
        k = 0
        for scheme in SCHEMES:
            for jitter in JITTERS_MS:
                sel = [r for r in runs if (r['body'], r['grip'], r['scheme'], r['jitter_ms'])
                       == (body, grip, scheme, jitter)]
                if not sel:
                    continue
                ax.plot([r['delay_ms'] for r in sel],
                        [r['injected_energy_j'] * 1e3 for r in sel],
                        label=f'{scheme}, jitter {jitter:.0f} ms',
                        **series_style(k, points=len(sel)))
                k += 1
        ax.axhline(0.0, color='k', lw=0.6)
        ax.set_yscale('symlog', linthresh=0.1)
        finish_axes(ax, f'{body}, {grip} grip: net energy injected', 'reply delay [ms]',
                    'injected energy [mJ] (symlog)', fontsize=7)
    bo.figure(fig, 'energy_vs_delay.png')

    focus = [r for r in runs if r['delay_ms'] == 50.0 and r['jitter_ms'] == 20.0]
    if not focus:
        return
    body, grip = focus[0]['body'], 'loose' if any(r['grip'] == 'loose' for r in focus) \
        else focus[0]['grip']
    focus = [r for r in focus if (r['body'], r['grip']) == (body, grip)]
    fig, axes = subplots(3, 1, figsize=(8, 7.5), sharex=True)
    a1, a2, a3 = axes[:, 0]
    for k, r in enumerate(focus):
        style = series_style(k, points=len(r['time_s']))
        a1.plot(r['time_s'], r['position_z_m'] * 1e3, label=r['scheme'], **style)
        a2.plot(r['time_s'], r['force_z_n'], label=r['scheme'], **style)
        a3.plot(r['time_s'], r['energy_j'] * 1e3, label=r['scheme'], **style)
    finish_axes(a1, f'{body}, {grip} grip, replies 50 ms + U(0, 20 ms): stylus height over '
                'first contact', '', 'height [mm]')
    finish_axes(a2, 'rendered force along z', '', 'F_z [N]')
    finish_axes(a3, 'net energy injected into the hand (running)', 'time [s]', 'energy [mJ]')
    bo.figure(fig, 'press_50ms_20ms.png')


def main(argv=None) -> int:
    args = parse_args('passivity_delay', argv, __doc__.splitlines()[0])
    bo = run(args.out, args.quick)
    print(f'passivity_delay: report in {os.path.join(bo.out, "report.md")}')
    return 0
