"""The body a scene simulates: a mesh file or a generated shape, built into a Model.

:class:`BodySpec` says which body (a file and its scale, or one of the generated
:class:`Shape` s with its size and subdivision level, and the property-estimation
scheme); :func:`build_body` builds its :class:`~deformable_sim.model.Model`.
"""
from __future__ import annotations

from dataclasses import dataclass
import enum

import numpy as np

from deformable_haptics_common.validation import check_choice, check_int, check_real

from . import shapes
from .mesh import Parts, Repair, load_mesh
from .model import Material, Model, Scheme, build_model

__all__ = ['Shape', 'BodySpec', 'build_body']


class Shape(enum.Enum):
    """The generated bodies (used when no mesh file is given)."""

    IRREGULAR_SPHERE = 'irregular_sphere'
    IRREGULAR_ELLIPSOID = 'irregular_ellipsoid'
    BREAST_PHANTOM = 'breast_phantom'
    ICOSPHERE = 'icosphere'


@dataclass(frozen=True)
class BodySpec:
    """Which body to build: a mesh file, or a generated shape.

    Attributes:
        mesh_path: OBJ/STL/PLY/OFF file; empty: the generated ``shape``.
        mesh_scale: file units to metres.
        shape: generated shape when ``mesh_path`` is empty.
        subdivisions: icosphere level of the generated shape (3: 642 nodes).
        size_m: generated shape radius (phantom: base radius) [m].
        scheme: property-estimation scheme.
        mesh_repair: how much loading may repair the file (:class:`~deformable_sim.mesh.Repair`).
        mesh_parts: what ``Repair.CLOSE`` does with several parts
            (:class:`~deformable_sim.mesh.Parts`).
    """

    mesh_path: str = ''
    mesh_scale: float = 1.0
    shape: Shape = Shape.IRREGULAR_SPHERE
    subdivisions: int = 3
    size_m: float = 0.05
    scheme: Scheme = Scheme.C
    mesh_repair: Repair = Repair.BASIC
    mesh_parts: Parts = Parts.LARGEST


def build_body(spec: BodySpec, material: Material) -> Model:
    """The Model of ``spec`` with ``material``.

    Generated shapes are built about the origin (centre (0, 0, 0)); the breast
    phantom has its base nodes fixed. A mesh file is loaded and validated by
    :func:`deformable_sim.mesh.load_mesh` (raises MeshError saying what is wrong).
    """
    shape = check_choice('shape', spec.shape, Shape)
    size = check_real('size_m', spec.size_m, lo=0.0, lo_open=True)
    level = check_int('subdivisions', spec.subdivisions, lo=0)
    fixed, centre = None, np.zeros(3)
    if spec.mesh_path:
        mesh, centre = load_mesh(spec.mesh_path, scale=spec.mesh_scale,
                                 repair=spec.mesh_repair, parts=spec.mesh_parts), None
    elif shape is Shape.BREAST_PHANTOM:
        phantom = shapes.breast_phantom(level, size, 0.8 * size)
        mesh, fixed, centre = phantom.mesh, phantom.fixed, None
    elif shape is Shape.IRREGULAR_ELLIPSOID:
        mesh = shapes.irregular_ellipsoid(level, (size, 0.75 * size, 0.6 * size))
    elif shape is Shape.ICOSPHERE:
        mesh = shapes.icosphere(level, size)
    else:
        mesh = shapes.irregular_sphere(level, size)
    return build_model(mesh, scheme=spec.scheme, material=material, centre=centre,
                       fixed_nodes=fixed)
