"""The simulator node: parameters, subscriptions, timers and publishing around a Scene.

Callbacks check (InputGate) and store the latest ``haptic/pose`` and, in force mode,
``haptic/wrench``; ``haptic/coupling`` sets the stiffness the bridge renders, which the
proxy is solved with unless ``tool.solve_coupling_n_per_m`` > 0 sets the simulator's own. A timer
at ``rate_hz`` hands them to :meth:`deformable_sim.scene.Scene.step` and publishes
the reply on ``haptic/proxy`` and ``haptic/feedback``, stamped with the pose they
answer. Mesh topics cost nothing while nobody subscribes; ``mesh/topology`` is
latched. ``~/refine`` keeps within ``refine.max_nodes`` and ``refine.min_interval_s``.
A second publisher on ``haptic/pose`` (bridge) or the replies (simulator) is warned
about. Topics: :mod:`.contract`; parameters: :mod:`.simulator_parameters`.

Several tools (``tools.names``): each :class:`ToolEndpoints` has its own topic set
(``<name>/haptic/*``), input gates, latest inputs and announced coupling; one step
takes every tool's input (:meth:`deformable_sim.scene.Scene.step_tools`) and each
reply goes out on the topics of the tool it answers, stamped with that tool's pose.
A tool whose pose is stale (``input.timeout_s``) is released alone. The markers and
``/tf`` show the first tool.

Run: ``ros2 run deformable_haptics simulator --ros-args --params-file
config/simulator.yaml`` (or the same executable from the venv without ROS).
"""
from __future__ import annotations

import functools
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

from deformable_haptics_common.validation import check_real
from deformable_haptics_ros import contract
from deformable_haptics_ros import conversions as conv
from deformable_haptics_ros.contact_conversions import contact_model_to_ros
from deformable_haptics_ros.input_gate import InputGate, clip
from deformable_haptics_ros.node_parameters import (check_value, declare_parameters,
                                                    report_bad_parameters,
                                                    report_security_refusal, start_runtime)
from deformable_haptics_ros.simulator_parameters import (LIVE_PARAMETERS, PARAMETERS,
                                                         ToolSpec, configure_scene,
                                                         declare_ignored, peer_topics,
                                                         peer_warnings, scene_from,
                                                         step_time_from, tools_from)
from deformable_haptics_ros.tf_frames import NodeFrames
from deformable_sim import _numba_cache
from deformable_sim.mesh import MeshError
from deformable_sim.scene import Interaction
from deformable_sim.step_clock import PosePredictor, StepClock
from deformable_sim.warmup import compile_kernels

__all__ = ['SimulatorNode', 'ToolEndpoints', 'main', 'PARAMETERS', 'LIVE_PARAMETERS']

TIMERS = {'step_timer': ('rate_hz', '_step'), 'mesh_timer': ('mesh_rate_hz', '_publish_mesh'),
          'diagnostics_timer': ('diagnostics_rate_hz', '_publish_diagnostics')}
"""Each timer, the rate parameter that sets its period and the method it calls."""


class ToolEndpoints:
    """One tool's side of the node: its topics, input gates, latest inputs and coupling.

    Attributes:
        spec: the tool's name, device frame and offset (:class:`ToolSpec`).
        index: its index in the scene's tools.
        pose_gate, wrench_gate: the :class:`InputGate` of its ``haptic/pose`` and
            ``haptic/wrench``.
        pose, wrench: the latest valid inputs, (receive ns, device-frame position [m] or
            force [N], stamp), or None.
        coupling_announced: the k its bridge announced [N/m]; None: the contract default.
        coupling_dropped: announcements refused.
        lead: its :class:`PosePredictor` (``tool.lead_s``): the point each step answers.
        pub_proxy, pub_feedback, pub_contact: its reply publishers (``pub_contact`` None
            without the ContactModel type).
    """

    def __init__(self, node, spec: ToolSpec, index: int, p: dict):
        self.spec, self.index = spec, index
        gate = dict(frame_id=spec.device_frame, max_age_s=p['input.max_age_s'],
                    max_rate_hz=p['input.max_rate_hz'])
        self.pose_gate = InputGate(spec.topic(contract.TOPIC_POSE), **gate)
        self.wrench_gate = InputGate(spec.topic(contract.TOPIC_WRENCH), **gate)
        self.pose = self.wrench = None
        self.coupling_announced, self.coupling_dropped = None, 0
        self.lead = PosePredictor(p['tool.lead_s'])
        pub = node.create_publisher
        self.pub_feedback = pub(WrenchStamped, spec.topic(contract.TOPIC_FEEDBACK),
                                rt.QOS_SENSOR_DATA)
        self.pub_proxy = pub(PoseStamped, spec.topic(contract.TOPIC_PROXY), rt.QOS_SENSOR_DATA)
        self.proxy_msg, self.feedback_msg = PoseStamped(), WrenchStamped()   # refilled
        self.pub_contact, self.contact_sequence = None, 0   # haptic/contact: the local model
        if ContactModelMsg is not None:
            self.pub_contact = pub(ContactModelMsg, spec.topic(contract.TOPIC_CONTACT),
                                   rt.QOS_SENSOR_DATA)
            self.contact_msg = ContactModelMsg()

    def counts(self) -> dict:
        """What its gates took and dropped, and the refused coupling announcements."""
        return {'pose_received': self.pose_gate.accepted,
                'pose_dropped': dict(self.pose_gate.dropped),
                'wrench_received': self.wrench_gate.accepted,
                'wrench_dropped': dict(self.wrench_gate.dropped),
                'coupling_dropped': self.coupling_dropped,
                'lead_limited': self.lead.limited}


def _sum_counts(counts: list) -> dict:
    """Per-tool :meth:`ToolEndpoints.counts` added up (drop reasons key by key)."""
    total = dict(counts[0])
    for more in counts[1:]:
        for key, value in more.items():
            if isinstance(value, dict):
                total[key] = {r: total[key].get(r, 0) + value.get(r, 0)
                              for r in {**total[key], **value}}
            else:
                total[key] += value
    return total


class SimulatorNode(rt.Node):
    """ROS 2 node stepping one deformable body for one or several tools (module docstring)."""

    def __init__(self, **kwargs):
        super().__init__('simulator', **kwargs)
        self._params = p = declare_parameters(self, PARAMETERS)
        declare_ignored(self)
        self.scene = scene_from(p)
        self.dt, self.device_frame = 1.0 / p['rate_hz'], p['device_frame']
        self.step_clock = StepClock(self.dt, step_time_from(p))
        self.scene_frame = p['scene_frame']
        self.started, self.peers = time.time(), {}
        self.tools = [ToolEndpoints(self, spec, i, p) for i, spec in enumerate(tools_from(p))]
        """One :class:`ToolEndpoints` per tool, in the scene's tool order."""
        if ContactModelMsg is None:
            self.get_logger().warning(f'{contract.TOPIC_CONTACT} not published: source the '
                                      'colcon-built deformable_haptics_interfaces')
        pub = self.create_publisher
        self._marker = Marker()        # refilled each publish: its Point objects are reused
        self.pub_marker = pub(Marker, 'mesh/marker', rt.QOS_DEFAULT)
        self.pub_points = pub(PointCloud2, 'mesh/points', rt.QOS_SENSOR_DATA)
        self.pub_topology = pub(Mesh, 'mesh/topology', rt.QOS_LATCHED)
        self.pub_diag = pub(DiagnosticArray, '/diagnostics', rt.QOS_DEFAULT)
        self.frames = NodeFrames(self, p)     # /tf_static, /tf, mesh/tool_markers (tf_frames.py)
        sub = self.create_subscription
        for tool in self.tools:
            topic = tool.spec.topic
            sub(PoseStamped, topic(contract.TOPIC_POSE),
                functools.partial(self._on_pose, tool=tool), rt.QOS_SENSOR_STREAM)
            if self.scene.interaction is Interaction.FORCE:   # contact mode reads no wrench
                sub(WrenchStamped, topic(contract.TOPIC_WRENCH),
                    functools.partial(self._on_wrench, tool=tool), rt.QOS_SENSOR_DATA)
            sub(Float64, topic(contract.TOPIC_COUPLING),
                functools.partial(self._on_coupling, tool=tool), rt.QOS_LATCHED)
        sub(Float64, contract.TOPIC_REFINE, self._on_refine, rt.QOS_DEFAULT)   # the last one
        self._publish_topology()
        self._retime(TIMERS)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        tools = '' if len(self.tools) == 1 and not self.tools[0].spec.name else (
            ', tools: ' + ', '.join(f'{t.spec.name or "(unnamed)"} on '
                                    f'{t.spec.topic("haptic/*")} in {t.spec.device_frame}'
                                    for t in self.tools))
        self.get_logger().info(f'{self.scene}, at {p["rate_hz"]:g} Hz{tools}')
        if p['tool.solve_coupling_n_per_m'] > 0.0:
            self.get_logger().info(
                f'tool.solve_coupling_n_per_m: the proxy is solved with k_c = '
                f'{p["tool.solve_coupling_n_per_m"]:g} N/m, sent on {contract.TOPIC_CONTACT}; '
                f'{contract.TOPIC_COUPLING} is not solved with. A bridge renders it with '
                'coupling.local_model on (its default); with it off it renders k / k_c of '
                'the reply force')

    # --- the first tool's endpoints under their one-tool names ----------------------------
    pose_gate = property(lambda self: self.tools[0].pose_gate)
    wrench_gate = property(lambda self: self.tools[0].wrench_gate)
    pub_proxy = property(lambda self: self.tools[0].pub_proxy)
    pub_feedback = property(lambda self: self.tools[0].pub_feedback)
    pub_contact = property(lambda self: self.tools[0].pub_contact)
    coupling_announced = property(lambda self: self.tools[0].coupling_announced)
    _pose = property(lambda self: self.tools[0].pose,
                     lambda self, value: setattr(self.tools[0], 'pose', value))
    _wrench = property(lambda self: self.tools[0].wrench,
                       lambda self, value: setattr(self.tools[0], 'wrench', value))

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
        for tool in self.tools:
            for gate in (tool.pose_gate, tool.wrench_gate):
                gate.configure(max_age_s=p['input.max_age_s'],
                               max_rate_hz=p['input.max_rate_hz'])
        self.dt, self.scene_frame = 1.0 / p['rate_hz'], p['scene_frame']
        self.step_clock.dt_s = self.dt
        for tool in self.tools:
            tool.lead.lead_s = p['tool.lead_s']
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

    def _on_pose(self, msg, tool: ToolEndpoints = None) -> None:
        tool = self.tools[0] if tool is None else tool
        try:
            now = self._now_ns()
            reason = tool.pose_gate.check_pose(
                msg, now, workspace_radius_m=self._params['input.workspace_radius_m'])
            if self._admit(tool.pose_gate, reason, now):
                tool.pose = (now, conv.point_from_ros(msg.pose.position), msg.header.stamp)
        except Exception as exc:  # noqa: BLE001 - a callback must never take the node down
            self._admit(tool.pose_gate, f'unreadable message ({clip(exc)})')

    def _on_wrench(self, msg, tool: ToolEndpoints = None) -> None:
        tool = self.tools[0] if tool is None else tool
        try:
            now = self._now_ns()
            reason = tool.wrench_gate.check_wrench(
                msg, now, max_force_n=self._params['input.max_force_n'])
            if self._admit(tool.wrench_gate, reason, now):
                tool.wrench = (now, conv.wrench_from_ros(msg)[0], msg.header.stamp)
        except Exception as exc:  # noqa: BLE001
            self._admit(tool.wrench_gate, f'unreadable message ({clip(exc)})')

    def _on_coupling(self, msg, tool: ToolEndpoints = None) -> None:
        tool = self.tools[0] if tool is None else tool
        try:   # refuses non-finite, <= 0
            if self._params['tool.solve_coupling_n_per_m'] > 0.0:   # the simulator's own k_c
                tool.coupling_announced = check_real(contract.TOPIC_COUPLING, float(msg.data),
                                                     lo=0.0, lo_open=True)
                return
            self.scene.set_coupling_stiffness(float(msg.data), tool=tool.index)
            tool.coupling_announced = self.scene.tools[tool.index].contact.k_coupling
        except Exception as exc:  # noqa: BLE001
            tool.coupling_dropped += 1
            self.get_logger().warning(
                f'{tool.spec.topic(contract.TOPIC_COUPLING)}: dropped: {clip(exc)}',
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
        held = [self.frames.hold(self._fresh(t.pose, now), self._fresh(t.wrench, now), t.index)
                for t in self.tools]
        first = held[0][0]
        h = self.step_clock.advance_ns(None if first is None else conv.stamp_to_ns(first[2]))
        points = [None if pose is None else t.lead.predict_ns(pose[1], conv.stamp_to_ns(pose[2]))
                  for t, (pose, _) in zip(self.tools, held)]
        replies = self.scene.step_tools(
            [(point, None if wrench is None else wrench[1])
             for point, (_, wrench) in zip(points, held)], h)
        problems = list(dict.fromkeys(r.problem for r in replies if r.problem))
        if problems:
            self.get_logger().error('; '.join(problems), throttle_duration_sec=1.0)
        contact = self.scene.interaction is Interaction.CONTACT
        for tool, (pose, wrench), reply in zip(self.tools, held, replies):
            self.frames.on_step(pose, reply, tool.index)       # /tf and markers, per tool
            if reply.answered:
                self._publish_reply(tool, pose if contact else wrench, reply)

    def _publish_reply(self, tool: ToolEndpoints, answered, reply) -> None:
        """Proxy, feedback and contact model on ``tool``'s topics, stamped with the input
        ``answered`` (receive ns, point or force, stamp) they answer. In free space the
        proxy is the pose sent, also when the step answered a point ahead of it
        (``tool.lead_s``): a bridge reads a proxy on its pose as no contact.
        """
        frame, stamp = tool.spec.device_frame, answered[2]
        free = self.scene.interaction is Interaction.CONTACT and not reply.in_contact
        proxy = answered[1] if free else reply.proxy_device
        msg = tool.proxy_msg           # refilled, not rebuilt: publish() serializes at once
        msg.header.stamp, msg.header.frame_id = stamp, frame
        tool.pub_proxy.publish(conv.pose_to_ros(msg, proxy))
        fb = tool.feedback_msg
        fb.header.stamp, fb.header.frame_id = stamp, frame
        tool.pub_feedback.publish(conv.wrench_to_ros(fb, reply.force_device))
        if tool.pub_contact is not None and reply.contact is not None:
            tool.contact_sequence += 1
            tool.pub_contact.publish(contact_model_to_ros(
                tool.contact_msg, reply.contact, stamp=stamp, frame_id=frame,
                sequence=tool.contact_sequence))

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
        counts = [t.counts() for t in self.tools]
        if 'tools' in s:           # several tools: each one's counts beside the sums
            for tool, count in zip(self.tools, counts):
                s['tools'][tool.spec.name].update(count, device_frame=tool.spec.device_frame)
        return {'node': 'simulator', **s, **self.step_clock.summary(),
                'lead_s': self.tools[0].lead.lead_s, 'step_rate_hz': s['steps'] / elapsed,
                **_sum_counts(counts), 'publishers': dict(self.peers),
                'reader_dropped': rt.drop_counts(self), 'elapsed_s': elapsed}

    def check_peers(self) -> list:
        """Count publishers on :data:`PEER_TOPICS`; warn (throttled); return the warnings."""
        self.peers = {t: self.count_publishers(t)
                      for t in peer_topics(t.spec.name for t in self.tools)}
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
                                    'recent_step_rate_hz', 'publishers', 'reader_dropped',
                                    'step_time', 'steps_clamped', 'step_clock_resyncs',
                                    'lead_s', 'lead_limited')}
        # From the objects the step uses, so a parameter set shows once applied.
        values.update(self.frames.describe())
        values.update(self.scene.describe(), rate_hz=1.0 / self.dt, coupling_source=(
            'tool.solve_coupling_n_per_m' if self._params['tool.solve_coupling_n_per_m'] > 0.0
            else contract.TOPIC_COUPLING if self.coupling_announced is not None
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
