"""Helpers shared by the experiments: load directions, figure output and progress.

Figures use :mod:`deformable_haptics_common.plot_style` (a distinct colour, marker
and line style per series, constrained layout, wrapped titles); long runs write
a progress line per case to stderr (:class:`deformable_haptics_common.progress.Progress`).
"""
from __future__ import annotations

import json
import os

import numpy as np

from deformable_haptics_common.plot_style import finish_axes, series_style, subplots
from deformable_haptics_common.progress import Progress

__all__ = ['inward_normal', 'finish_axes', 'series_style', 'subplots', 'Progress',
           'save_figure', 'write_outputs']


def inward_normal(mesh, node: int) -> np.ndarray:
    """Unit inward normal at ``node``: minus the sum of its faces' area vectors, (3,)."""
    v, f = mesh.vertices, mesh.faces
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    normal = n[np.any(f == node, axis=1)].sum(axis=0)
    return -normal / np.linalg.norm(normal)


def save_figure(fig, out: str, filename: str) -> str:
    """Write ``out/filename`` at 110 dpi (nothing cut off at the edges), close; returns the name.

    The figure should come from :func:`subplots` (constrained layout); others are
    laid out with ``tight_layout`` first.
    """
    import matplotlib.pyplot as plt
    if fig.get_layout_engine() is None:
        fig.tight_layout()
    fig.savefig(os.path.join(out, filename), dpi=110, bbox_inches='tight')
    plt.close(fig)
    return filename


def write_outputs(out: str, doc: dict, report: str) -> None:
    """Write ``out/results.json`` and ``out/report.md``; print the report and what was written."""
    with open(os.path.join(out, 'results.json'), 'w') as fh:
        json.dump(doc, fh, indent=1)
    with open(os.path.join(out, 'report.md'), 'w') as fh:
        fh.write(report)
    print(report)
    print(f'wrote {out}/results.json, report.md, {", ".join(doc["plots"])} '
          f'in {doc["wall_time_s"]:.1f} s')
