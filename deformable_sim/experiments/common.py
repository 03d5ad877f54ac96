"""Helpers shared by the experiments: load directions and figure output."""
from __future__ import annotations

import json
import os

import numpy as np

__all__ = ['inward_normal', 'finish_axes', 'save_figure', 'write_outputs']


def inward_normal(mesh, node: int) -> np.ndarray:
    """Unit inward normal at ``node``: minus the sum of its faces' area vectors, (3,)."""
    v, f = mesh.vertices, mesh.faces
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    normal = n[np.any(f == node, axis=1)].sum(axis=0)
    return -normal / np.linalg.norm(normal)


def finish_axes(ax, title: str, xlabel: str, ylabel: str, **legend) -> None:
    """Title, axis labels, a light grid and the legend (``legend``: its keyword options)."""
    ax.set_title(title)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend(**legend)


def save_figure(fig, out: str, filename: str) -> str:
    """Lay out, write ``out/filename`` at 110 dpi, close; returns the file name."""
    import matplotlib.pyplot as plt
    fig.tight_layout()
    fig.savefig(os.path.join(out, filename), dpi=110)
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
