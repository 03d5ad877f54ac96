"""The haptic bridge node: a thin ROS wrapper around the servo loop.

Publishes ``haptic/pose`` (PoseStamped), ``haptic/wrench`` (WrenchStamped,
the user's force in force-input mode, when the device reports one) and
``haptic/buttons`` (Joy) with sensor-data QoS; subscribes ``haptic/proxy``
(PoseStamped) and ``haptic/feedback`` (WrenchStamped) and hands the latest
valid one to the servo loop; publishes servo-loop health on ``/diagnostics``.

The 1 kHz servo loop runs in its own process by default (``servo_mode:
process``) under SCHED_FIFO (``realtime_priority: 50``, falling back to normal
scheduling with a warning): in this node's process DDS callbacks, timers and
any numpy work hold the GIL for milliseconds at a time, which a servo thread
here feels as missed ticks even with real-time priority, and without
real-time priority a loaded machine delays either (benchmarks/servo_loop.py
measures all four). The node only reads the loop's latest sample and writes
its latest inputs through lock-free shared memory (haptic_bridge.shared).

Run: ``ros2 run deformable_haptics haptic_bridge --ros-args --params-file
config/haptic_bridge.yaml`` or ``python -m deformable_haptics_ros.bridge_node``.
"""
from __future__ import annotations

import collections
import dataclasses
import json
import math
import os
import sys
import time
from typing import Optional

import numpy as np

import ros_runtime as rt
from ros_runtime.msgs import DiagnosticArray, DiagnosticStatus, Joy, KeyValue, PoseStamped, WrenchStamped

from haptic_bridge.device import DeviceFault
from haptic_bridge.factory import DeviceKind, DeviceSpec
from haptic_bridge.frames import quaternion_from_rotation
from haptic_bridge.mock import Scenario, ScenarioConfig
from haptic_bridge.servo_core import ServoConfig
from haptic_bridge.servo_loop import interval_stats
from haptic_bridge.servo_runners import ServoProcess, ServoThread

__all__ = ['HapticBridgeNode', 'main']

NODE_NAME = 'haptic_bridge'
BUTTON_COUNT = 2   # Phantom / Touch class devices have two stylus buttons


def _d(description: str, *, live: bool = False, lo=None, hi=None, ilo=None, ihi=None,
       constraints: str = ''):
    """Descriptor; a parameter is read-only unless ``live`` (its change is applied at run time)."""
    kwargs = {'description': description, 'read_only': not live}
    if lo is not None:
        kwargs['floating_point_range'] = (lo, hi)
    if ilo is not None:
        kwargs['integer_range'] = (ilo, ihi)
    if constraints:
        kwargs['additional_constraints'] = constraints
    return rt.ParameterDescriptor(**kwargs)


# name: (default, descriptor). Floats are written as floats so the type is DOUBLE.
# Live parameters take effect when set at run time (HapticBridgeNode._on_set_parameters);
# the others choose the device, the servo process or the mock scenario, which are built
# once, so they are read-only: restart the node to change them.
PARAMETERS = {
    'device': ('mock', _d('device back end', constraints='mock | openhaptics')),
    'library_path': ('libHD.so', _d('OpenHaptics: path or soname of libHD')),
    'device_name': ('', _d('OpenHaptics: device name ("" = HD_DEFAULT_DEVICE, e.g. "Default PHANToM")')),
    'servo_mode': ('process', _d('where the 1 kHz servo loop runs', constraints='process | thread')),
    'realtime_priority': (50, _d('SCHED_FIFO priority of the servo loop, 0 = normal scheduling; '
                                 'if refused (no CAP_SYS_NICE / rtprio limit) the loop runs at normal '
                                 'priority with a warning', ilo=0, ihi=99)),
    'frame_id': ('haptic_base', _d('frame of the published pose/wrench and of accepted proxy/feedback')),
    'pose_rate_hz': (1000.0, _d('haptic/pose (and haptic/wrench) publish rate [Hz]', live=True, lo=1.0, hi=1000.0)),
    'buttons_rate_hz': (10.0, _d('haptic/buttons rate [Hz]; changes are published at once', live=True,
                                 lo=0.1, hi=1000.0)),
    'diagnostics_rate_hz': (1.0, _d('/diagnostics rate [Hz]', live=True, lo=0.1, hi=10.0)),
    'publish_wrench': (True, _d('publish the user force on haptic/wrench when the device reports one', live=True)),
    'free_space_tolerance_m': (1e-4, _d('a proxy within this distance of the pose it answers (matched by '
                                        'stamp) means no contact: no spring is rendered, so the stylus '
                                        'does not drag the delayed proxy through free space; 0 = always '
                                        'render the spring [m]', live=True, lo=0.0, hi=0.01)),
    'max_message_age_s': (0.5, _d('proxy/feedback older than this (by header stamp) are dropped [s]',
                                  live=True, lo=0.001, hi=10.0)),
    'stiffness_n_per_m': (200.0, _d('virtual coupling stiffness k [N/m] (clamped to the passivity bound)',
                                    live=True, lo=0.0, hi=10000.0)),
    'damping_ns_per_m': (0.5, _d('virtual coupling damping b [N s/m] (clamped to the passivity bound)',
                                 live=True, lo=-100.0, hi=100.0)),
    'feedforward_gain': (0.0, _d('fraction of haptic/feedback added to the coupling force', live=True,
                                 lo=0.0, hi=1.0)),
    'passivity_margin': (0.9, _d('fraction of the device damping the coupling may use', live=True,
                                 lo=0.05, hi=0.99)),
    'max_force_n': (0.0, _d('extra force clamp [N]; 0 = the device nominal continuous force '
                            '(a larger value never raises the clamp)', live=True, lo=0.0, hi=100.0)),
    'input_timeout_s': (0.05, _d('proxy/feedback age after which the force ramps to zero [s]',
                                 live=True, lo=0.001, hi=1.0)),
    'ramp_time_s': (0.2, _d('force ramp-in / ramp-out time [s]', live=True, lo=0.001, hi=10.0)),
    'slew_rate_n_per_s': (200.0, _d('largest force change per second [N/s]', live=True, lo=0.01, hi=1000.0)),
    'scenario': ('hold', _d('mock motion', constraints='hold | press | poke | circle | replay')),
    # Above the default body (simulator: 5 cm sphere at the device origin, 5 mm tool), so the
    # default press starts in free space and ends 1.5 cm past first touch.
    'scenario_point': ([0.0, 0.0, 0.06], _d('mock: hold point / press start / poke and circle centre [m]')),
    'scenario_direction': ([0.0, 0.0, -1.0], _d('mock: press and poke direction, circle normal')),
    'scenario_depth_m': (0.025, _d('mock press travel [m]', lo=0.0, hi=0.5)),
    'scenario_speed_m_per_s': (0.02, _d('mock press speed [m/s]', lo=1e-4, hi=5.0)),
    'scenario_hold_time_s': (1.0, _d('mock press hold time [s]', lo=0.0, hi=3600.0)),
    'scenario_start_delay_s': (0.5, _d('mock press delay before moving [s]', lo=0.0, hi=3600.0)),
    'scenario_start_on_reply': (False, _d('mock: hold the start pose until the first haptic/proxy '
                                          'reply, then start the motion')),
    'scenario_amplitude_m': (0.005, _d('mock poke amplitude [m]', lo=0.0, hi=0.5)),
    'scenario_frequency_hz': (1.0, _d('mock poke / circle frequency [Hz]', lo=0.0, hi=100.0)),
    'scenario_radius_m': (0.02, _d('mock circle radius [m]', lo=0.0, hi=0.5)),
    'scenario_user_force_n': (1.0, _d('mock press user force along the direction [N]', lo=0.0, hi=100.0)),
    'scenario_replay_path': ('', _d('mock replay CSV (t,x,y,z[,fx,fy,fz])')),
    'mock_fault_after_s': (-1.0, _d('mock: inject HD_DEVICE_FAULT after this time [s], < 0 = never',
                                    lo=-1.0, hi=1e6)),
    'force_record_path': ('', _d('mock: write every force the servo loop wrote to this CSV at exit')),
    'summary_path': ('', _d('write the exit summary (ticks, rates, peak force) as JSON here', live=True)),
}

# Live parameters the servo loop takes over (each is the ServoConfig field of that name).
SERVO_LIVE_PARAMETERS = ('stiffness_n_per_m', 'damping_ns_per_m', 'feedforward_gain', 'passivity_margin',
                         'max_force_n', 'input_timeout_s', 'ramp_time_s', 'slew_rate_n_per_s')


class HapticBridgeNode(rt.Node):
    """The bridge node. Raises DeviceFault if the device will not open, ValueError on bad parameters."""

    def __init__(self, **node_kwargs):
        super().__init__(NODE_NAME, **node_kwargs)
        self.runner = None
        self.summary: Optional[dict] = None
        self.device_info: dict = {}
        try:
            for name, (default, descriptor) in PARAMETERS.items():
                self.declare_parameter(name, default, descriptor)
            self._configure()
            self._start_servo()
        except DeviceFault as exc:
            self.get_logger().error(f'haptic device did not open: {exc}')
            self._abort()
            raise
        except rt.PARAMETER_ERRORS as exc:
            self.get_logger().error(f'bad configuration: {rt.describe_parameter_error(exc)}')
            self._abort()
            raise
        except BaseException:
            self._abort()
            raise
        self._setup_ros()
        self.add_on_set_parameters_callback(self._on_set_parameters)

    def _abort(self) -> None:
        self._stop_servo(write_summary=False)
        super().destroy_node()

    # --- configuration ---
    def _p(self, name):
        return self.get_parameter(name).value

    def _configure(self) -> None:
        def check(name, fn):
            try:
                return fn()
            except (TypeError, ValueError) as exc:
                raise ValueError(f'parameter {name!r}: {exc}') from None

        kind = check('device', lambda: DeviceKind.parse(self._p('device')))
        scenario = check('scenario / scenario_<field>', lambda: ScenarioConfig(
            kind=Scenario.parse(self._p('scenario')),
            point=list(self._p('scenario_point')), direction=list(self._p('scenario_direction')),
            depth_m=self._p('scenario_depth_m'), speed_m_per_s=self._p('scenario_speed_m_per_s'),
            hold_time_s=self._p('scenario_hold_time_s'), start_delay_s=self._p('scenario_start_delay_s'),
            amplitude_m=self._p('scenario_amplitude_m'), frequency_hz=self._p('scenario_frequency_hz'),
            radius_m=self._p('scenario_radius_m'), user_force_n=self._p('scenario_user_force_n'),
            replay_path=self._p('scenario_replay_path'),
            start_on_reply=self._p('scenario_start_on_reply')))
        fault_after = self._p('mock_fault_after_s')
        self.spec = DeviceSpec(kind=kind, scenario=scenario,
                               mock_fault_after_s=None if fault_after < 0 else fault_after,
                               library_path=self._p('library_path'), device_name=self._p('device_name'))
        self.servo_config = check('servo', lambda: ServoConfig(
            stiffness_n_per_m=self._p('stiffness_n_per_m'), damping_ns_per_m=self._p('damping_ns_per_m'),
            feedforward_gain=self._p('feedforward_gain'), input_timeout_s=self._p('input_timeout_s'),
            ramp_time_s=self._p('ramp_time_s'), slew_rate_n_per_s=self._p('slew_rate_n_per_s'),
            max_force_n=self._p('max_force_n'), passivity_margin=self._p('passivity_margin'),
            realtime_priority=self._p('realtime_priority'), force_record_path=self._p('force_record_path')))
        mode = str(self._p('servo_mode')).strip().lower()
        if mode not in ('process', 'thread'):
            raise ValueError(f"parameter 'servo_mode' must be process or thread, got {mode!r}")
        self.servo_mode = mode
        self.frame_id = str(self._p('frame_id'))
        if not self.frame_id:
            raise ValueError("parameter 'frame_id' must not be empty")
        self.max_message_age_ns = int(self._p('max_message_age_s') * 1e9)
        self.coupling_clamp_reason = ''

    def _start_servo(self) -> None:
        if self.servo_mode == 'process':
            self.runner = ServoProcess(self.spec, self.servo_config)
        else:
            self.runner = ServoThread(self.spec, self.servo_config)
        self.device_info = self.runner.start()
        log = self.get_logger()
        i = self.device_info
        log.info(f'device {i["model"]!r} open ({self.spec.kind.value}, servo in a {self.servo_mode}): '
                 f'continuous {i["nominal_max_continuous_force_n"]:.3g} N, peak {i["nominal_max_force_n"]:.3g} N, '
                 f'damping {i["device_damping_ns_per_m"]:.3g} N s/m; force clamp {i["force_clamp_n"]:.3g} N; '
                 f'k = {i["stiffness_n_per_m"]:.4g} N/m, b = {i["damping_ns_per_m"]:.4g} N s/m')
        if i['coupling_clamped']:
            self.coupling_clamp_reason = i['coupling_clamp_reason']
            log.warning(f'coupling gains clamped: {i["coupling_clamp_reason"]}')
        if self.servo_config.realtime_priority and i.get('realtime'):
            log.warning(f'real-time priority not applied: {i["realtime"]}')

    def _setup_ros(self) -> None:
        self._t_start = time.monotonic()
        self._pose_count = 0
        self._wrench_count = 0
        self._buttons_count = 0
        self._proxy_count = 0
        self._feedback_count = 0
        self._dropped = {'proxy': 0, 'feedback': 0}
        self._last_tick = -1
        self._last_buttons: Optional[int] = None
        self._last_buttons_pub = 0.0
        self._buttons_period = 1.0 / self._p('buttons_rate_hz')
        self._publish_wrench = bool(self._p('publish_wrench'))
        self._diag_ring_count = 0
        self._was_stale: Optional[bool] = None
        self._had_input = False
        self._fault_text = ''
        self._runner_lost = False
        # Published poses by stamp, to tell contact from free space when the proxy comes back.
        self._sent = {}
        self._sent_order = collections.deque()
        self._free_space_tol = float(self._p('free_space_tolerance_m'))
        self._free_space_count = 0

        self.pose_pub = self.create_publisher(PoseStamped, 'haptic/pose', rt.QOS_SENSOR_DATA)
        self.wrench_pub = self.create_publisher(WrenchStamped, 'haptic/wrench', rt.QOS_SENSOR_DATA)
        # One message object per 1 kHz topic, refilled each tick: publish() serializes at once
        # on both backends, and building rclpy messages (nested __init__ with imports and
        # type checks) was a measured share of the rclpy path's pose-rate loss.
        self._pose_msg, self._wrench_msg = PoseStamped(), WrenchStamped()
        self.buttons_pub = self.create_publisher(Joy, 'haptic/buttons', rt.QOS_SENSOR_DATA)
        self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', rt.QOS_DEFAULT)
        self.create_subscription(PoseStamped, 'haptic/proxy', self._on_proxy, rt.QOS_SENSOR_DATA)
        self.create_subscription(WrenchStamped, 'haptic/feedback', self._on_feedback, rt.QOS_SENSOR_DATA)
        self.pose_timer = self.create_timer(1.0 / self._p('pose_rate_hz'), self._publish_state)
        self.create_timer(0.05, self._monitor)
        self.diagnostics_timer = self.create_timer(1.0 / self._p('diagnostics_rate_hz'),
                                                   self._publish_diagnostics)

    # --- parameters set at run time ---
    def _on_set_parameters(self, parameters) -> 'rt.SetParametersResult':
        """Validate a batch of live parameters as a whole, then apply all of it or nothing.

        The runtime has already refused read-only names and values outside the
        declared ranges; this checks what the servo core checks (the coupling's
        passivity bound clamps, as at start-up, and the result's reason says so).
        Runs in the executor thread, like the timers that read what it changes.
        """
        changes = {p.name: p.value for p in parameters if p.name in PARAMETERS}
        servo_changes = {n: v for n, v in changes.items() if n in SERVO_LIVE_PARAMETERS}
        reason = ''
        if servo_changes:
            if self.runner is None:
                return rt.SetParametersResult(successful=False, reason='the servo loop is not running')
            try:
                config = dataclasses.replace(self.servo_config, **servo_changes)
                gains, safety = self.runner.check_config(config)
            except (TypeError, ValueError) as exc:
                return rt.SetParametersResult(successful=False, reason=f'{", ".join(servo_changes)}: {exc}')
            self.servo_config = config
            self.runner.update_config(config)
            self.coupling_clamp_reason = gains.reason
            self.device_info.update(
                stiffness_n_per_m=gains.stiffness_n_per_m, damping_ns_per_m=gains.damping_ns_per_m,
                requested_stiffness_n_per_m=gains.requested_stiffness_n_per_m,
                requested_damping_ns_per_m=gains.requested_damping_ns_per_m,
                coupling_clamped=gains.clamped, coupling_clamp_reason=gains.reason,
                force_clamp_n=safety.max_force_n)
            if gains.clamped:
                reason = f'coupling gains clamped: {gains.reason}'
                self.get_logger().warning(reason)
        for name, value in changes.items():
            if name == 'pose_rate_hz':
                self.destroy_timer(self.pose_timer)
                self.pose_timer = self.create_timer(1.0 / value, self._publish_state)
            elif name == 'diagnostics_rate_hz':
                self.destroy_timer(self.diagnostics_timer)
                self.diagnostics_timer = self.create_timer(1.0 / value, self._publish_diagnostics)
            elif name == 'buttons_rate_hz':
                self._buttons_period = 1.0 / value
            elif name == 'publish_wrench':
                self._publish_wrench = bool(value)
            elif name == 'free_space_tolerance_m':
                self._free_space_tol = float(value)
            elif name == 'max_message_age_s':
                self.max_message_age_ns = int(value * 1e9)
            # summary_path is read when the node stops; the servo settings are applied above.
        if changes:
            self.get_logger().info('parameters set: ' + ', '.join(f'{n}={v!r}' for n, v in changes.items()))
        return rt.SetParametersResult(successful=True, reason=reason)

    # --- inputs ---
    def _reject(self, topic: str, header, values) -> str:
        if header.frame_id != self.frame_id:
            return f'frame {header.frame_id!r} is not {self.frame_id!r}'
        if not all(math.isfinite(v) for v in values):
            return 'NaN or inf'
        stamp_ns = int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)
        age_ns = self.get_clock().now().nanoseconds - stamp_ns
        if abs(age_ns) > self.max_message_age_ns:
            return f'stamp {age_ns * 1e-9:+.3f} s old (limit {self.max_message_age_ns * 1e-9:g} s)'
        return ''

    def _on_proxy(self, msg) -> None:
        try:
            p = msg.pose.position
            values = (p.x, p.y, p.z)
            reason = self._reject('haptic/proxy', msg.header, values)
            if reason:
                self._dropped['proxy'] += 1
                self.get_logger().warning(f'dropping haptic/proxy: {reason}', throttle_duration_sec=1.0)
                return
            position = np.array(values)
            stamp_ns = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
            sent = self._sent.get(stamp_ns)
            free = (sent is not None and self._free_space_tol > 0.0
                    and float(np.linalg.norm(position - sent)) <= self._free_space_tol)
            self.runner.set_proxy(position, free_space=free)
            self._proxy_count += 1
            self._free_space_count += free
        except Exception as exc:  # noqa: BLE001 - never raise inside a callback
            self.get_logger().warning(f'haptic/proxy callback failed: {exc!r}', throttle_duration_sec=1.0)

    def _on_feedback(self, msg) -> None:
        try:
            f = msg.wrench.force
            values = (f.x, f.y, f.z)
            reason = self._reject('haptic/feedback', msg.header, values)
            if reason:
                self._dropped['feedback'] += 1
                self.get_logger().warning(f'dropping haptic/feedback: {reason}', throttle_duration_sec=1.0)
                return
            self.runner.set_feedback(np.array(values))
            self._feedback_count += 1
        except Exception as exc:  # noqa: BLE001
            self.get_logger().warning(f'haptic/feedback callback failed: {exc!r}', throttle_duration_sec=1.0)

    # --- outputs ---
    def _publish_state(self) -> None:
        try:
            out = self.runner.latest()
            if out is None or out.tick_count == self._last_tick:
                return
            self._last_tick = out.tick_count
            stamp = self.get_clock().now().to_msg()
            s = out.sample
            msg = self._pose_msg
            msg.header.stamp = stamp
            msg.header.frame_id = self.frame_id
            pos = msg.pose.position
            pos.x, pos.y, pos.z = (float(v) for v in s.position)
            q = quaternion_from_rotation(s.rotation)
            ori = msg.pose.orientation
            ori.x, ori.y, ori.z, ori.w = (float(v) for v in q)
            self.pose_pub.publish(msg)
            self._pose_count += 1
            stamp_ns = int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
            self._sent[stamp_ns] = s.position
            self._sent_order.append(stamp_ns)
            if len(self._sent_order) > 4096:
                self._sent.pop(self._sent_order.popleft(), None)
            if self._publish_wrench and s.user_force is not None:
                w = self._wrench_msg
                w.header.stamp = stamp
                w.header.frame_id = self.frame_id
                w.wrench.force.x, w.wrench.force.y, w.wrench.force.z = (float(v) for v in s.user_force)
                self.wrench_pub.publish(w)
                self._wrench_count += 1
            now = time.monotonic()
            if s.buttons != self._last_buttons or now - self._last_buttons_pub >= self._buttons_period:
                joy = Joy()
                joy.header.stamp = stamp
                joy.header.frame_id = self.frame_id
                joy.buttons = [int((s.buttons >> i) & 1) for i in range(BUTTON_COUNT)]
                self.buttons_pub.publish(joy)
                self._buttons_count += 1
                self._last_buttons = s.buttons
                self._last_buttons_pub = now
        except Exception as exc:  # noqa: BLE001
            self.get_logger().warning(f'publishing the device state failed: {exc!r}', throttle_duration_sec=1.0)

    def _monitor(self) -> None:
        try:
            log = self.get_logger()
            for event in self.runner.poll_events():
                if event['type'] in ('fault', 'error'):
                    self._fault_text = event['message']
                    log.error(f'servo loop stopped, force output off: {event["message"]}')
            if not self.runner.alive and not self._runner_lost:
                self._runner_lost = True
                if not self._fault_text:
                    self._fault_text = 'servo loop exited'
                log.error(f'servo loop is not running ({self._fault_text}); no force, no pose')
            out = self.runner.latest()
            if out is None:
                return
            if out.stale != self._was_stale:
                if out.stale and self._had_input:
                    log.warning('proxy/feedback stale (simulator stopped?): force ramping to zero; '
                                'still running')
                elif not out.stale:
                    log.info('proxy/feedback fresh again: force ramping in' if self._had_input
                             else 'receiving haptic/proxy: force ramping in')
            self._had_input = self._had_input or not out.stale
            self._was_stale = out.stale
        except Exception as exc:  # noqa: BLE001
            self.get_logger().warning(f'servo monitor failed: {exc!r}', throttle_duration_sec=1.0)

    def counters(self) -> dict:
        """Message counts so far: published poses/wrenches/buttons, received and dropped inputs."""
        return {
            'poses_published': self._pose_count,
            'wrenches_published': self._wrench_count,
            'buttons_published': self._buttons_count,
            'proxy_received': self._proxy_count,
            'proxy_dropped': self._dropped['proxy'],
            'proxy_free_space': self._free_space_count,
            'feedback_received': self._feedback_count,
            'feedback_dropped': self._dropped['feedback'],
        }

    def diagnostics_status(self):
        """The servo-loop DiagnosticStatus (also used by tests)."""
        intervals, work, count = self.runner.recent_ticks(since=self._diag_ring_count)
        self._diag_ring_count = count
        stats = interval_stats(intervals)
        out = self.runner.latest()
        st = DiagnosticStatus()
        st.name = f'{self.get_name()}: servo loop'
        st.hardware_id = str(self.device_info.get('model', ''))
        problems = []
        level = DiagnosticStatus.OK
        if self._fault_text or (out is not None and out.faulted):
            level = DiagnosticStatus.ERROR
            problems.append(f'fault: {self._fault_text or "device fault"}')
        elif out is None:
            level = DiagnosticStatus.WARN
            problems.append('no servo tick yet')
        else:
            if out.stale:
                level = DiagnosticStatus.WARN
                problems.append('proxy/feedback stale: force ramped to zero' if self._had_input
                                else 'waiting for haptic/proxy')
            if stats['gaps_over_5ms']:
                level = DiagnosticStatus.WARN
                problems.append(f'{stats["gaps_over_5ms"]} tick gaps > 5 ms')
            if out.clamp_active:
                problems.append('force clamp active')
        st.level = level
        st.message = '; '.join(problems) if problems else 'ok'
        w = work[np.isfinite(work)]
        values = {
            'tick_count': out.tick_count if out else 0,
            'tick_interval_median_ms': f'{stats["median_ms"]:.4f}',
            'tick_interval_p99_ms': f'{stats["p99_ms"]:.4f}',
            'tick_interval_max_ms': f'{stats["max_ms"]:.4f}',
            'tick_work_median_us': f'{np.median(w) * 1e6:.1f}' if w.size else 'nan',
            'window_ticks': stats['count'],
            'window_gaps_over_5ms': stats['gaps_over_5ms'],
            'missed_ticks_total': out.missed_ticks if out else 0,
            'gaps_over_5ms_total': out.gaps_over_5ms if out else 0,
            'stale': out.stale if out else True,
            'clamp_active': out.clamp_active if out else False,
            'ramp_gain': f'{out.gain:.3f}' if out else '0',
            'force_n': ' '.join(f'{v:.4f}' for v in out.force) if out else '',
            'peak_force_n': f'{out.peak_force_n:.4f}' if out else '0',
            # What the loop renders now (a parameter set reaches it at its next tick).
            'force_clamp_n': out.force_clamp_n if out else self.device_info.get('force_clamp_n'),
            'stiffness_n_per_m': out.stiffness_n_per_m if out else self.device_info.get('stiffness_n_per_m'),
            'damping_ns_per_m': out.damping_ns_per_m if out else self.device_info.get('damping_ns_per_m'),
            'coupling_clamp': self.coupling_clamp_reason or 'none',
            'feedforward_gain': self.servo_config.feedforward_gain,
            'input_timeout_s': self.servo_config.input_timeout_s,
            'ramp_time_s': self.servo_config.ramp_time_s,
            'slew_rate_n_per_s': self.servo_config.slew_rate_n_per_s,
            'fault': self._fault_text or 'none',
            'poses_published': self._pose_count,
            'proxy_received': self._proxy_count,
            'proxy_dropped': self._dropped['proxy'],
            'proxy_free_space': self._free_space_count,
            'feedback_received': self._feedback_count,
            'feedback_dropped': self._dropped['feedback'],
            'servo_mode': self.servo_mode,
        }
        st.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
        return st

    def _publish_diagnostics(self) -> None:
        try:
            arr = DiagnosticArray()
            arr.header.stamp = self.get_clock().now().to_msg()
            arr.status = [self.diagnostics_status()]
            self.diag_pub.publish(arr)
        except Exception as exc:  # noqa: BLE001
            self.get_logger().warning(f'publishing diagnostics failed: {exc!r}', throttle_duration_sec=1.0)

    # --- shutdown ---
    def _stop_servo(self, *, write_summary: bool = True) -> Optional[dict]:
        runner, self.runner = self.runner, None
        if runner is None:
            return self.summary
        servo = runner.stop()
        if hasattr(runner, 'close'):
            runner.close()
        if not write_summary:
            return None
        wall = time.monotonic() - self._t_start
        summary = {
            'node': self.get_name(),
            'device': self.spec.kind.value,
            'model': self.device_info.get('model'),
            'servo_mode': self.servo_mode,
            'ticks': servo.get('ticks', 0),
            'servo_rate_hz': servo.get('mean_rate_hz', 0.0),
            'missed_ticks': servo.get('missed_ticks', 0),
            'gaps_over_5ms': servo.get('gaps_over_5ms', 0),
            'peak_force_n': servo.get('peak_force_n', 0.0),
            'wall_time_s': wall,
            'poses_published': self._pose_count,
            'pose_rate_hz': self._pose_count / wall if wall > 0 else 0.0,
            'wrenches_published': self._wrench_count,
            'buttons_published': self._buttons_count,
            'proxy_received': self._proxy_count,
            'proxy_dropped': self._dropped['proxy'],
            'proxy_free_space': self._free_space_count,
            'feedback_received': self._feedback_count,
            'feedback_dropped': self._dropped['feedback'],
            'fault': servo.get('fault', '') or self._fault_text,
            'servo': servo,
            'device_info': self.device_info,
        }
        self.summary = summary
        self.get_logger().info('summary: ' + json.dumps(summary, default=str))
        path = self._p('summary_path')
        if path:
            try:
                os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
                with open(path, 'w') as fh:
                    json.dump(summary, fh, indent=2, default=str)
            except OSError as exc:
                self.get_logger().error(f'cannot write summary_path {path!r}: {exc}')
        return summary

    def destroy_node(self):
        """Stop the servo loop (zero force), log and write the summary, then destroy the node."""
        if self.runner is not None:
            self._stop_servo()
        return super().destroy_node()


def main(args=None) -> int:
    """Entry point: run the bridge until Ctrl-C / SIGTERM. Returns the exit status."""
    rt.init(args=sys.argv if args is None else args)
    node = None
    status = 0
    try:
        node = HapticBridgeNode()
        rt.spin(node)
    except KeyboardInterrupt:
        pass
    except DeviceFault:
        status = 1   # logged by the node: why the device did not open
    except rt.PARAMETER_ERRORS:
        status = 2   # logged by the node: which parameter is wrong
    finally:
        if node is not None:
            node.destroy_node()
        rt.try_shutdown()
    return status


if __name__ == '__main__':
    sys.exit(main())
