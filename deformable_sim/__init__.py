"""deformable_sim: irregular surface mass-spring soft bodies (Arnab and Raja 2007) and beyond.

The physics core never imports ROS. Typical use::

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
from .volume import mesh_volume

__all__ = [
    'MeshError', 'SurfaceMesh', 'load_mesh', 'validate_surface', 'CentreMode', 'Control',
    'Material', 'Model', 'Scheme', 'State', 'build_model', 'estimate_properties',
    'ImplicitEuler', 'IntegratorKind', 'SemiImplicitEuler', 'make_integrator', 'mesh_volume',
]
