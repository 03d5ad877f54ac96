"""``make demo``: the simulator and the mock haptic bridge as two processes over ROS 2 DDS.

Starts ``deformable_sim.node`` and ``haptic_bridge.node`` as separate OS
processes (the same executables ``ros2 run`` starts), runs the mock press
scenario on the default model for about ``--duration`` seconds, listens on
the wire as a third DDS participant (pose and feedback rates, pose-to-feedback
latency from the stamps), stops both with SIGINT, reads their exit summaries
and prints what happened. Exits 0 when feedback flowed and the press produced
a force, 1 otherwise.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time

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
        self.node.create_subscription(PoseStamped, 'haptic/pose', self._on_pose,
                                      rt.QOS_SENSOR_DATA)
        self.node.create_subscription(WrenchStamped, 'haptic/feedback', self._on_feedback,
                                      rt.QOS_SENSOR_DATA)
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


def _rate(times) -> float:
    if len(times) < 2:
        return 0.0
    return (len(times) - 1) / (times[-1] - times[0])


def _spawn(module: str, params: list[str], log_path: str) -> subprocess.Popen:
    cmd = [sys.executable, '-m', module, '--ros-args'] + params
    log = open(log_path, 'w')
    return subprocess.Popen(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT,
                            start_new_session=True)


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


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog='python -m deformable_sim.demo', description=__doc__)
    parser.add_argument('--duration', type=float, default=10.0, help='press run time [s]')
    parser.add_argument('--out', default=os.path.join(ROOT, 'out', 'demo'),
                        help='directory for logs and summaries')
    args = parser.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    sim_summary = os.path.join(args.out, 'simulator_summary.json')
    bridge_summary = os.path.join(args.out, 'bridge_summary.json')
    for path in (sim_summary, bridge_summary):
        if os.path.exists(path):
            os.remove(path)
    config = os.path.join(ROOT, 'config')
    sim = _spawn('deformable_sim.node',
                 ['--params-file', os.path.join(config, 'simulator.yaml'),
                  '-p', f'summary_path:={sim_summary}'],
                 os.path.join(args.out, 'simulator.log'))
    # The default model is a 5 cm sphere at the origin; the mock stylus starts 2 cm above
    # its top and presses 3 cm down at 1 cm/s, holds, and retracts.
    bridge = _spawn('haptic_bridge.node',
                    ['--params-file', os.path.join(config, 'haptic_bridge.yaml'),
                     '-p', 'scenario:=press', '-p', 'scenario_point:=[0.0, 0.0, 0.075]',
                     '-p', 'scenario_direction:=[0.0, 0.0, -1.0]',
                     '-p', 'scenario_depth_m:=0.035', '-p', 'scenario_speed_m_per_s:=0.01',
                     '-p', 'scenario_start_delay_s:=1.0', '-p', 'scenario_hold_time_s:=3.0',
                     '-p', 'publish_wrench:=false',
                     '-p', f'summary_path:={bridge_summary}'],
                    os.path.join(args.out, 'bridge.log'))
    observer = WireObserver()
    observer.start()
    print(f'demo: simulator pid {sim.pid}, haptic_bridge pid {bridge.pid}; pressing for '
          f'{args.duration:.0f} s (ROS_DOMAIN_ID={os.environ.get("ROS_DOMAIN_ID", "0")})',
          flush=True)
    t_end = time.monotonic() + args.duration
    while time.monotonic() < t_end:
        if sim.poll() is not None or bridge.poll() is not None:
            break
        time.sleep(0.2)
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
        'simulator_exit_code': sim_rc, 'bridge_exit_code': bridge_rc,
        'wire': {'pose_messages': len(observer.pose_times), 'pose_rate_hz': pose_rate,
                 'feedback_messages': int(forces.shape[0]), 'feedback_rate_hz': fb_rate,
                 'pose_to_feedback_latency_ms_median': float(np.median(lat)) if lat.size else None,
                 'pose_to_feedback_latency_ms_p99': float(np.percentile(lat, 99)) if lat.size else None,
                 'peak_feedback_n': peak},
        'simulator': s, 'bridge': b,
    }
    with open(os.path.join(args.out, 'demo_report.json'), 'w') as fh:
        json.dump(report, fh, indent=1, default=str)

    def g(d, k, fmt='{:.3g}'):
        v = d.get(k)
        return fmt.format(v) if isinstance(v, (int, float)) else 'n/a'

    print('\n== deformable_haptics demo: simulator + mock haptic bridge over DDS ==')
    print(f"bridge -> sim   haptic/pose      {report['wire']['pose_messages']} msgs on the wire, "
          f"{pose_rate:.0f} Hz; simulator accepted {g(s, 'pose_received', '{}')}, dropped "
          f"{s.get('pose_dropped', {})}")
    print(f"sim -> bridge   haptic/feedback  {forces.shape[0]} msgs, {fb_rate:.0f} Hz; bridge "
          f"received {g(b, 'feedback_received', '{}')} feedback, "
          f"{g(b, 'proxy_received', '{}')} proxy")
    if lat.size:
        print(f'latency         pose published -> feedback received: median {np.median(lat):.2f} '
              f'ms, p99 {np.percentile(lat, 99):.2f} ms')
    print(f"simulator       {g(s, 'nodes', '{}')} nodes, {g(s, 'steps', '{}')} steps at "
          f"{g(s, 'step_rate_hz', '{:.0f}')} Hz, step time median {g(s, 'step_time_ms_median')} "
          f"ms, p99 {g(s, 'step_time_ms_p99')} ms")
    print(f"volume          max |variation| {g(s, 'max_abs_volume_variation_pct', '{:.4f}')} %")
    print(f"force           peak feedback {peak:.3f} N (simulator), peak rendered "
          f"{g(b, 'peak_force_n', '{:.3f}')} N (servo loop, clamped to the device)")
    print(f"servo loop      {g(b, 'ticks', '{}')} ticks at {g(b, 'servo_rate_hz', '{:.0f}')} Hz, "
          f"missed {g(b, 'missed_ticks', '{}')}, gaps > 5 ms {g(b, 'gaps_over_5ms', '{}')}")
    print(f"exit codes      simulator {sim_rc}, haptic_bridge {bridge_rc}; logs and summaries in "
          f'{args.out}')
    ok = forces.shape[0] > 0 and peak > 0.0 and s and b
    if not ok:
        print('demo FAILED: no feedback force flowed; see the logs above', file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
