"""deformable_sim: irregular surface mass-spring soft bodies (Arnab and Raja 2007) and beyond.

Its one job: simulate a soft body given as a closed surface mesh, and the tool that
touches it, with no ROS and no device in sight. From the file up: the mesh input
gate (``mesh``), the model and its property estimation (``model``), compiled force
and solve kernels with their integrators, ``Simulation`` (recovery, sleep), contact,
refinement, and ``scene.Scene``, which owns all of them behind one ``step``.
Typical use::

    from deformable_sim import shapes, build_model, Material, Scheme, ImplicitEuler
    mesh = shapes.irregular_sphere(3, 0.05)
    model = build_model(mesh, scheme=Scheme.C, material=Material.paper())
    state0, state1 = model.state(), model.state()
    integrator = ImplicitEuler(model)          # an integrator is bound to its model
    integrator.step(state0, state1, 0.01)
"""
from . import _numba_cache  # noqa: F401  (before any kernel module imports numba)
from .mesh import MeshError, SurfaceMesh, load_mesh, validate_surface
from .model import CentreMode, Control, Material, Model, Scheme, State, build_model, \
    estimate_properties
from .integrators import ImplicitEuler, IntegratorKind, SemiImplicitEuler, make_integrator
from .bdf2 import CompiledBDF2
from .volume import mesh_volume

__all__ = [
    'MeshError', 'SurfaceMesh', 'load_mesh', 'validate_surface', 'CentreMode', 'Control',
    'Material', 'Model', 'Scheme', 'State', 'build_model', 'estimate_properties',
    'ImplicitEuler', 'IntegratorKind', 'SemiImplicitEuler', 'make_integrator', 'mesh_volume',
    'CompiledBDF2',
]
