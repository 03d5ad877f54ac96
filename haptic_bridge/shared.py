"""Lock-free exchange between the bridge and the servo loop (same or separate process).

One flat buffer holds:

* four seqlock blocks of float64 slots: ``proxy`` (the latest reply's proxy and,
  when the simulator sends one, its local contact model: :class:`ProxySlot`) and
  ``feedback`` (bridge writes, servo reads), ``output`` (servo writes the latest device sample,
  force and status; bridge reads) and ``settings`` (bridge writes the live
  servo settings after a parameter change; servo reads when its version moves);
* a few control words (stop request, state);
* two rings of per-tick figures (interval between ticks, tick work time)
  with a monotonically increasing write count.

:class:`ServoOutput` is the output block decoded (what the bridge reads).

The servo never waits on the bridge: a seqlock reader that finds a write in
progress retries a few times and otherwise keeps its previous value. This is
why a lock is not used: a Python writer holding a lock can lose the GIL to
another of its threads for a whole switch interval (5 ms) and stall the servo.

Each block has exactly one writer (the bridge side serialises its own
threads with a local lock). The protocol relies on stores becoming visible in
program order, which holds on x86-64 (TSO); on weakly ordered CPUs a torn read
of a block is possible in principle (values mixed from two consecutive
writes), which the consumers tolerate because consecutive values are close
and all are checked for finiteness.
"""

from __future__ import annotations

import dataclasses
import enum
from multiprocessing import shared_memory
from typing import Optional

import numpy as np

from haptic_bridge.device import DeviceSample

__all__ = ['OutputSlot', 'ProxySlot', 'SeqlockBlock', 'ServoOutput', 'ServoShared',
           'ServoState', 'SettingSlot', 'pack_contact_model']


class ProxySlot(enum.IntEnum):
    """Slot indices in the proxy block (all float64), device frame, SI units.

    The first five are the reply's proxy; from ``MODEL`` on, the local contact model
    of ``haptic/contact`` (:mod:`haptic_bridge.local_model`), all zero until one came.
    """

    POS = 0  # 0..2 proxy [m]
    RECEIPT_TIME = 3  # [s, monotonic] of the latest reply (proxy or model)
    FREE = 4  # 1.0: the simulator reports no contact (no spring)
    MODEL = 5  # 1.0: the slots below hold a contact model
    IN_CONTACT = 6  # 1.0: the model's proxy touches the surface
    TOOL = 7  # 7..9 the device point the model answers [m]
    MODEL_PROXY = 10  # 10..12 the model's proxy [m]
    NORMAL = 13  # 13..15 outward unit normal of the contact plane
    STIFFNESS = 16  # 16..24 tissue stiffness K_local [N/m], 3x3 row-major
    COUPLING = 25  # k_c the simulator solved with [N/m]
    FRICTION_STATIC = 26
    FRICTION_KINETIC = 27
    STICKING = 28  # 1.0: the proxy sticks
    SEQUENCE = 29  # the simulator's reply count (a new value: a new model)
    COUNT = 30


PROXY_SLOTS = int(ProxySlot.COUNT)
FEEDBACK_SLOTS = 4  # fx, fy, fz [N], receipt time [s, monotonic]


def pack_contact_model(out: np.ndarray, *, in_contact: bool, tool, proxy, normal, stiffness,
                       coupling_n_per_m: float, friction_static: float,
                       friction_kinetic: float, sticking: bool, sequence: int,
                       receipt_time: float) -> np.ndarray:
    """Write a contact model into a proxy block buffer ``out`` (PROXY_SLOTS,) and return it.

    Args:
        in_contact: the proxy touches the surface.
        tool, proxy, normal: device point, proxy [m] and unit normal, each (3,).
        stiffness: K_local [N/m], (3, 3) or (9,).
        coupling_n_per_m, friction_static, friction_kinetic, sticking: as in the message.
        sequence: the simulator's reply count.
        receipt_time: monotonic time it arrived [s].
    """
    S = ProxySlot
    out[S.POS : S.POS + 3] = tool if not in_contact else proxy
    out[S.RECEIPT_TIME] = receipt_time
    out[S.FREE] = 0.0 if in_contact else 1.0
    out[S.MODEL] = 1.0
    out[S.IN_CONTACT] = 1.0 if in_contact else 0.0
    out[S.TOOL : S.TOOL + 3] = tool
    out[S.MODEL_PROXY : S.MODEL_PROXY + 3] = proxy
    out[S.NORMAL : S.NORMAL + 3] = normal
    out[S.STIFFNESS : S.STIFFNESS + 9] = np.ravel(stiffness)
    out[S.COUPLING] = coupling_n_per_m
    out[S.FRICTION_STATIC] = friction_static
    out[S.FRICTION_KINETIC] = friction_kinetic
    out[S.STICKING] = 1.0 if sticking else 0.0
    out[S.SEQUENCE] = float(sequence)
    return out


class OutputSlot(enum.IntEnum):
    """Slot indices in the output block (all float64)."""

    POS = 0  # 0..2 position [m]
    VEL = 3  # 3..5 velocity [m/s]
    ROT = 6  # 6..14 rotation, row-major
    BUTTONS = 15
    DEVICE_TIME = 16  # device timestamp [s]
    USER_FORCE = 17  # 17..19 user force [N] (NaN when the device cannot tell)
    FORCE = 20  # 20..22 force written [N]
    TICK_TIME = 23  # monotonic time of the tick [s]
    TICK_COUNT = 24
    MISSED = 25  # ticks missed (intervals beyond one period)
    GAPS_5MS = 26  # intervals > 5 ms
    STALE = 27  # 1.0 when inputs were stale this tick
    CLAMP = 28  # 1.0 when the force clamp acted this tick
    SLEW = 29  # 1.0 when the slew limit acted this tick
    GAIN = 30  # ramp gain
    FAULTED = 31  # 1.0 after a device fault
    PEAK_FORCE = 32  # largest |force| written [N]
    CLAMP_COUNT = 33
    STALE_COUNT = 34
    NONFINITE_COUNT = 35
    MAX_INTERVAL = 36  # largest tick interval [s]
    STIFFNESS = 37  # rendered coupling stiffness k [N/m] (after the passivity clamp)
    DAMPING = 38  # rendered coupling damping b [N s/m]
    FORCE_CLAMP = 39  # force clamp in use [N]
    SETTINGS_VERSION = 40  # version of the settings block applied (0: the start-up config)
    INJECTED_ENERGY = 41  # net energy the device injected over the last second [J]
    ENERGY_LIMITED_COUNT = 42  # ticks the injected-energy bound shortened the force
    REVERSAL_BLOCKED_COUNT = 43  # ticks the reversal bound kept the force from flipping
    # The time-domain passivity observer and controller (haptic_bridge.passivity):
    TOTAL_INJECTED_ENERGY = 44  # net energy the device injected since the start [J]
    CONTACT_ENERGY = 45  # the controller's balance since the contact began [J] (<= 0 held)
    CREDIT_FORGOTTEN = 46  # credit the controller forgot in free space [J]
    PASSIVITY_REMOVED = 47  # predicted work the energy stages removed [J]
    PASSIVITY_LIMITED_COUNT = 48  # ticks the passivity controller shortened the force
    PASSIVITY_CONTROLLER = 49  # 1.0: the passivity controller runs
    COUNT = 50


class SettingSlot(enum.IntEnum):
    """Slot indices in the settings block: the servo settings that may change at run time."""

    STIFFNESS = 0  # requested k [N/m]
    DAMPING = 1  # requested b [N s/m]
    FEEDFORWARD_GAIN = 2
    PASSIVITY_MARGIN = 3
    MAX_FORCE = 4  # extra force clamp [N], 0 = the device's nominal continuous force
    INPUT_TIMEOUT = 5  # [s]
    RAMP_TIME = 6  # [s]
    SLEW_RATE = 7  # [N/s]
    MAX_INJECTED_POWER = 8  # [W]
    MAX_FORCE_REVERSALS = 9  # [1/s]
    COUNT = 10


@dataclasses.dataclass(frozen=True)
class ServoOutput:
    """Latest device sample and servo status, as read from the exchange.

    Attributes:
        sample: The device sample of the latest tick.
        force: Force written that tick [N], shape (3,).
        tick_time: Monotonic time of the tick [s].
        tick_count: Ticks so far.
        missed_ticks: Periods without a tick.
        gaps_over_5ms: Tick intervals longer than 5 ms.
        max_interval_s: Longest tick interval [s].
        stale: Inputs were stale that tick.
        clamp_active: The clamp acted that tick.
        slew_active: The slew limit acted that tick.
        gain: Ramp gain.
        faulted: A device fault stopped the output.
        peak_force_n: Largest |force| so far [N].
        clamp_count: Ticks with the clamp acting.
        stale_count: Ticks with stale inputs.
        nonfinite_count: Ticks zeroed for a NaN/inf command.
        stiffness_n_per_m: Coupling stiffness rendered [N/m] (after the passivity clamp).
        damping_ns_per_m: Coupling damping rendered [N s/m].
        force_clamp_n: Force clamp in use [N].
        settings_version: Version of the live settings the loop runs with (0: start-up).
        injected_energy_j: Net energy the device injected over the last second [J].
        energy_limited_count: Ticks the injected-energy bound shortened the force.
        reversal_blocked_count: Ticks the reversal bound kept the force from flipping.
        total_injected_energy_j: Net energy the device injected since the loop started
            [J], the passivity observer's total (negative: the hand did more work).
        contact_energy_j: The passivity controller's balance since the current contact
            began [J] (held at or below zero; positive: a debt being absorbed).
        credit_forgotten_j: Credit the controller forgot in free space [J].
        passivity_removed_j: Predicted work the energy stages removed [J].
        passivity_limited_count: Ticks the passivity controller shortened the force.
        passivity_controller: The passivity controller runs.
    """

    sample: DeviceSample
    force: np.ndarray
    tick_time: float
    tick_count: int
    missed_ticks: int
    gaps_over_5ms: int
    max_interval_s: float
    stale: bool
    clamp_active: bool
    slew_active: bool
    gain: float
    faulted: bool
    peak_force_n: float
    clamp_count: int
    stale_count: int
    nonfinite_count: int
    stiffness_n_per_m: float
    damping_ns_per_m: float
    force_clamp_n: float
    settings_version: int
    injected_energy_j: float = 0.0
    energy_limited_count: int = 0
    reversal_blocked_count: int = 0
    total_injected_energy_j: float = 0.0
    contact_energy_j: float = 0.0
    credit_forgotten_j: float = 0.0
    passivity_removed_j: float = 0.0
    passivity_limited_count: int = 0
    passivity_controller: bool = False

    @classmethod
    def from_slots(cls, v: np.ndarray) -> 'ServoOutput':
        """Decode an output block snapshot, shape (OutputSlot.COUNT,)."""
        S = OutputSlot
        uf = v[S.USER_FORCE : S.USER_FORCE + 3]
        sample = DeviceSample(
            position=v[S.POS : S.POS + 3].copy(),
            velocity=v[S.VEL : S.VEL + 3].copy(),
            rotation=v[S.ROT : S.ROT + 9].reshape(3, 3).copy(),
            buttons=int(v[S.BUTTONS]),
            timestamp=float(v[S.DEVICE_TIME]),
            user_force=None if np.isnan(uf[0]) else uf.copy(),
        )
        return cls(
            sample=sample,
            force=v[S.FORCE : S.FORCE + 3].copy(),
            tick_time=float(v[S.TICK_TIME]),
            tick_count=int(v[S.TICK_COUNT]),
            missed_ticks=int(v[S.MISSED]),
            gaps_over_5ms=int(v[S.GAPS_5MS]),
            max_interval_s=float(v[S.MAX_INTERVAL]),
            stale=bool(v[S.STALE]),
            clamp_active=bool(v[S.CLAMP]),
            slew_active=bool(v[S.SLEW]),
            gain=float(v[S.GAIN]),
            faulted=bool(v[S.FAULTED]),
            peak_force_n=float(v[S.PEAK_FORCE]),
            clamp_count=int(v[S.CLAMP_COUNT]),
            stale_count=int(v[S.STALE_COUNT]),
            nonfinite_count=int(v[S.NONFINITE_COUNT]),
            stiffness_n_per_m=float(v[S.STIFFNESS]),
            damping_ns_per_m=float(v[S.DAMPING]),
            force_clamp_n=float(v[S.FORCE_CLAMP]),
            settings_version=int(v[S.SETTINGS_VERSION]),
            injected_energy_j=float(v[S.INJECTED_ENERGY]),
            energy_limited_count=int(v[S.ENERGY_LIMITED_COUNT]),
            reversal_blocked_count=int(v[S.REVERSAL_BLOCKED_COUNT]),
            total_injected_energy_j=float(v[S.TOTAL_INJECTED_ENERGY]),
            contact_energy_j=float(v[S.CONTACT_ENERGY]),
            credit_forgotten_j=float(v[S.CREDIT_FORGOTTEN]),
            passivity_removed_j=float(v[S.PASSIVITY_REMOVED]),
            passivity_limited_count=int(v[S.PASSIVITY_LIMITED_COUNT]),
            passivity_controller=bool(v[S.PASSIVITY_CONTROLLER]),
        )


class ServoState(enum.IntEnum):
    """Life-cycle word of the servo side."""

    STARTING = 0
    RUNNING = 1
    FAILED = 2
    FAULTED = 3
    STOPPED = 4


class SeqlockBlock:
    """Single-writer, many-reader seqlock over ``n`` float64 slots.

    Args:
        buf: Writable buffer (bytearray or shared memory ``buf``).
        offset: Byte offset, multiple of 8.
        n: Number of float64 slots.
    """

    def __init__(self, buf, offset: int, n: int):
        self._seq = np.ndarray((1,), dtype=np.uint64, buffer=buf, offset=offset)
        self._data = np.ndarray((n,), dtype=np.float64, buffer=buf, offset=offset + 8)
        self.n = n

    @staticmethod
    def nbytes(n: int) -> int:
        """Bytes needed for ``n`` slots."""
        return 8 + 8 * n

    def write(self, values) -> None:
        """Publish ``values``, shape (m,), m <= n: the first m slots (the rest keep
        theirs, e.g. a proxy without a contact model). Only one thread/process may write
        a block.
        """
        s = int(self._seq[0])
        self._seq[0] = s + 1  # odd: write in progress
        self._data[: len(values)] = values
        self._seq[0] = s + 2

    def read(self, out: np.ndarray, *, tries: int = 8) -> bool:
        """Copy a consistent snapshot into ``out``, shape (n,).

        Returns:
            True on success; False (``out`` untouched) when every try met a
            write in progress or nothing has been written yet.
        """
        for _ in range(tries):
            s1 = int(self._seq[0])
            if s1 == 0:
                return False
            if s1 & 1:
                continue
            snap = self._data.copy()
            if int(self._seq[0]) == s1:
                out[:] = snap
                return True
        return False

    @property
    def version(self) -> int:
        """Number of completed writes."""
        return int(self._seq[0]) // 2


class ServoShared:
    """The exchange buffer, over a bytearray (same process) or named shared memory.

    Args:
        ring_size: Entries in each per-tick ring (65536 = 65 s at 1 kHz).
        name: Attach to an existing shared-memory block of this name;
            None creates a new one (with ``shared=True``) or a private one.
        shared: Create the block in shared memory (for a servo process).
    """

    _CONTROL_WORDS = 4  # stop request, state, ring count, spare

    def __init__(
        self, *, ring_size: int = 65536, name: Optional[str] = None, shared: bool = False
    ):
        if ring_size < 16:
            raise ValueError('ring_size must be >= 16')
        self.ring_size = int(ring_size)
        size = (
            SeqlockBlock.nbytes(PROXY_SLOTS)
            + SeqlockBlock.nbytes(FEEDBACK_SLOTS)
            + SeqlockBlock.nbytes(OutputSlot.COUNT)
            + SeqlockBlock.nbytes(SettingSlot.COUNT)
            + 8 * self._CONTROL_WORDS
            + 2 * 8 * self.ring_size
        )
        self._shm: Optional[shared_memory.SharedMemory] = None
        self._owner = False
        if name is not None:
            self._shm = shared_memory.SharedMemory(name=name)
            # Python < 3.13 registers attached blocks with the resource tracker
            # too; a spawned servo process shares its parent's tracker, whose
            # registry is a set, so the creator's unlink still balances it.
            buf = self._shm.buf
        elif shared:
            self._shm = shared_memory.SharedMemory(create=True, size=size)
            self._owner = True
            buf = self._shm.buf
            buf[:size] = bytes(size)
        else:
            buf = bytearray(size)
        self._buf = buf
        off = 0
        self.proxy = SeqlockBlock(buf, off, PROXY_SLOTS)
        off += SeqlockBlock.nbytes(PROXY_SLOTS)
        self.feedback = SeqlockBlock(buf, off, FEEDBACK_SLOTS)
        off += SeqlockBlock.nbytes(FEEDBACK_SLOTS)
        self.output = SeqlockBlock(buf, off, OutputSlot.COUNT)
        off += SeqlockBlock.nbytes(OutputSlot.COUNT)
        self.settings = SeqlockBlock(buf, off, SettingSlot.COUNT)
        off += SeqlockBlock.nbytes(SettingSlot.COUNT)
        self._control = np.ndarray((self._CONTROL_WORDS,), dtype=np.int64, buffer=buf, offset=off)
        off += 8 * self._CONTROL_WORDS
        self.interval_ring = np.ndarray(
            (self.ring_size,), dtype=np.float64, buffer=buf, offset=off
        )
        off += 8 * self.ring_size
        self.work_ring = np.ndarray((self.ring_size,), dtype=np.float64, buffer=buf, offset=off)

    @property
    def name(self) -> Optional[str]:
        """Shared-memory name to attach from another process (None if private)."""
        return self._shm.name if self._shm is not None else None

    # --- control words ---
    @property
    def stop_requested(self) -> bool:
        """Set by the bridge to end the servo loop."""
        return bool(self._control[0])

    def request_stop(self) -> None:
        """Ask the servo loop to stop (it zeroes the force first)."""
        self._control[0] = 1

    @property
    def state(self) -> ServoState:
        """Life-cycle state written by the servo side."""
        return ServoState(int(self._control[1]))

    @state.setter
    def state(self, value: ServoState) -> None:
        self._control[1] = int(value)

    # --- rings ---
    @property
    def ring_count(self) -> int:
        """Ticks recorded so far (the rings hold the last ``ring_size``)."""
        return int(self._control[2])

    def push_tick(self, interval_s: float, work_s: float) -> None:
        """Record one tick's interval and work time (servo side only)."""
        i = int(self._control[2])
        j = i % self.ring_size
        self.interval_ring[j] = interval_s
        self.work_ring[j] = work_s
        self._control[2] = i + 1

    def recent_ticks(self, count: Optional[int] = None, *, since: Optional[int] = None):
        """Copy recent ring entries, oldest first.

        Args:
            count: Most entries to return (default: all the ring holds).
            since: Return only entries recorded after this ring count.

        Returns:
            ``(intervals [s], work [s], ring_count)``; the arrays have the same
            shape (m,).
        """
        total = self.ring_count
        avail = min(total, self.ring_size)
        if since is not None:
            avail = min(avail, max(0, total - since))
        if count is not None:
            avail = min(avail, int(count))
        idx = np.arange(total - avail, total) % self.ring_size
        return self.interval_ring[idx].copy(), self.work_ring[idx].copy(), total

    def close(self, *, unlink: bool = False) -> None:
        """Detach; unlink if this object created the shared memory or ``unlink`` is set
        (the servo process outliving its bridge is the block's last user).
        """
        # Drop the numpy views before closing or SharedMemory refuses (exported buffers).
        for attr in ('proxy', 'feedback', 'output', 'settings'):
            setattr(self, attr, None)
        self._control = None
        self.interval_ring = None
        self.work_ring = None
        self._buf = None
        if self._shm is not None:
            shm, self._shm = self._shm, None
            try:
                shm.close()
            finally:
                if self._owner:
                    shm.unlink()
                elif unlink:
                    try:
                        shm.unlink()
                    except FileNotFoundError:  # its creator was faster
                        pass
