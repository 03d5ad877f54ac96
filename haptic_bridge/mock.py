"""A deterministic mock haptic device driven by an injectable clock.

The stylus follows a scripted trajectory (a :class:`Scenario`) in
``haptic_base`` and records every force the servo loop writes, so tests can
step time by hand and the demo can report what the user would have felt.
"""

from __future__ import annotations

import csv
import dataclasses
import enum
import math
import os
import time
from typing import Callable, Optional, Sequence

import numpy as np

from deformable_haptics_common.validation import check_int, check_real, check_vector
from haptic_bridge.device import (
    DeviceError,
    DeviceFault,
    DeviceSample,
    HapticDevice,
    NominalData,
    WorkspaceBox,
)

__all__ = ['MockDevice', 'ReplayTrajectory', 'Scenario', 'ScenarioConfig', 'load_replay_csv']

#: Fault record the mock raises when ``fault_after_s`` passes.
MOCK_DEVICE_FAULT = DeviceError(
    code=0x0300, name='HD_DEVICE_FAULT', message='injected mock device fault'
)


class Scenario(enum.Enum):
    """Scripted stylus motions."""

    #: still at ``point``
    HOLD = 'hold'
    #: from ``point`` along ``direction`` to ``depth_m`` at ``speed_m_per_s``, hold, retract
    PRESS = 'press'
    #: ``point + amplitude sin(2 pi f t) direction``
    POKE = 'poke'
    #: circle of ``radius_m`` around ``point`` in the plane normal to ``direction``
    CIRCLE = 'circle'
    #: a trajectory (CSV ``t,x,y,z[,fx,fy,fz]`` or given), linearly interpolated
    REPLAY = 'replay'

    @classmethod
    def parse(cls, value) -> 'Scenario':
        """Accept a Scenario or its name ('press'); raise ValueError listing the choices."""
        if isinstance(value, cls):
            return value
        try:
            return cls(str(value).strip().lower())
        except ValueError:
            choices = ', '.join(s.value for s in cls)
            raise ValueError(f'scenario must be one of {choices}, got {value!r}') from None


def _frozen_vector(name: str, value, *, unit: bool = False) -> np.ndarray:
    a = check_vector(name, value, (3,), nonzero=unit)
    if unit:
        a = a / np.linalg.norm(a)
    a.setflags(write=False)
    return a


@dataclasses.dataclass(frozen=True)
class ReplayTrajectory:
    """A recorded trajectory.

    Attributes:
        time_s: Sample times [s], shape (n,), strictly increasing, n >= 2.
        position_m: Positions [m], shape (n, 3).
        user_force_n: User forces [N], shape (n, 3), or None when the file has
            no force columns.
    """

    time_s: np.ndarray
    position_m: np.ndarray
    user_force_n: Optional[np.ndarray] = None

    def __post_init__(self) -> None:
        t = np.array(self.time_s, dtype=float)
        p = np.array(self.position_m, dtype=float)
        if t.ndim != 1 or t.shape[0] < 2:
            raise ValueError(f'replay time_s must be a 1-D array of at least 2 times, '
                             f'got shape {t.shape}')
        if p.shape != (t.shape[0], 3):
            raise ValueError(f'replay position_m must have shape ({t.shape[0]}, 3), '
                             f'got {p.shape}')
        f = None
        if self.user_force_n is not None:
            f = np.array(self.user_force_n, dtype=float)
            if f.shape != p.shape:
                raise ValueError(f'replay user_force_n must have shape {p.shape}, got {f.shape}')
        if not all(np.isfinite(a).all() for a in (t, p) + (() if f is None else (f,))):
            raise ValueError('replay trajectory holds NaN or inf')
        steps = np.diff(t)
        if (steps <= 0.0).any():
            i = int(np.argmax(steps <= 0.0)) + 1
            raise ValueError(f'replay time_s must strictly increase: sample {i} (t = {t[i]} s) '
                             f'is not after sample {i - 1} (t = {t[i - 1]} s)')
        for name, a in (('time_s', t), ('position_m', p), ('user_force_n', f)):
            if a is not None:
                a.setflags(write=False)
            object.__setattr__(self, name, a)


_REPLAY_COLUMNS = ('t', 'x', 'y', 'z')
_REPLAY_FORCE_COLUMNS = ('fx', 'fy', 'fz')


def load_replay_csv(path: str) -> ReplayTrajectory:
    """Load and validate a replay CSV.

    The file needs a header row naming the columns ``t,x,y,z`` or
    ``t,x,y,z,fx,fy,fz`` (times [s], positions [m] in ``haptic_base``, user
    forces [N]), then at least two data rows, all finite, with strictly
    increasing ``t``. Blank lines and lines starting with ``#`` are skipped.

    Args:
        path: CSV file path.

    Returns:
        The trajectory.

    Raises:
        ValueError: The file is missing or malformed; the message names the
            file, the line and what to fix.
    """
    if not isinstance(path, (str, os.PathLike)) or not str(path):
        raise ValueError('replay_path must name a CSV file with columns t,x,y,z[,fx,fy,fz]')
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise ValueError(f'replay file {path!r} does not exist')
    rows = []
    header = None
    with open(path, newline='') as fh:
        for line_no, row in enumerate(csv.reader(fh), start=1):
            if not row or all(not c.strip() for c in row) or row[0].strip().startswith('#'):
                continue
            cells = [c.strip() for c in row]
            if header is None:
                header = tuple(c.lower() for c in cells)
                if header not in (_REPLAY_COLUMNS, _REPLAY_COLUMNS + _REPLAY_FORCE_COLUMNS):
                    raise ValueError(
                        f'{path}:{line_no}: header must be "t,x,y,z" or "t,x,y,z,fx,fy,fz", '
                        f'got {",".join(cells)!r}'
                    )
                continue
            if len(cells) != len(header):
                raise ValueError(
                    f'{path}:{line_no}: expected {len(header)} columns ({",".join(header)}), '
                    f'got {len(cells)}'
                )
            try:
                values = [float(c) for c in cells]
            except ValueError:
                raise ValueError(
                    f'{path}:{line_no}: non-numeric value in {",".join(cells)!r}'
                ) from None
            if not all(math.isfinite(v) for v in values):
                raise ValueError(f'{path}:{line_no}: NaN or inf in {",".join(cells)!r}')
            if rows and values[0] <= rows[-1][1][0]:
                raise ValueError(
                    f'{path}:{line_no}: t = {values[0]} is not after the previous row '
                    f'(t = {rows[-1][1][0]}); times must strictly increase'
                )
            rows.append((line_no, values))
    if header is None:
        raise ValueError(
            f'{path}: empty file; expected a header "t,x,y,z[,fx,fy,fz]" and data rows'
        )
    if len(rows) < 2:
        raise ValueError(f'{path}: needs at least 2 data rows, found {len(rows)}')
    data = np.array([v for _, v in rows], dtype=float)
    force = data[:, 4:7].copy() if data.shape[1] == 7 else None
    return ReplayTrajectory(
        time_s=data[:, 0].copy(), position_m=data[:, 1:4].copy(), user_force_n=force
    )


@dataclasses.dataclass(frozen=True)
class ScenarioConfig:
    """A scripted motion and its parameters (those a scenario does not use are ignored).

    Attributes:
        kind: Which motion.
        point: Hold point / press start / poke and circle centre [m], shape (3,).
        direction: Press and poke direction, circle plane normal; normalised;
            shape (3,).
        depth_m: Press travel [m].
        speed_m_per_s: Press approach and retract speed [m/s], > 0.
        hold_time_s: Press hold time at full depth [s].
        start_delay_s: Press: time held at ``point`` before moving [s].
        amplitude_m: Poke amplitude [m].
        frequency_hz: Poke and circle frequency [Hz].
        radius_m: Circle radius [m].
        user_force_n: Press: user force magnitude along ``direction`` during
            approach and hold [N] (0 while retracting and afterwards).
        replay_path: Replay CSV (see :func:`load_replay_csv`).
        replay: Replay trajectory given directly (e.g. the poses of a recorded
            bag, read by the caller); ``kind`` replay takes either this or
            ``replay_path``, not both.
        start_on_reply: Hold the scenario's start pose until the first
            simulator reply (haptic/proxy) reaches the servo loop, then start
            the motion (:meth:`MockDevice.on_first_reply`), so a press cannot
            run out while the simulator is still starting.
    """

    kind: Scenario = Scenario.HOLD
    point: Sequence[float] = (0.0, 0.0, 0.0)
    direction: Sequence[float] = (0.0, 0.0, -1.0)
    depth_m: float = 0.01
    speed_m_per_s: float = 0.02
    hold_time_s: float = 1.0
    start_delay_s: float = 0.5
    amplitude_m: float = 0.005
    frequency_hz: float = 1.0
    radius_m: float = 0.02
    user_force_n: float = 1.0
    replay_path: str = ''
    start_on_reply: bool = False
    replay: Optional[ReplayTrajectory] = None

    def __post_init__(self) -> None:
        object.__setattr__(self, 'kind', Scenario.parse(self.kind))
        object.__setattr__(self, 'point', _frozen_vector('point', self.point))
        object.__setattr__(
            self, 'direction', _frozen_vector('direction', self.direction, unit=True)
        )
        for name in (
            'depth_m',
            'hold_time_s',
            'start_delay_s',
            'amplitude_m',
            'frequency_hz',
            'radius_m',
            'user_force_n',
        ):
            object.__setattr__(self, name, check_real(name, getattr(self, name), lo=0.0))
        object.__setattr__(
            self,
            'speed_m_per_s',
            check_real('speed_m_per_s', self.speed_m_per_s, lo=0.0, lo_open=True),
        )
        if not isinstance(self.start_on_reply, (bool, np.bool_)):
            raise TypeError(f'start_on_reply must be a bool, got {self.start_on_reply!r}')
        object.__setattr__(self, 'start_on_reply', bool(self.start_on_reply))
        if self.replay is not None and not isinstance(self.replay, ReplayTrajectory):
            raise TypeError(f'replay must be a ReplayTrajectory, got {type(self.replay).__name__}')
        if self.kind is Scenario.REPLAY and not self.replay_path and self.replay is None:
            raise ValueError('replay_path (or a replay trajectory) must be set for scenario '
                             '"replay"')
        if self.replay_path and self.replay is not None:
            raise ValueError('give replay_path or a replay trajectory, not both')
        if self.replay is not None and self.kind is not Scenario.REPLAY:
            raise ValueError(f'a replay trajectory was given but the scenario is '
                             f'"{self.kind.value}": set it to "replay"')


class _Trajectory:
    """Pure function of time for one scenario: t [s] -> (position, velocity, user force)."""

    def __init__(self, config: ScenarioConfig):
        self.config = config
        self.replay = None
        if config.kind is Scenario.REPLAY:
            self.replay = (
                config.replay if config.replay is not None else load_replay_csv(config.replay_path)
            )
        if config.kind is Scenario.CIRCLE:
            n = config.direction
            helper = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
            u = np.cross(n, helper)
            self._u = u / np.linalg.norm(u)
            self._w = np.cross(n, self._u)
        self._zero = np.zeros(3)

    def __call__(self, t: float):
        c = self.config
        kind = c.kind
        if kind is Scenario.HOLD:
            return c.point.copy(), self._zero.copy(), self._zero.copy()
        if kind is Scenario.PRESS:
            travel_time = c.depth_m / c.speed_m_per_s
            t1 = c.start_delay_s
            t2 = t1 + travel_time
            t3 = t2 + c.hold_time_s
            t4 = t3 + travel_time
            push = c.user_force_n * c.direction
            if t < t1:
                return c.point.copy(), self._zero.copy(), self._zero.copy()
            if t < t2:
                return (
                    c.point + c.speed_m_per_s * (t - t1) * c.direction,
                    c.speed_m_per_s * c.direction,
                    push.copy(),
                )
            if t < t3:
                return c.point + c.depth_m * c.direction, self._zero.copy(), push.copy()
            if t < t4:
                return (
                    c.point + (c.depth_m - c.speed_m_per_s * (t - t3)) * c.direction,
                    -c.speed_m_per_s * c.direction,
                    self._zero.copy(),
                )
            return c.point.copy(), self._zero.copy(), self._zero.copy()
        if kind is Scenario.POKE:
            w = 2.0 * math.pi * c.frequency_hz
            return (
                c.point + c.amplitude_m * math.sin(w * t) * c.direction,
                c.amplitude_m * w * math.cos(w * t) * c.direction,
                self._zero.copy(),
            )
        if kind is Scenario.CIRCLE:
            w = 2.0 * math.pi * c.frequency_hz
            ct, st = math.cos(w * t), math.sin(w * t)
            return (
                c.point + c.radius_m * (ct * self._u + st * self._w),
                c.radius_m * w * (-st * self._u + ct * self._w),
                self._zero.copy(),
            )
        # REPLAY
        r = self.replay
        tt = r.time_s[0] + t
        if tt >= r.time_s[-1]:
            force = r.user_force_n[-1].copy() if r.user_force_n is not None else self._zero.copy()
            return r.position_m[-1].copy(), self._zero.copy(), force
        i = int(np.searchsorted(r.time_s, tt, side='right')) - 1
        i = max(0, i)
        t0, t1 = r.time_s[i], r.time_s[i + 1]
        a = (tt - t0) / (t1 - t0)
        p = r.position_m[i] + a * (r.position_m[i + 1] - r.position_m[i])
        v = (r.position_m[i + 1] - r.position_m[i]) / (t1 - t0)
        if r.user_force_n is not None:
            f = r.user_force_n[i] + a * (r.user_force_n[i + 1] - r.user_force_n[i])
        else:
            f = self._zero.copy()
        return p, v, f


class MockDevice(HapticDevice):
    """Scripted device with Touch-like nominal limits.

    Args:
        scenario: The motion (a ScenarioConfig, or a Scenario / name for its
            defaults).
        clock: Time source [s]; scenario time is ``clock() - clock()@start``.
            Inject a fake clock to step time in tests.
        model_name: Reported model.
        max_force_n: Nominal peak force [N].
        max_continuous_force_n: Nominal continuous force [N] (the safety clamp).
        damping_ns_per_m: Device damping for the passivity bound [N s/m].
        max_stiffness_n_per_m: Nominal max stiffness [N/m] or None.
        workspace: Workspace box, default 160 x 70 x 120 mm around the origin.
        fault_after_s: Raise DeviceFault (HD_DEVICE_FAULT) from read() and
            write_force() once this much scenario time has passed; None: never.
        record_limit: Most forces kept in the record (later ones are counted
            in ``dropped_record_count``).
    """

    def __init__(
        self,
        scenario=Scenario.HOLD,
        *,
        clock: Callable[[], float] = time.monotonic,
        model_name: str = 'mock Touch',
        max_force_n: float = 3.3,
        max_continuous_force_n: float = 0.88,
        damping_ns_per_m: float = 4.0,
        max_stiffness_n_per_m: Optional[float] = 400.0,
        workspace: Optional[WorkspaceBox] = None,
        fault_after_s: Optional[float] = None,
        record_limit: int = 600_000,
    ):
        if isinstance(scenario, ScenarioConfig):
            self.scenario = scenario
        else:
            self.scenario = ScenarioConfig(kind=Scenario.parse(scenario))
        if not callable(clock):
            raise TypeError('clock must be a callable returning seconds')
        self._clock = clock
        positive = dict(lo=0.0, lo_open=True)
        max_force = check_real('max_force_n', max_force_n, **positive)
        max_cont = check_real('max_continuous_force_n', max_continuous_force_n, **positive)
        if max_cont > max_force:
            raise ValueError('max_continuous_force_n must not exceed max_force_n')
        self._nominal = NominalData(
            model_name=str(model_name),
            max_force_n=max_force,
            max_continuous_force_n=max_cont,
            damping_ns_per_m=check_real('damping_ns_per_m', damping_ns_per_m, lo=0.0),
            max_stiffness_n_per_m=(
                None
                if max_stiffness_n_per_m is None
                else check_real('max_stiffness_n_per_m', max_stiffness_n_per_m, **positive)
            ),
            workspace=workspace
            or WorkspaceBox(np.array([-0.08, -0.035, -0.06]), np.array([0.08, 0.035, 0.06])),
        )
        self._fault_after = (
            None if fault_after_s is None else check_real('fault_after_s', fault_after_s, lo=0.0)
        )
        self._record_limit = check_int('record_limit', record_limit, lo=0)
        self._trajectory = _Trajectory(self.scenario)
        self._t0: Optional[float] = None
        self._motion_t0: Optional[float] = None  # scenario time the motion starts at
        self._fault: Optional[DeviceFault] = None
        self._chunks: list[np.ndarray] = []
        self._chunk = np.empty((4096, 4))
        self._chunk_fill = 0
        self._record_count = 0
        self.dropped_record_count = 0
        self._last_force = np.zeros(3)
        self._rotation = np.eye(3)

    @property
    def fault(self) -> Optional[DeviceFault]:
        return self._fault

    @property
    def started(self) -> bool:
        """True between start() and stop()."""
        return self._t0 is not None

    # --- life cycle ---
    def start(self) -> None:
        """Start the scenario clock (scenario time 0 is now)."""
        self._t0 = float(self._clock())
        self._motion_t0 = None if self.scenario.start_on_reply else 0.0
        self._fault = None
        self._last_force = np.zeros(3)

    def stop(self) -> None:
        """Record a final zero force and stop. Safe to call twice."""
        if self._t0 is not None:
            self._record(self._scenario_time(), np.zeros(3))
        self._last_force = np.zeros(3)
        self._t0 = None

    def scenario_time(self) -> float:
        """Seconds since start() on the injected clock."""
        if self._t0 is None:
            raise RuntimeError('MockDevice is not started; call start() first')
        return self._scenario_time()

    def _scenario_time(self) -> float:
        return float(self._clock()) - self._t0

    @property
    def waiting_for_reply(self) -> bool:
        """True while a ``start_on_reply`` scenario holds its start pose."""
        return self._t0 is not None and self._motion_t0 is None

    def on_first_reply(self) -> None:
        """Start a ``start_on_reply`` scenario's motion now (later calls do nothing)."""
        if self.waiting_for_reply:
            self._motion_t0 = self._scenario_time()

    def _check_fault(self, t: float) -> None:
        if self._fault is not None:
            raise self._fault
        if self._fault_after is not None and t >= self._fault_after:
            self._fault = DeviceFault('mock device fault', [MOCK_DEVICE_FAULT])
            self._last_force = np.zeros(3)
            self._record(t, self._last_force)
            raise self._fault

    def read(self) -> DeviceSample:
        """Sample the scripted trajectory at the current clock time."""
        if self._t0 is None:
            raise RuntimeError('MockDevice is not started; call start() first')
        t = self._scenario_time()
        self._check_fault(t)
        motion_t = 0.0 if self._motion_t0 is None else t - self._motion_t0
        p, v, f = self._trajectory(motion_t)
        return DeviceSample(
            position=p,
            velocity=v,
            rotation=self._rotation.copy(),
            buttons=0,
            timestamp=t,
            user_force=f,
        )

    def write_force(self, force) -> None:
        """Record the force [N], shape (3,), with the current scenario time."""
        if self._t0 is None:
            raise RuntimeError('MockDevice is not started; call start() first')
        f = np.asarray(force, dtype=float).reshape(-1)
        if f.shape != (3,):
            raise ValueError(f'force must have shape (3,), got {np.shape(force)}')
        t = self._scenario_time()
        self._check_fault(t)
        self._last_force = f.copy()
        self._record(t, f)

    @property
    def last_force(self) -> np.ndarray:
        """The last force written [N], shape (3,)."""
        return self._last_force.copy()

    # --- force record ---
    def _record(self, t: float, f: np.ndarray) -> None:
        if self._record_count >= self._record_limit:
            self.dropped_record_count += 1
            return
        row = self._chunk[self._chunk_fill]
        row[0] = t
        row[1:] = f
        self._chunk_fill += 1
        self._record_count += 1
        if self._chunk_fill == self._chunk.shape[0]:
            self._chunks.append(self._chunk)
            self._chunk = np.empty_like(self._chunk)
            self._chunk_fill = 0

    def recorded_forces(self) -> np.ndarray:
        """Every force written so far, rows ``(t [s], fx, fy, fz [N])``, shape (n, 4), a copy."""
        parts = self._chunks + [self._chunk[: self._chunk_fill]]
        return np.concatenate(parts, axis=0) if parts else np.empty((0, 4))

    def save_recorded_forces(self, path: str) -> None:
        """Write the force record as CSV ``t,fx,fy,fz``."""
        data = self.recorded_forces()
        np.savetxt(path, data, delimiter=',', header='t,fx,fy,fz', comments='', fmt='%.9g')
