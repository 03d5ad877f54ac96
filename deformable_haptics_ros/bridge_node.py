"""The haptic bridge node: a thin ROS wrapper around the servo loop (:mod:`haptic_bridge`).

Publishes ``haptic/pose``, ``haptic/wrench`` (the user's force, when the device reports
one) and ``haptic/buttons`` with sensor-data QoS, ``haptic/coupling`` (latched: the
stiffness the servo loop renders, after the passivity clamp) and ``/diagnostics``;
passes ``haptic/proxy`` and ``haptic/feedback`` through an InputGate each and hands the
latest valid one to the servo loop. The loop runs in its own process by default
(``servo.mode``; benchmarks/servo_loop.py says why); the node reads its latest sample
and writes its inputs through lock-free shared memory. Parameters:
:mod:`deformable_haptics_ros.bridge_parameters`.

Run: ``ros2 run deformable_haptics haptic_bridge --ros-args --params-file
config/haptic_bridge.yaml`` or ``python -m deformable_haptics_ros.bridge_node``.
"""
from __future__ import annotations

import dataclasses
import functools
import json
import sys
import time
from typing import Optional

import numpy as np

import ros_runtime as rt
from ros_runtime.msgs import (DiagnosticArray, DiagnosticStatus, Float64, Joy, KeyValue,
                              PoseStamped, WrenchStamped)

from deformable_haptics_ros import contract, conversions as conv
from deformable_haptics_ros.bridge_parameters import (PARAMETERS, SERVO_FIELDS, device_spec,
                                                      servo_config)
from deformable_haptics_ros.input_gate import InputGate
from deformable_haptics_ros.node_parameters import (EXIT_DEVICE_FAULT, declare_parameters,
                                                    report_bad_parameters)
from haptic_bridge import DeviceFault, make_runner
from haptic_bridge.coupling import FreeSpaceDetector
from haptic_bridge.frames import quaternion_from_rotation
from haptic_bridge.servo_health import (HealthLevel, ServoWatch, run_summary, save_summary,
                                        servo_health, start_report)

__all__ = ['HapticBridgeNode', 'main']

NODE_NAME = 'haptic_bridge'
BUTTON_COUNT = 2        # Phantom / Touch class devices have two stylus buttons


def _never_raises(what: str):
    """Wrap a callback so an exception is a throttled warning: callbacks must never raise."""
    def wrap(method):
        @functools.wraps(method)
        def guarded(self, *args):
            try:
                method(self, *args)
            except Exception as exc:  # noqa: BLE001
                self.get_logger().warning(f'{what} failed: {exc!r}', throttle_duration_sec=1.0)
        return guarded
    return wrap


class HapticBridgeNode(rt.Node):
    """The bridge node; DeviceFault if the device will not open, ValueError on bad parameters."""

    def __init__(self, **node_kwargs):
        super().__init__(NODE_NAME, **node_kwargs)
        self.runner, self.summary, self.device_info = None, None, {}
        try:
            p = self.params = declare_parameters(self, PARAMETERS)
            self.spec, self.servo_config = device_spec(p), servo_config(p)
            self.servo_mode, self.device_frame = p['servo.mode'], p['device_frame']
            if not self.device_frame:
                raise ValueError("parameter 'device_frame' must not be empty")
            self.runner = make_runner(self.servo_mode, self.spec, self.servo_config)
            self.device_info = self.runner.start()
        except DeviceFault as exc:
            self.get_logger().error(f'haptic device did not open: {exc}')
            self._abort()
            raise
        except BaseException:
            self._abort()
            raise
        self._log(start_report(self.device_info, kind=self.spec.kind.value,
                               mode=self.servo_mode.value,
                               realtime_requested=bool(self.servo_config.realtime_priority)))
        self._setup_ros()
        self.add_on_set_parameters_callback(self._on_set_parameters)

    def _abort(self) -> None:
        self._stop_servo(write_summary=False)
        super().destroy_node()

    def _log(self, lines) -> None:
        # One call site per severity: rclpy's logger refuses a site whose severity changes.
        log = self.get_logger()
        for level, text in lines:
            if level is HealthLevel.ERROR:
                log.error(text)
            elif level is HealthLevel.WARN:
                log.warning(text)
            else:
                log.info(text)

    def _setup_ros(self) -> None:
        self._t_start = time.monotonic()
        self._counts = dict.fromkeys(('poses', 'wrenches', 'buttons', 'free_space'), 0)
        self._last_tick = -1
        self._last_buttons, self._last_buttons_pub = None, 0.0
        self._diag_ring_count = 0
        self.watch = ServoWatch()
        self.free_space = FreeSpaceDetector(
            tolerance_m=self.params['coupling.free_space_tolerance_m'])   # poses by stamp
        gate = dict(frame_id=self.device_frame, max_age_s=self.params['input.max_age_s'],
                    max_rate_hz=self.params['input.max_rate_hz'])
        self.proxy_gate = InputGate(contract.TOPIC_PROXY, **gate)
        self.feedback_gate = InputGate(contract.TOPIC_FEEDBACK, **gate)
        qos = rt.QOS_SENSOR_DATA
        self.pose_pub = self.create_publisher(PoseStamped, contract.TOPIC_POSE, qos)
        self.wrench_pub = self.create_publisher(WrenchStamped, contract.TOPIC_WRENCH, qos)
        # One message per 1 kHz topic, refilled each tick: publish() serializes at once on
        # both backends, and building rclpy messages was a measured share of the pose cost.
        self._pose_msg, self._wrench_msg = PoseStamped(), WrenchStamped()
        self.buttons_pub = self.create_publisher(Joy, contract.TOPIC_BUTTONS, qos)
        self.coupling_pub = self.create_publisher(Float64, contract.TOPIC_COUPLING, rt.QOS_LATCHED)
        self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', rt.QOS_DEFAULT)
        self.create_subscription(PoseStamped, contract.TOPIC_PROXY, self._on_proxy, qos)
        self.create_subscription(WrenchStamped, contract.TOPIC_FEEDBACK, self._on_feedback, qos)
        self.pose_timer = self.create_timer(1.0 / self.params['pose_rate_hz'], self._publish_state)
        self.create_timer(0.05, self._monitor)
        self.diagnostics_timer = self.create_timer(1.0 / self.params['diagnostics_rate_hz'],
                                                   self._publish_diagnostics)
        self._announce_coupling()

    def _announce_coupling(self) -> None:
        """Publish the rendered stiffness on haptic/coupling (the simulator's proxy uses it)."""
        msg = Float64()
        msg.data = self.announced_stiffness_n_per_m = float(self.device_info['stiffness_n_per_m'])
        self.coupling_pub.publish(msg)

    # --- parameters set at run time ---
    def _on_set_parameters(self, parameters) -> 'rt.SetParametersResult':
        """Apply a batch of live parameters whole or not at all (the servo core checks them)."""
        changes = {p.name: p.value for p in parameters if p.name in PARAMETERS}
        servo = {SERVO_FIELDS[n]: v for n, v in changes.items() if n in SERVO_FIELDS}
        reason = ''
        if servo:
            try:
                config = dataclasses.replace(self.servo_config, **servo)
                gains = self.runner.reconfigure(config)
            except (TypeError, ValueError, AttributeError) as exc:
                names = ', '.join(n for n in changes if n in SERVO_FIELDS)
                return rt.SetParametersResult(successful=False, reason=f'{names}: {exc}')
            self.servo_config = config
            if gains.clamped:
                reason = f'coupling gains clamped: {gains.reason}'
                self.get_logger().warning(reason)
            if gains.stiffness_n_per_m != self.announced_stiffness_n_per_m:
                self._announce_coupling()
        self.params.update(changes)   # buttons, wrench, summary: read where used
        self.free_space.tolerance_m = self.params['coupling.free_space_tolerance_m']
        for name, timer, callback in (('pose_rate_hz', 'pose_timer', self._publish_state), (
                'diagnostics_rate_hz', 'diagnostics_timer', self._publish_diagnostics)):
            if name in changes:
                self.destroy_timer(getattr(self, timer))
                setattr(self, timer, self.create_timer(1.0 / changes[name], callback))
        for gate in (self.proxy_gate, self.feedback_gate):
            gate.configure(max_age_s=self.params['input.max_age_s'],
                           max_rate_hz=self.params['input.max_rate_hz'])
        if changes:
            self.get_logger().info('parameters set: ' +
                                   ', '.join(f'{n}={v!r}' for n, v in changes.items()))
        return rt.SetParametersResult(successful=True, reason=reason)

    # --- inputs: gate, hand the latest to the servo loop, never raise ---
    def _accepted(self, gate: InputGate, msg, values: np.ndarray) -> bool:
        now = self.get_clock().now().nanoseconds
        reason = gate.check(msg.header, now) or (None if np.all(np.isfinite(values))
                                                 else 'NaN or inf')
        if reason is None:
            gate.accept(now)
            return True
        warning = gate.reject(reason, time.monotonic())
        if warning:
            self.get_logger().warning(warning)
        return False

    @_never_raises('haptic/proxy callback')
    def _on_proxy(self, msg) -> None:
        position = conv.point_from_ros(msg.pose.position)
        if not self._accepted(self.proxy_gate, msg, position):
            return
        free = self.free_space.free(conv.stamp_to_ns(msg.header.stamp), position)
        self.runner.set_proxy(position, free_space=free)
        self._counts['free_space'] += free

    @_never_raises('haptic/feedback callback')
    def _on_feedback(self, msg) -> None:
        force, _ = conv.wrench_from_ros(msg)
        if self._accepted(self.feedback_gate, msg, force):
            self.runner.set_feedback(force)

    # --- outputs ---
    def _header(self, header, now_ns: int):
        conv.ns_to_stamp(now_ns, header.stamp)
        header.frame_id = self.device_frame
        return header

    @_never_raises('publishing the device state')
    def _publish_state(self) -> None:
        out = self.runner.latest()
        if out is None or out.tick_count == self._last_tick:
            return
        self._last_tick = out.tick_count
        now, s, counts = self.get_clock().now().nanoseconds, out.sample, self._counts
        self._header(self._pose_msg.header, now)
        conv.pose_to_ros(self._pose_msg, s.position, quaternion_from_rotation(s.rotation))
        self.pose_pub.publish(self._pose_msg)
        counts['poses'] += 1
        self.free_space.sent(now, s.position)
        if self.params['publish_wrench'] and s.user_force is not None:
            self._header(self._wrench_msg.header, now)
            self.wrench_pub.publish(conv.wrench_to_ros(self._wrench_msg, s.user_force))
            counts['wrenches'] += 1
        t = time.monotonic()
        if s.buttons != self._last_buttons or \
                t - self._last_buttons_pub >= 1.0 / self.params['buttons_rate_hz']:
            joy = Joy()
            self._header(joy.header, now)
            joy.buttons = [int((s.buttons >> i) & 1) for i in range(BUTTON_COUNT)]
            self.buttons_pub.publish(joy)
            counts['buttons'] += 1
            self._last_buttons, self._last_buttons_pub = s.buttons, t

    @_never_raises('servo monitor')
    def _monitor(self) -> None:
        self._log(self.watch.poll(self.runner))

    def counters(self) -> dict:
        """Message counts so far: published poses/wrenches/buttons, received and dropped inputs."""
        c, proxy, feedback = self._counts, self.proxy_gate, self.feedback_gate
        return {'poses_published': c['poses'], 'wrenches_published': c['wrenches'],
                'buttons_published': c['buttons'], 'proxy_received': proxy.accepted,
                'proxy_dropped': sum(proxy.dropped.values()), 'proxy_free_space': c['free_space'],
                'feedback_received': feedback.accepted,
                'feedback_dropped': sum(feedback.dropped.values())}

    def diagnostics_status(self):
        """The servo-loop DiagnosticStatus (also used by tests)."""
        intervals, work, self._diag_ring_count = self.runner.recent_ticks(
            since=self._diag_ring_count)
        health = servo_health(self.runner.latest(), intervals, work, config=self.servo_config,
                              device_info=self.device_info, fault_text=self.watch.fault_text,
                              had_input=self.watch.had_input)
        values = {**health.values, **self.counters(), 'servo_mode': self.servo_mode.value}
        st = DiagnosticStatus()
        st.level = (st.OK, st.WARN, st.ERROR)[health.level]
        st.name, st.message = f'{self.get_name()}: servo loop', health.message
        st.hardware_id = str(self.device_info.get('model', ''))
        st.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
        return st

    @_never_raises('publishing diagnostics')
    def _publish_diagnostics(self) -> None:
        arr = DiagnosticArray()
        conv.ns_to_stamp(self.get_clock().now().nanoseconds, arr.header.stamp)
        arr.status = [self.diagnostics_status()]
        self.diag_pub.publish(arr)

    # --- shutdown ---
    def _stop_servo(self, *, write_summary: bool = True) -> Optional[dict]:
        runner, self.runner = self.runner, None
        if runner is None:
            return self.summary
        servo = runner.stop()
        runner.close()
        if not write_summary:
            return None
        self.summary = run_summary(
            servo, self.counters(), wall_s=time.monotonic() - self._t_start,
            fault_text=self.watch.fault_text, node=self.get_name(), device=self.spec.kind.value,
            model=self.device_info.get('model'), servo_mode=self.servo_mode.value,
            device_info=self.device_info)
        self.get_logger().info('summary: ' + json.dumps(self.summary, default=str))
        error = self.params['summary_path'] and save_summary(self.params['summary_path'],
                                                             self.summary)
        if error:
            self.get_logger().error(f'summary_path: {error}')
        return self.summary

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
        status = EXIT_DEVICE_FAULT           # logged by the node: why the device did not open
    except rt.PARAMETER_ERRORS as exc:
        status = report_bad_parameters(NODE_NAME, exc)
    finally:
        if node is not None:
            node.destroy_node()
        rt.try_shutdown()
    return status


if __name__ == '__main__':
    sys.exit(main())
