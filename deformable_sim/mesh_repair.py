"""Closing open surfaces: holes, non-manifold edges and parts, with MeshFix.

Used by :func:`deformable_sim.mesh.load_mesh` at ``Repair.CLOSE`` once the
shape-preserving repairs (welding, degenerate and duplicate faces) are done.

Why MeshFix (``pymeshfix``, Attene 2010, "A lightweight approach to repairing
digitized polygon meshes"): it is the one maintained library on PyPI that
fills holes and cuts non-manifold edges of a triangle soup, with numpy as its
only dependency. Measured on the smooth liver with five holes punched in it
(56 boundary edges): ``PyTMesh.fill_small_boundaries`` closed all five in
0.09 s and left every original vertex exactly where it was (the fill adds
vertices only inside the holes; volume 0.07 % below the intact liver); one
edge shared by four faces was cut and the stray fin dropped, restoring the
icosphere's volume to 1e-15. The alternatives: ``manifold3d`` refuses an
open mesh (``Error.NotManifold``, 0 triangles) because it is a boolean library
for solids that are already closed; trimesh's ``repair.fill_holes`` needs
networkx and fills only holes of three or four edges. MeshFix's all-in-one
``clean_from_arrays`` is not used: it also removes self-intersections and
moved 2,161 of the liver's 2,183 vertices (up to 0.36 mm), which is not
what a simulator loading a scan wants, so only the targeted calls are made.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .mesh import MeshError, Parts

__all__ = ['CloseResult', 'close_surface']


@dataclass
class CloseResult:
    """The closed surface and what MeshFix did.

    Attributes:
        vertices: positions [m], shape (N, 3); original vertices keep their exact
            coordinates, new ones lie inside the filled holes.
        faces: triangles, shape (F, 3) int64.
        parts_removed: parts dropped (``Parts.LARGEST``), including fins cut off at
            non-manifold edges.
        parts_joined: whether MeshFix joined the nearest open parts (``Parts.MERGE``).
        holes_filled: boundary loops MeshFix filled.
    """

    vertices: np.ndarray
    faces: np.ndarray
    parts_removed: int
    parts_joined: bool
    holes_filled: int


def close_surface(vertices: np.ndarray, faces: np.ndarray, *, parts: Parts,
                  name: str = 'mesh') -> CloseResult:
    """Cut non-manifold edges, keep or join parts, and fill every hole.

    Args:
        vertices: positions [m], shape (N, 3), finite, welded.
        faces: triangles, shape (F, 3), no degenerate or duplicate faces.
        parts: ``Parts.LARGEST`` keeps the part with most triangles;
            ``Parts.MERGE`` first lets MeshFix join the nearest open parts
            (their boundaries are bridged); ``Parts.REJECT`` keeps all parts
            (the caller reports several parts as a defect).
        name: for messages.

    Returns:
        A :class:`CloseResult`.

    Raises:
        MeshError: pymeshfix is not installed, or it left nothing.
    """
    try:
        import pymeshfix
    except ImportError as exc:
        raise MeshError(f'{name}: closing holes needs pymeshfix ("pip install pymeshfix", a '
                        'dependency of deformable_haptics); or load with repair=Repair.BASIC '
                        'and close the mesh in an editor.') from exc
    tm = pymeshfix.PyTMesh()
    tm.set_quiet(True)
    # Loading builds MeshFix's half-edge structure, which cuts every non-manifold edge
    # (the faces beyond two become a separate part with a boundary there).
    tm.load_array(np.ascontiguousarray(vertices, dtype=np.float64),
                  np.ascontiguousarray(faces, dtype=np.int32))
    removed, joined = 0, False
    if parts is Parts.MERGE:
        tm.join_closest_components()
        joined = True
    elif parts is Parts.LARGEST:
        removed = int(tm.remove_smallest_components())
    filled = int(tm.fill_small_boundaries(nbe=0, refine=True))
    v, f = tm.return_arrays()
    if f.shape[0] == 0:
        raise MeshError(f'{name}: MeshFix left no triangles; the mesh is not a surface it can '
                        'close. Remesh it (e.g. in MeshLab) before loading.')
    return CloseResult(np.asarray(v, dtype=np.float64), np.asarray(f, dtype=np.int64),
                       removed, joined, filled)
