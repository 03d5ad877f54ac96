"""``make demo``: the simulator and the mock haptic bridge as two processes over ROS 2 DDS.

Starts ``deformable_haptics_ros.simulator_node`` and ``deformable_haptics_ros.bridge_node``
as separate OS processes (the same executables ``ros2 run`` starts) and waits for each phase
by what it waits for, not by the clock, printing a line per phase with the
elapsed seconds: the simulator compiling its kernels and ready, the bridge
ready, discovery (poses on the wire), the first reply. The mock press starts
its motion at the first simulator reply (``mock.start_on_reply``), so a
slow start (a cold numba cache, a busy machine) cannot eat the press. The
demo listens on the wire as a third DDS participant (pose and feedback
rates, pose-to-feedback latency from the stamps), lets the press run for
``--duration`` seconds after the first reply, stops both nodes with SIGINT,
reads their exit summaries and prints what happened. Exits 0 when feedback
flowed and the press produced a force, 1 otherwise; a node that exits or is
not ready within ``--ready-timeout`` seconds fails the demo with its name and
log path.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import signal
import subprocess
import sys
import threading
import time
from typing import Callable

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


class WireObserver:
    """A third DDS participant counting pose/feedback messages and feedback latency."""

    def __init__(self):
        import ros_runtime as rt
        from ros_runtime.msgs import PoseStamped, WrenchStamped

        self.rt = rt
        rt.init(args=['demo_observer'])
        self.node = rt.Node('demo_observer')
        self.lock = threading.Lock()
        self.pose_times = []
        self.feedback_times = []
        self.latency_s = []
        self.forces = []
        self.node.create_subscription(
            PoseStamped, 'haptic/pose', self._on_pose, rt.QOS_SENSOR_STREAM
        )
        self.node.create_subscription(
            WrenchStamped, 'haptic/feedback', self._on_feedback, rt.QOS_SENSOR_DATA
        )
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._stop = False

    def _now(self) -> float:
        return self.node.get_clock().now().nanoseconds * 1e-9

    def _on_pose(self, msg) -> None:
        with self.lock:
            self.pose_times.append(time.monotonic())

    def _on_feedback(self, msg) -> None:
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        f = msg.wrench.force
        with self.lock:
            self.feedback_times.append(time.monotonic())
            self.latency_s.append(self._now() - stamp)
            self.forces.append((f.x, f.y, f.z))

    def _spin(self) -> None:
        while not self._stop and self.rt.ok():
            self.rt.spin_once(self.node, timeout_sec=0.1)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop = True
        self._thread.join(timeout=2.0)
        self.node.destroy_node()
        self.rt.try_shutdown()


SIM_COMPILING = 'compiling kernels'  # the simulator's log lines (deformable_sim/node.py)
SIM_READY = ': ready'
BRIDGE_READY = 'open ('  # "device 'mock Touch' open (mock, servo in a process)"


class NodeNotReady(RuntimeError):
    """A node exited, or did not reach a phase before the deadline."""


class LogWatch:
    """Reads a node's log as it grows and remembers whether a marker appeared.

    Args:
        path: the log file the node writes (may not exist yet).
    """

    def __init__(self, path: str):
        self.path = path
        self._offset = 0
        self._text = ''

    def poll(self) -> str:
        """Everything logged so far."""
        try:
            with open(self.path, errors='replace') as fh:
                fh.seek(self._offset)
                chunk = fh.read()
        except OSError:
            return self._text
        self._offset += len(chunk.encode(errors='replace'))
        self._text += chunk
        return self._text

    def seen(self, marker: str) -> bool:
        """Whether ``marker`` is in the log."""
        return marker in self.poll()

    def tail(self, lines: int = 15) -> str:
        """The last lines of the log."""
        return '\n'.join(self.poll().splitlines()[-lines:])


@dataclasses.dataclass
class Watched:
    """A node process the demo waits on: its name, process and log."""

    name: str
    proc: subprocess.Popen
    log: LogWatch


@dataclasses.dataclass
class Phase:
    """One thing the demo waits for.

    Attributes:
        label: what it is, for the progress line (e.g. 'simulator: ready').
        owner: the node whose phase it is (named if it never comes).
        done: true once the phase is reached.
    """

    label: str
    owner: Watched
    done: Callable[[], bool]


def wait_for_phases(
    phases: list,
    watched: list,
    *,
    deadline: float,
    report: Callable[[str], None] = print,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
    poll_s: float = 0.1,
) -> None:
    """Wait until every phase is done, reporting each as it happens (in any order).

    Args:
        phases: the :class:`Phase` list, in the order they normally come.
        watched: every node process; any of them exiting fails the wait.
        deadline: ``clock()`` value [s] by which all phases must be done.
        report: called with the label of each phase when it is first seen done.
        clock: monotonic time source [s].
        sleep: waits this many seconds.
        poll_s: polling period [s].

    Raises:
        NodeNotReady: a node exited first (naming it, its exit code and its log),
            or the deadline passed (naming the first pending phase's node and its log).
    """
    pending = list(phases)
    while True:
        for phase in list(pending):
            if phase.done():
                pending.remove(phase)
                report(phase.label)
        if not pending:
            return
        for w in watched:
            code = w.proc.poll()
            if code is not None:
                raise NodeNotReady(
                    f'{w.name} exited with code {code} before {pending[0].label}; '
                    f'its log is {w.log.path}:\n{w.log.tail()}'
                )
        if clock() >= deadline:
            first = pending[0]
            raise NodeNotReady(
                f'{first.owner.name} not there in time (--ready-timeout): still waiting for '
                f'{first.label}; its log is {first.owner.log.path}:\n{first.owner.log.tail()}'
            )
        sleep(poll_s)


def _rate(times) -> float:
    if len(times) < 2:
        return 0.0
    return (len(times) - 1) / (times[-1] - times[0])


def _spawn(module: str, params: list[str], log_path: str) -> subprocess.Popen:
    cmd = [sys.executable, '-m', module, '--ros-args'] + params
    log = open(log_path, 'w')
    return subprocess.Popen(
        cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, start_new_session=True
    )


def _stop(proc: subprocess.Popen, timeout: float = 10.0) -> int:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode


def _read_json(path: str) -> dict:
    try:
        with open(path) as fh:
            return json.load(fh)
    except (OSError, ValueError):
        return {}


PROFILES = ('default', 'transparent')
"""As launch/teleop.launch.py's ``profile``: the overlays config/<profile>_<node>.yaml."""


def _overlay(config: str, profile: str, node: str) -> list:
    """``--params-file`` of the profile's overlay for ``node`` (none for the default)."""
    return [] if profile == 'default' else [
        '--params-file', os.path.join(config, f'{profile}_{node}.yaml')]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog='python -m deformable_haptics_ros.demo', description=__doc__
    )
    parser.add_argument(
        '--duration',
        type=float,
        default=12.0,
        help='run time after the first reply [s] (the press takes about 11 s)',
    )
    parser.add_argument(
        '--ready-timeout',
        type=float,
        default=float(os.environ.get('DEMO_READY_TIMEOUT_S', 300.0)),
        help='longest wait from the start until both nodes are ready and '
        'replies flow [s] (env DEMO_READY_TIMEOUT_S; a cold numba cache '
        'on a busy machine needs minutes)',
    )
    parser.add_argument(
        '--out', default=os.path.join(ROOT, 'out', 'demo'), help='directory for logs and summaries'
    )
    parser.add_argument(
        '--view',
        action='store_true',
        help='also serve the browser view (deformable_haptics_ros.view, the view extra) and '
        'print its URL; `make view`',
    )
    parser.add_argument('--view-port', type=int, default=8080, help='the browser view port')
    parser.add_argument(
        '--profile',
        choices=PROFILES,
        default='default',
        help='transparent: the nodes also load config/transparent_simulator.yaml and '
        "config/transparent_bridge.yaml (the transparency benchmark's best scheme); "
        '`make demo PROFILE=transparent`',
    )
    args = parser.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    sim_summary = os.path.join(args.out, 'simulator_summary.json')
    bridge_summary = os.path.join(args.out, 'bridge_summary.json')
    for path in (sim_summary, bridge_summary):
        if os.path.exists(path):
            os.remove(path)
    config = os.path.join(ROOT, 'config')
    t0 = time.monotonic()
    sim_log = os.path.join(args.out, 'simulator.log')
    bridge_log = os.path.join(args.out, 'bridge.log')
    sim = _spawn(
        'deformable_haptics_ros.simulator_node',
        [
            '--params-file',
            os.path.join(config, 'simulator.yaml'),
            *_overlay(config, args.profile, 'simulator'),
            '-p',
            f'summary_path:={sim_summary}',
        ]
        # The view's step-time plot reads the diagnostics: 5 Hz instead of 1.
        + (['-p', 'diagnostics_rate_hz:=5.0'] if args.view else []),
        sim_log,
    )
    # The default model is a 5 cm sphere at the origin; the mock stylus starts 2 cm above
    # its top and presses 3.5 cm down at 1 cm/s, holds, and retracts. It holds still until
    # the simulator's first reply reaches the servo loop, however long the start takes.
    bridge = _spawn(
        'deformable_haptics_ros.bridge_node',
        [
            '--params-file',
            os.path.join(config, 'haptic_bridge.yaml'),
            *_overlay(config, args.profile, 'bridge'),
            '-p',
            'mock.scenario:=press',
            '-p',
            'mock.point:=[0.0, 0.0, 0.075]',
            '-p',
            'mock.direction:=[0.0, 0.0, -1.0]',
            '-p',
            'mock.depth_m:=0.035',
            '-p',
            'mock.speed_m_per_s:=0.01',
            '-p',
            'mock.start_delay_s:=1.0',
            '-p',
            'mock.hold_time_s:=3.0',
            '-p',
            'mock.start_on_reply:=true',
            '-p',
            'publish_wrench:=false',
            '-p',
            f'summary_path:={bridge_summary}',
        ],
        bridge_log,
    )
    view = None
    if args.view:
        view_log = os.path.join(args.out, 'view.log')
        view = subprocess.Popen(
            [sys.executable, '-m', 'deformable_haptics_ros.view', '--port', str(args.view_port)],
            cwd=ROOT, stdout=open(view_log, 'w'), stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        print(f'demo: browser view pid {view.pid}: open http://localhost:{args.view_port}/ '
              f'(a busy port: the next free one, see {view_log})', flush=True)
    observer = WireObserver()
    observer.start()
    print(
        f'demo: simulator pid {sim.pid}, haptic_bridge pid {bridge.pid} '
        f'(ROS_DOMAIN_ID={os.environ.get("ROS_DOMAIN_ID", "0")}); waiting up to '
        f'{args.ready_timeout:.0f} s until replies flow',
        flush=True,
    )
    w_sim = Watched('simulator', sim, LogWatch(sim_log))
    w_bridge = Watched('haptic_bridge', bridge, LogWatch(bridge_log))
    watched = [w_sim, w_bridge]

    def count(name):
        def done():
            with observer.lock:
                return len(getattr(observer, name)) > 0

        return done

    phases = [
        Phase('simulator: compiling kernels', w_sim, lambda: w_sim.log.seen(SIM_COMPILING)),
        Phase('simulator: ready', w_sim, lambda: w_sim.log.seen(SIM_READY)),
        Phase('haptic_bridge: ready', w_bridge, lambda: w_bridge.log.seen(BRIDGE_READY)),
        Phase('discovery: haptic/pose on the wire', w_bridge, count('pose_times')),
        Phase(
            'first reply: haptic/feedback on the wire, the press starts',
            w_sim,
            count('feedback_times'),
        ),
    ]
    failure = None
    try:
        wait_for_phases(
            phases,
            watched,
            deadline=t0 + args.ready_timeout,
            report=lambda label: print(
                f'demo: [{time.monotonic() - t0:6.1f} s] {label}', flush=True
            ),
        )
        t_end = time.monotonic() + args.duration
        while time.monotonic() < t_end:
            if sim.poll() is not None or bridge.poll() is not None:
                break
            time.sleep(0.2)
        print(
            f'demo: [{time.monotonic() - t0:6.1f} s] press done; stopping both nodes', flush=True
        )
    except NodeNotReady as exc:
        failure = str(exc)
    if view is not None:
        _stop(view)
    sim_rc = _stop(sim)
    bridge_rc = _stop(bridge)
    observer.stop()
    s = _read_json(sim_summary)
    b = _read_json(bridge_summary)
    with observer.lock:
        lat = np.asarray(observer.latency_s) * 1e3
        forces = np.asarray(observer.forces).reshape(-1, 3)
        pose_rate = _rate(observer.pose_times)
        fb_rate = _rate(observer.feedback_times)
    peak = float(np.linalg.norm(forces, axis=1).max()) if forces.size else 0.0
    report = {
        'simulator_exit_code': sim_rc,
        'bridge_exit_code': bridge_rc,
        'wire': {
            'pose_messages': len(observer.pose_times),
            'pose_rate_hz': pose_rate,
            'feedback_messages': int(forces.shape[0]),
            'feedback_rate_hz': fb_rate,
            'pose_to_feedback_latency_ms_median': float(np.median(lat)) if lat.size else None,
            'pose_to_feedback_latency_ms_p99': float(np.percentile(lat, 99)) if lat.size else None,
            'peak_feedback_n': peak,
        },
        'simulator': s,
        'bridge': b,
    }
    with open(os.path.join(args.out, 'demo_report.json'), 'w') as fh:
        json.dump(report, fh, indent=1, default=str)

    def g(d, k, fmt='{:.3g}'):
        v = d.get(k)
        return fmt.format(v) if isinstance(v, (int, float)) else 'n/a'

    print('\n== deformable_haptics demo: simulator + mock haptic bridge over DDS ==')
    print(
        f'bridge -> sim   haptic/pose      {report["wire"]["pose_messages"]} msgs on the wire, '
        f'{pose_rate:.0f} Hz; simulator accepted {g(s, "pose_received", "{}")}, dropped '
        f'{s.get("pose_dropped", {})}'
    )
    print(
        f'sim -> bridge   haptic/feedback  {forces.shape[0]} msgs, {fb_rate:.0f} Hz; bridge '
        f'received {g(b, "feedback_received", "{}")} feedback, '
        f'{g(b, "proxy_received", "{}")} proxy'
    )
    if lat.size:
        print(
            f'latency         pose published -> feedback received: median {np.median(lat):.2f} '
            f'ms, p99 {np.percentile(lat, 99):.2f} ms'
        )
    print(
        f'simulator       {g(s, "nodes", "{}")} nodes, {g(s, "steps", "{}")} steps at '
        f'{g(s, "recent_step_rate_hz", "{:.0f}")} Hz, step time median '
        f'{g(s, "step_time_ms_median")} ms, p99 {g(s, "step_time_ms_p99")} ms'
    )
    print(f'volume          max |variation| {g(s, "max_abs_volume_variation_pct", "{:.4f}")} %')
    print(
        f'force           peak feedback {peak:.3f} N (simulator), peak rendered '
        f'{g(b, "peak_force_n", "{:.3f}")} N (servo loop, clamped to the device)'
    )
    print(
        f'servo loop      {g(b, "ticks", "{}")} ticks at {g(b, "servo_rate_hz", "{:.0f}")} Hz, '
        f'missed {g(b, "missed_ticks", "{}")}, gaps > 5 ms {g(b, "gaps_over_5ms", "{}")}'
    )
    print(
        f'passivity       device injected {g(b, "injected_energy_j")} J net into the hand; '
        f'the controller shortened the force on {g(b, "passivity_limited_ticks", "{}")} ticks'
    )
    print(
        f'exit codes      simulator {sim_rc}, haptic_bridge {bridge_rc}; logs and summaries in '
        f'{args.out}'
    )
    if failure is not None:
        print(f'demo FAILED: {failure}', file=sys.stderr)
        return 1
    ok = forces.shape[0] > 0 and peak > 0.0 and s and b
    if not ok:
        print('demo FAILED: no feedback force flowed; see the logs above', file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
