"""The body's step length: a fixed dt, or the time between the poses a step answers.

A simulator stepping at 300 Hz takes the newest device pose at each step. With poses
at 1 kHz and a delivery delay that jitters, the pose a step answers is 2 to 5 ms newer
than the previous step's, while the body advances a fixed 3.33 ms: the tool then moves
a third more or less per step than the body's time, and the body's velocity (and so a
viscous tissue's force) jitters with it. :class:`StepClock` with
``StepTime.POSE_STAMPS`` advances the body by the time between the stamps of the poses
it answers instead, so the body's time is the device's: a reply stamped with a pose is
the body's state at that pose's time.

Measured (``benchmarks transparency``, the 642-node sphere's slide at 300 Hz against
its 4 kHz point-contact truth, poses at 1 kHz delivered 0.5-1 ms late, 2026-12-17):
the body's force on the tool 14.2 % RMS off with a fixed dt and 3.8 % with pose
stamps; with the exact device position at each step time, 2.9 %.

Bounded: each step is clamped to [``min_ratio``, ``max_ratio``] x dt; a body time that
falls more than ``resync_ratio`` x dt away from the poses' (a pause, a restarted
bridge, another clock) is set to the pose's time with one step of dt. Without a new
pose (none yet, stale, or the previous step's again: poses slower than the steps) the
step is dt, and the next new pose's step is what is left to its stamp.

Only with the backward-Euler integrators that take a different dt each step at no
cost (:data:`VARIABLE_DT_INTEGRATORS`): BDF2 restarts at every dt change, the
prefactored integrator factors per dt, and the explicit one's substep count (checked
against its cap for dt) would grow with a longer step.
"""
from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from deformable_haptics_common.validation import check_choice, check_real

__all__ = ['StepTime', 'StepClock', 'PosePredictor', 'VARIABLE_DT_INTEGRATORS',
           'check_step_time']


class StepTime(enum.Enum):
    """How long each body step is."""

    FIXED = 'fixed'
    """Every step is dt."""
    POSE_STAMPS = 'pose_stamps'
    """Each step is the time between the stamps of the poses it answers (bounded)."""
    AUTO = 'auto'
    """POSE_STAMPS with an integrator of :data:`VARIABLE_DT_INTEGRATORS`, else FIXED."""


#: Integrators (IntegratorKind values) that take a different dt each step at no cost.
VARIABLE_DT_INTEGRATORS = ('compiled_implicit_euler', 'implicit_euler',
                           'active_region_implicit_euler',
                           'active_region_compiled_implicit_euler')


def check_step_time(step_time, integrator: Optional[str] = None) -> StepTime:
    """``step_time`` as FIXED or POSE_STAMPS for ``integrator`` (an IntegratorKind value;
    None: not checked, AUTO is FIXED); refuses POSE_STAMPS with an integrator outside
    :data:`VARIABLE_DT_INTEGRATORS`.
    """
    mode = check_choice('step_time', step_time, StepTime)
    if mode is StepTime.AUTO:
        return StepTime.POSE_STAMPS if str(integrator) in VARIABLE_DT_INTEGRATORS \
            else StepTime.FIXED
    if (mode is StepTime.POSE_STAMPS and integrator is not None
            and str(integrator) not in VARIABLE_DT_INTEGRATORS):
        raise ValueError(
            f"step_time 'pose_stamps' gives each step its own dt, which the integrator "
            f"{str(integrator)!r} does not take at no cost (BDF2 restarts at a dt change, "
            "the prefactored integrator factors per dt, the explicit one's substeps are "
            "capped for dt): choose step_time 'fixed', or one of the integrators "
            f"{', '.join(VARIABLE_DT_INTEGRATORS)}")
    return mode


@dataclass
class StepClock:
    """The length of each body step (:class:`StepTime`).

    Attributes:
        dt_s: the nominal step [s] (the simulator's 1 / rate).
        mode: :class:`StepTime`.
        min_ratio, max_ratio: a pose-stamped step is clamped to [min_ratio, max_ratio] dt.
        resync_ratio: a body time more than this many dt from a pose's is reset to it.
        body_time_s: the body's time on the poses' clock [s] (nan until the first pose;
            from the first stamp with :meth:`advance_ns`).
        steps_clamped, resyncs: counters (a clamped step; a reset, the first one included).
    """

    dt_s: float
    mode: StepTime = StepTime.FIXED
    min_ratio: float = 0.25
    max_ratio: float = 2.0
    resync_ratio: float = 4.0
    body_time_s: float = math.nan
    steps_clamped: int = 0
    resyncs: int = 0
    _last_pose_time_s: float = math.nan
    _origin_ns: Optional[int] = None

    def __post_init__(self):
        self.dt_s = check_real('dt_s', self.dt_s, lo=0.0, lo_open=True)
        self.mode = check_choice('mode', self.mode, StepTime)
        if self.mode is StepTime.AUTO:
            raise ValueError("StepClock mode 'auto' is resolved by check_step_time(mode, "
                             "integrator) first: pass its result")
        self.min_ratio = check_real('min_ratio', self.min_ratio, lo=0.0, lo_open=True, hi=1.0)
        self.max_ratio = check_real('max_ratio', self.max_ratio, lo=1.0)
        self.resync_ratio = check_real('resync_ratio', self.resync_ratio, lo=self.max_ratio)

    def advance(self, pose_time_s: Optional[float]) -> float:
        """The next step's length [s], given the stamp [s] of the pose it answers (None:
        no fresh pose); moves the body time on by it.
        """
        dt = self.dt_s
        if self.mode is StepTime.FIXED:
            return dt
        if (pose_time_s is None or not math.isfinite(pose_time_s)
                or pose_time_s == self._last_pose_time_s):
            if math.isfinite(self.body_time_s):
                self.body_time_s += dt
            return dt
        self._last_pose_time_s = pose_time_s
        lead = pose_time_s - self.body_time_s
        if not math.isfinite(lead) or abs(lead) > self.resync_ratio * dt:
            self.resyncs += 1
            self.body_time_s = pose_time_s
            return dt
        h = min(max(lead, self.min_ratio * dt), self.max_ratio * dt)
        if h != lead:
            self.steps_clamped += 1
        self.body_time_s += h
        return h

    def advance_ns(self, stamp_ns: Optional[int]) -> float:
        """:meth:`advance` for an integer stamp [ns] (a ROS stamp): the time is taken from
        the first stamp, so a float of seconds keeps sub-nanosecond steps (a float of
        seconds since the epoch keeps only 0.24 us).
        """
        if stamp_ns is None:
            return self.advance(None)
        if self._origin_ns is None:
            self._origin_ns = int(stamp_ns)
        return self.advance((int(stamp_ns) - self._origin_ns) * 1e-9)

    def summary(self) -> dict:
        """The mode and its counters, for a node's summary and diagnostics."""
        return {'step_time': self.mode.value, 'steps_clamped': self.steps_clamped,
                'step_clock_resyncs': self.resyncs}


class PosePredictor:
    """The device point ``lead_s`` after a pose's stamp: the body answers where the hand
    will be when the reply is felt, not where it was when the pose left.

    A reply is felt 3 to 7 ms after the pose it answers was sent (the pose's transport,
    the wait for the next step, the step, the reply's transport, the servo's hold until
    the next reply). Fed the device path shifted by ``lead_s``, the body (time-invariant)
    is, at each step, in the state the unshifted path gives ``lead_s`` later: the reply's
    time dynamics (a press's viscous part, ringing) are as old as the prediction's error,
    not as the reply. The prediction is the pose plus the velocity between the last two
    new poses taken times ``lead_s``; the bridge's local model corrects for the hand's
    deviation from it along the contact normal (the reply's contact model carries the
    predicted point as the point it answers).

    Measured (``benchmarks transparency``, scheme ``static_k_b0_penalty_lead``, the
    642-node sphere's slide at 300 Hz against its 4 kHz truth, replies 5.2 ms old on
    average when rendered): see that scheme's description for the figures.

    Bounded: no velocity across a gap between stamps over ``max_gap_s`` (a pause, a
    restarted bridge) or a stamp that goes back, and the lead's displacement is at most
    ``max_lead_m``. ``lead_s`` = 0 does nothing (the pose is returned as it is).

    Args:
        lead_s: how far ahead of a pose's stamp to answer [s], in [0, 0.05].
        max_gap_s: poses further apart give no velocity [s], > 0.
        max_lead_m: largest displacement of the prediction [m], > 0.
    """

    def __init__(self, lead_s: float = 0.0, *, max_gap_s: float = 0.02,
                 max_lead_m: float = 0.005):
        self.lead_s = check_real('lead_s', lead_s, lo=0.0, hi=0.05)
        self.max_gap_s = check_real('max_gap_s', max_gap_s, lo=0.0, lo_open=True)
        self.max_lead_m = check_real('max_lead_m', max_lead_m, lo=0.0, lo_open=True)
        self.velocity_m_s = np.zeros(3)
        self.limited = 0             # predictions cut to max_lead_m
        self._stamp_ns: Optional[int] = None
        self._position = np.zeros(3)
        self._out = np.zeros(3)

    def reset(self) -> None:
        """Forget the poses seen (the next one gives no velocity)."""
        self._stamp_ns = None
        self.velocity_m_s[:] = 0.0

    def predict_ns(self, position: np.ndarray, stamp_ns: Optional[int]) -> np.ndarray:
        """The point ``lead_s`` after the pose ``position`` [m] (3,) stamped ``stamp_ns``
        [ns] (None: no stamp, no velocity). Returns ``position`` itself with ``lead_s`` 0
        or a non-finite position, else an internal (3,) array, valid until the next call.
        """
        if self.lead_s == 0.0:
            return position
        x = np.asarray(position, dtype=float)
        if x.shape != (3,) or not np.isfinite(x).all():
            return position           # the scene refuses it with its own message
        if stamp_ns is None:
            self.reset()
        elif stamp_ns != self._stamp_ns:
            gap_s = (stamp_ns - self._stamp_ns) * 1e-9 if self._stamp_ns is not None else 0.0
            if 0.0 < gap_s <= self.max_gap_s:
                np.subtract(x, self._position, out=self.velocity_m_s)
                self.velocity_m_s *= 1.0 / gap_s
            else:
                self.velocity_m_s[:] = 0.0
            self._stamp_ns = int(stamp_ns)
            self._position[:] = x
        out = self._out
        np.multiply(self.velocity_m_s, self.lead_s, out=out)
        size = math.sqrt(float(out @ out))
        if size > self.max_lead_m:
            out *= self.max_lead_m / size
            self.limited += 1
        out += x
        return out

    def predict(self, position: np.ndarray, stamp_s: Optional[float]) -> np.ndarray:
        """:meth:`predict_ns` for a stamp in seconds (None or non-finite: no stamp)."""
        ok = stamp_s is not None and math.isfinite(stamp_s)
        return self.predict_ns(position, int(round(stamp_s * 1e9)) if ok else None)
