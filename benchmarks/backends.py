"""Backends benchmark: the two nodes on Cyclone/Cyclone, rclpy/rclpy and both mixes.

For each pairing (simulator backend / bridge backend) the real executables
run as two processes (``python -m deformable_haptics_ros.simulator_node`` and ``python -m
deformable_haptics_ros.bridge_node`` with the installed config and a mock press on the
default sphere), each forced onto its backend with
``DEFORMABLE_HAPTICS_BACKEND``. This process is a third participant (always
the Cyclone backend) that listens to ``haptic/feedback`` and ``/diagnostics``.

Measured in a window that starts once replies flow (after a settle time):

- pose rate [Hz]: the bridge's ``poses_published`` counter (from its
  /diagnostics) over the window;
- acceptance [%]: poses the simulator accepted (``pose_received`` in its
  /diagnostics) over poses the bridge published in the same interval (the
  bridge counter is interpolated to the simulator's diagnostic stamps);
- pose-to-feedback latency [ms], median and p99: receive time of each
  ``haptic/feedback`` at this observer minus its stamp (the stamp of the
  pose it answers), so it includes the observer's own delivery;
- exit codes after SIGINT (0 = normal exit).

rclpy pairings need a sourced ROS 2 Jazzy (rclpy importable); without one
they are reported as skipped. Goals (for the report, not a test): pose rate
within 2 % of ``pose_rate_hz`` (1 kHz) and acceptance >= 95 %.

Run: ``python -m benchmarks backends --out DIR [--quick]``. Writes
DIR/results.json and DIR/report.md.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np

from deformable_haptics_common.progress import Progress

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PAIRS = [
    ('cyclonedds', 'cyclonedds'),
    ('rclpy', 'rclpy'),
    ('cyclonedds', 'rclpy'),
    ('rclpy', 'cyclonedds'),
]
GOAL_RATE_FRACTION = 0.98
GOAL_ACCEPTANCE = 0.95
# The default model is a 5 cm sphere at the origin: press from 2.5 cm above its top.
PRESS = [
    '-p',
    'mock.scenario:=press',
    '-p',
    'mock.point:=[0.0, 0.0, 0.075]',
    '-p',
    'mock.direction:=[0.0, 0.0, -1.0]',
    '-p',
    'mock.depth_m:=0.035',
    '-p',
    'mock.speed_m_per_s:=0.005',
    '-p',
    'mock.hold_time_s:=30.0',
]


class _Observer:
    """Cyclone participant: feedback latency and both nodes' diagnostic counters."""

    def __init__(self, domain: str):
        os.environ['DEFORMABLE_HAPTICS_BACKEND'] = 'cyclonedds'
        os.environ['ROS_DOMAIN_ID'] = domain
        os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
        import ros_runtime as rt
        from ros_runtime.msgs import DiagnosticArray, WrenchStamped

        if rt.backend() != 'cyclonedds':
            raise RuntimeError(
                'the benchmark observer must use the Cyclone backend; '
                'import benchmarks.backends before ros_runtime'
            )
        self.rt = rt
        rt.init(args=['backends_observer'])
        self.node = rt.Node('backends_observer')
        self.lock = threading.Lock()
        self.feedback = []  # (receive time [s], stamp [s])
        self.sim_diag = []  # (stamp [s], pose_received)
        self.bridge_diag = []  # (stamp [s], poses_published)
        self.node.create_subscription(
            WrenchStamped, 'haptic/feedback', self._on_feedback, rt.QOS_SENSOR_DATA
        )
        self.node.create_subscription(
            DiagnosticArray, '/diagnostics', self._on_diag, rt.QOS_DEFAULT
        )
        self._stop = False
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _now(self) -> float:
        return self.node.get_clock().now().nanoseconds * 1e-9

    def _on_feedback(self, msg) -> None:
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        with self.lock:
            self.feedback.append((self._now(), stamp))

    def _on_diag(self, msg) -> None:
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        for status in msg.status:
            values = {kv.key: kv.value for kv in status.values}
            with self.lock:
                if 'pose_received' in values:
                    self.sim_diag.append((stamp, int(values['pose_received'])))
                if 'poses_published' in values:
                    self.bridge_diag.append((stamp, int(values['poses_published'])))

    def _spin(self) -> None:
        while not self._stop and self.rt.ok():
            self.rt.spin_once(self.node, timeout_sec=0.05)

    def clear(self) -> None:
        with self.lock:
            self.feedback.clear()
            self.sim_diag.clear()
            self.bridge_diag.clear()

    def close(self) -> None:
        self._stop = True
        self._thread.join(timeout=2.0)
        self.node.destroy_node()
        self.rt.try_shutdown()


def _spawn(module: str, backend: str, params: list, log_path: str, domain: str):
    env = dict(
        os.environ,
        DEFORMABLE_HAPTICS_BACKEND=backend,
        ROS_DOMAIN_ID=domain,
        PYTHONPATH=ROOT + os.pathsep + os.environ.get('PYTHONPATH', ''),
    )
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    log = open(log_path, 'w')
    return subprocess.Popen(
        [sys.executable, '-m', module, '--ros-args'] + params,
        cwd=ROOT,
        env=env,
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )


def _stop(proc, timeout: float = 20.0):
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
            return 'killed'
    return proc.returncode


def window_metrics(sim_diag, bridge_diag, feedback) -> dict:
    """Pose rate, acceptance and latency from the observer's samples of one window.

    Args:
        sim_diag: (stamp [s], simulator pose_received) pairs, time-ordered.
        bridge_diag: (stamp [s], bridge poses_published) pairs, time-ordered.
        feedback: (receive time [s], stamp [s]) of each haptic/feedback.

    Returns:
        dict with pose_rate_hz, acceptance (fraction), latency_ms_median/p99 and the
        sample counts; None where a value cannot be formed (too few samples).
    """
    out = {
        'pose_rate_hz': None,
        'acceptance': None,
        'latency_ms_median': None,
        'latency_ms_p99': None,
        'feedback_count': len(feedback),
    }
    if len(bridge_diag) >= 2:
        (t0, n0), (t1, n1) = bridge_diag[0], bridge_diag[-1]
        if t1 > t0:
            out['pose_rate_hz'] = (n1 - n0) / (t1 - t0)
    if len(sim_diag) >= 2 and len(bridge_diag) >= 2:
        bt = np.array([t for t, _ in bridge_diag])
        bn = np.array([n for _, n in bridge_diag], dtype=float)
        inside = [(t, n) for t, n in sim_diag if bt[0] <= t <= bt[-1]]
        if len(inside) >= 2:
            (ta, ra), (tb, rb) = inside[0], inside[-1]
            published = np.interp(tb, bt, bn) - np.interp(ta, bt, bn)
            if published > 0:
                out['acceptance'] = (rb - ra) / published
    if feedback:
        lat = np.array([(r - s) * 1e3 for r, s in feedback])
        out['latency_ms_median'] = float(np.median(lat))
        out['latency_ms_p99'] = float(np.percentile(lat, 99))
    return out


def run_pair(
    sim_backend: str,
    bridge_backend: str,
    *,
    out_dir: str,
    observer: _Observer,
    domain: str,
    duration_s: float,
    settle_s: float,
    ready_timeout_s: float,
) -> dict:
    """One pairing: start both nodes, wait for replies, measure a window, SIGINT both."""
    tag = f'{sim_backend}-{bridge_backend}'
    config = os.path.join(ROOT, 'config')
    observer.clear()
    sim = _spawn(
        'deformable_haptics_ros.simulator_node',
        sim_backend,
        ['--params-file', os.path.join(config, 'simulator.yaml')],
        os.path.join(out_dir, f'{tag}.simulator.log'),
        domain,
    )
    bridge = _spawn(
        'deformable_haptics_ros.bridge_node',
        bridge_backend,
        ['--params-file', os.path.join(config, 'haptic_bridge.yaml')] + PRESS,
        os.path.join(out_dir, f'{tag}.bridge.log'),
        domain,
    )
    result = {'simulator_backend': sim_backend, 'bridge_backend': bridge_backend}
    t_start = time.monotonic()
    ready = False
    while time.monotonic() - t_start < ready_timeout_s:
        if sim.poll() is not None or bridge.poll() is not None:
            break
        with observer.lock:
            ready = len(observer.feedback) > 0
        if ready:
            break
        time.sleep(0.2)
    result['ready_after_s'] = time.monotonic() - t_start if ready else None
    if ready:
        time.sleep(settle_s)
        observer.clear()
        time.sleep(duration_s)
        with observer.lock:
            metrics = window_metrics(
                list(observer.sim_diag), list(observer.bridge_diag), list(observer.feedback)
            )
        result.update(metrics)
    else:
        result['error'] = (
            f'no haptic/feedback within {ready_timeout_s:.0f} s; see {out_dir}/{tag}.*.log'
        )
    result['simulator_exit'] = _stop(sim)
    result['bridge_exit'] = _stop(bridge)
    print(
        f'backends: {tag}: '
        + json.dumps(
            {k: v for k, v in result.items() if k not in ('simulator_backend', 'bridge_backend')}
        ),
        flush=True,
    )
    return result


def _fmt(v, spec='{:.1f}'):
    return spec.format(v) if isinstance(v, (int, float)) else 'n/a'


def report_md(results: dict) -> str:
    lines = [
        '# Backends: Cyclone and rclpy, side by side',
        '',
        f'Machine: {results["machine"].get("cpu_model")} x{results["machine"].get("cpu_count")}, '
        f'load at start {results["machine"].get("load_average_at_start")}; '
        f'window {results["duration_s"]} s after replies flow and {results["settle_s"]} s '
        'settle; observer = a third (Cyclone) participant.',
        '',
        '| simulator | bridge | pose rate [Hz] | acceptance [%] | latency median [ms] | '
        'latency p99 [ms] | ready after [s] | exit sim / bridge |',
        '|---|---|---|---|---|---|---|---|',
    ]
    for r in results['pairs']:
        if r.get('skipped'):
            lines.append(
                f'| {r["simulator_backend"]} | {r["bridge_backend"]} | skipped: '
                f'{r["skipped"]} | | | | | |'
            )
            continue
        acc = r.get('acceptance')
        lines.append(
            f'| {r["simulator_backend"]} | {r["bridge_backend"]} | '
            f'{_fmt(r.get("pose_rate_hz"))} | '
            f'{_fmt(acc * 100 if acc is not None else None)} | '
            f'{_fmt(r.get("latency_ms_median"), "{:.2f}")} | '
            f'{_fmt(r.get("latency_ms_p99"), "{:.2f}")} | {_fmt(r.get("ready_after_s"))} | '
            f'{r.get("simulator_exit")} / {r.get("bridge_exit")} |'
        )
    lines += [
        '',
        f'Goals (report only): pose rate >= {GOAL_RATE_FRACTION:.0%} of 1000 Hz, '
        f'acceptance >= {GOAL_ACCEPTANCE:.0%}, exit 0 after SIGINT.',
    ]
    return '\n'.join(lines) + '\n'


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog='python -m benchmarks backends',
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument('--out', required=True, help='output directory')
    parser.add_argument('--quick', action='store_true', help='short windows (smoke run)')
    parser.add_argument('--duration', type=float, default=None, help='window per pair [s]')
    parser.add_argument(
        '--pairs',
        default='all',
        help='comma list of sim-bridge pairs, e.g. cyclonedds-rclpy; default all',
    )
    parser.add_argument(
        '--ready-timeout',
        type=float,
        default=300.0,
        help='deadline for the first reply per pair [s] (cold numba cache)',
    )
    args = parser.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    duration = args.duration or (4.0 if args.quick else 15.0)
    settle = 1.0 if args.quick else 3.0
    pairs = PAIRS
    if args.pairs != 'all':
        wanted = [tuple(p.split('-')) for p in args.pairs.split(',')]
        bad = [p for p in wanted if p not in PAIRS]
        if bad:
            parser.error(
                f'--pairs: unknown {bad}; choose from ' + ', '.join(f'{a}-{b}' for a, b in PAIRS)
            )
        pairs = wanted
    have_rclpy = importlib.util.find_spec('rclpy') is not None
    domain = str(int(os.environ.get('BENCH_ROS_DOMAIN_ID', 40 + os.getpid() % 50)))
    from benchmarks.common import machine_info

    results = {
        'machine': machine_info(),
        'duration_s': duration,
        'settle_s': settle,
        'ros_domain_id': domain,
        'pairs': [],
    }
    observer = _Observer(domain)
    progress = Progress('backends', len(pairs))
    try:
        for sim_backend, bridge_backend in pairs:
            if 'rclpy' in (sim_backend, bridge_backend) and not have_rclpy:
                results['pairs'].append(
                    {
                        'simulator_backend': sim_backend,
                        'bridge_backend': bridge_backend,
                        'skipped': 'rclpy not importable (source ROS 2 Jazzy)',
                    }
                )
                progress.done(f'simulator {sim_backend}, bridge {bridge_backend}',
                              note='skipped: rclpy not importable')
                continue
            results['pairs'].append(
                run_pair(
                    sim_backend,
                    bridge_backend,
                    out_dir=args.out,
                    observer=observer,
                    domain=domain,
                    duration_s=duration,
                    settle_s=settle,
                    ready_timeout_s=args.ready_timeout,
                )
            )
            progress.done(f'simulator {sim_backend}, bridge {bridge_backend}')
    finally:
        observer.close()
    with open(os.path.join(args.out, 'results.json'), 'w') as fh:
        json.dump(results, fh, indent=1, default=str)
    text = report_md(results)
    with open(os.path.join(args.out, 'report.md'), 'w') as fh:
        fh.write(text)
    print(text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
