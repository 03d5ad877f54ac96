"""The simulator node: parameters, subscriptions, timers and publishing around a Scene.

Callbacks check (InputGate) and store the latest ``haptic/pose`` and, in force mode,
``haptic/wrench``; ``haptic/coupling`` sets the stiffness the bridge renders. A timer
at ``rate_hz`` hands them to :meth:`deformable_sim.scene.Scene.step` and publishes
the reply on ``haptic/proxy`` and ``haptic/feedback``, stamped with the pose they
answer. Mesh topics cost nothing while nobody subscribes; ``mesh/topology`` is
latched. ``~/refine`` keeps within ``refine.max_nodes`` and ``refine.min_interval_s``.
A second publisher on ``haptic/pose`` (bridge) or the replies (simulator) is warned
about. Topics: :mod:`.contract`; parameters: :mod:`.simulator_parameters`.

Run: ``ros2 run deformable_haptics simulator --ros-args --params-file
config/simulator.yaml`` (or the same executable from the venv without ROS).
"""
from __future__ import annotations

import json
import sys
import time

import numpy as np

import ros_runtime as rt
from ros_runtime.msgs import ContactModel as ContactModelMsg
from ros_runtime.msgs import (ColorRGBA, DiagnosticArray, DiagnosticStatus, Float64, KeyValue,
                              Marker,
                              Mesh, MeshTriangle, Point, PointCloud2, PointField, PoseStamped,
                              WrenchStamped)

from deformable_haptics_ros import contract
from deformable_haptics_ros import conversions as conv
from deformable_haptics_ros.contact_conversions import contact_model_to_ros
from deformable_haptics_ros.input_gate import InputGate, clip
from deformable_haptics_ros.node_parameters import (check_value, declare_parameters,
                                                    report_bad_parameters,
                                                    report_security_refusal, start_runtime)
from deformable_haptics_ros.simulator_parameters import (LIVE_PARAMETERS, PARAMETERS,
                                                         PEER_TOPICS, configure_scene,
                                                         declare_ignored, peer_warnings,
                                                         scene_from)
from deformable_haptics_ros.tf_frames import NodeFrames
from deformable_sim import _numba_cache
from deformable_sim.mesh import MeshError
from deformable_sim.scene import Interaction
from deformable_sim.warmup import compile_kernels

__all__ = ['SimulatorNode', 'main', 'PARAMETERS', 'LIVE_PARAMETERS']

TIMERS = {'step_timer': ('rate_hz', '_step'), 'mesh_timer': ('mesh_rate_hz', '_publish_mesh'),
          'diagnostics_timer': ('diagnostics_rate_hz', '_publish_diagnostics')}
"""Each timer, the rate parameter that sets its period and the method it calls."""


class SimulatorNode(rt.Node):
    """ROS 2 node stepping one deformable body (see module docstring)."""

    def __init__(self, **kwargs):
        super().__init__('simulator', **kwargs)
        self._params = p = declare_parameters(self, PARAMETERS)
        declare_ignored(self)
        self.scene = scene_from(p)
        self.dt, self.device_frame = 1.0 / p['rate_hz'], p['device_frame']
        self.scene_frame = p['scene_frame']
        gate = dict(frame_id=self.device_frame, max_age_s=p['input.max_age_s'],
                    max_rate_hz=p['input.max_rate_hz'])
        self.pose_gate = InputGate(contract.TOPIC_POSE, **gate)
        self.wrench_gate = InputGate(contract.TOPIC_WRENCH, **gate)
        # The latest valid inputs: (receive ns, device-frame position [m] or force [N], stamp).
        self._pose = self._wrench = None
        self.coupling_announced = None   # the bridge's k [N/m]; None: contract default
        self.coupling_dropped, self.started, self.peers = 0, time.time(), {}
        pub = self.create_publisher
        self.pub_feedback = pub(WrenchStamped, contract.TOPIC_FEEDBACK, rt.QOS_SENSOR_DATA)
        self.pub_proxy = pub(PoseStamped, contract.TOPIC_PROXY, rt.QOS_SENSOR_DATA)
        self._proxy_msg, self._feedback_msg = PoseStamped(), WrenchStamped()
        self.pub_contact, self._contact_sequence = None, 0   # haptic/contact: the local model
        if ContactModelMsg is None:
            self.get_logger().warning(f'{contract.TOPIC_CONTACT} not published: source the '
                                      'colcon-built deformable_haptics_interfaces')
        else:
            self.pub_contact = pub(ContactModelMsg, contract.TOPIC_CONTACT, rt.QOS_SENSOR_DATA)
            self._contact_msg = ContactModelMsg()
        self._marker = Marker()        # refilled each publish: its Point objects are reused
        self.pub_marker = pub(Marker, 'mesh/marker', rt.QOS_DEFAULT)
        self.pub_points = pub(PointCloud2, 'mesh/points', rt.QOS_SENSOR_DATA)
        self.pub_topology = pub(Mesh, 'mesh/topology', rt.QOS_LATCHED)
        self.pub_diag = pub(DiagnosticArray, '/diagnostics', rt.QOS_DEFAULT)
        self.frames = NodeFrames(self, p)     # /tf_static, /tf, mesh/tool_markers (tf_frames.py)
        sub = self.create_subscription
        sub(PoseStamped, contract.TOPIC_POSE, self._on_pose, rt.QOS_SENSOR_STREAM)
        if self.scene.interaction is Interaction.FORCE:   # contact mode reads no wrench
            sub(WrenchStamped, contract.TOPIC_WRENCH, self._on_wrench, rt.QOS_SENSOR_DATA)
        sub(Float64, contract.TOPIC_COUPLING, self._on_coupling, rt.QOS_LATCHED)
        sub(Float64, contract.TOPIC_REFINE, self._on_refine, rt.QOS_DEFAULT)   # the last one
        self._publish_topology()
        self._retime(TIMERS)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.get_logger().info(f'{self.scene}, at {p["rate_hz"]:g} Hz')

    def _retime(self, names) -> None:
        for name in names:
            rate, method = TIMERS[name]
            if getattr(self, name, None) is not None:
                self.destroy_timer(getattr(self, name))
            setattr(self, name, self.create_timer(1.0 / self._params[rate],
                                                  getattr(self, method)))

    # --- parameters set at run time -------------------------------------------------------
    def _on_set_parameters(self, parameters) -> 'rt.SetParametersResult':
        """A batch of live parameters, all or nothing (configure_scene checks first)."""
        changes = {q.name: q.value for q in parameters if q.name in PARAMETERS}
        p = dict(self._params)
        try:
            for name, value in changes.items():
                p[name] = check_value(name, PARAMETERS[name], value)
            configure_scene(self.scene, p, set(changes))   # all or nothing
        except (TypeError, ValueError) as exc:
            return rt.SetParametersResult(successful=False, reason=str(exc))
        # The scene took it: what follows cannot fail. input.timeout_s, input.workspace_*,
        # input.max_force_n, refine.radius_m and summary_path are read where used.
        self._params = p
        self.frames.on_parameters(p, set(changes))
        for gate in (self.pose_gate, self.wrench_gate):
            gate.configure(max_age_s=p['input.max_age_s'], max_rate_hz=p['input.max_rate_hz'])
        self.dt, self.scene_frame = 1.0 / p['rate_hz'], p['scene_frame']
        self._retime(t for t, (rate, _) in TIMERS.items() if rate in changes)
        if changes:
            self.get_logger().info('parameters set: ' +
                                   ', '.join(f'{n}={v!r}' for n, v in changes.items()))
        return rt.SetParametersResult(successful=True)

    # --- input callbacks: check, store the latest, never raise ------------------------------
    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def _admit(self, gate: InputGate, reason, now_ns: int = 0) -> bool:
        return gate.admit(reason, now_ns, self.get_logger())

    def _on_pose(self, msg) -> None:
        try:
            now = self._now_ns()
            reason = self.pose_gate.check_pose(
                msg, now, workspace_radius_m=self._params['input.workspace_radius_m'])
            if self._admit(self.pose_gate, reason, now):
                self._pose = (now, conv.point_from_ros(msg.pose.position), msg.header.stamp)
        except Exception as exc:  # noqa: BLE001 - a callback must never take the node down
            self._admit(self.pose_gate, f'unreadable message ({clip(exc)})')

    def _on_wrench(self, msg) -> None:
        try:
            now = self._now_ns()
            reason = self.wrench_gate.check_wrench(
                msg, now, max_force_n=self._params['input.max_force_n'])
            if self._admit(self.wrench_gate, reason, now):
                self._wrench = (now, conv.wrench_from_ros(msg)[0], msg.header.stamp)
        except Exception as exc:  # noqa: BLE001
            self._admit(self.wrench_gate, f'unreadable message ({clip(exc)})')

    def _on_coupling(self, msg) -> None:
        try:
            self.scene.set_coupling_stiffness(float(msg.data))   # refuses non-finite, <= 0
            self.coupling_announced = self.scene.coupling_stiffness_n_per_m
        except Exception as exc:  # noqa: BLE001
            self.coupling_dropped += 1
            self.get_logger().warning(f'{contract.TOPIC_COUPLING}: dropped: {clip(exc)}',
                                      throttle_duration_sec=2.0)

    def _on_refine(self, msg) -> None:
        try:
            radius = float(msg.data) if msg.data > 0 else self._params['refine.radius_m']
            self.refine_at_tool(radius)
        except Exception as exc:  # noqa: BLE001
            self.get_logger().error(f'~/refine: refinement failed: {clip(exc)}',
                                    throttle_duration_sec=1.0)

    # --- the step ----------------------------------------------------------------------
    def _fresh(self, item, now_ns):
        ok = item is not None and now_ns - item[0] <= self._params['input.timeout_s'] * 1e9
        return item if ok else None

    def _step(self) -> None:
        now = self._now_ns()
        pose, wrench = self.frames.hold(self._fresh(self._pose, now),
                                        self._fresh(self._wrench, now))
        reply = self.scene.step(None if pose is None else pose[1],
                                None if wrench is None else wrench[1], self.dt)
        self.frames.on_step(pose, reply)
        if reply.problem:
            self.get_logger().error(reply.problem, throttle_duration_sec=1.0)
        if not reply.answered:
            return
        stamp = (pose if self.scene.interaction is Interaction.CONTACT else wrench)[2]
        msg = self._proxy_msg          # refilled, not rebuilt: publish() serializes at once
        msg.header.stamp, msg.header.frame_id = stamp, self.device_frame
        self.pub_proxy.publish(conv.pose_to_ros(msg, reply.proxy_device))
        fb = self._feedback_msg
        fb.header.stamp, fb.header.frame_id = stamp, self.device_frame
        self.pub_feedback.publish(conv.wrench_to_ros(fb, reply.force_device))
        if self.pub_contact is not None and reply.contact is not None:
            self._contact_sequence += 1
            self.pub_contact.publish(contact_model_to_ros(
                self._contact_msg, reply.contact, stamp=stamp, frame_id=self.device_frame,
                sequence=self._contact_sequence))

    def refine_at_tool(self, radius_m: float) -> int:
        """Refine around the proxy (the apex without a tool) within ``refine.*``; nodes added."""
        done = self.scene.refine(radius_m)
        if done.added:
            self.get_logger().info(str(done))
            self._publish_topology()
        else:              # refused (counted) or nothing there: throttled
            self.get_logger().warning(f'~/refine: {done}', throttle_duration_sec=2.0)
        return done.added

    # --- mesh state and diagnostics ----------------------------------------------------
    def _header(self, msg, frame):
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = frame
        return msg

    def _publish_topology(self) -> None:
        model = self.scene.model
        self.pub_topology.publish(conv.mesh_to_ros(Mesh(), model.particle_rest_q,
                                                   model.tri_indices, Point, MeshTriangle))

    def _publish_mesh(self) -> None:
        # The volume is monitored at this rate, not every step: O(F) work the step skips.
        self.scene.sample_volume()
        sim = self.scene.sim
        q = sim.state.particle_q
        if not np.all(np.isfinite(q)):
            return
        if self.pub_points.get_subscription_count() > 0:
            self.pub_points.publish(conv.cloud_to_ros(
                self._header(PointCloud2(), self.scene_frame), q, PointField))
        if self.pub_marker.get_subscription_count() > 0:
            self.pub_marker.publish(conv.marker_to_ros(   # coloured by displacement
                self._header(self._marker, self.scene_frame), q, sim.model.tri_indices, Point,
                rest_positions=sim.model.particle_rest_q, color_cls=ColorRGBA,
                full_scale_m=self._params['markers.displacement_full_scale_m']))

    def summary(self) -> dict:
        """Counters and step-time statistics (of the latest steps)."""
        s, elapsed = self.scene.summary(), max(time.time() - self.started, 1e-9)
        pose, wrench = self.pose_gate, self.wrench_gate
        return {'node': 'simulator', **s, 'step_rate_hz': s['steps'] / elapsed,
                'pose_received': pose.accepted, 'pose_dropped': dict(pose.dropped),
                'wrench_received': wrench.accepted, 'wrench_dropped': dict(wrench.dropped),
                'coupling_dropped': self.coupling_dropped, 'publishers': dict(self.peers),
                'reader_dropped': rt.drop_counts(self), 'elapsed_s': elapsed}

    def check_peers(self) -> list:
        """Count publishers on :data:`PEER_TOPICS`; warn (throttled); return the warnings."""
        self.peers = {t: self.count_publishers(t) for t in PEER_TOPICS}
        warnings = peer_warnings(self.peers) + self.scene.take_notices()
        if warnings:       # one call site: rclpy throttles per site
            self.get_logger().warning('; '.join(warnings), throttle_duration_sec=5.0)
        return warnings

    def diagnostics_status(self):
        """The simulation DiagnosticStatus: health, and the values the step now uses."""
        warnings, s, status = self.check_peers(), self.summary(), DiagnosticStatus()
        status.name, status.hardware_id = f'{self.get_name()}: simulation', s['mesh']
        status.level, status.message = (
            (DiagnosticStatus.ERROR, 'diverged and was reset') if s['diverged_resets'] else
            (DiagnosticStatus.WARN, '; '.join(warnings)) if warnings else
            (DiagnosticStatus.WARN, 'slower than real time')
            if s['step_time_ms_p99'] > 1e3 * self.dt else (DiagnosticStatus.OK, 'running'))
        values = {k: s[k] for k in ('step_time_ms_median', 'step_time_ms_p99', 'pose_received',
                                    'pose_dropped', 'wrench_dropped', 'contact_replies',
                                    'recent_step_rate_hz', 'publishers', 'reader_dropped')}
        # From the objects the step uses, so a parameter set shows once applied.
        values.update(self.frames.describe())
        values.update(self.scene.describe(), rate_hz=1.0 / self.dt, coupling_source=(
            contract.TOPIC_COUPLING if self.coupling_announced is not None
            else 'default (nothing announced yet)'))
        return conv.diagnostic_values_to_ros(status, values, KeyValue)

    def _publish_diagnostics(self) -> None:
        arr = self._header(DiagnosticArray(), '')
        arr.status = [self.diagnostics_status()]
        self.pub_diag.publish(arr)


def main(args=None) -> int:
    """Entry point: ``simulator [--ros-args ...]``; exit 2: bad parameters or mesh, 3: security."""
    if (status := start_runtime('simulator', args)) is not None:
        return status
    node = None
    try:
        try:
            node = SimulatorNode()
        except (MeshError, *rt.PARAMETER_ERRORS) as exc:
            return report_bad_parameters('simulator', exc)
        except rt.SecurityError as exc:
            return report_security_refusal('simulator', exc)
        # Every kernel compiles before the first pose, not inside the first contact step.
        node.get_logger().info(f'compiling kernels (numba cache {_numba_cache.CACHE_DIR})')
        report = compile_kernels()
        node.get_logger().info(f'ready: kernels compiled in {report.seconds:.1f} s')
        rt.spin(node)
    except KeyboardInterrupt:
        pass
    finally:
        if node is not None:
            if node._params['summary_path']:
                with open(node._params['summary_path'], 'w') as fh:
                    json.dump(node.summary(), fh, indent=1)
            node.destroy_node()
        rt.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
