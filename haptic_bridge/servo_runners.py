"""Where the servo loop runs, behind one interface: :class:`ServoRunner`.

* :class:`ServoProcess`: the loop in its own OS process (spawned, no DDS there);
  the default, because a Python thread next to DDS work misses ticks (see
  benchmarks/servo_loop.py).
* :class:`ServoThread`: the loop in a thread of this process (tests, comparison).

The bridge side hands inputs and live settings to the loop and reads its latest
output through the lock-free exchange (:mod:`haptic_bridge.shared`) either way.
"""

from __future__ import annotations

import abc
import enum
import gc
import multiprocessing
import os
import signal
import sys
import threading
import time
import traceback
from typing import Optional

import numpy as np

from deformable_haptics_common.validation import check_choice
from haptic_bridge.coupling import CouplingGains
from haptic_bridge.device import DeviceFault
from haptic_bridge.factory import DeviceSpec, open_device
from haptic_bridge.safety import SafetyConfig
from haptic_bridge.servo_core import ServoConfig, ServoCore
from haptic_bridge.servo_loop import ServoLoop, ServoOutput, set_realtime_priority
from haptic_bridge.shared import FEEDBACK_SLOTS, PROXY_SLOTS, OutputSlot, ServoShared, ServoState

__all__ = ['START_TIMEOUT_S', 'ServoMode', 'ServoProcess', 'ServoRunner', 'ServoThread',
           'make_runner']

START_TIMEOUT_S = 60.0
"""How long a servo process may take to start and open its device [s]: a spawned
interpreter importing numpy took over 15 s on a 2-core machine at load 14."""


class ServoMode(enum.Enum):
    """Where the servo loop runs."""

    PROCESS = 'process'  #: its own OS process (the default)
    THREAD = 'thread'  #: a thread of the caller's process


def make_runner(mode, spec: DeviceSpec, config: ServoConfig) -> 'ServoRunner':
    """The runner for ``mode`` (a ServoMode or its value), not started.

    Raises:
        ValueError: ``mode`` is not a ServoMode value.
    """
    if check_choice('servo mode', mode, ServoMode) is ServoMode.PROCESS:
        return ServoProcess(spec, config)
    return ServoThread(spec, config)


class ServoRunner(abc.ABC):
    """Bridge-side handle on a running servo loop (thread or process)."""

    shared: ServoShared

    def __init__(self) -> None:
        self._lock = threading.Lock()  # serialises this process's writers per block
        self._proxy_buf = np.zeros(PROXY_SLOTS)
        self._feedback_buf = np.zeros(FEEDBACK_SLOTS)
        self._out_buf = np.zeros(OutputSlot.COUNT)
        self._last_output: Optional[ServoOutput] = None   # the last complete read
        self.info: dict = {}
        self._summary: Optional[dict] = None

    @abc.abstractmethod
    def start(self, *, timeout_s: float = 15.0) -> dict:
        """Open the device and start ticking. Returns :meth:`ServoLoop.info`.

        Raises:
            DeviceFault: The device would not open (the message says why).
        """

    @abc.abstractmethod
    def stop(self, *, timeout_s: float = 5.0) -> dict:
        """Stop the loop (force zeroed, device closed). Returns the summary."""

    @abc.abstractmethod
    def poll_events(self) -> list:
        """Fault and life-cycle events since the last call (dicts with 'type')."""

    @property
    @abc.abstractmethod
    def alive(self) -> bool:
        """The loop is still running."""

    def set_proxy(
        self, position, receipt_time: Optional[float] = None, *, free_space: bool = False
    ) -> None:
        """Hand the latest proxy position [m], shape (3,), to the loop.

        Args:
            position: Proxy in haptic_base [m].
            receipt_time: Monotonic time it arrived [s] (default now).
            free_space: The simulator reports no contact (the proxy is just
                the delayed tool position): render no spring.
        """
        with self._lock:
            self._proxy_buf[:3] = position
            self._proxy_buf[3] = time.monotonic() if receipt_time is None else receipt_time
            self._proxy_buf[4] = 1.0 if free_space else 0.0
            self.shared.proxy.write(self._proxy_buf)

    def set_contact_model(self, slots) -> None:
        """Hand the latest reply's contact model to the loop (local_model.py renders it).

        Args:
            slots: a proxy block, shape (PROXY_SLOTS,), as
                :func:`~haptic_bridge.shared.pack_contact_model` fills it.
        """
        with self._lock:
            self._proxy_buf[:] = slots
            self.shared.proxy.write(self._proxy_buf)

    def set_feedback(self, force, receipt_time: Optional[float] = None) -> None:
        """Hand the latest simulator feedback force [N], shape (3,), to the loop."""
        with self._lock:
            self._feedback_buf[:3] = force
            self._feedback_buf[3] = time.monotonic() if receipt_time is None else receipt_time
            self.shared.feedback.write(self._feedback_buf)

    def check_config(self, config: ServoConfig) -> tuple[CouplingGains, SafetyConfig]:
        """Validate new live settings against the open device without applying them.

        Args:
            config: The settings (its non-live fields, e.g. realtime_priority, are ignored).

        Returns:
            The gains the loop would render (``reason`` says which bound clamped
            them) and its safety settings (``max_force_n`` is the clamp), as
            :meth:`ServoCore.resolve`.

        Raises:
            ValueError, TypeError: A value the servo core refuses.
        """
        if not isinstance(config, ServoConfig):
            raise TypeError(f'config must be a ServoConfig, got {type(config).__name__}')
        i = self.info
        return ServoCore.resolve(
            config,
            max_continuous_force_n=i['nominal_max_continuous_force_n'],
            device_damping_ns_per_m=i['device_damping_ns_per_m'],
            period_s=i['servo_period_s'],
            max_stiffness_n_per_m=i['nominal_max_stiffness_n_per_m'],
        )

    def update_config(self, config: ServoConfig) -> int:
        """Hand new live settings to the running loop (it takes them at its next tick).

        Call :meth:`check_config` first: the loop keeps its old settings if these are refused.

        Returns:
            The settings version; ``latest().settings_version`` reaches it once applied.
        """
        with self._lock:
            self.shared.settings.write(config.live_settings())
            return self.shared.settings.version

    def reconfigure(self, config: ServoConfig) -> CouplingGains:
        """Check new live settings against the device, hand them to the loop, update :attr:`info`.

        Returns:
            The gains the loop renders from its next tick (``reason`` says what clamped them).

        Raises:
            ValueError, TypeError: A value the servo core refuses; nothing is sent.
        """
        gains, safety = self.check_config(config)
        self.update_config(config)
        self.info.update(
            stiffness_n_per_m=gains.stiffness_n_per_m,
            damping_ns_per_m=gains.damping_ns_per_m,
            requested_stiffness_n_per_m=gains.requested_stiffness_n_per_m,
            requested_damping_ns_per_m=gains.requested_damping_ns_per_m,
            coupling_clamped=gains.clamped,
            coupling_clamp_reason=gains.reason,
            force_clamp_n=safety.max_force_n,
        )
        return gains

    def latest(self) -> Optional[ServoOutput]:
        """The latest tick's sample and status, or None before the first tick.

        A read the writer tore every try (a busy loop on a loaded machine) answers the
        last complete one, not None: only "no tick yet" is None.
        """
        if self.shared.output.read(self._out_buf):
            self._last_output = ServoOutput.from_slots(self._out_buf)
        return self._last_output

    def recent_ticks(self, count: Optional[int] = None, *, since: Optional[int] = None):
        """See :meth:`ServoShared.recent_ticks`."""
        return self.shared.recent_ticks(count, since=since)

    @property
    def summary(self) -> Optional[dict]:
        """The summary after :meth:`stop` (None before)."""
        return self._summary

    def close(self) -> None:  # noqa: B027 - a thread holds nothing to release
        """Release what the runner holds after :meth:`stop` (a process: its shared memory)."""


class ServoThread(ServoRunner):
    """The servo loop in a thread of this process (tests, and the GIL comparison).

    Args:
        device: A device (not started) or a DeviceSpec.
        config: Servo settings.
        ring_size: Per-tick ring entries.
    """

    def __init__(self, device, config: ServoConfig, *, ring_size: int = 65536):
        super().__init__()
        self.device = open_device(device) if isinstance(device, DeviceSpec) else device
        self.config = config
        self.shared = ServoShared(ring_size=ring_size)
        self.loop = ServoLoop(self.device, config, self.shared)
        self._thread: Optional[threading.Thread] = None
        self._events: list = []
        self._events_lock = threading.Lock()

    def start(self, *, timeout_s: float = 15.0) -> dict:
        self.info = self.loop.open()
        self._priority_set = threading.Event()
        self._thread = threading.Thread(target=self._run, name='servo', daemon=True)
        self._thread.start()
        self._priority_set.wait(timeout_s)
        self.info['realtime'] = self.loop.realtime_note
        return self.info

    def _run(self) -> None:
        self.loop.realtime_note = set_realtime_priority(self.config.realtime_priority)
        self._priority_set.set()
        try:
            self.loop.run()
        except DeviceFault as exc:
            with self._events_lock:
                self._events.append(
                    {'type': 'fault', 'message': str(exc), 'names': list(exc.error_names)}
                )
        except Exception as exc:  # noqa: BLE001 - a bug must still stop the output
            with self._events_lock:
                self._events.append(
                    {'type': 'error', 'message': f'{exc!r}\n{traceback.format_exc()}'}
                )
            self.loop.core.safety.trip(repr(exc))

    def poll_events(self) -> list:
        with self._events_lock:
            events, self._events = self._events, []
        return events

    @property
    def alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def stop(self, *, timeout_s: float = 5.0) -> dict:
        if self._summary is not None:
            return self._summary
        self.shared.request_stop()
        if self._thread is not None:
            self._thread.join(timeout_s)
        self.loop.close()
        self._summary = self.loop.summary()
        return self._summary


def _send(conn, message: dict) -> bool:
    """Send to the bridge; False (nothing raised) when it is gone (a closed pipe)."""
    try:
        conn.send(message)
        return True
    except (BrokenPipeError, ConnectionError, EOFError, OSError):
        return False


PARENT_CHECK_EVERY = 10
"""The servo process looks for its bridge every this many stop checks (10 ms at 1 kHz)."""


def _servo_process_main(
    conn, shm_name: str, ring_size: int, spec: DeviceSpec, config: ServoConfig, parent_pid: int
) -> None:
    """Entry point of the servo process: no DDS, no ROS, just the loop.

    When the bridge process dies without stopping it (SIGKILL, a crash), its pid is no
    longer this process's parent: the loop then treats the inputs as gone, lets the
    force ramp to zero over ``ramp_time_s`` (not a one-tick cut), closes the device and
    unlinks the shared memory itself, as its last user, and exits quietly.
    """
    # Ctrl-C in a terminal and `ros2 launch` signal the whole process group: the loop
    # must still end through its own stop path (zero force, device closed, summary sent),
    # never by the default handlers, which end the process without running `finally`.
    signalled = [0]                  # the signal number that asked the loop to stop

    def on_signal(signum, _frame) -> None:
        signalled[0] = signalled[0] or signum

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    shared = ServoShared(name=shm_name, ring_size=ring_size)
    loop = None
    orphaned = False
    try:
        try:
            device = open_device(spec)
            loop = ServoLoop(device, config, shared)
            info = loop.open()
        except Exception as exc:  # noqa: BLE001 - report any reason the device will not open
            shared.state = ServoState.FAILED
            names = list(exc.error_names) if isinstance(exc, DeviceFault) else []
            _send(conn, {'type': 'failed', 'message': f'{type(exc).__name__}: {exc}',
                         'names': names})
            return
        loop.realtime_note = set_realtime_priority(config.realtime_priority)
        info['realtime'] = loop.realtime_note
        info['pid'] = os.getpid()
        _send(conn, {'type': 'ready', 'info': info})
        # Keep collector passes short: everything allocated so far is permanent.
        gc.collect()
        gc.freeze()
        check = [0]

        def should_stop() -> bool:
            nonlocal orphaned
            check[0] += 1
            if not orphaned and check[0] % PARENT_CHECK_EVERY == 0 \
                    and os.getppid() != parent_pid:
                orphaned = True
                loop.cut_inputs()
                sys.stderr.write('haptic_servo: the bridge process is gone; ramping the '
                                 'force to zero and exiting\n')
            return bool(signalled[0]) or (orphaned and loop.ramped_out())

        try:
            loop.run(should_stop=should_stop)
        except DeviceFault as exc:
            _send(conn, {'type': 'fault', 'message': str(exc), 'names': list(exc.error_names)})
        except Exception as exc:  # noqa: BLE001
            loop.core.safety.trip(repr(exc))
            _send(conn, {'type': 'error', 'message': f'{exc!r}\n{traceback.format_exc()}'})
    finally:
        try:
            if loop is not None:
                try:
                    loop.close()
                finally:
                    summary = loop.summary()
                    # The bridge tells a stop on a signal (its own stop path ran: not a
                    # fault) from a loop that died.
                    summary['stop_signal'] = (signal.Signals(signalled[0]).name
                                              if signalled[0] else '')
                    _send(conn, {'type': 'summary', 'summary': summary})
        finally:
            orphaned = orphaned or os.getppid() != parent_pid
            shared.close(unlink=orphaned)   # the bridge cannot unlink it any more
            conn.close()


class ServoProcess(ServoRunner):
    """The servo loop in its own OS process (spawned: a fresh interpreter, no DDS).

    Args:
        spec: Which device to open in the servo process.
        config: Servo settings.
        ring_size: Per-tick ring entries.
    """

    def __init__(self, spec: DeviceSpec, config: ServoConfig, *, ring_size: int = 65536):
        super().__init__()
        if not isinstance(spec, DeviceSpec):
            raise TypeError(
                'spec must be a DeviceSpec (the device is opened in the servo process)'
            )
        self.spec = spec
        self.config = config
        self.ring_size = ring_size
        self.shared = ServoShared(ring_size=ring_size, shared=True)
        self._ctx = multiprocessing.get_context('spawn')
        self._conn, child_conn = self._ctx.Pipe(duplex=False)
        self._child_conn = child_conn
        self._process = None
        self._events: list = []

    def start(self, *, timeout_s: float = START_TIMEOUT_S) -> dict:
        self._process = self._ctx.Process(
            target=_servo_process_main,
            name='haptic_servo',
            daemon=True,
            args=(
                self._child_conn,
                self.shared.name,
                self.ring_size,
                self.spec,
                self.config,
                os.getpid(),
            ),
        )
        self._process.start()
        self._child_conn.close()
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                self._kill()
                self._process = None
                self._close_shared()
                raise DeviceFault(f'servo process did not report ready within {timeout_s} s '
                                  '(a loaded machine: start the bridge again; a real device: '
                                  'check that its driver answers)')
            try:
                has_msg = self._conn.poll(min(left, 0.1))
                msg = self._conn.recv() if has_msg else None
            except (EOFError, OSError):
                has_msg, msg = False, None
            if msg is None:
                if not self._process.is_alive():
                    code = self._process.exitcode
                    self._process = None
                    self._close_shared()
                    raise DeviceFault(
                        f'servo process exited (code {code}) while opening the device'
                    )
                continue
            if msg['type'] == 'ready':
                self.info = msg['info']
                return self.info
            if msg['type'] == 'failed':
                self._process.join(2.0)
                self._process = None
                self._close_shared()
                raise DeviceFault(f'device did not open: {msg["message"]}')
            self._events.append(msg)

    def _drain(self) -> None:
        try:
            while self._conn.poll():
                msg = self._conn.recv()
                if msg['type'] == 'summary':
                    self._summary = msg['summary']
                else:
                    self._events.append(msg)
        except (EOFError, OSError):
            pass

    def poll_events(self) -> list:
        self._drain()
        events, self._events = self._events, []
        return events

    @property
    def alive(self) -> bool:
        return self._process is not None and self._process.is_alive()

    def _kill(self) -> None:
        if self._process is not None and self._process.is_alive():
            self._process.terminate()
            self._process.join(2.0)

    def _close_shared(self) -> None:
        if self.shared is not None and self.shared.name is not None:
            self.shared.close()

    def stop(self, *, timeout_s: float = 5.0) -> dict:
        if self._process is None:
            return self._summary or {}
        self.shared.request_stop()
        deadline = time.monotonic() + timeout_s
        while self._summary is None and time.monotonic() < deadline:
            if self._conn.poll(0.05):
                self._drain()
            elif not self._process.is_alive():
                self._drain()
                break
        self._process.join(max(0.1, deadline - time.monotonic()))
        self._kill()
        self._process = None
        if self._summary is None:
            self._summary = {
                'ticks': int(self.shared.ring_count),
                'fault': 'servo process gave no summary',
            }
        return self._summary

    def close(self) -> None:
        """Stop if running and release the shared memory."""
        if self._process is not None:
            self.stop()
        self._close_shared()

    def __del__(self):  # best effort: never leave a shared-memory block behind
        try:
            self.close()
        except Exception:  # noqa: BLE001 - a finaliser must not raise
            pass
