"""Fill numba's on-disk kernel cache for the suite: ``python test/kernel_prewarm.py``.

The suite's conftest starts this in a background process at the start of a full run
(see ``conftest.py``), so that on a cold cache (a clean clone, a fresh CI machine) the
kernels compile on the other core while the tests that use no kernel run. It compiles
what :func:`deformable_sim.warmup.compile_kernels` compiles (every simulator path)
and the kernels only the benchmarks and tests use: the active-region integrators and
the prefactored implicit Euler (fixed nodes, volume term, attachments), and the
contact query's closest-point kernel test_contact calls alone. numba
specialises on types, not sizes: tiny bodies give the signatures the tests use. On a
warm cache it loads them and ends in seconds. The step benchmark's reference
integrators (``benchmarks/reference_integrators.py``) are compiled here too.

Each part is independent: one that fails (an API changed) is reported on stderr and
the others still run; the tests then compile what is missing themselves. The exit
code is 0 either way (the cache is an optimisation, never a result).
"""
from __future__ import annotations

import os
import sys
import time
import traceback

if __name__ == '__main__':
    # Run as a script, test/ comes first on sys.path, and test/deformable_sim (the tests'
    # folder) would shadow the package: the repository root instead.
    sys.path[0] = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _warmup():
    from deformable_sim import warmup
    return warmup.compile_kernels()


def _small_sphere(material):
    """A 42-node icosphere of ``material`` and its top node (the signatures, not the size,
    are what numba compiles).
    """
    import numpy as np
    from deformable_sim import build_model, shapes
    model = build_model(shapes.icosphere(1, 0.05), material=material, centre=(0.0, 0.0, 0.0))
    return model, int(np.argmax(model.particle_rest_q[:, 2]))


def _active_region():
    from deformable_sim import Material
    from deformable_sim.active_region import (ActiveRegionImplicitEuler,
                                              ActiveRegionSemiImplicitEuler)
    model, node = _small_sphere(Material.tissue().with_gravity(False))
    for integ in (ActiveRegionImplicitEuler(model), ActiveRegionSemiImplicitEuler(model)):
        ctl = model.control()
        ctl.set_force(node, (0.0, 0.0, -0.05))
        s0, s1 = model.state(), model.state()
        integ.reset_region()
        for _ in range(3):
            integ.step(s0, s1, 1e-3, ctl)
            s0, s1 = s1, s0


def _prefactored():
    import numpy as np
    from deformable_sim import Material, build_model, shapes
    from deformable_sim.prefactored import PrefactoredImplicitEuler
    phantom = shapes.breast_phantom(1)
    for bulk in (0.0, 2e4):
        model = build_model(phantom.mesh, fixed_nodes=phantom.fixed,
                            material=Material.tissue(bulk_modulus_pa=bulk))
        ctl = model.control()
        ctl.set_force(phantom.apex, (0.0, 0.0, -0.2))
        ctl.set_attachments([phantom.apex], model.particle_rest_q[phantom.apex:phantom.apex + 1]
                            - np.array([0.0, 0.0, 0.001]), 50.0)
        for control in (ctl, None):
            integ = PrefactoredImplicitEuler(model, 1e-3, newton_iterations=2)
            s0, s1 = model.state(), model.state()
            for _ in range(2):
                integ.step(s0, s1, 1e-3, control)
                s0, s1 = s1, s0


def _reference():
    from benchmarks.reference_integrators import (ReferenceImplicitEuler,
                                                  ReferenceSemiImplicitEuler)
    from deformable_sim import Material
    model, node = _small_sphere(Material.tissue())
    for integ in (ReferenceSemiImplicitEuler(model), ReferenceImplicitEuler(model)):
        ctl = model.control()
        ctl.set_force(node, (0.0, 0.0, -0.05))
        s0, s1 = model.state(), model.state()
        for control in (ctl, None):
            integ.step(s0, s1, 1e-4, control)
            s0, s1 = s1, s0


def _closest_point():
    import numpy as np
    from deformable_sim import contact
    contact._closest_point(np.ones(3), np.zeros(3), np.eye(3)[0], np.eye(3)[1], np.zeros(3))


PARTS = (('simulator paths (warmup.compile_kernels)', _warmup),
         ('active-region integrators', _active_region),
         ('prefactored implicit Euler', _prefactored),
         ('closest point on a triangle (test_contact)', _closest_point),
         ('reference integrators (benchmarks step)', _reference))


def main() -> int:
    t0 = time.perf_counter()
    for label, part in PARTS:
        t = time.perf_counter()
        try:
            part()
        except Exception:  # noqa: BLE001 - an optimisation only: report, go on
            print(f'kernel_prewarm: {label} failed:\n{traceback.format_exc()}', file=sys.stderr)
        else:
            print(f'kernel_prewarm: {label}: {time.perf_counter() - t:.1f} s', flush=True)
    print(f'kernel_prewarm: done in {time.perf_counter() - t0:.1f} s', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
