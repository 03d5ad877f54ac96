"""In-process co-simulation of the teleoperation loop on a fake clock: no ROS, no threads.

One run ticks :class:`haptic_bridge.servo_core.ServoCore` at the servo rate (1 kHz) and
steps a :class:`deformable_sim.scene.Scene` at the simulator's rate (300 Hz by default),
with the poses and the replies travelling between them through :class:`DelayLine` s
(latency plus seeded uniform jitter, so replies may overtake each other). What each
side does is what the nodes do:

- the bridge side publishes the device position every ``pose_period_s`` (1 ms) and
  writes every reply that arrives into the servo's proxy block, in arrival order, as
  ``bridge_node`` does (``haptic/contact`` through
  :func:`haptic_bridge.shared.pack_contact_model`, proxy and free-space flag in the
  same block); the real bridge keeps the reply that arrived last, not the newest by
  sequence (``bridge_node._on_contact`` has no order check; the local model ignores a
  model older than the one it renders, :mod:`haptic_bridge.local_model`);
  ``keep_newest_reply`` makes the co-simulation drop an older reply before the exchange
  instead;
- the simulator side steps every ``1 / sim_rate_hz`` with the newest pose delivered by
  then (none for ``sim_input_timeout_s``: the tool is released, as
  ``simulator_node``'s ``input.timeout_s``), and sends each answer (proxy, force,
  contact model, its sequence number) back ``sim_compute_s`` after the step time;
  each step is ``1 / sim_rate_hz`` long, or, with ``step_time`` 'pose_stamps', the time
  between the stamps of the poses it answers (:class:`deformable_sim.step_clock.StepClock`,
  as ``simulator_node``'s ``step_time``).

The device is pluggable (:class:`CosimDevice`): :class:`PrescribedDevice` plays a
position and velocity per tick whatever the force; a hand model (device dynamics
driven by the rendered force) implements ``reset`` and ``advance``. Per tick the run
records time, device position and velocity, the rendered force, the newest reply the
servo holds (its sequence, proxy and in-contact flag) and the power the device puts
into the hand, ``F . v`` [W] (:class:`CosimRecord`).

Usage::

    cosim = TeleopCosim(scene, PrescribedDevice(positions, velocities), CosimConfig())
    record = cosim.run(ticks)
"""
from __future__ import annotations

import dataclasses
import heapq
import math
from typing import Optional, Protocol

import numpy as np

from deformable_haptics_common.validation import check_choice, check_int, check_real
from deformable_sim.step_clock import PosePredictor, StepClock, StepTime, check_step_time
from haptic_bridge.device import DeviceSample
from haptic_bridge.servo_core import ServoConfig, ServoCore
from haptic_bridge.shared import PROXY_SLOTS, pack_contact_model

__all__ = ['DelayConfig', 'DelayLine', 'CosimConfig', 'CosimDevice', 'PrescribedDevice',
           'CosimRecord', 'TeleopCosim']

_IDENTITY = np.eye(3)


@dataclasses.dataclass(frozen=True)
class DelayConfig:
    """One direction's transport delay.

    Attributes:
        latency_s: fixed delay [s], 0..1.
        jitter_s: extra delay drawn uniformly from [0, jitter_s] per message [s], 0..1;
            messages may then arrive out of order.
    """

    latency_s: float = 0.0
    jitter_s: float = 0.0

    def __post_init__(self):
        check_real('latency_s', self.latency_s, lo=0.0, hi=1.0)
        check_real('jitter_s', self.jitter_s, lo=0.0, hi=1.0)


class DelayLine:
    """Messages delivered ``latency + U(0, jitter)`` after they are sent (seeded).

    Args:
        config: latency and jitter.
        rng: the random generator drawing the jitter.
    """

    def __init__(self, config: DelayConfig, rng: np.random.Generator):
        self.config = config
        self._rng = rng
        self._queue: list = []
        self._count = 0
        self.sent = 0
        self.reordered = 0          # delivered before a message sent earlier
        self._last_sent_delivered = -1

    def send(self, time_s: float, item) -> float:
        """Queue ``item`` sent at ``time_s`` [s]; returns its delivery time [s]."""
        c = self.config
        due = time_s + c.latency_s + (float(self._rng.uniform(0.0, c.jitter_s))
                                      if c.jitter_s > 0.0 else 0.0)
        heapq.heappush(self._queue, (due, self._count, item))
        self._count += 1
        self.sent += 1
        return due

    def deliver(self, now_s: float) -> list:
        """The items due by ``now_s`` [s], in delivery order."""
        out = []
        while self._queue and self._queue[0][0] <= now_s:
            _, order, item = heapq.heappop(self._queue)
            if order < self._last_sent_delivered:
                self.reordered += 1
            self._last_sent_delivered = max(self._last_sent_delivered, order)
            out.append(item)
        return out

    def __len__(self) -> int:
        return len(self._queue)


class CosimDevice(Protocol):
    """The device side of a co-simulation (a prescribed trajectory or a hand model).

    ``reset(period_s)`` returns the first sample; ``advance(force_n, dt)`` applies the
    force rendered this tick [N], shape (3,), for ``dt`` [s] and returns the next
    sample (position [m] and velocity [m/s] in the device frame).
    """

    def reset(self, period_s: float) -> DeviceSample:
        ...

    def advance(self, force_n: np.ndarray, dt: float) -> DeviceSample:
        ...


class PrescribedDevice:
    """A device that plays a trajectory, whatever force it renders.

    Args:
        positions: device position per tick [m], (N, 3).
        velocities: velocity per tick [m/s], (N, 3); None: finite differences of the
            positions at the servo period.
    """

    def __init__(self, positions, velocities=None):
        self.positions = np.array(positions, dtype=float)
        if self.positions.ndim != 2 or self.positions.shape[1] != 3 or not len(self.positions):
            raise ValueError(f'positions must have shape (N, 3) with N >= 1, got '
                             f'{self.positions.shape}')
        self.velocities = None if velocities is None else np.array(velocities, dtype=float)
        if self.velocities is not None and self.velocities.shape != self.positions.shape:
            raise ValueError(f'velocities must have the shape of positions '
                             f'{self.positions.shape}, got {self.velocities.shape}')
        if not np.all(np.isfinite(self.positions)) or (
                self.velocities is not None and not np.all(np.isfinite(self.velocities))):
            raise ValueError('positions and velocities must be finite')
        self._i = 0
        self._t = 0.0

    def __len__(self) -> int:
        return len(self.positions)

    def _sample(self) -> DeviceSample:
        i = min(self._i, len(self.positions) - 1)
        return DeviceSample(position=self.positions[i].copy(), velocity=self.velocities[i].copy(),
                            rotation=_IDENTITY, buttons=0, timestamp=self._t)

    def reset(self, period_s: float) -> DeviceSample:
        if self.velocities is None:
            self.velocities = np.gradient(self.positions, period_s, axis=0) \
                if len(self.positions) > 1 else np.zeros_like(self.positions)
        self._i, self._t = 0, 0.0
        return self._sample()

    def advance(self, force_n: np.ndarray, dt: float) -> DeviceSample:
        self._i += 1
        self._t += dt
        return self._sample()


@dataclasses.dataclass(frozen=True)
class CosimConfig:
    """Rates, delays and device data of a co-simulation.

    Attributes:
        servo: the bridge's servo settings (its ``local_model`` picks the scheme).
        servo_period_s: servo tick [s].
        sim_rate_hz: simulator steps per second (dt = 1 / rate).
        pose_period_s: haptic/pose publish period [s] (the bridge's pose_rate_hz).
        pose_delay, reply_delay: transport delay bridge -> simulator and back.
        sim_compute_s: time from a step's start to its reply leaving [s].
        sim_input_timeout_s: no pose delivered for this long: the tool is released [s].
        keep_newest_reply: drop a reply older (by sequence) than one already written;
            False: the last to arrive wins, as ``bridge_node`` does.
        max_continuous_force_n, device_damping_ns_per_m, max_stiffness_n_per_m: the
            device's nominal data (default: the mock device's, a Phantom Omni class).
        free_space_tolerance_m: a reply's proxy this close to the pose it answers means
            free space (the bridge's ``coupling.free_space_tolerance_m``) [m].
        seed: seeds the jitter.
        step_time: :class:`~deformable_sim.step_clock.StepTime` of the simulator's steps
            (AUTO: as ``simulator_node``'s default, resolved for the scene's integrator).
        lead_s: the simulator answers each pose's point this far after its stamp
            (:class:`~deformable_sim.step_clock.PosePredictor`, the node's
            ``tool.lead_s``) [s]; 0: the pose's own point.
    """

    servo: ServoConfig = dataclasses.field(default_factory=ServoConfig)
    servo_period_s: float = 1e-3
    sim_rate_hz: float = 300.0
    pose_period_s: float = 1e-3
    pose_delay: DelayConfig = dataclasses.field(default_factory=DelayConfig)
    reply_delay: DelayConfig = dataclasses.field(default_factory=DelayConfig)
    sim_compute_s: float = 0.0
    sim_input_timeout_s: float = 0.1
    keep_newest_reply: bool = False
    max_continuous_force_n: float = 0.88
    device_damping_ns_per_m: float = 4.0
    max_stiffness_n_per_m: Optional[float] = 400.0
    free_space_tolerance_m: float = 1e-4
    seed: int = 0
    step_time: StepTime | str = StepTime.FIXED
    lead_s: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, 'step_time', check_choice('step_time', self.step_time,
                                                           StepTime))
        check_real('servo_period_s', self.servo_period_s, lo=1e-5, hi=0.1)
        check_real('sim_rate_hz', self.sim_rate_hz, lo=1.0, hi=1e5)
        check_real('pose_period_s', self.pose_period_s, lo=1e-5, hi=1.0)
        check_real('sim_compute_s', self.sim_compute_s, lo=0.0, hi=1.0)
        check_real('sim_input_timeout_s', self.sim_input_timeout_s, lo=0.0, lo_open=True)
        check_real('free_space_tolerance_m', self.free_space_tolerance_m, lo=0.0, hi=0.01)
        check_int('seed', self.seed, lo=0)
        check_real('lead_s', self.lead_s, lo=0.0, hi=0.05)
        if not isinstance(self.servo, ServoConfig):
            raise TypeError(f'servo must be a ServoConfig, got {type(self.servo).__name__}')


@dataclasses.dataclass
class CosimRecord:
    """Per-tick record of a run (N ticks), device frame, SI units.

    Attributes:
        time_s: tick time [s], (N,).
        position_m, velocity_m_s: device sample used by the tick, (N, 3).
        force_n: force the servo rendered (after its safety layer) [N], (N, 3).
        power_w: ``force . velocity`` [W], (N,): > 0 when the device pushes the hand
            along its motion (energy into the hand).
        reply_sequence: sequence of the reply in the proxy block (-1: none yet), (N,).
        reply_proxy_m: that reply's proxy [m], (N, 3) (NaN before the first).
        reply_force_n: that reply's force k_c (proxy - tool) [N], (N, 3) (NaN before).
        reply_in_contact: that reply's contact flag, (N,).
        reply_arrival_s: arrival time of each reply the servo received [s], (R,).
        reply_sent_s: when each of those left the simulator [s], (R,).
        sim_time_s: time of each simulator step [s], (S,).
        sim_answered: whether that step had a pose to answer, (S,).
        sim_force_n: force in that step's reply [N] (NaN without), (S, 3).
        sim_proxy_m: proxy in that step's reply [m] (NaN without), (S, 3).
        sim_tool_m: the pose that step answered [m] (NaN without), (S, 3).
        sim_pose_time_s: when that pose was sent, its stamp [s] (NaN without), (S,).
        replies_reordered, replies_dropped_older: replies that overtook an earlier one;
            replies dropped as older than one written (``keep_newest_reply``).
        stiffness_n_per_m, damping_ns_per_m: the gains the servo rendered.
    """

    time_s: np.ndarray
    position_m: np.ndarray
    velocity_m_s: np.ndarray
    force_n: np.ndarray
    power_w: np.ndarray
    reply_sequence: np.ndarray
    reply_proxy_m: np.ndarray
    reply_force_n: np.ndarray
    reply_in_contact: np.ndarray
    reply_arrival_s: np.ndarray
    reply_sent_s: np.ndarray
    sim_time_s: np.ndarray
    sim_answered: np.ndarray
    sim_force_n: np.ndarray
    sim_proxy_m: np.ndarray
    sim_tool_m: np.ndarray
    sim_pose_time_s: np.ndarray
    replies_reordered: int = 0
    replies_dropped_older: int = 0
    stiffness_n_per_m: float = 0.0
    damping_ns_per_m: float = 0.0

    def injected_energy_j(self, period_s: float) -> float:
        """Net energy the device put into the hand [J]: sum of ``F . v`` dt."""
        return float(self.power_w.sum() * period_s)


class TeleopCosim:
    """ServoCore at the servo rate + Scene at the simulator rate, over delay lines.

    Args:
        scene: the simulator's scene (contact interaction); its coupling stiffness is
            set to the k the servo renders, as the bridge's ``haptic/coupling``
            announcement does, unless ``sim_coupling_n_per_m`` is given.
        device: the device side (:class:`CosimDevice`).
        config: rates, delays, servo settings.
        sim_coupling_n_per_m: the k_c the simulator solves its proxy with [N/m];
            None: the servo's rendered k (the contract).
    """

    def __init__(self, scene, device: CosimDevice, config: CosimConfig | None = None, *,
                 sim_coupling_n_per_m: Optional[float] = None):
        self.config = config or CosimConfig()
        c = self.config
        self.scene = scene
        self.device = device
        self.core = ServoCore(c.servo, max_continuous_force_n=c.max_continuous_force_n,
                              device_damping_ns_per_m=c.device_damping_ns_per_m,
                              period_s=c.servo_period_s,
                              max_stiffness_n_per_m=c.max_stiffness_n_per_m)
        k_sim = self.core.stiffness_n_per_m if sim_coupling_n_per_m is None \
            else check_real('sim_coupling_n_per_m', sim_coupling_n_per_m, lo=0.0, lo_open=True)
        scene.set_coupling_stiffness(k_sim)
        rng = np.random.default_rng(c.seed)
        self.poses = DelayLine(c.pose_delay, rng)
        self.replies = DelayLine(c.reply_delay, rng)

    def run(self, ticks: int) -> CosimRecord:
        """Run ``ticks`` servo ticks from t = 0; returns the per-tick record."""
        ticks = check_int('ticks', ticks, lo=1)
        c, core, scene = self.config, self.core, self.scene
        period, sim_dt = c.servo_period_s, 1.0 / c.sim_rate_hz
        n = ticks
        rec = dict(time_s=np.zeros(n), position_m=np.zeros((n, 3)),
                   velocity_m_s=np.zeros((n, 3)), force_n=np.zeros((n, 3)),
                   power_w=np.zeros(n), reply_sequence=np.full(n, -1, dtype=np.int64),
                   reply_proxy_m=np.full((n, 3), np.nan), reply_force_n=np.full((n, 3), np.nan),
                   reply_in_contact=np.zeros(n, dtype=bool))
        sim_steps = int(math.floor((ticks - 1) * period / sim_dt + 1e-9)) + 1
        sim = dict(sim_time_s=np.zeros(sim_steps), sim_answered=np.zeros(sim_steps, dtype=bool),
                   sim_force_n=np.full((sim_steps, 3), np.nan),
                   sim_proxy_m=np.full((sim_steps, 3), np.nan),
                   sim_tool_m=np.full((sim_steps, 3), np.nan),
                   sim_pose_time_s=np.full(sim_steps, np.nan))
        arrivals, sent_times = [], []
        block = np.zeros(PROXY_SLOTS)
        have_block = False
        latest_pose: Optional[np.ndarray] = None
        latest_pose_time = -math.inf      # when it was delivered [s]
        latest_pose_stamp = math.nan      # when it was sent [s]
        next_pose_time = 0.0
        sim_step = 0
        written_sequence = -1
        dropped_older = 0
        current = (-1, np.full(3, np.nan), np.full(3, np.nan), False)
        clock = StepClock(sim_dt, check_step_time(c.step_time, scene.sim.integrator.kind.value))
        lead = PosePredictor(c.lead_s)
        sample = self.device.reset(period)
        for i in range(ticks):
            now = i * period
            # Bridge: publish the device position at the pose rate.
            if now + 1e-12 >= next_pose_time:
                self.poses.send(now, (now, sample.position.copy()))
                next_pose_time += c.pose_period_s
            # Simulator: its steps due by now, each with the newest pose delivered by then.
            while sim_step < sim_steps and sim_step * sim_dt <= now + 1e-12:
                t_step = sim_step * sim_dt
                for stamp, position in self.poses.deliver(t_step):
                    latest_pose, latest_pose_time, latest_pose_stamp = position, t_step, stamp
                fresh = latest_pose if t_step - latest_pose_time <= c.sim_input_timeout_s \
                    else None
                h = clock.advance(None if fresh is None else latest_pose_stamp)
                answer = None if fresh is None else lead.predict(fresh, latest_pose_stamp)
                reply = scene.step(answer, None, h)
                sim['sim_time_s'][sim_step] = t_step
                if reply.answered and answer is not fresh and not reply.in_contact:
                    # as simulator_node: free space answers with the pose sent
                    reply = dataclasses.replace(reply, proxy_device=fresh.copy())
                if reply.answered:
                    sim['sim_answered'][sim_step] = True
                    sim['sim_force_n'][sim_step] = reply.force_device
                    sim['sim_proxy_m'][sim_step] = reply.proxy_device
                    sim['sim_tool_m'][sim_step] = answer
                    sim['sim_pose_time_s'][sim_step] = latest_pose_stamp
                    self.replies.send(t_step + c.sim_compute_s,
                                      (sim_step, t_step + c.sim_compute_s, fresh.copy(), reply))
                sim_step += 1
            # Bridge: replies that arrived, in arrival order, into the proxy block.
            for sequence, sent, tool, reply in self.replies.deliver(now):
                if c.keep_newest_reply and sequence < written_sequence:
                    dropped_older += 1
                    continue
                written_sequence = max(written_sequence, sequence)
                _write_reply(block, reply, tool, sequence, now, c.free_space_tolerance_m)
                have_block = True
                arrivals.append(now)
                sent_times.append(sent)
                current = (sequence, reply.proxy_device, reply.force_device, reply.in_contact)
            # Servo: one tick.
            force = core.step(sample, now=now, proxy=block if have_block else None)
            rec['time_s'][i] = now
            rec['position_m'][i] = sample.position
            rec['velocity_m_s'][i] = sample.velocity
            rec['force_n'][i] = force
            rec['power_w'][i] = float(force @ sample.velocity)
            rec['reply_sequence'][i] = current[0]
            rec['reply_proxy_m'][i] = current[1]
            rec['reply_force_n'][i] = current[2]
            rec['reply_in_contact'][i] = current[3]
            sample = self.device.advance(force, period)
        return CosimRecord(**rec, **sim, reply_arrival_s=np.array(arrivals),
                           reply_sent_s=np.array(sent_times),
                           replies_reordered=self.replies.reordered,
                           replies_dropped_older=dropped_older,
                           stiffness_n_per_m=core.stiffness_n_per_m,
                           damping_ns_per_m=core.damping_ns_per_m)


def _write_reply(block: np.ndarray, reply, tool: np.ndarray, sequence: int, now: float,
                 tolerance_m: float) -> None:
    """The bridge's handling of one reply: proxy, free-space flag and contact model.

    Free space as :class:`~haptic_bridge.replies.ReplyMatcher` says: the proxy within
    ``tolerance_m`` of the pose it answers.
    """
    free = 1.0 if float(np.linalg.norm(reply.proxy_device - tool)) <= tolerance_m else 0.0
    model = reply.contact
    if model is not None:
        pack_contact_model(block, in_contact=bool(model.in_contact), tool=model.tool_position,
                           proxy=model.proxy, normal=model.normal,
                           stiffness=model.tissue_stiffness_n_per_m,
                           coupling_n_per_m=model.coupling_stiffness_n_per_m,
                           friction_static=model.friction_static,
                           friction_kinetic=model.friction_kinetic, sticking=model.sticking,
                           sequence=sequence, receipt_time=now)
        # haptic/proxy: the reply's proxy; free space when it equals the pose it answers
        # (replies.ReplyMatcher).
        block[:3] = reply.proxy_device
        block[4] = free
        return
    block[:3] = reply.proxy_device
    block[3] = now
    block[4] = free
