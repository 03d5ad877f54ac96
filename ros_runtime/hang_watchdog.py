"""A spin loop that stops coming round is reported with every thread's stack, then ended.

A node whose main thread is stuck in a C call (a DDS write waiting for a reader's
acknowledgement: rmw_cyclonedds gives reliable writers an infinite blocking time,
and rclpy's publish holds the GIL) runs no Python signal handler: it logs
nothing more, ignores SIGINT and SIGTERM, and only SIGKILL ends it, with no clue
left of where it hung. ``spin`` therefore pets a watchdog on every pass of its
loop; when no pass comes for ``timeout_s``, Python's :mod:`faulthandler` (a C
thread that needs no GIL) writes ``Timeout (h:mm:ss)!`` and the Python stack of
every thread to stderr (the node's log) and ends the process with exit code 1.
A stuck node then ends within a bounded time, says where it was, and the
bridge's stale-input watchdog ramps the device force to zero as for any
simulator that stops.

The timeout is ``DEFORMABLE_HAPTICS_HANG_TIMEOUT_S`` seconds (default 120; 0
turns the watchdog off). It must exceed the longest legitimate callback: the
nodes' work per callback is bounded far below it (one simulation step, one
refinement capped by ``refine.max_nodes``). faulthandler keeps one timer per
process, so every spin loop of a process pets the same one.
"""
from __future__ import annotations

import faulthandler
import math
import os
import sys
import time
from typing import Callable, Mapping, Optional

__all__ = ['ENV_VAR', 'DEFAULT_TIMEOUT_S', 'REARM_PERIOD_S', 'HangWatchdog', 'timeout_from_env']

ENV_VAR = 'DEFORMABLE_HAPTICS_HANG_TIMEOUT_S'
DEFAULT_TIMEOUT_S = 120.0
"""A spin loop silent this long [s] is hung."""
REARM_PERIOD_S = 1.0
"""The timer is re-armed at most this often [s]; the deadline is timeout_s - 1 s to timeout_s
after the last pass. Spin loops wait at most this long, so an idle node still comes round."""


def timeout_from_env(environ: Optional[Mapping[str, str]] = None) -> float:
    """The watchdog timeout [s] from ``DEFORMABLE_HAPTICS_HANG_TIMEOUT_S`` (0: off).

    Raises:
        ValueError: the variable is not a finite number >= 0, or is in (0, 2 * REARM_PERIOD_S).
    """
    environ = os.environ if environ is None else environ
    text = environ.get(ENV_VAR, '').strip()
    if not text:
        return DEFAULT_TIMEOUT_S
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value) or value < 0 or 0 < value < 2 * REARM_PERIOD_S:
        raise ValueError(f'{ENV_VAR}={text!r}: expected the seconds a spin loop may stay '
                         f'silent before the node is ended, a number >= {2 * REARM_PERIOD_S:g} '
                         f'(0 turns the watchdog off; default {DEFAULT_TIMEOUT_S:g})')
    return value


def _stderr_file():
    for stream in (sys.stderr, sys.__stderr__):
        try:
            if stream is not None:
                stream.fileno()
                return stream
        except (AttributeError, OSError, ValueError):
            continue
    return None


class HangWatchdog:
    """faulthandler's dump-and-exit timer, re-armed by each pass of a spin loop.

    Use as a context manager around the loop and call :meth:`pet` on every pass::

        with HangWatchdog(timeout_from_env()) as watchdog:
            while ok():
                spin_once(node, timeout_sec=watchdog.wait_s(0.1))
                watchdog.pet()

    Args:
        timeout_s: seconds without a pass before the dump and exit (0: off).
        clock: monotonic clock [s] (tests).
    """

    def __init__(self, timeout_s: float, *, clock: Callable[[], float] = time.monotonic):
        if not (math.isfinite(timeout_s) and timeout_s >= 0):
            raise ValueError(f'timeout_s: expected a finite number >= 0, got {timeout_s!r}')
        self.timeout_s = float(timeout_s)
        self._clock = clock
        self._file = _stderr_file() if self.timeout_s > 0 else None
        self._armed_at = -math.inf

    @property
    def active(self) -> bool:
        """Whether the watchdog is armed (a timeout > 0 and a real stderr to write to)."""
        return self._file is not None

    def wait_s(self, wanted_s: Optional[float]) -> Optional[float]:
        """The spin wait to use [s]: ``wanted_s`` capped at REARM_PERIOD_S while active."""
        if not self.active:
            return wanted_s
        return REARM_PERIOD_S if wanted_s is None or wanted_s < 0 else min(wanted_s,
                                                                          REARM_PERIOD_S)

    def pet(self) -> None:
        """One pass of the loop: re-arm the timer (at most once per REARM_PERIOD_S)."""
        if self._file is None:
            return
        now = self._clock()
        if now - self._armed_at < REARM_PERIOD_S:
            return
        self._armed_at = now
        faulthandler.dump_traceback_later(self.timeout_s, repeat=False, file=self._file,
                                          exit=True)

    def __enter__(self) -> 'HangWatchdog':
        self.pet()
        return self

    def __exit__(self, *exc) -> None:
        if self._file is not None:
            faulthandler.cancel_dump_traceback_later()
            self._armed_at = -math.inf
