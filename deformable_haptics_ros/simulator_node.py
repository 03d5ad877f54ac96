"""The simulator node: a thin ROS 2 wrapper over the physics core.

Subscribes ``haptic/pose`` (PoseStamped) and ``haptic/wrench`` (WrenchStamped)
from the haptic bridge; callbacks only validate and store the latest input.
A timer steps the core at ``rate_hz``: tool contact (god-object proxy) or
force input, one integrator step, then ``haptic/proxy`` and
``haptic/feedback`` stamped with the pose they answer. Mesh-state topics
(``mesh/marker``, ``mesh/points``) cost nothing while nobody subscribes;
``mesh/topology`` is latched. ``/diagnostics`` reports step time, volume
variation, energy and integrator health once a second.

Run: ``ros2 run deformable_haptics simulator --ros-args --params-file
config/simulator.yaml`` (or the same executable from the venv without ROS).
"""
from __future__ import annotations

import dataclasses
import json
import math
import sys
import time

import numpy as np

import ros_runtime as rt
from ros_runtime.msgs import (DiagnosticArray, DiagnosticStatus, Float64, KeyValue, Marker,
                              Mesh, MeshTriangle, Point, PointCloud2, PointField, PoseStamped,
                              WrenchStamped)

from deformable_haptics_ros import conversions as conv
from deformable_haptics_ros.input_gate import InputGate
from deformable_sim import shapes
from deformable_sim.contact import ToolContact
from deformable_sim.integrators import ImplicitEuler, make_integrator
from deformable_sim.mesh import MeshError, load_mesh
from deformable_sim.model import Material, Scheme, build_model
from deformable_sim.simulation import Simulation, SimulationDiverged
from deformable_sim import _numba_cache
from deformable_sim.warmup import compile_kernels

SHAPES = ('irregular_sphere', 'irregular_ellipsoid', 'breast_phantom', 'icosphere')
MODES = ('contact', 'force')


def _fr(lo, hi):
    return {'floating_point_range': (lo, hi)}


def _ir(lo, hi):
    return {'integer_range': (lo, hi)}


# name: (default, description, range/constraints)
PARAMETERS = {
    'mesh': ('', 'mesh file (OBJ/STL/PLY/OFF); empty: the generated shape below', {}),
    'mesh_scale': (1.0, 'file units to metres', _fr(1e-6, 1e3)),
    'shape': ('irregular_sphere', f'generated shape when mesh is empty: {", ".join(SHAPES)}',
              {'additional_constraints': 'one of ' + ', '.join(SHAPES)}),
    'subdivisions': (3, 'icosphere level of the generated shape (3: 642 nodes)', _ir(1, 7)),
    'size_m': (0.05, 'generated shape radius / base radius [m]', _fr(1e-3, 10.0)),
    'scheme': ('C', 'property estimation scheme: A, B, C or C_barycentric', {}),
    'material.mass_kg': (0.2, 'total mass M [kg]', _fr(1e-6, 1e3)),
    'material.surface_modulus_pa': (500.0, 'surface modulus E_surface [N/m^2]', _fr(0.0, 1e9)),
    'material.inner_modulus_pa': (3000.0, 'inner elasticity E_inner [N/m^2]', _fr(0.0, 1e9)),
    'material.mass_damping_per_s': (6.0, 'Rayleigh alpha [1/s]', _fr(0.0, 1e4)),
    'material.stiffness_damping_s': (0.001, 'Rayleigh beta [s]', _fr(0.0, 1.0)),
    'material.gravity': (False, 'apply gravity (-9.81 m/s^2 along scene z)', {}),
    'material.bulk_modulus_pa': (0.0, 'volume preservation: bulk modulus [Pa], 0 = off (the '
                                 "paper's model); tissue is nearly incompressible",
                                 _fr(0.0, 1e9)),
    'integrator': ('implicit_euler', 'implicit_euler or semi_implicit_euler', {}),
    'newton_iterations': (1, 'Newton iterations per implicit step', _ir(1, 20)),
    'cg_tolerance': (1e-3, 'relative CG residual of the implicit solve (tighter buys no '
                     'accuracy: benchmarks work_precision)', _fr(1e-12, 0.1)),
    'rate_hz': (300.0, 'simulation steps per second (dt = 1 / rate_hz)', _fr(1.0, 5000.0)),
    'mesh_rate_hz': (20.0, 'mesh-state publishing rate when subscribed [Hz]', _fr(0.1, 1000.0)),
    'diagnostics_rate_hz': (1.0, 'diagnostics rate [Hz]', _fr(0.01, 100.0)),
    'scene_frame': ('world', 'frame of the mesh topics', {}),
    'device_frame': ('haptic_base', 'frame of haptic/pose, haptic/wrench and the replies', {}),
    'device_to_scene.translation': ([0.0, 0.0, 0.0], 'device origin in the scene [m]', {}),
    'device_to_scene.rotation_xyzw': ([0.0, 0.0, 0.0, 1.0], 'device-to-scene rotation', {}),
    'device_to_scene.scale': (1.0, 'scene metres per device metre', _fr(1e-4, 1e4)),
    'device_to_scene.force_scale': (1.0, 'device newtons per scene newton', _fr(0.0, 1e3)),
    'floating': (False, 'anchors follow the body (it may move and turn as a whole); needs '
                 'implicit_euler and no fixed base', {}),
    'interaction': ('contact', 'contact (pose drives a tool) or force (wrench at nearest node)',
                    {'additional_constraints': 'contact or force'}),
    'tool.radius_m': (0.005, 'tool sphere radius [m]', _fr(1e-5, 1.0)),
    'tool.contact_stiffness_n_per_m': (2000.0, 'contact penalty per triangle [N/m]',
                                       _fr(1e-3, 1e7)),
    'tool.coupling_stiffness_n_per_m': (300.0, 'device-proxy coupling [N/m]', _fr(1e-3, 1e6)),
    'input.max_age_s': (0.5, 'inputs older than this are dropped as stale [s]', _fr(1e-3, 60.0)),
    'input.timeout_s': (0.1, 'no fresh pose for this long: tool released [s]', _fr(1e-3, 60.0)),
    'input.workspace_radius_m': (2.0, 'device poses farther from the device origin are dropped',
                                 _fr(1e-3, 100.0)),
    'input.max_force_n': (50.0, 'wrenches above this magnitude are dropped [N]', _fr(1e-3, 1e4)),
    'input.max_rate_hz': (5000.0, 'messages beyond this rate per topic are dropped',
                          _fr(1.0, 1e6)),
    'refine.radius_m': (0.01, 'radius of a run-time refinement around the tool [m]',
                        _fr(1e-5, 10.0)),
    'summary_path': ('', 'write a JSON summary here on exit (empty: none)', {}),
}

# Parameters a set at run time applies (SimulatorNode._on_set_parameters); every other one
# builds the body, the integrator or the topic contract with the bridge once, so it is
# declared read-only: restart the node to change it. Material changes re-estimate the
# model's properties on the current mesh and keep the body's state.
LIVE_PARAMETERS = frozenset((
    'material.mass_kg', 'material.surface_modulus_pa', 'material.inner_modulus_pa',
    'material.mass_damping_per_s', 'material.stiffness_damping_s', 'material.gravity',
    'material.bulk_modulus_pa', 'newton_iterations', 'cg_tolerance', 'rate_hz', 'mesh_rate_hz',
    'diagnostics_rate_hz', 'scene_frame', 'device_to_scene.translation',
    'device_to_scene.rotation_xyzw', 'device_to_scene.scale', 'device_to_scene.force_scale',
    'tool.radius_m', 'tool.contact_stiffness_n_per_m', 'tool.coupling_stiffness_n_per_m',
    'input.max_age_s', 'input.timeout_s', 'input.workspace_radius_m', 'input.max_force_n',
    'input.max_rate_hz', 'refine.radius_m', 'summary_path'))


class SimulatorNode(rt.Node):
    """ROS 2 node stepping one deformable body (see module docstring)."""

    def __init__(self, **kwargs):
        super().__init__('simulator', **kwargs)
        for name, (default, description, extra) in PARAMETERS.items():
            self.declare_parameter(name, default, rt.ParameterDescriptor(
                description=description, read_only=name not in LIVE_PARAMETERS, **extra))
        p = {name: self.get_parameter(name).value for name in PARAMETERS}
        self._params = p
        self._check_choices(p)
        self.model, self.fixed = self._build_model(p)
        options = {}
        if p['integrator'] == 'implicit_euler':
            options = {'newton_iterations': int(p['newton_iterations']),
                       'cg_tolerance': float(p['cg_tolerance'])}
        self.sim = Simulation(self.model, make_integrator(p['integrator'], **options))
        self.anchors = None
        if p['floating']:
            if p['integrator'] != 'implicit_euler':
                raise ValueError('parameter "floating" needs integrator implicit_euler')
            from deformable_sim.anchors import FloatingAnchors
            self.anchors = FloatingAnchors(self.model)
        self.dt = 1.0 / float(p['rate_hz'])
        self.transform = conv.DeviceToScene(p['device_to_scene.translation'],
                                            p['device_to_scene.rotation_xyzw'],
                                            float(p['device_to_scene.scale']),
                                            float(p['device_to_scene.force_scale']))
        self.tool = self._make_tool(self.model, p)
        self.device_frame = p['device_frame']
        self.scene_frame = p['scene_frame']
        gate = dict(frame_id=self.device_frame, max_age_s=p['input.max_age_s'],
                    max_rate_hz=p['input.max_rate_hz'])
        self.pose_gate = InputGate('haptic/pose', **gate)
        self.wrench_gate = InputGate('haptic/wrench', **gate)
        self._warned: dict = {}
        self._pose = None            # (receive ns, position device (3,), stamp msg)
        self._wrench = None          # (receive ns, force device (3,), stamp msg)
        self._proxy_scene = None
        self.stats = {'steps': 0, 'step_time_s': [], 'feedback_published': 0,
                      'peak_feedback_n': 0.0, 'max_abs_volume_variation_pct': 0.0,
                      'diverged': 0, 'refinements': 0, 'started': time.time()}

        self.pub_feedback = self.create_publisher(WrenchStamped, 'haptic/feedback',
                                                  rt.QOS_SENSOR_DATA)
        self.pub_proxy = self.create_publisher(PoseStamped, 'haptic/proxy', rt.QOS_SENSOR_DATA)
        self._proxy_msg, self._feedback_msg = PoseStamped(), WrenchStamped()
        self.pub_marker = self.create_publisher(Marker, 'mesh/marker', rt.QOS_DEFAULT)
        self.pub_points = self.create_publisher(PointCloud2, 'mesh/points', rt.QOS_SENSOR_DATA)
        self.pub_topology = self.create_publisher(Mesh, 'mesh/topology', rt.QOS_LATCHED)
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', rt.QOS_DEFAULT)
        self.create_subscription(PoseStamped, 'haptic/pose', self._on_pose,
                                 rt.QOS_SENSOR_STREAM)
        if p['interaction'] == 'force':     # contact mode needs no wrench: no subscription
            self.create_subscription(WrenchStamped, 'haptic/wrench', self._on_wrench,
                                     rt.QOS_SENSOR_DATA)
        self.create_subscription(Float64, '~/refine', self._on_refine, rt.QOS_DEFAULT)
        self._publish_topology()
        self.step_timer = self.create_timer(self.dt, self._step)
        self.mesh_timer = self.create_timer(1.0 / p['mesh_rate_hz'], self._publish_mesh_state)
        self.diagnostics_timer = self.create_timer(1.0 / p['diagnostics_rate_hz'],
                                                   self._publish_diagnostics)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.get_logger().info(
            f'{self.model.mesh.name}: {self.model.particle_count} nodes, scheme '
            f'{self.model.scheme.value}, {p["integrator"]} at {p["rate_hz"]:g} Hz, '
            f'interaction {p["interaction"]}')

    # --- construction -----------------------------------------------------------------
    @staticmethod
    def _check_choices(p) -> None:
        if p['shape'] not in SHAPES:
            raise ValueError(f'parameter "shape" must be one of {SHAPES}, got {p["shape"]!r}')
        if p['interaction'] not in MODES:
            raise ValueError(f'parameter "interaction" must be one of {MODES}, '
                             f'got {p["interaction"]!r}')
        if p['integrator'] not in ('implicit_euler', 'semi_implicit_euler'):
            raise ValueError('parameter "integrator" must be implicit_euler or '
                             f'semi_implicit_euler, got {p["integrator"]!r}')
        try:
            Scheme.parse(p['scheme'])
        except ValueError as exc:
            raise ValueError(f'parameter "scheme": {exc}') from None
        for name, n in (('device_to_scene.translation', 3), ('device_to_scene.rotation_xyzw', 4)):
            v = p[name]
            if len(v) != n or not all(isinstance(x, (int, float)) and math.isfinite(x) for x in v):
                raise ValueError(f'parameter "{name}" must be {n} finite numbers, got {v!r}')

    @staticmethod
    def _make_tool(model, p) -> ToolContact:
        return ToolContact(model, radius_m=p['tool.radius_m'],
                           contact_stiffness_n_per_m=p['tool.contact_stiffness_n_per_m'],
                           coupling_stiffness_n_per_m=p['tool.coupling_stiffness_n_per_m'])

    @staticmethod
    def _material(p) -> Material:
        return Material(mass_kg=p['material.mass_kg'],
                        surface_modulus_pa=p['material.surface_modulus_pa'],
                        inner_modulus_pa=p['material.inner_modulus_pa'],
                        mass_damping_per_s=p['material.mass_damping_per_s'],
                        stiffness_damping_s=p['material.stiffness_damping_s'],
                        gravity_m_s2=(0.0, 0.0, -9.81 if p['material.gravity'] else 0.0),
                        bulk_modulus_pa=p['material.bulk_modulus_pa'])

    @classmethod
    def _build_model(cls, p):
        material = cls._material(p)
        fixed, centre = None, None
        if p['mesh']:
            try:
                mesh = load_mesh(p['mesh'], scale=p['mesh_scale'])
            except MeshError as exc:
                raise MeshError(f'parameter "mesh": {exc}') from None
        elif p['shape'] == 'breast_phantom':
            phantom = shapes.breast_phantom(p['subdivisions'], p['size_m'], 0.8 * p['size_m'])
            mesh, fixed = phantom.mesh, phantom.fixed
        elif p['shape'] == 'irregular_ellipsoid':
            s = p['size_m']
            mesh = shapes.irregular_ellipsoid(p['subdivisions'], (s, 0.75 * s, 0.6 * s))
            centre = np.zeros(3)
        elif p['shape'] == 'icosphere':
            mesh, centre = shapes.icosphere(p['subdivisions'], p['size_m']), np.zeros(3)
        else:
            mesh, centre = shapes.irregular_sphere(p['subdivisions'], p['size_m']), np.zeros(3)
        model = build_model(mesh, scheme=p['scheme'], material=material, centre=centre,
                            fixed_nodes=fixed)
        return model, fixed

    # --- parameters set at run time -------------------------------------------------------
    def _on_set_parameters(self, parameters) -> 'rt.SetParametersResult':
        """Validate a batch of live parameters as a whole, then apply all of it or nothing.

        The runtime has already refused read-only names and values outside the
        declared ranges; the core objects (Material, ToolContact, DeviceToScene,
        ImplicitEuler) check the rest while the new ones are built, before
        anything changes. Runs in the executor thread, between timer callbacks.
        """
        changes = {q.name: q.value for q in parameters if q.name in PARAMETERS}
        if not changes:
            return rt.SetParametersResult(successful=True)
        p = dict(self._params)
        p.update(changes)
        try:
            apply = self._plan_changes(p, set(changes))
        except (TypeError, ValueError) as exc:
            return rt.SetParametersResult(successful=False, reason=str(exc))
        self._params = p
        for step in apply:
            step()
        self.get_logger().info('parameters set: ' +
                               ', '.join(f'{n}={v!r}' for n, v in changes.items()))
        return rt.SetParametersResult(successful=True)

    def _plan_changes(self, p: dict, names: set) -> list:
        """Build and check what ``names`` change under the new values ``p``.

        Returns:
            Callables that apply the change and cannot fail, in order.

        Raises:
            ValueError, TypeError: a value the core refuses (the message names it).
        """
        def checked(prefix, build):
            try:
                return build()
            except (TypeError, ValueError) as exc:
                raise ValueError(f'parameter "{prefix}": {exc}') from None

        apply = []
        if any(n.startswith('material.') for n in names):
            material = checked('material', lambda: self._material(p))
            m = self.model
            new_model = build_model(m.mesh, scheme=m.scheme, material=material, centre=m.centre,
                                    fixed_nodes=m.particle_fixed)
            new_model.inner_anchor = m.inner_anchor.copy()
            apply.append(lambda: self._replace_model(new_model))
        if names & {'newton_iterations', 'cg_tolerance'}:
            checked('newton_iterations / cg_tolerance', lambda: ImplicitEuler(
                newton_iterations=p['newton_iterations'], cg_tolerance=p['cg_tolerance']))
            apply.append(self._apply_integrator_options)
        if any(n.startswith('tool.') or n.startswith('material.') for n in names):
            # Values checked here on the current model; built on the final one below.
            checked('tool', lambda: self._make_tool(self.model, p))
            apply.append(self._apply_tool)
        if any(n.startswith('device_to_scene.') for n in names):
            transform = checked('device_to_scene', lambda: conv.DeviceToScene(
                p['device_to_scene.translation'], p['device_to_scene.rotation_xyzw'],
                float(p['device_to_scene.scale']), float(p['device_to_scene.force_scale'])))
            apply.append(lambda: self._apply_transform(transform))
        if names & {'input.max_age_s', 'input.max_rate_hz'}:
            apply.append(self._apply_gates)
        if 'rate_hz' in names:
            apply.append(self._apply_rate)
        if 'mesh_rate_hz' in names:
            apply.append(self._apply_mesh_rate)
        if 'diagnostics_rate_hz' in names:
            apply.append(self._apply_diagnostics_rate)
        if 'scene_frame' in names:
            apply.append(lambda: setattr(self, 'scene_frame', p['scene_frame']))
        # input.timeout_s, input.workspace_radius_m, input.max_force_n, refine.radius_m and
        # summary_path are read from self._params where they are used.
        return apply

    def _replace_model(self, new_model) -> None:
        state = self.sim.state.copy()
        self.model = new_model
        self.sim = Simulation(new_model, self.sim.integrator)
        self.sim.state.assign(state)
        if self.anchors is not None:
            from deformable_sim.anchors import FloatingAnchors
            self.anchors = FloatingAnchors(new_model)

    def _apply_integrator_options(self) -> None:
        # The running integrator, also when recovery switched to the implicit one.
        if isinstance(self.sim.integrator, ImplicitEuler):
            self.sim.integrator.newton_iterations = int(self._params['newton_iterations'])
            self.sim.integrator.cg_tolerance = float(self._params['cg_tolerance'])

    def _apply_tool(self) -> None:
        proxy = self.tool.proxy
        self.tool = self._make_tool(self.model, self._params)
        self.tool.proxy = proxy

    def _apply_transform(self, transform) -> None:
        self.transform = transform
        # The tool's scene position jumps: start the proxy again from the new one.
        self.sim.control.clear_attachments()
        self.tool.reset()

    def _apply_gates(self) -> None:
        for gate in (self.pose_gate, self.wrench_gate):
            gate.configure(max_age_s=self._params['input.max_age_s'],
                           max_rate_hz=self._params['input.max_rate_hz'])

    def _apply_rate(self) -> None:
        self.dt = 1.0 / float(self._params['rate_hz'])
        self.destroy_timer(self.step_timer)
        self.step_timer = self.create_timer(self.dt, self._step)

    def _apply_mesh_rate(self) -> None:
        self.destroy_timer(self.mesh_timer)
        self.mesh_timer = self.create_timer(1.0 / self._params['mesh_rate_hz'],
                                            self._publish_mesh_state)

    def _apply_diagnostics_rate(self) -> None:
        self.destroy_timer(self.diagnostics_timer)
        self.diagnostics_timer = self.create_timer(1.0 / self._params['diagnostics_rate_hz'],
                                                   self._publish_diagnostics)

    # --- input callbacks: validate, store the latest, never raise ----------------------
    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def _reject(self, gate: InputGate, reason: str) -> None:
        key = gate.drop(reason)
        # Throttled per topic and reason (the logger's own throttle is per call site,
        # which would show only the first kind of bad input).
        now = time.monotonic()
        slot = (gate.topic, key)
        if now - self._warned.get(slot, -1e9) >= 2.0:
            self._warned[slot] = now
            self.get_logger().warning(f'{gate.topic}: dropped message: {reason} '
                                      f'({gate.dropped[key]} so far)')

    def _on_pose(self, msg) -> None:
        try:
            now = self._now_ns()
            reason = self.pose_gate.check(msg.header, now)
            # Plain floats, not numpy: this runs for every pose (1 kHz).
            p, q = msg.pose.position, msg.pose.orientation
            x, y, z = float(p.x), float(p.y), float(p.z)
            if reason is None and not all(map(math.isfinite, (x, y, z, q.x, q.y, q.z, q.w))):
                reason = 'NaN or inf in the pose'
            distance = math.sqrt(x * x + y * y + z * z)
            if reason is None and distance > self._params['input.workspace_radius_m']:
                reason = (f'outside the workspace ({distance:.3f} m > '
                          f'input.workspace_radius_m)')
            if reason is not None:
                self._reject(self.pose_gate, reason)
                return
            self.pose_gate.accept(now)
            self._pose = (now, np.array((x, y, z)), msg.header.stamp)
        except Exception as exc:  # a callback must never take the node down
            self._reject(self.pose_gate, f'unreadable message ({exc})')

    def _on_wrench(self, msg) -> None:
        try:
            now = self._now_ns()
            reason = self.wrench_gate.check(msg.header, now)
            force, torque = conv.wrench_from_ros(msg)
            if reason is None and not (np.all(np.isfinite(force)) and np.all(np.isfinite(torque))):
                reason = 'NaN or inf in the wrench'
            if reason is None and np.linalg.norm(force) > self._params['input.max_force_n']:
                reason = f'force above input.max_force_n ({np.linalg.norm(force):.1f} N)'
            if reason is not None:
                self._reject(self.wrench_gate, reason)
                return
            self.wrench_gate.accept(now)
            self._wrench = (now, force, msg.header.stamp)
        except Exception as exc:
            self._reject(self.wrench_gate, f'unreadable message ({exc})')

    def _on_refine(self, msg) -> None:
        try:
            radius = float(msg.data) if msg.data > 0 else self._params['refine.radius_m']
            self.refine_at_tool(radius)
        except Exception as exc:
            self.get_logger().error(f'~/refine: refinement failed: {exc}')

    # --- the step ----------------------------------------------------------------------
    def _fresh(self, item, now_ns) -> bool:
        return item is not None and now_ns - item[0] <= self._params['input.timeout_s'] * 1e9

    def _step(self) -> None:
        t0 = time.perf_counter()
        now = self._now_ns()
        pose_fresh = self._fresh(self._pose, now)
        reply = None
        control = self.sim.control
        if self._params['interaction'] == 'contact':
            if pose_fresh:
                device_scene = self.transform.point_to_scene(self._pose[1])
                res = self.tool.update(device_scene, self.sim.state.particle_q, control)
                self._proxy_scene = res.proxy
                reply = (res.proxy, res.force_n, self._pose[2])
            elif control.attach_nodes.size or self.tool.proxy is not None:
                control.clear_attachments()      # tool released: no contact query, no force
                self.tool.reset()
        else:
            if self._fresh(self._wrench, now) and pose_fresh:
                device_scene = self.transform.point_to_scene(self._pose[1])
                node = int(np.argmin(np.sum((self.sim.state.particle_q - device_scene) ** 2, 1)))
                force_scene = self.transform.force_to_scene(self._wrench[1])
                control.set_force(node, force_scene)
                reply = (self.sim.state.particle_q[node].copy(), -force_scene, self._wrench[2])
            elif not control.empty:
                control.clear()
        if self.anchors is not None:
            self.anchors.update(self.sim.state.particle_q, self.sim.state.particle_qd, self.dt)
        try:
            self.sim.step(self.dt)
        except SimulationDiverged as exc:
            self.stats['diverged'] += 1
            self.get_logger().error(f'{exc}; resetting the body to rest',
                                    throttle_duration_sec=1.0)
            self.sim.reset()
            self.tool.reset()
            if self.anchors is not None:
                self.anchors.reset()
            reply = None
        if reply is not None:
            self._publish_reply(*reply)
        self.stats['steps'] += 1
        elapsed = time.perf_counter() - t0
        times = self.stats['step_time_s']
        if len(times) < 100000:
            times.append(elapsed)

    def _publish_reply(self, proxy_scene, force_scene, stamp) -> None:
        proxy_dev = self.transform.point_to_device(proxy_scene)
        force_dev = self.transform.force_to_device(force_scene)
        if not (np.all(np.isfinite(proxy_dev)) and np.all(np.isfinite(force_dev))):
            self.get_logger().error('non-finite proxy or force not published',
                                    throttle_duration_sec=1.0)
            return
        msg = self._proxy_msg          # refilled, not rebuilt: publish() serializes at once
        msg.header.stamp = stamp
        msg.header.frame_id = self.device_frame
        conv.pose_to_ros(msg, proxy_dev)
        self.pub_proxy.publish(msg)
        fb = self._feedback_msg
        fb.header.stamp = stamp
        fb.header.frame_id = self.device_frame
        conv.wrench_to_ros(fb, force_dev)
        self.pub_feedback.publish(fb)
        self.stats['feedback_published'] += 1
        self.stats['peak_feedback_n'] = max(self.stats['peak_feedback_n'],
                                            float(np.linalg.norm(force_dev)))

    # --- refinement ----------------------------------------------------------------------
    def refine_at_tool(self, radius_m: float) -> int:
        """Refine the surface around the proxy (or the apex if no tool) at run time."""
        from deformable_sim.refine import refine_model
        centre = self._proxy_scene if self._proxy_scene is not None else \
            self.sim.state.particle_q[int(np.argmax(self.sim.state.particle_q[:, 2]))]
        new_model, new_state, result = refine_model(self.model, self.sim.state, centre=centre,
                                                    radius=radius_m)
        if result.is_noop:
            self.get_logger().warning('refinement: no triangle within the radius')
            return 0
        integrator = self.sim.integrator.__class__(**self._integrator_options())
        self.model = new_model
        self.sim = Simulation(new_model, integrator)
        self.sim.state.assign(new_state)
        if self.anchors is not None:
            from deformable_sim.anchors import FloatingAnchors
            self.anchors = FloatingAnchors(new_model)
        self.tool = ToolContact(new_model, radius_m=self.tool.radius,
                                contact_stiffness_n_per_m=self.tool.k_contact,
                                coupling_stiffness_n_per_m=self.tool.k_coupling)
        self.stats['refinements'] += 1
        self._publish_topology()
        added = result.new_vertex_count
        self.get_logger().info(f'refined around {np.round(centre, 4).tolist()} m, r={radius_m} m: '
                               f'+{added} nodes, now {new_model.particle_count}')
        return added

    def _integrator_options(self):
        if self._params['integrator'] == 'implicit_euler':
            return {'newton_iterations': int(self._params['newton_iterations']),
                    'cg_tolerance': float(self._params['cg_tolerance'])}
        return {}

    # --- mesh state and diagnostics ----------------------------------------------------
    def _header(self, msg, frame):
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = frame
        return msg

    def _publish_topology(self) -> None:
        msg = conv.mesh_to_ros(Mesh(), self.model.particle_rest_q, self.model.tri_indices,
                               Point, MeshTriangle)
        self.pub_topology.publish(msg)

    def _publish_mesh_state(self) -> None:
        # The volume is monitored at this rate, not every step: O(F) work the step skips.
        dv = abs(self.sim.volume_variation_pct())
        self.stats['max_abs_volume_variation_pct'] = max(
            self.stats['max_abs_volume_variation_pct'], dv)
        q = self.sim.state.particle_q
        if not np.all(np.isfinite(q)):
            return
        if self.pub_points.get_subscription_count() > 0:
            msg = conv.cloud_to_ros(self._header(PointCloud2(), self.scene_frame), q, PointField)
            self.pub_points.publish(msg)
        if self.pub_marker.get_subscription_count() > 0:
            msg = conv.marker_to_ros(self._header(Marker(), self.scene_frame), q,
                                     self.model.tri_indices, Point)
            self.pub_marker.publish(msg)

    def summary(self) -> dict:
        times = np.asarray(self.stats['step_time_s'] or [0.0])
        elapsed = max(time.time() - self.stats['started'], 1e-9)
        return {
            'node': 'simulator',
            'nodes': self.model.particle_count,
            'steps': self.stats['steps'],
            'step_rate_hz': self.stats['steps'] / elapsed,
            'step_time_ms_median': float(np.median(times) * 1e3),
            'step_time_ms_p99': float(np.percentile(times, 99) * 1e3),
            'step_time_ms_max': float(times.max() * 1e3),
            'pose_received': self.pose_gate.accepted,
            'pose_dropped': dict(self.pose_gate.dropped),
            'wrench_received': self.wrench_gate.accepted,
            'wrench_dropped': dict(self.wrench_gate.dropped),
            'feedback_published': self.stats['feedback_published'],
            'peak_feedback_n': self.stats['peak_feedback_n'],
            # Sampled at mesh_rate_hz.
            'max_abs_volume_variation_pct': self.stats['max_abs_volume_variation_pct'],
            'recoveries': self.sim.health.recoveries,
            'diverged_resets': self.stats['diverged'],
            'refinements': self.stats['refinements'],
            'elapsed_s': elapsed,
        }

    def diagnostics_status(self):
        """The simulation DiagnosticStatus: health, and the values the step now uses."""
        s = self.summary()
        h = self.sim.health
        status = DiagnosticStatus()
        status.name = f'{self.get_name()}: simulation'
        status.hardware_id = self.model.mesh.name
        if s['diverged_resets']:
            status.level, status.message = DiagnosticStatus.ERROR, 'diverged and was reset'
        elif s['step_time_ms_p99'] > 1e3 * self.dt:
            status.level, status.message = DiagnosticStatus.WARN, 'slower than real time'
        else:
            status.level, status.message = DiagnosticStatus.OK, 'running'
        values = {
            'step_time_ms_median': f"{s['step_time_ms_median']:.3f}",
            'step_time_ms_p99': f"{s['step_time_ms_p99']:.3f}",
            'volume_variation_pct': f'{self.sim.volume_variation_pct():.5f}',
            'energy_total_j': f"{h.energy.get('total', 0.0):.6g}",
            'kinetic_energy_j': f"{h.energy.get('kinetic', 0.0):.6g}",
            'integrator': h.integrator,
            'substeps': str(h.substeps),
            'cg_iterations': str(h.cg_iterations),
            'recoveries': str(h.recoveries),
            'last_recovery': h.last_recovery,
            'pose_received': str(s['pose_received']),
            'pose_dropped': json.dumps(s['pose_dropped']),
            'wrench_dropped': json.dumps(s['wrench_dropped']),
            'nodes': str(s['nodes']),
            # Taken from the objects the step uses, so a parameter set shows once applied.
            'rate_hz': f'{1.0 / self.dt:g}',
            'material': json.dumps(dataclasses.asdict(self.model.material)),
            'tool': json.dumps({'radius_m': self.tool.radius,
                                'contact_stiffness_n_per_m': self.tool.k_contact,
                                'coupling_stiffness_n_per_m': self.tool.k_coupling}),
        }
        if isinstance(self.sim.integrator, ImplicitEuler):
            values['newton_iterations'] = str(self.sim.integrator.newton_iterations)
            values['cg_tolerance'] = f'{self.sim.integrator.cg_tolerance:g}'
        values['device_to_scene'] = json.dumps({
            'translation': self.transform.translation.tolist(), 'scale': self.transform.scale,
            'force_scale': self.transform.force_scale})
        kvs = []
        for k, v in values.items():
            kv = KeyValue()
            kv.key, kv.value = k, v
            kvs.append(kv)
        status.values = kvs
        return status

    def _publish_diagnostics(self) -> None:
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status = [self.diagnostics_status()]
        self.pub_diag.publish(arr)


def main(args=None) -> int:
    """Entry point: ``simulator [--ros-args ...]``; exit 1 on bad parameters or mesh."""
    rt.init(args=sys.argv if args is None else args)
    node = None
    code = 0
    try:
        node = SimulatorNode()
        # Every kernel compiles before the first pose, not inside the first contact step.
        node.get_logger().info(f'compiling kernels (numba cache {_numba_cache.CACHE_DIR})')
        report = compile_kernels()
        node.get_logger().info(f'ready: kernels compiled in {report.seconds:.1f} s')
        rt.spin(node)
    except (MeshError, *rt.PARAMETER_ERRORS) as exc:
        sys.stderr.write(f'simulator: {rt.describe_parameter_error(exc)}\n')
        code = 1
    except KeyboardInterrupt:
        pass
    finally:
        if node is not None:
            path = node.get_parameter('summary_path').value
            if path:
                with open(path, 'w') as fh:
                    json.dump(node.summary(), fh, indent=1)
            node.destroy_node()
        rt.try_shutdown()
    return code


if __name__ == '__main__':
    sys.exit(main())
