"""Shared helpers: machine info, timing, result/report writing, argument parsing.

Progress and plot styles come from :mod:`deformable_haptics_common` (re-exported
here): ``bo.progress(total)`` writes a line per case with elapsed time and ETA to
stderr; ``series_style(k, points=n)`` gives series k its own colour, marker, line
style and width; ``subplots(...)`` makes a constrained-layout figure;
``finish_axes(ax, title, xlabel, ylabel)`` wraps the title to the axes.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from typing import Callable, Sequence

import numpy as np

from deformable_haptics_common.plot_style import finish_axes, series_style, subplots
from deformable_haptics_common.progress import Progress

__all__ = ['machine_info', 'time_call', 'BenchmarkOutput', 'parse_args', 'md_table',
           'finite_or_none', 'Progress', 'series_style', 'subplots', 'finish_axes']


def machine_info() -> dict:
    """CPU, load and library versions of the machine running the benchmark."""
    import numba
    import scipy
    cpu = platform.processor() or ''
    try:
        with open('/proc/cpuinfo') as fh:
            for line in fh:
                if line.startswith('model name'):
                    cpu = line.split(':', 1)[1].strip()
                    break
    except OSError:
        pass
    try:
        load = list(os.getloadavg())
    except OSError:
        load = None
    return {
        'cpu_model': cpu,
        'cpu_count': os.cpu_count(),
        'load_average_at_start': load,
        'platform': platform.platform(),
        'python': sys.version.split()[0],
        'numpy': np.__version__,
        'numba': numba.__version__,
        'scipy': scipy.__version__,
        'numba_threads': numba.config.NUMBA_NUM_THREADS,
        'time_utc': time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime()),
    }


def time_call(fn: Callable[[], object], *, repeats: int = 7, warmup: int = 1,
              setup: Callable[[], object] | None = None) -> dict:
    """Wall time [s] of ``fn()``: median and min of ``repeats`` runs after ``warmup`` runs.

    ``setup`` (untimed) runs before every call, e.g. to reset a state.
    """
    for _ in range(warmup):
        if setup is not None:
            setup()
        fn()
    samples = []
    for _ in range(repeats):
        if setup is not None:
            setup()
        t0 = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - t0)
    return {'median_s': float(np.median(samples)), 'min_s': float(np.min(samples)),
            'repeats': repeats}


def finite_or_none(x):
    """JSON-safe float: None for NaN/inf."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def md_table(header: Sequence[str], rows: Sequence[Sequence]) -> str:
    """A markdown table; floats printed with 4 significant digits."""
    def cell(v):
        if isinstance(v, float):
            if not math.isfinite(v):
                return str(v)
            return f'{v:.4g}'
        return '' if v is None else str(v)
    lines = ['| ' + ' | '.join(header) + ' |', '|' + '---|' * len(header)]
    lines += ['| ' + ' | '.join(cell(v) for v in row) + ' |' for row in rows]
    return '\n'.join(lines) + '\n'


class BenchmarkOutput:
    """Collects results, report text and figures, and writes them to ``out``."""

    def __init__(self, name: str, out: str, *, quick: bool):
        self.name = name
        self.out = out
        self.quick = quick
        os.makedirs(out, exist_ok=True)
        self.results: dict = {'benchmark': name, 'quick': quick, 'machine': machine_info()}
        self.report: list[str] = []
        self.figures: list[str] = []
        self._t0 = time.perf_counter()

    def md(self, text: str) -> None:
        self.report.append(text)

    def progress(self, total: float, *, cases: int | None = None) -> Progress:
        """A :class:`Progress` labelled with this benchmark's name (lines to stderr)."""
        label = f'{self.name} quick' if self.quick else self.name
        return Progress(label, total, cases=cases)

    def figure(self, fig, filename: str) -> None:
        path = os.path.join(self.out, filename)
        fig.savefig(path, dpi=110, bbox_inches='tight')
        import matplotlib.pyplot as plt
        plt.close(fig)
        self.figures.append(filename)

    def write(self) -> str:
        self.results['wall_time_s'] = time.perf_counter() - self._t0
        self.results['figures'] = self.figures
        with open(os.path.join(self.out, 'results.json'), 'w') as fh:
            json.dump(self.results, fh, indent=1, allow_nan=False, default=_json_default)
        m = self.results['machine']
        head = (f'# Benchmark `{self.name}`{" (quick)" if self.quick else ""}\n\n'
                f'Machine: {m["cpu_model"]}, {m["cpu_count"]} CPUs, load at start '
                f'{m["load_average_at_start"]}; numpy {m["numpy"]}, numba {m["numba"]}, '
                f'scipy {m["scipy"]}; {m["time_utc"]}.\n\n')
        body = '\n'.join(self.report)
        figs = ''.join(f'\n![{f}]({f})\n' for f in self.figures)
        with open(os.path.join(self.out, 'report.md'), 'w') as fh:
            fh.write(head + body + figs)
        return self.out


def _json_default(o):
    if isinstance(o, (np.floating,)):
        return finite_or_none(o)
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.bool_):
        return bool(o)
    raise TypeError(f'not JSON serialisable: {type(o).__name__}')


def parse_args(name: str, argv: Sequence[str] | None, description: str) -> argparse.Namespace:
    """--out DIR (required) and --quick."""
    p = argparse.ArgumentParser(prog=f'python -m benchmarks {name}', description=description)
    p.add_argument('--out', required=True, help='output directory (created)')
    p.add_argument('--quick', action='store_true', help='CI-sized run (a few seconds)')
    return p.parse_args(argv)


def plt():
    """matplotlib.pyplot on the Agg backend."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as pyplot
    return pyplot
