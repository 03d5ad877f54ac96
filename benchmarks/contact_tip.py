"""``contact_tip``: pressing the god-object proxy onto sharp tips and thin parts.

Each case presses the 5 mm tool (the simulator node's defaults: r = 5 mm,
contact penalty 2000 N/m, coupling 200 N/m, implicit Euler with CG tolerance
1e-3 at 300 Hz, tissue material with gravity, scheme C) onto a tip along the
tip's rest vertex normal n: from 5 mm clear of the surface, at 2 cm/s, to 5 mm
past first touch, then held for 1 s. Reported: peak |F|, the largest change of
F between two steps, the angle between F and n (largest while |F| > 0.05 N,
and at the end), steps without contact after the first touch (the proxy slid
off or lost the surface), and the monitor's recoveries.

Cases: the cow's snout tip (test/data/meshes/cow.obj, 5 cm and 10 cm long,
``Material.tissue()`` as the node gives any mesh: 200 g; at 5 cm the tool is as
wide as the snout), and the apex of a generated cone (half-angle 18 degrees,
3 cm tall, 1000 kg/m^3: 3 g), pressed on its axis and 1 mm off it.
"""
from __future__ import annotations

import os
import warnings

import numpy as np

from deformable_sim import Material, build_model, load_mesh, mesh_volume, validate_surface
from deformable_sim.scene import Scene

from .common import BenchmarkOutput, md_table, parse_args, plt

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
COW = os.path.join(REPO, 'test', 'data', 'meshes', 'cow.obj')
DT_S = 1.0 / 300.0
SPEED_M_S = 0.02
DEPTH_M = 0.005
CLEAR_M = 0.005
TISSUE_DENSITY_KG_M3 = 1000.0


def cone_mesh(height_m: float = 0.03, radius_m: float = 0.01, rings: int = 12,
              segments: int = 32):
    """A closed cone, apex at (0, 0, height) on +z, base disc at z = 0 [m]."""
    verts = [(0.0, 0.0, height_m)]
    angles = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    for k in range(1, rings + 1):
        s = (k / rings) ** 1.5                        # denser towards the apex
        verts += [(s * radius_m * np.cos(a), s * radius_m * np.sin(a), height_m * (1 - s))
                  for a in angles]
    base_rings = 4
    for k in range(base_rings - 1, 0, -1):
        s = k / base_rings
        verts += [(s * radius_m * np.cos(a), s * radius_m * np.sin(a), 0.0) for a in angles]
    verts.append((0.0, 0.0, 0.0))
    faces = []

    def ring(k):                                      # ring k's first vertex index
        return 1 + (k - 1) * segments
    for j in range(segments):
        faces.append((0, ring(1) + j, ring(1) + (j + 1) % segments))
    total_rings = rings + base_rings - 1
    for k in range(1, total_rings):
        a0, b0 = ring(k), ring(k + 1)
        for j in range(segments):
            j1 = (j + 1) % segments
            faces.append((a0 + j, b0 + j, b0 + j1))
            faces.append((a0 + j, b0 + j1, a0 + j1))
    centre = len(verts) - 1
    last = ring(total_rings)
    for j in range(segments):
        faces.append((last + j, centre, last + (j + 1) % segments))
    return validate_surface(np.array(verts), np.array(faces), name='cone')


def vertex_normal(model, node: int) -> np.ndarray:
    """Area-weighted rest normal at ``node``, (3,)."""
    v, f = model.particle_rest_q, model.tri_indices
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n = fn[np.any(f == node, axis=1)].sum(axis=0)
    return n / np.linalg.norm(n)


def tip_model(case: str, scheme: str = 'C'):
    """(model, tip node, lateral offset of the press [m] (3,)) of a case."""
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', UserWarning)        # the cow: local centres
        if case.startswith('cow'):
            scale = 0.005 if case == 'cow-5cm' else 0.01
            model = build_model(load_mesh(COW, scale=scale), scheme=scheme,
                                material=Material.tissue())
            return model, int(np.argmax(model.particle_rest_q[:, 0])), np.zeros(3)
        mesh = cone_mesh()
        mass = TISSUE_DENSITY_KG_M3 * mesh_volume(mesh.vertices, mesh.faces)
        model = build_model(mesh, scheme=scheme, material=Material.tissue(mass_kg=mass))
        apex = int(np.argmax(model.particle_rest_q[:, 2]))
        offset = np.array([0.001, 0.0, 0.0]) if case == 'cone-off-axis' else np.zeros(3)
        return model, apex, offset


def press_tip(model, tip: int, offset, *, hold_s: float = 1.0, tool=None) -> dict:
    """Press along the tip's rest normal (see the module docstring); the measures.

    ``tool``: a ToolContact-like object to use instead of the scene's (to compare
    implementations on the same scene).
    """
    scene = Scene(model, integrator='implicit_euler', integrator_options={'cg_tolerance': 1e-3})
    if tool is not None:
        scene.tool = tool
    n = vertex_normal(model, tip)
    r = scene.tool.radius
    touch = model.particle_rest_q[tip] + offset + n * r
    start, end = touch + n * CLEAR_M, touch - n * DEPTH_M
    t_in = (CLEAR_M + DEPTH_M) / SPEED_M_S
    steps = int(round((t_in + hold_s) / DT_S))
    forces = np.zeros((steps, 3))
    touched = lost = 0
    for k in range(steps):
        device = start + min(1.0, k * DT_S / t_in) * (end - start)
        reply = scene.step(device, None, DT_S)
        if reply.force_device is not None:
            forces[k] = reply.force_device
        touched = touched or reply.in_contact
        lost += bool(touched and not reply.in_contact)
    mag = np.linalg.norm(forces, axis=1)
    cosine = forces @ n / np.maximum(mag, 1e-300)
    angle = np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0)))
    loaded = mag > 0.05
    h = scene.sim.health
    return {'peak_force_n': float(mag.max()), 'final_force_n': float(mag[-1]),
            'max_force_jump_n': float(np.abs(np.diff(forces, axis=0)).max()),
            'max_angle_deg': float(angle[loaded].max()) if loaded.any() else 0.0,
            'final_angle_deg': float(angle[-1]), 'lost_contact_steps': int(lost),
            'recoveries': int(h.recoveries), 'steps': steps,
            'force_n': mag.tolist()}


CASES = ('cow-5cm', 'cow-10cm', 'cone', 'cone-off-axis')


def run(out: str, quick: bool, cases=None) -> BenchmarkOutput:
    bo = BenchmarkOutput('contact_tip', out, quick=quick)
    cases = cases or (('cone',) if quick else CASES)
    hold = 0.2 if quick else 1.0
    rows, results = [], {}
    for case in cases:
        model, tip, offset = tip_model(case)
        res = press_tip(model, tip, offset, hold_s=hold)
        results[case] = res
        rows.append([case, model.particle_count, res['peak_force_n'], res['final_force_n'],
                     res['max_force_jump_n'], res['max_angle_deg'], res['final_angle_deg'],
                     res['lost_contact_steps'], res['recoveries']])
    bo.results.update(cases=results, dt_s=DT_S, depth_m=DEPTH_M, hold_s=hold)
    bo.md(__doc__.split('\n\n', 1)[1])
    bo.md(md_table(['case', 'nodes', 'peak |F| [N]', 'final |F| [N]', 'max |dF| per step [N]',
                    'max angle to n [deg]', 'final angle [deg]', 'steps without contact',
                    'recoveries'], rows))
    pyplot = plt()
    fig, ax = pyplot.subplots(figsize=(7, 3.5))
    for case, res in results.items():
        ax.plot(np.arange(res['steps']) * DT_S, res['force_n'], label=case)
    ax.set_xlabel('time [s]')
    ax.set_ylabel('|F| on the tool [N]')
    ax.legend(fontsize=7)
    bo.figure(fig, 'contact_tip.png')
    return bo


def main(argv=None) -> int:
    args = parse_args('contact_tip', argv, __doc__.splitlines()[0])
    bo = run(args.out, args.quick)
    bo.write()
    print('\n'.join(bo.report))
    return 0
