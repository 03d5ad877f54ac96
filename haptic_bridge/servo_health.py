"""What a running servo loop says about itself: one level, the problems, the figures.

:func:`servo_health` reads a :class:`~haptic_bridge.servo_loop.ServoOutput` and the
recent tick intervals and work times from the ring, and returns a
:class:`ServoHealth` a node can put on ``/diagnostics`` as it is (the values are
strings already). Pure: no clocks, no ROS.
"""

from __future__ import annotations

import dataclasses
import enum
import json
import os
import time
from typing import Optional, Sequence

import numpy as np

from haptic_bridge.servo_core import ServoConfig
from haptic_bridge.servo_loop import ServoOutput, interval_stats

__all__ = [
    'HealthLevel',
    'ServoHealth',
    'ServoWatch',
    'log_lines',
    'start_report',
    'run_summary',
    'save_summary',
    'summary_lines',
    'servo_health',
]


class HealthLevel(enum.IntEnum):
    """Severity, in diagnostic_msgs' order (OK 0, WARN 1, ERROR 2)."""

    OK = 0
    WARN = 1
    ERROR = 2


@dataclasses.dataclass(frozen=True)
class ServoHealth:
    """A servo loop's state in words and figures.

    Attributes:
        level: The worst problem's severity.
        message: The problems joined with '; ', or 'ok'.
        values: Figure name -> text (tick intervals [ms], work [us], force [N], gains).
    """

    level: HealthLevel
    message: str
    values: dict


def servo_health(
    out: Optional[ServoOutput],
    intervals_s: np.ndarray,
    work_s: np.ndarray,
    *,
    config: ServoConfig,
    device_info: dict,
    fault_text: str = '',
    had_input: bool = False,
    wire_problems: Sequence[str] = (),
) -> ServoHealth:
    """Judge the latest output and a window of ticks.

    Args:
        out: The latest output, or None before the first tick.
        intervals_s: Tick intervals of the window [s], shape (n,).
        work_s: Tick work times of the window [s], shape (n,).
        config: The servo settings in use (the figures the output does not carry).
        device_info: What the runner's start returned (updated by live settings).
        fault_text: Why the loop stopped, '' while it runs.
        had_input: A fresh proxy has been seen (stale then means the simulator went away).
        wire_problems: What the node sees wrong on the wire (a second simulator), each a
            warning.
    """
    stats = interval_stats(intervals_s)
    problems, level = [], HealthLevel.OK
    if fault_text or (out is not None and out.faulted):
        level = HealthLevel.ERROR
        problems.append(f'fault: {fault_text or "device fault"}')
    elif out is None:
        level = HealthLevel.WARN
        problems.append('no servo tick yet')
    else:
        if out.stale:
            level = HealthLevel.WARN
            problems.append(
                'proxy/feedback stale: force ramped to zero'
                if had_input
                else 'waiting for haptic/proxy'
            )
        if stats['gaps_over_5ms']:
            level = HealthLevel.WARN
            problems.append(f'{stats["gaps_over_5ms"]} tick gaps > 5 ms')
        if out.clamp_active:
            problems.append('force clamp active')
    for problem in wire_problems:
        if problem:
            level = max(level, HealthLevel.WARN)
            problems.append(problem)
    work = work_s[np.isfinite(work_s)]
    info = device_info
    values = {
        'tick_count': out.tick_count if out else 0,
        'tick_interval_median_ms': f'{stats["median_ms"]:.4f}',
        'tick_interval_p99_ms': f'{stats["p99_ms"]:.4f}',
        'tick_interval_max_ms': f'{stats["max_ms"]:.4f}',
        'tick_work_median_us': f'{np.median(work) * 1e6:.1f}' if work.size else 'nan',
        'window_ticks': stats['count'],
        'window_gaps_over_5ms': stats['gaps_over_5ms'],
        'missed_ticks_total': out.missed_ticks if out else 0,
        'gaps_over_5ms_total': out.gaps_over_5ms if out else 0,
        'stale': out.stale if out else True,
        'clamp_active': out.clamp_active if out else False,
        'ramp_gain': f'{out.gain:.3f}' if out else '0',
        'force_n': ' '.join(f'{v:.4f}' for v in out.force) if out else '',
        'peak_force_n': f'{out.peak_force_n:.4f}' if out else '0',
        # What the loop renders now (a live setting reaches it at its next tick).
        'force_clamp_n': out.force_clamp_n if out else info.get('force_clamp_n'),
        'stiffness_n_per_m': out.stiffness_n_per_m if out else info.get('stiffness_n_per_m'),
        'damping_ns_per_m': out.damping_ns_per_m if out else info.get('damping_ns_per_m'),
        'coupling_clamp': info.get('coupling_clamp_reason') or 'none',
        'feedforward_gain': config.feedforward_gain,
        'input_timeout_s': config.input_timeout_s,
        'ramp_time_s': config.ramp_time_s,
        'slew_rate_n_per_s': config.slew_rate_n_per_s,
        'injected_energy_last_s_j': f'{out.injected_energy_j:.5f}' if out else '0',
        'energy_limited_ticks': out.energy_limited_count if out else 0,
        'reversal_blocked_ticks': out.reversal_blocked_count if out else 0,
        # The time-domain passivity observer and controller (haptic_bridge.passivity).
        'passivity_controller': out.passivity_controller if out else config.passivity_controller,
        'injected_energy_total_j': f'{out.total_injected_energy_j:.5f}' if out else '0',
        'contact_energy_j': f'{out.contact_energy_j:.5f}' if out else '0',
        'credit_forgotten_j': f'{out.credit_forgotten_j:.5f}' if out else '0',
        'passivity_removed_j': f'{out.passivity_removed_j:.5f}' if out else '0',
        'passivity_limited_ticks': out.passivity_limited_count if out else 0,
        'max_injected_power_w': config.max_injected_power_w,
        'max_force_reversals_hz': config.max_force_reversals_hz,
        'fault': fault_text or 'none',
    }
    return ServoHealth(
        level=level,
        message='; '.join(problems) or 'ok',
        values={k: str(v) for k, v in values.items()},
    )


class ServoWatch:
    """Follows a runner between ticks of a supervisor: faults, loss, stale and fresh inputs.

    :meth:`poll` returns what changed as ``(level, text)`` lines to log; the watch keeps
    the fault text and whether input was ever fresh, for :func:`servo_health`. Changes
    between stale and fresh input are said at most once per ``warn_interval_s``, so an
    input that comes and goes cannot flood the log; the next line counts the changes
    in between, and the state it ends in is always said. Input that goes stale after
    a steady fresh spell (at least ``steady_s``: the simulator stopped, not a flap) is
    said at once: that line is the one a user needs.

    Args:
        warn_interval_s: Least time between two stale/fresh lines of a flapping input [s].
        steady_s: A fresh spell this long makes the next stale line due at once [s].
    """

    def __init__(self, *, warn_interval_s: float = 2.0, steady_s: float = 0.5) -> None:
        self.fault_text = ''
        self.stopped_text = ''      # the loop ended cleanly on a signal (not a fault)
        self.had_input = False
        self.warn_interval_s = float(warn_interval_s)
        self.steady_s = float(steady_s)
        self._changed_at = -float('inf')
        self._steady_fresh_then_stale = False
        self._was_stale: Optional[bool] = None
        self._said_stale: Optional[bool] = None
        self._said_at = -float('inf')
        self._changes = 0
        self._lost = False

    def poll(self, runner, now: Optional[float] = None) -> list[tuple[HealthLevel, str]]:
        """Read the runner's events and latest output; the lines to log, oldest first.

        Args:
            runner: The servo runner.
            now: Monotonic time [s] (default: now).
        """
        now = time.monotonic() if now is None else now
        lines = []
        alive = runner.alive       # before the events: a loop seen ended has sent them all
        for event in runner.poll_events():
            if event['type'] in ('fault', 'error'):
                self.fault_text = event['message']
                lines.append(
                    (
                        HealthLevel.ERROR,
                        f'servo loop stopped, force output off: {event["message"]}',
                    )
                )
        if not alive and not self._lost:
            self._lost = True
            stop_signal = (runner.summary or {}).get('stop_signal', '')
            if stop_signal and not self.fault_text:
                # Ctrl-C or a signal to the process group: the loop ran its own stop path
                # (force zeroed, device closed, summary sent); the bridge got the same
                # signal and is stopping too. Not a fault; still no force from here on.
                self.stopped_text = f'servo process stopped on {stop_signal}'
                lines.append((HealthLevel.WARN, f'{self.stopped_text}: no force, no pose'))
            else:
                self.fault_text = self.fault_text or 'servo loop exited'
                lines.append(
                    (
                        HealthLevel.ERROR,
                        f'servo loop is not running ({self.fault_text}); no force, no pose',
                    )
                )
        out = runner.latest()
        if out is None:
            return lines
        if out.stale != self._was_stale:
            self._changes += 1
            self._steady_fresh_then_stale = bool(
                out.stale and self._was_stale is False and now - self._changed_at >= self.steady_s)
            self._changed_at = now
        self._was_stale = out.stale
        # Say the state when it differs from the last line, or when it flapped since (a
        # stale line, an unsaid fresh spell, stale again: the new stale spell is news);
        # a flapping input at most once per interval, a stop after steady input at once.
        flapped = self._changes > 0 and self._said_stale is not None
        due = now - self._said_at >= self.warn_interval_s \
            or (out.stale and self._steady_fresh_then_stale)
        if (out.stale != self._said_stale or flapped) and due:
            self._steady_fresh_then_stale = False
            line = self._stale_line(out.stale)
            if line is not None:
                if self._changes > 1:
                    line = (line[0], f'{line[1]} ({self._changes} changes since the last line)')
                lines.append(line)
                self._said_at = now
            self._said_stale, self._changes = out.stale, 0
        self.had_input = self.had_input or not out.stale
        return lines

    def _stale_line(self, stale: bool) -> Optional[tuple[HealthLevel, str]]:
        if stale and self.had_input:
            return (HealthLevel.WARN, 'proxy/feedback stale (simulator stopped?): '
                    'force ramping to zero; still running')
        if not stale:
            return (HealthLevel.OK, 'proxy/feedback fresh again: force ramping in'
                    if self.had_input else 'receiving haptic/proxy: force ramping in')
        return None


def start_report(
    info: dict, *, kind: str, mode: str, realtime_requested: bool
) -> list[tuple[HealthLevel, str]]:
    """Lines to log once a runner has started: the device, its limits, what was clamped.

    Args:
        info: What the runner's ``start`` returned.
        kind: Device back end ('mock', 'openhaptics').
        mode: Where the loop runs ('process', 'thread').
        realtime_requested: A SCHED_FIFO priority was asked for.
    """
    text = (f'device {info["model"]!r} open ({kind}, servo in a {mode}): continuous '
            f'{info["nominal_max_continuous_force_n"]:.3g} N, peak '
            f'{info["nominal_max_force_n"]:.3g} N, damping '
            f'{info["device_damping_ns_per_m"]:.3g} N s/m; force clamp '
            f'{info["force_clamp_n"]:.3g} N; k = {info["stiffness_n_per_m"]:.4g} N/m, b = '
            f'{info["damping_ns_per_m"]:.4g} N s/m; passivity controller '
            f'{"on" if info.get("passivity_controller") else "off"}')
    lines = [(HealthLevel.OK, text)]
    if info.get('passivity_controller') is False:
        lines.append((HealthLevel.WARN, 'passivity controller off (safety.passivity_controller '
                      'false): late replies can inject energy into the hand, up to '
                      'safety.max_injected_power_w'))
    if info['coupling_clamped']:
        lines.append(
            (HealthLevel.WARN, f'coupling gains clamped: {info["coupling_clamp_reason"]}')
        )
    if realtime_requested and info.get('realtime'):
        lines.append((HealthLevel.WARN, f'real-time priority not applied: {info["realtime"]}'))
    return lines


def log_lines(logger, lines) -> None:
    """Log ``(level, text)`` lines on a ROS-style logger (error / warning / info)."""
    # One call site per severity: rclpy's logger refuses a site whose severity changes.
    for level, text in lines:
        if level is HealthLevel.ERROR:
            logger.error(text)
        elif level is HealthLevel.WARN:
            logger.warning(text)
        else:
            logger.info(text)


def run_summary(
    servo: dict, counters: dict, *, wall_s: float, fault_text: str = '', **identity
) -> dict:
    """The exit summary of a bridge run (JSON-friendly).

    Args:
        servo: :meth:`ServoLoop.summary` as the runner's ``stop`` returned it.
        counters: Message counts of the node (``poses_published`` among them).
        wall_s: Run time [s].
        fault_text: Why the loop stopped, if the servo summary does not say.
        identity: Who ran (node, device, model, servo_mode, device_info), put first.
    """
    return {
        **identity,
        'ticks': servo.get('ticks', 0),
        'servo_rate_hz': servo.get('mean_rate_hz', 0.0),
        'missed_ticks': servo.get('missed_ticks', 0),
        'gaps_over_5ms': servo.get('gaps_over_5ms', 0),
        'peak_force_n': servo.get('peak_force_n', 0.0),
        'injected_energy_j': servo.get('injected_energy_j', 0.0),
        'passivity_limited_ticks': servo.get('passivity_limited_ticks', 0),
        'wall_time_s': wall_s,
        'pose_rate_hz': counters.get('poses_published', 0) / wall_s if wall_s > 0 else 0.0,
        **counters,
        'fault': servo.get('fault', '') or fault_text,
        'servo': servo,
    }


def save_summary(path: str, summary: dict) -> str:
    """Write ``summary`` as JSON to ``path`` (directories made); '' or why it could not."""
    try:
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        with open(path, 'w') as fh:
            json.dump(summary, fh, indent=2, default=str)
    except OSError as exc:
        return f'cannot write {path!r}: {exc}'
    return ''


def summary_lines(summary: dict, path: str) -> list[tuple[HealthLevel, str]]:
    """Write ``summary`` to ``path`` ('' = nowhere); the lines to log: it, and any error."""
    lines = [(HealthLevel.OK, 'summary: ' + json.dumps(summary, default=str))]
    error = path and save_summary(path, summary)
    if error:
        lines.append((HealthLevel.ERROR, f'summary_path: {error}'))
    return lines
