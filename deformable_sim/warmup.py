"""Compile every kernel the simulator can hit before it answers its first pose.

numba compiles a kernel on its first call (or loads it from the on-disk
cache, see :mod:`deformable_sim._numba_cache`). Left to the first call, the
compile lands inside a haptic step: the first contact stalled the simulator
for seconds. :func:`compile_kernels` instead drives the same code paths the
simulator node uses, through the same :class:`~deformable_sim.scene.Scene`, on a
tiny body at start-up: the node's three integrators (and the
recovery retries, which use the same kernels), the stability monitor,
sleeping, the volume-preservation term, gravity, tool contact (approach,
contact, release), force input, floating anchors, per-triangle centres and
run-time refinement. numba specialises on argument types, not on sizes, and
the tiny body has the same array types as any body the node builds, so
nothing compiles later.

The active-region integrators serve only the benchmarks, and the reference
kernels live in ``benchmarks/reference_integrators.py``; neither is compiled here.
"""
from __future__ import annotations

from dataclasses import dataclass
import time
from typing import Iterator

import numpy as np

from . import shapes
from .local_centres import local_centres
from .model import Material, build_model
from .scene import Interaction, Scene
from .simulation import Simulation, _ControlSnapshot

__all__ = ['WarmupReport', 'compile_kernels', 'kernel_dispatchers']

_KERNEL_MODULES = ('kernels', 'implicit_kernels', 'integrators', 'simulation', 'contact', 'volume',
                   'local_centres', 'active_region')


@dataclass
class WarmupReport:
    """What :func:`compile_kernels` did.

    Attributes:
        seconds: wall time of the warm-up [s] (compiling, or loading from the cache).
        kernels: kernels with at least one compiled signature afterwards.
        signatures_added: signatures compiled or loaded by this call.
    """

    seconds: float
    kernels: int
    signatures_added: int


def kernel_dispatchers() -> Iterator[tuple[str, object]]:
    """Every numba kernel of the physics core, as ('module.name', dispatcher) pairs.

    The kernel modules listed here and any other ``deformable_sim`` module
    already imported (so a new kernel module shows up once something uses it).
    """
    import importlib
    import sys
    from numba.core.registry import CPUDispatcher
    for short in _KERNEL_MODULES:
        importlib.import_module(f'{__package__}.{short}')
    loaded = sorted(m for m in list(sys.modules) if m.startswith(f'{__package__}.'))
    for module_name in loaded:
        module = sys.modules[module_name]
        short = module_name[len(__package__) + 1:]
        for name, value in sorted(vars(module).items()):
            if isinstance(value, CPUDispatcher) and value.__module__ == module.__name__:
                yield f'{short}.{name}', value


def _signature_count() -> int:
    return sum(len(d.signatures) for _, d in kernel_dispatchers())


_OPTIONS = {'compiled_implicit_euler': {'newton_iterations': 2, 'cg_tolerance': 1e-3},
            'compiled_bdf2': {'newton_iterations': 2, 'cg_tolerance': 1e-3},
            'implicit_euler': {'newton_iterations': 1, 'cg_tolerance': 1e-3},
            'semi_implicit_euler': {}}
"""The node's integrators with the options its defaults give them."""

IMPLICIT_KINDS = ('compiled_implicit_euler', 'compiled_bdf2', 'implicit_euler')
"""The node's implicit integrators (floating anchors and refinement are warmed on each)."""


def _press(scene: Scene, dt: float, top: float, steps: int) -> float:
    """Move the tool from above the apex to inside and back out, then release it.

    Returns:
        The peak reaction force [N].
    """
    peak = 0.0
    path = np.concatenate([np.linspace(top + 0.01, top - 0.01, steps),
                           np.linspace(top - 0.01, top + 0.01, steps // 2)])
    for z in path:
        reply = scene.step(np.array([0.0, 0.0, z]), None, dt)
        if reply.answered:
            peak = max(peak, float(np.linalg.norm(reply.force_device)))
    scene.step(None, None, dt)      # released, as on a pose timeout
    return peak


def _push(scene: Scene, dt: float, top: float) -> None:
    """Force input: the user's force on the node nearest the device point, then none."""
    for _ in range(3):
        scene.step(np.array([0.0, 0.0, top]), np.array([0.0, 0.0, -0.2]), dt)
    scene.step(None, None, dt)


def _compare_controls(sim: Simulation, node: int) -> None:
    """The sleeping body's input comparison for each kind of input (forces, contact springs)."""
    control = sim.model.control()
    control.set_force(node, (0.0, 0.0, -0.2))
    control.set_attachments([node], sim.state.particle_q[node:node + 1], 100.0)
    snapshot = _ControlSnapshot(sim.model.particle_count)
    for active in (control.active, None):   # listed rows, and "scan all rows"
        control.active = active
        snapshot.take(control)
        snapshot.same(control)


def compile_kernels() -> WarmupReport:
    """Run every simulator code path once on a tiny body so its kernels are compiled.

    Takes well under a second when the kernels are in numba's cache; a cold
    cache compiles them (tens of seconds).

    Returns:
        A :class:`WarmupReport`.
    """
    t0 = time.perf_counter()
    before = _signature_count()
    radius, dt = 0.05, 1.0 / 300.0
    mesh = shapes.irregular_sphere(1, radius)
    local_centres(mesh.vertices, mesh.faces)  # non-star-shaped meshes (cow, organs) at build
    # Plain; with volume preservation; with gravity and a fixed node (phantoms have a base).
    for bulk, gravity, fixed in ((0.0, 0.0, None), (2e4, 0.0, None), (0.0, -9.81, [0])):
        material = Material(mass_kg=0.2, surface_modulus_pa=500.0, inner_modulus_pa=3000.0,
                            mass_damping_per_s=6.0, stiffness_damping_s=0.001,
                            gravity_m_s2=(0.0, 0.0, gravity), bulk_modulus_pa=bulk)
        model = build_model(mesh, scheme='C', material=material, centre=np.zeros(3),
                            fixed_nodes=fixed)
        top = float(model.particle_rest_q[:, 2].max())
        for kind, options in _OPTIONS.items():
            scene = Scene(model, integrator=kind, integrator_options=options)
            _press(scene, dt, top, 12)
            _push(Scene(model, integrator=kind, integrator_options=options,
                        interaction=Interaction.FORCE), dt, top)
            scene.sim.volume_variation_pct()
            scene.reset()
            for _ in range(25):   # at rest with unchanged input: falls asleep, stays asleep
                scene.step(None, None, dt)
            _compare_controls(scene.sim, int(np.argmax(scene.sim.state.particle_q[:, 2])))
        if fixed is None:   # floating anchors need a free body
            for kind in IMPLICIT_KINDS:
                Scene(model, integrator=kind, integrator_options=_OPTIONS[kind],
                      floating=True).step(None, None, dt)
    # A large mesh's renumbered step (node_order 'auto' renumbers from RCM_MIN_NODES).
    _press(Scene(model, integrator='compiled_implicit_euler',
                 integrator_options={**_OPTIONS['compiled_implicit_euler'], 'node_order': 'rcm'}),
           dt, top, 6)
    # Run-time refinement (the node's ~/refine): rebuild, carry the state, step on.
    for kind in IMPLICIT_KINDS:
        scene = Scene(model, integrator=kind, integrator_options=_OPTIONS[kind])
        scene.step(None, None, dt)
        scene.refine(0.02, centre=(0.0, 0.0, top))
        _press(scene, dt, top, 6)
    kernels = sum(1 for _, d in kernel_dispatchers() if d.signatures)
    return WarmupReport(seconds=time.perf_counter() - t0, kernels=kernels,
                        signatures_added=_signature_count() - before)
