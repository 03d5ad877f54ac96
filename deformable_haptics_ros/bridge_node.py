"""The haptic bridge node: a thin ROS wrapper around the servo loop (:mod:`haptic_bridge`).

Publishes ``haptic/pose``, ``haptic/wrench``, ``haptic/buttons`` (sensor-data QoS),
``haptic/coupling`` (latched: the stiffness rendered) and ``/diagnostics``; gates
``haptic/proxy`` and ``haptic/feedback`` (InputGate), renders only replies to its own
poses (:mod:`haptic_bridge.replies`) and hands them to the servo loop, in its own process
by default (``servo.mode``), which bounds what any proxy stream can inject
(:mod:`haptic_bridge.passivity`). Parameters: :mod:`deformable_haptics_ros.bridge_parameters`.

Run: ``ros2 run deformable_haptics haptic_bridge --ros-args --params-file
config/haptic_bridge.yaml`` or ``python -m deformable_haptics_ros.bridge_node``.
"""
from __future__ import annotations

import sys
import time
from typing import Optional

import ros_runtime as rt
from ros_runtime.msgs import (ContactModel, DiagnosticArray, DiagnosticStatus, Float64, Joy,
                              KeyValue, PoseStamped, WrenchStamped)

from deformable_haptics_ros import contract, conversions as conv
from deformable_haptics_ros.contact_conversions import contact_slots_from_ros
from deformable_haptics_ros.bridge_parameters import PARAMETERS, bridge_settings, servo_update
from deformable_haptics_ros.input_gate import InputGate, never_raises
from deformable_haptics_ros.node_parameters import (
    EXIT_DEVICE_FAULT, declare_parameters, report_bad_parameters, report_security_refusal,
    start_runtime)
from haptic_bridge import DeviceFault, make_runner
from haptic_bridge.device import ButtonReport
from haptic_bridge.frames import quaternion_from_rotation
from haptic_bridge.replies import (NOT_OUR_POSE, OVERTAKEN, ReplyKind, ReplyMatcher, ReplySources,
                                   input_counters)
from haptic_bridge.servo_health import (ServoWatch, log_lines, run_summary, servo_health,
                                        start_report, summary_lines)

__all__ = ['HapticBridgeNode', 'main']

NODE_NAME = 'haptic_bridge'


class HapticBridgeNode(rt.Node):
    """The bridge node; DeviceFault if the device will not open, ValueError on bad parameters."""

    def __init__(self, **node_kwargs):
        super().__init__(NODE_NAME, **node_kwargs)
        self.runner, self.summary, self.device_info = None, None, {}
        try:
            self.params = declare_parameters(self, PARAMETERS)
            self.spec, self.servo_config, self.servo_mode, self.device_frame = \
                bridge_settings(self.params)
            self.runner = make_runner(self.servo_mode, self.spec, self.servo_config)
            self.device_info = self.runner.start()
        except DeviceFault as exc:
            self.get_logger().error(f'haptic device did not open: {exc}')
            self._abort()
            raise
        except BaseException:
            self._abort()
            raise
        log_lines(self.get_logger(), start_report(
            self.device_info, kind=self.spec.kind.value, mode=self.servo_mode.value,
            realtime_requested=bool(self.servo_config.realtime_priority)))
        self._setup_ros()
        self.add_on_set_parameters_callback(self._on_set_parameters)

    def _abort(self) -> None:
        # Called while an exception propagates: clean up without hiding it.
        try:
            self._stop_servo(write_summary=False)
        except Exception as exc:  # noqa: BLE001 - the start failure is what the user needs
            self.get_logger().warning(f'servo clean-up after a failed start: {exc!r}')
        super().destroy_node()

    def _setup_ros(self) -> None:
        self._t_start = time.monotonic()
        self._counts = dict.fromkeys(('poses', 'wrenches', 'buttons', 'free_space'), 0)
        self._last_tick, self._diag_ring_count, self.buttons = -1, 0, ButtonReport()
        self.watch, self.reply_sources = ServoWatch(), ReplySources(contract.TOPIC_PROXY)
        self.replies = ReplyMatcher(   # the poses sent, by stamp: whose replies to render
            tolerance_m=self.params['coupling.free_space_tolerance_m'])
        gate = dict(frame_id=self.device_frame, max_age_s=self.params['input.max_age_s'],
                    max_rate_hz=self.params['input.max_rate_hz'])
        self.proxy_gate = InputGate(contract.TOPIC_PROXY, **gate)
        self.feedback_gate = InputGate(contract.TOPIC_FEEDBACK, **gate)
        self.contact_gate = InputGate(contract.TOPIC_CONTACT, **gate)
        qos = rt.QOS_SENSOR_DATA
        if ContactModel is not None:   # the local model the servo renders between replies
            self.create_subscription(ContactModel, contract.TOPIC_CONTACT, self._on_contact, qos)
        self.pose_pub = self.create_publisher(PoseStamped, contract.TOPIC_POSE, qos)
        self.wrench_pub = self.create_publisher(WrenchStamped, contract.TOPIC_WRENCH, qos)
        # Refilled each tick, not rebuilt: publish() serializes at once (a measured cost).
        self._pose_msg, self._wrench_msg = PoseStamped(), WrenchStamped()
        self.buttons_pub = self.create_publisher(Joy, contract.TOPIC_BUTTONS, qos)
        self.coupling_pub = self.create_publisher(Float64, contract.TOPIC_COUPLING, rt.QOS_LATCHED)
        self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', rt.QOS_DEFAULT)
        self._input_subs = (
            self.create_subscription(PoseStamped, contract.TOPIC_PROXY, self._on_proxy, qos),
            self.create_subscription(WrenchStamped, contract.TOPIC_FEEDBACK, self._on_feedback,
                                     qos))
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
        reason = ''
        try:
            config = servo_update(self.servo_config, changes)   # None: no servo setting
            gains = config and self.runner.reconfigure(config)
        except (TypeError, ValueError, AttributeError) as exc:
            return rt.SetParametersResult(successful=False, reason=str(exc))
        if config is not None:
            self.servo_config = config
            if gains.clamped:
                reason = f'coupling gains clamped: {gains.reason}'
                self.get_logger().warning(reason)
            if gains.stiffness_n_per_m != self.announced_stiffness_n_per_m:
                self._announce_coupling()
        self.params.update(changes)   # buttons, wrench, summary: read where used
        self.replies.tolerance_m = self.params['coupling.free_space_tolerance_m']
        for name, timer, callback in (('pose_rate_hz', 'pose_timer', self._publish_state), (
                'diagnostics_rate_hz', 'diagnostics_timer', self._publish_diagnostics)):
            if name in changes:
                self.destroy_timer(getattr(self, timer))
                setattr(self, timer, self.create_timer(1.0 / changes[name], callback))
        for gate in (self.proxy_gate, self.feedback_gate, self.contact_gate):
            gate.configure(max_age_s=self.params['input.max_age_s'],
                           max_rate_hz=self.params['input.max_rate_hz'])
        if changes:
            self.get_logger().info(f'parameters set: {changes!r}')
        return rt.SetParametersResult(successful=True, reason=reason)

    # --- inputs: gate, keep replies to our own poses, hand them to the loop, never raise ---
    def _admitted(self, gate: InputGate, reason, now_ns: int) -> bool:
        return gate.admit(reason, now_ns, self.get_logger())

    @never_raises('haptic/proxy callback')
    def _on_proxy(self, msg) -> None:
        now = self.get_clock().now().nanoseconds
        reason, kind = self.proxy_gate.check_pose(msg, now), None
        if reason is None:
            key = conv.stamp_to_ns(msg.header.stamp)
            position = conv.point_from_ros(msg.pose.position)
            kind = self.replies.classify(key, position)
            reason = NOT_OUR_POSE if kind is ReplyKind.NOT_OURS else (
                OVERTAKEN if self.replies.overtaken('proxy', key) else None)
        if self._admitted(self.proxy_gate, reason, now):
            self.replies.rendered('proxy', key)
            free = kind is ReplyKind.FREE_SPACE
            self.runner.set_proxy(position, free_space=free)
            self._counts['free_space'] += free

    @never_raises('haptic/contact callback')
    def _on_contact(self, msg) -> None:
        now, slots = self.get_clock().now().nanoseconds, None
        reason = self.contact_gate.check(msg.header, now)
        if reason is None and not self.replies.ours(conv.stamp_to_ns(msg.header.stamp)):
            reason = NOT_OUR_POSE
        if reason is None:
            slots, reason = contact_slots_from_ros(msg, time.monotonic())
        if self._admitted(self.contact_gate, reason or None, now):
            self.runner.set_contact_model(slots)

    @never_raises('haptic/feedback callback')
    def _on_feedback(self, msg) -> None:
        now = self.get_clock().now().nanoseconds
        reason, key = self.feedback_gate.check_wrench(msg, now), conv.stamp_to_ns(msg.header.stamp)
        if reason is None and not self.replies.ours(key):
            reason = NOT_OUR_POSE
        elif reason is None and self.replies.overtaken('feedback', key):
            reason = OVERTAKEN
        if self._admitted(self.feedback_gate, reason, now):
            self.replies.rendered('feedback', key)
            self.runner.set_feedback(conv.wrench_from_ros(msg)[0])

    # --- outputs ---
    def _header(self, header, now_ns: int):
        conv.ns_to_stamp(now_ns, header.stamp)
        header.frame_id = self.device_frame
        return header

    @never_raises('publishing the device state')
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
        self.replies.sent(now, s.position)
        if self.params['publish_wrench'] and s.user_force is not None:
            self._header(self._wrench_msg.header, now)
            self.wrench_pub.publish(conv.wrench_to_ros(self._wrench_msg, s.user_force))
            counts['wrenches'] += 1
        bits = self.buttons.due(s.buttons, time.monotonic(), self.params['buttons_rate_hz'])
        if bits is not None:
            joy = Joy(buttons=bits)
            self._header(joy.header, now)
            self.buttons_pub.publish(joy)
            counts['buttons'] += 1

    @never_raises('servo monitor')
    def _monitor(self) -> None:
        log_lines(self.get_logger(), self.watch.poll(self.runner) + self.reply_sources.poll(
            self.count_publishers(contract.TOPIC_PROXY)))

    def counters(self) -> dict:
        """Message counts so far: published poses/wrenches/buttons, received and dropped
        inputs (by the gate, 'not our pose' among them, and by the runtime's reader).
        """
        c, (proxy_sub, feedback_sub) = self._counts, self._input_subs
        drops = rt.drop_counts(self)      # one poll of every reader: {topic: {reason: n}}
        return {'poses_published': c['poses'], 'wrenches_published': c['wrenches'],
                'buttons_published': c['buttons'], 'proxy_free_space': c['free_space'],
                'proxy_publishers': self.reply_sources.count,
                **input_counters('proxy', self.proxy_gate, drops.get(proxy_sub.topic_name, {})),
                **input_counters('feedback', self.feedback_gate,
                                 drops.get(feedback_sub.topic_name, {})),
                'reader_dropped': drops}

    def diagnostics_status(self):
        """The servo-loop DiagnosticStatus (also used by tests)."""
        intervals, work, self._diag_ring_count = self.runner.recent_ticks(
            since=self._diag_ring_count)
        health = servo_health(self.runner.latest(), intervals, work, config=self.servo_config,
                              device_info=self.device_info,
                              fault_text=self.watch.fault_text or self.watch.stopped_text,
                              had_input=self.watch.had_input,
                              wire_problems=[self.reply_sources.problem])
        values = {**health.values, **self.counters(), 'servo_mode': self.servo_mode.value}
        st = DiagnosticStatus()
        st.level = (st.OK, st.WARN, st.ERROR)[health.level]
        st.name, st.message = f'{self.get_name()}: servo loop', health.message
        st.hardware_id = str(self.device_info.get('model', ''))
        st.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
        return st

    @never_raises('publishing diagnostics')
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
        log_lines(self.get_logger(), summary_lines(self.summary, self.params['summary_path']))
        return self.summary

    def destroy_node(self):
        """Stop the servo loop (zero force), log and write the summary, then destroy the node."""
        if self.runner is not None:
            self._stop_servo()
        return super().destroy_node()


def main(args=None) -> int:
    """Entry point: run the bridge until Ctrl-C / SIGTERM. Returns the exit status."""
    if (status := start_runtime(NODE_NAME, args)) is not None:
        return status                        # security requested and not available
    node, status = None, 0
    try:
        node = HapticBridgeNode()
        rt.spin(node)
    except KeyboardInterrupt:
        pass
    except rt.SecurityError as exc:
        status = report_security_refusal(NODE_NAME, exc)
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
