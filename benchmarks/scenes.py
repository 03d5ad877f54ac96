"""Seeded scenes shared by the benchmarks: bodies, materials, presses."""
from __future__ import annotations

import numpy as np

from deformable_sim import Material, build_model, shapes

__all__ = ['icosphere_model', 'press_node', 'MATERIALS', 'sphere_level']

MATERIALS = {'paper': Material.paper, 'tissue': Material.tissue}


def sphere_level(node_count: int) -> int:
    """Icosphere subdivision level with exactly ``node_count`` nodes."""
    return shapes.subdivisions_for(node_count)


def icosphere_model(node_count: int, *, material: str = 'tissue', gravity: bool = True,
                    radius_m: float = 0.05, irregular: bool = False):
    """A Model of a (regular or irregular) icosphere of ``node_count`` nodes, scheme C."""
    level = sphere_level(node_count)
    mesh = shapes.irregular_sphere(level, radius_m) if irregular \
        else shapes.icosphere(level, radius_m)
    mat = MATERIALS[material]().with_gravity(gravity)
    return build_model(mesh, material=mat, centre=(0.0, 0.0, 0.0))


def press_node(model) -> int:
    """The node at the top of the body (largest z): where presses are applied."""
    return int(np.argmax(model.particle_rest_q[:, 2]))
