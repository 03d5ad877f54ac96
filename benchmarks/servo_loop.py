"""Servo-loop timing benchmark: tick intervals of the 1 kHz loop under bridge load.

For each configuration the real bridge node (deformable_haptics_ros.bridge_node) runs in this
process with the mock device, publishing ``haptic/pose`` at 1 kHz over the
ros_runtime seam, while a second process (a simulator stand-in) receives
those poses and answers ``haptic/proxy`` + ``haptic/feedback`` at 100 Hz.
The servo loop runs either in its own process (``servo.mode: process``, the
default) or in a thread of the bridge process (``thread``), optionally with
an extra thread doing numpy and pure-Python work in the bridge process (the
GIL stress: what a Python servo thread has to compete with).

Reported per configuration: tick interval median / p99 / max, missed ticks
(deadlines skipped), gaps over 5 ms, the achieved pose rate and the feedback
received. Goal (for the report, not a test): p99 within 1.5 ms, no gap over
5 ms.

Run: ``python -m benchmarks servo --out DIR [--quick]`` (or
``python -m benchmarks.servo_loop``). Writes DIR/results.json,
DIR/report.md and DIR/servo_intervals.png.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import platform
import sys
import threading
import time

import numpy as np

from deformable_haptics_common.plot_style import subplots, wrap_title
from deformable_haptics_common.progress import Progress

GOAL_P99_MS = 1.5
GOAL_MAX_GAP_MS = 5.0

# name: (servo_mode, numpy stress thread, SCHED_FIFO priority)
CONFIGS = {
    'process': ('process', False, 0),
    'thread': ('thread', False, 0),
    'process+numpy': ('process', True, 0),
    'thread+numpy': ('thread', True, 0),
    'process+numpy+fifo': ('process', True, 50),
    'thread+numpy+fifo': ('thread', True, 50),
}


def _sim_standin(domain: str, rate_hz: float, stop, ready, results) -> None:
    """Second process: receive 1 kHz poses, answer proxy + feedback at ``rate_hz``."""
    os.environ['ROS_DOMAIN_ID'] = domain
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    import ros_runtime as rt
    from ros_runtime.msgs import PoseStamped, WrenchStamped

    rt.init(args=['sim_standin'])
    node = rt.Node('sim_standin')
    latest = {}
    counts = {'poses': 0, 'answers': 0}

    def on_pose(msg):
        latest['pose'] = msg
        counts['poses'] += 1

    node.create_subscription(PoseStamped, 'haptic/pose', on_pose, rt.QOS_SENSOR_DATA)
    proxy_pub = node.create_publisher(PoseStamped, 'haptic/proxy', rt.QOS_SENSOR_DATA)
    feedback_pub = node.create_publisher(WrenchStamped, 'haptic/feedback', rt.QOS_SENSOR_DATA)

    def step():
        pose = latest.get('pose')
        if pose is None:
            return
        proxy = PoseStamped()
        proxy.header.stamp = pose.header.stamp  # the stamp of the pose it answers
        proxy.header.frame_id = pose.header.frame_id
        proxy.pose.position.x = pose.pose.position.x
        proxy.pose.position.y = pose.pose.position.y
        proxy.pose.position.z = pose.pose.position.z + 0.001
        proxy_pub.publish(proxy)
        fb = WrenchStamped()
        fb.header.stamp = pose.header.stamp
        fb.header.frame_id = pose.header.frame_id
        fb.wrench.force.z = 0.2
        feedback_pub.publish(fb)
        counts['answers'] += 1

    node.create_timer(1.0 / rate_hz, step)
    ready.set()
    try:
        while not stop.is_set():
            rt.spin_once(node, timeout_sec=0.01)
    finally:
        results.put(dict(counts))
        node.destroy_node()
        rt.try_shutdown()


def _stress(stop: threading.Event, counter: list) -> None:
    """numpy and pure-Python work that holds the GIL in slices (a busy bridge process)."""
    rng = np.random.default_rng(0)
    a = rng.random((400, 3))
    while not stop.is_set():
        n = np.linalg.norm(a, axis=1)
        a = a + 1e-6 * n[:, None]
        s = 0.0
        for v in a[:200, 0]:  # pure Python: holds the GIL between bytecodes
            s += float(v) * 1.0001
        _ = np.argsort(a[:, 1])
        counter[0] += 1


def run_config(name: str, *, duration_s: float, domain: str, warmup_s: float = 0.5) -> dict:
    """Run one configuration; returns its figures and the raw intervals [s]."""
    import ros_runtime as rt
    from deformable_haptics_ros.bridge_node import HapticBridgeNode
    from haptic_bridge.servo_loop import interval_stats

    mode, numpy_stress, priority = CONFIGS[name]
    ctx = multiprocessing.get_context('spawn')
    stop_sim, ready, results = ctx.Event(), ctx.Event(), ctx.Queue()
    sim = ctx.Process(
        target=_sim_standin, args=(domain, 100.0, stop_sim, ready, results), daemon=True
    )
    sim.start()
    ready.wait(30.0)
    rt.init(
        args=[
            'servo_bench',
            '--ros-args',
            '-p',
            f'servo.mode:={mode}',
            '-p',
            f'servo.realtime_priority:={priority}',
            '-p',
            'mock.scenario:=circle',
            '-p',
            'mock.radius_m:=0.01',
            '-p',
            'pose_rate_hz:=1000.0',
            '-p',
            'coupling.feedforward_gain:=0.5',
        ]
    )
    node = None
    stop_stress = threading.Event()
    stress_counter = [0]
    stress = None
    try:
        node = HapticBridgeNode()
        t_end = time.monotonic() + warmup_s
        while time.monotonic() < t_end:
            rt.spin_once(node, timeout_sec=0.01)
        if numpy_stress:
            stress = threading.Thread(
                target=_stress, args=(stop_stress, stress_counter), daemon=True
            )
            stress.start()
        _, _, ring_start = node.runner.recent_ticks(count=0)
        counts_start = node.counters()
        t0 = time.monotonic()
        t_end = t0 + duration_s
        while time.monotonic() < t_end:
            rt.spin_once(node, timeout_sec=0.01)
        elapsed = time.monotonic() - t0
        intervals, work, _ = node.runner.recent_ticks(since=ring_start)
        out = node.runner.latest()
        counts = node.counters()
        poses = counts['poses_published'] - counts_start['poses_published']
        feedback = counts['feedback_received'] - counts_start['feedback_received']
        realtime_note = node.device_info.get('realtime', '')
    finally:
        stop_stress.set()
        if stress is not None:
            stress.join(5.0)
        if node is not None:
            node.destroy_node()
        rt.try_shutdown()
        stop_sim.set()
        try:
            sim_counts = results.get(timeout=10.0)
        except Exception:  # noqa: BLE001 - the figures below do not depend on it
            sim_counts = {}
        sim.join(5.0)
        if sim.is_alive():
            sim.terminate()
    summary = node.summary or {}
    stats = interval_stats(intervals)
    w = work[np.isfinite(work)]
    return {
        'servo_mode': mode,
        'numpy_stress': numpy_stress,
        'realtime_priority': priority,
        'realtime_note': realtime_note,
        'duration_s': elapsed,
        'ticks': int(stats['count']) + 1,
        'interval_median_ms': stats['median_ms'],
        'interval_p99_ms': stats['p99_ms'],
        'interval_max_ms': stats['max_ms'],
        'missed_ticks': int(summary.get('servo', {}).get('missed_ticks', stats['missed_ticks'])),
        'gaps_over_5ms': stats['gaps_over_5ms'],
        'work_median_us': float(np.median(w) * 1e6) if w.size else float('nan'),
        'work_p99_us': float(np.percentile(w, 99) * 1e6) if w.size else float('nan'),
        'pose_rate_hz': poses / elapsed,
        'feedback_rate_hz': feedback / elapsed,
        'sim_poses_received': sim_counts.get('poses'),
        'stress_iterations': stress_counter[0],
        'stale_at_end': bool(out.stale) if out is not None else None,
        'meets_goal': bool(stats['p99_ms'] <= GOAL_P99_MS and stats['max_ms'] <= GOAL_MAX_GAP_MS),
        '_intervals_s': intervals,
    }


def _plot(results: dict, path: str) -> None:
    import matplotlib.pyplot as plt

    names = list(results)
    fig, axes = subplots(len(names), 1, figsize=(8, 2.4 * len(names)), sharex=True)
    axes = axes[:, 0]
    top = max(
        10.0,
        max(
            float(np.nanmax(r['_intervals_s'])) * 1e3 if r['_intervals_s'].size else 0.0
            for r in results.values()
        ),
    )
    bins = np.linspace(0.0, min(top, 50.0), 200)
    for ax, name in zip(axes, names):
        iv = results[name]['_intervals_s']
        iv = iv[np.isfinite(iv)] * 1e3
        ax.hist(np.clip(iv, 0.0, bins[-1]), bins=bins, color='tab:blue')
        ax.set_yscale('log')
        ax.axvline(GOAL_P99_MS, color='tab:orange', lw=1, label=f'p99 goal {GOAL_P99_MS} ms')
        ax.axvline(GOAL_MAX_GAP_MS, color='tab:red', lw=1, label=f'gap limit {GOAL_MAX_GAP_MS} ms')
        r = results[name]
        wrap_title(
            ax,
            f'{name}: median {r["interval_median_ms"]:.3f} ms, p99 {r["interval_p99_ms"]:.3f} ms, '
            f'max {r["interval_max_ms"]:.2f} ms',
            fontsize=9,
        )
        ax.set_ylabel('ticks')
    axes[0].legend(fontsize=8)
    axes[-1].set_xlabel('servo tick interval [ms] (clipped at the right edge)')
    fig.savefig(path, dpi=110, bbox_inches='tight')
    plt.close(fig)


def _report(results: dict, meta: dict) -> str:
    lines = [
        '# Servo loop timing',
        '',
        f'Machine: {meta["cpu_count"]} CPUs, {meta["platform"]}, Python {meta["python"]}; '
        f'{meta["duration_s"]:g} s per configuration; runtime backend `{meta["backend"]}`.',
        '',
        'Load in every configuration: the bridge node publishes haptic/pose at 1 kHz from the '
        'servo output and receives haptic/proxy + haptic/feedback at 100 Hz from a second '
        'process over DDS. `+numpy`: an extra thread in the bridge process does numpy and pure '
        'Python work. `+fifo`: the servo process (or thread) under SCHED_FIFO 50.',
        '',
        f'Goal: p99 <= {GOAL_P99_MS} ms and no interval > {GOAL_MAX_GAP_MS} ms.',
        '',
        '| config | median ms | p99 ms | max ms | missed ticks | gaps > 5 ms | '
        'tick work median us | pose Hz | feedback Hz | goal |',
        '|---|---|---|---|---|---|---|---|---|---|',
    ]
    for name, r in results.items():
        lines.append(
            f'| {name} | {r["interval_median_ms"]:.3f} | {r["interval_p99_ms"]:.3f} | '
            f'{r["interval_max_ms"]:.2f} | {r["missed_ticks"]} | {r["gaps_over_5ms"]} | '
            f'{r["work_median_us"]:.0f} | {r["pose_rate_hz"]:.0f} | {r["feedback_rate_hz"]:.0f} | '
            f'{"met" if r["meets_goal"] else "missed"} |'
        )
    notes = [
        n for n in (r.get('realtime_note') for r in results.values()) if n and n != 'not requested'
    ]
    if notes:
        lines += ['', 'Real-time priority: ' + '; '.join(sorted(set(notes)))]
    lines += ['', '![tick intervals](servo_intervals.png)', '']
    return '\n'.join(lines)


def main(argv=None) -> int:
    """``--out DIR [--quick] [--configs a,b] [--duration S]``; returns 0."""
    parser = argparse.ArgumentParser(
        prog='python -m benchmarks servo', description=__doc__.split('\n')[0]
    )
    parser.add_argument('--out', required=True, help='output directory')
    parser.add_argument(
        '--quick', action='store_true', help='1 s per configuration instead of 10 s'
    )
    parser.add_argument('--duration', type=float, default=None, help='seconds per configuration')
    parser.add_argument(
        '--configs',
        default=','.join(CONFIGS),
        help=f'comma-separated subset of {",".join(CONFIGS)}',
    )
    parser.add_argument(
        '--domain',
        default=os.environ.get('SERVO_BENCH_DOMAIN', '77'),
        help='ROS_DOMAIN_ID for the run (default 77)',
    )
    args = parser.parse_args(argv)
    names = [n.strip() for n in args.configs.split(',') if n.strip()]
    unknown = [n for n in names if n not in CONFIGS]
    if unknown:
        parser.error(f'unknown configs {unknown}; choose from {list(CONFIGS)}')
    duration = args.duration if args.duration is not None else (1.0 if args.quick else 10.0)
    os.makedirs(args.out, exist_ok=True)
    os.environ['ROS_DOMAIN_ID'] = str(args.domain)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

    import ros_runtime as rt

    results = {}
    progress = Progress('servo quick' if args.quick else 'servo', len(names))
    for name in names:
        results[name] = run_config(name, duration_s=duration, domain=str(args.domain))
        r = results[name]
        progress.done(
            f'{name} ({duration:g} s)',
            note=f'median {r["interval_median_ms"]:.3f} ms, '
            f'p99 {r["interval_p99_ms"]:.3f} ms, max {r["interval_max_ms"]:.2f} ms, '
            f'missed {r["missed_ticks"]}, gaps>5ms {r["gaps_over_5ms"]}',
        )
    meta = {
        'cpu_count': os.cpu_count(),
        'platform': platform.platform(),
        'python': platform.python_version(),
        'duration_s': duration,
        'backend': rt.backend(),
        'quick': bool(args.quick),
        'goal_p99_ms': GOAL_P99_MS,
        'goal_max_gap_ms': GOAL_MAX_GAP_MS,
    }
    _plot(results, os.path.join(args.out, 'servo_intervals.png'))
    clean = {n: {k: v for k, v in r.items() if not k.startswith('_')} for n, r in results.items()}
    with open(os.path.join(args.out, 'results.json'), 'w') as fh:
        json.dump({'benchmark': 'servo', 'meta': meta, 'configs': clean}, fh, indent=2)
    with open(os.path.join(args.out, 'report.md'), 'w') as fh:
        fh.write(_report(results, meta))
    return 0


if __name__ == '__main__':
    sys.exit(main())
