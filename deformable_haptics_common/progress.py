"""Progress lines for long runs: one line per finished case, with elapsed time and ETA.

Experiments and benchmarks run for seconds to minutes; without output a
reader cannot tell a slow run from a hung one. :class:`Progress` writes one
line to stderr (stdout stays the report) after each case::

    [gravity 3/36  8%] irregular_sphere paper C: 1.9 s | elapsed 5.8 s, ETA 1 min 10 s

No dependency beyond the standard library. ``DEFORMABLE_HAPTICS_PROGRESS=0``
in the environment silences it (the lines still count, nothing is written).

Usage::

    progress = Progress('gravity', total=len(cases))
    for case in cases:
        run(case)
        progress.done(f'{case.name}')

    # or, wrapping an iterable (the line is written when the next item is asked for):
    for case in Progress('stability', total=len(cases)).track(cases, name=lambda c: c['name']):
        run(case)

Cases of unequal cost can carry a ``work`` weight (e.g. node count x steps):
``Progress(label, total=sum(weights), cases=len(weights))`` and
``done(name, work=w)``; the ETA
then scales with the work left rather than the cases left.
"""
from __future__ import annotations

import os
import sys
import time
from typing import Callable, Iterable, Iterator, TextIO, TypeVar

__all__ = ['Progress', 'format_duration', 'progress_enabled']

T = TypeVar('T')

ENV_SWITCH = 'DEFORMABLE_HAPTICS_PROGRESS'


def progress_enabled() -> bool:
    """False when ``DEFORMABLE_HAPTICS_PROGRESS`` is set to 0, off, false or no."""
    return os.environ.get(ENV_SWITCH, '1').strip().lower() not in ('0', 'off', 'false', 'no')


def format_duration(seconds: float) -> str:
    """A duration [s] for people: '0.42 s', '12.3 s', '2 min 05 s', '1 h 03 min'."""
    if seconds != seconds or seconds < 0:        # NaN or negative: unknown
        return '?'
    if seconds < 1.0:
        return f'{seconds:.2f} s'
    if seconds < 60.0:
        return f'{seconds:.1f} s'
    minutes, sec = divmod(int(round(seconds)), 60)
    if minutes < 60:
        return f'{minutes} min {sec:02d} s'
    hours, minutes = divmod(minutes, 60)
    return f'{hours} h {minutes:02d} min'


class Progress:
    """Counts finished cases of a run and writes one line per case to a stream.

    Args:
        label: what runs (the experiment or benchmark name), printed in brackets.
        total: the number of cases, or the total work when cases carry a ``work``
            weight; > 0.
        stream: where lines go; None: ``sys.stderr`` at the time of writing (so a
            test's capture sees it).
        clock: a monotonic clock [s]; for tests.
        enabled: write lines; None: unless ``DEFORMABLE_HAPTICS_PROGRESS=0``.
        cases: the number of cases when ``total`` is work (shown as 'count/cases').

    Attributes:
        count: cases finished so far.
        work_done: work finished so far (equals ``count`` without weights).
        lines: the lines written (also kept when disabled), newest last.
    """

    def __init__(self, label: str, total: float, *, stream: TextIO | None = None,
                 clock: Callable[[], float] = time.perf_counter,
                 enabled: bool | None = None, cases: int | None = None):
        if not isinstance(label, str) or not label:
            raise ValueError(f'label must be a non-empty string naming the run, got {label!r}')
        try:
            total = float(total)
        except (TypeError, ValueError):
            raise ValueError(f'total must be the number of cases (> 0), got {total!r}') from None
        if not total > 0 or total == float('inf'):
            raise ValueError(f'total must be the number of cases (> 0), got {total!r}; '
                             'a run with no cases needs no progress')
        self.label = label
        self.cases = cases
        self._weighted = False
        self.total = total
        self.count = 0
        self.work_done = 0.0
        self.lines: list[str] = []
        self._stream = stream
        self._clock = clock
        self._enabled = progress_enabled() if enabled is None else bool(enabled)
        self._start = clock()
        self._last = self._start

    @property
    def elapsed_s(self) -> float:
        """Seconds since the run started (this object was made)."""
        return self._clock() - self._start

    def eta_s(self) -> float:
        """Estimated seconds left: elapsed per unit of work done times the work left.

        NaN before the first case is done.
        """
        if self.work_done <= 0:
            return float('nan')
        left = max(self.total - self.work_done, 0.0)
        return self.elapsed_s / self.work_done * left

    def done(self, name: str = '', *, work: float | None = None, note: str = '') -> str:
        """Count one finished case and write its line; returns the line.

        Args:
            name: the case (e.g. 'irregular_sphere paper C').
            work: this case's share of ``total`` (None: 1, a case of ``total`` cases); >= 0.
            note: a short result to show after the case's time (e.g. 'stable').
        """
        if work is None:
            work = 1.0
        else:
            self._weighted = True
        if not work >= 0:
            raise ValueError(f'work must be >= 0 (a share of total), got {work!r}')
        now = self._clock()
        case_s = now - self._last
        self._last = now
        self.count += 1
        self.work_done += float(work)
        fraction = min(self.work_done / self.total, 1.0)
        if not self._weighted:
            counter = f'{self.count}/{self.total:g}'
        elif self.cases is not None:
            counter = f'{self.count}/{self.cases}'
        else:
            counter = f'{self.count}'
        finished = self.work_done >= self.total
        tail = (f'total {format_duration(now - self._start)}' if finished else
                f'elapsed {format_duration(now - self._start)}, '
                f'ETA {format_duration(self.eta_s())}')
        what = f' {name}' if name else ''
        extra = f' ({note})' if note else ''
        line = (f'[{self.label} {counter} {100 * fraction:3.0f}%]{what}: '
                f'{format_duration(case_s)}{extra} | {tail}')
        self.lines.append(line)
        if self._enabled:
            stream = self._stream if self._stream is not None else sys.stderr
            stream.write(line + '\n')
            stream.flush()
        return line

    def track(self, items: Iterable[T], *, name: Callable[[T], str] = str,
              work: Callable[[T], float] | None = None) -> Iterator[T]:
        """Yield ``items``; after the body of the loop finishes each one, write its line.

        Args:
            items: the cases.
            name: the case's name for its line.
            work: the case's weight (default 1 each).
        """
        for item in items:
            yield item
            self.done(name(item), work=None if work is None else work(item))
