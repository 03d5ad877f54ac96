"""The simulator's frames on TF, and the tool, proxy and force as RViz markers.

TF (tf2_msgs/TFMessage, both backends; ``record`` and RViz read the same):

- ``/tf_static`` (keep-last 1, reliable, transient-local, as tf2_ros's static
  broadcaster offers it): ``scene_frame`` -> ``device_frame`` (``world`` ->
  ``haptic_base``), the device-to-scene transform the step uses, so RViz and a
  robot stack can place the device. Re-published when ``device_to_scene.*`` or
  ``scene_frame`` is set. TF has no scale: with ``device_to_scene.scale`` != 1 the
  frame carries only the rotation and translation (a warning says so), and
  ``haptic/*`` poses shown in ``haptic_base`` sit at R x + t, not at s R x + t.
- ``/tf`` (``tf.publish_tool``, off by default; keep-last 10, reliable, volatile):
  ``scene_frame`` -> ``tf.tool_frame`` (the tool centre) and ``scene_frame`` ->
  ``tf.proxy_frame`` (the god-object proxy) at ``tf.rate_hz``. Children of the
  scene frame, in scene coordinates, so they sit on the mesh whatever the
  scale; orientation: the scene's axes (the simulator keeps no tool
  orientation). Nothing is sent while the tool is released.
- ``tf.device_frame_from_tf``: the transform comes from TF instead: the node
  reads ``/tf_static`` (transient-local, so transforms sent before it started
  arrive too), composes ``scene_frame`` <- ``device_frame`` through any chain of
  static transforms (``world`` -> ``robot_base`` -> ``haptic_base``) and uses it,
  with ``device_to_scene.scale`` and ``.force_scale`` from the parameters; it
  publishes no ``/tf_static`` itself. Until the transform arrives the tool is
  held released (poses and wrenches get no reply, so the bridge renders no
  force): a tool placed by a guessed transform could start inside the body.
  After ``tf.wait_s`` without it the node logs an error naming the frames and
  the fix, then a warning every 30 s, and keeps waiting; a later or changed
  transform is applied when it arrives. Only ``/tf_static`` is read: a device
  frame that moves (``/tf``) is not supported.

Markers (``contract.TOPIC_TOOL_MARKERS``, visualization_msgs/MarkerArray, frame
``scene_frame``, at ``tf.rate_hz`` while subscribed): the tool sphere, the proxy
sphere (green in contact) and the feedback force as an arrow from the tool,
|F| * ``markers.force_scale_m_per_n`` long, F the force the device renders,
rotated into the scene. The surface marker's displacement colours are
:func:`deformable_haptics_ros.conversions.marker_to_ros`'s.

Several tools (``tools.names``, docs/ARCHITECTURE.md "Several tools on one body"):
each tool is shown and placed on its own; one unnamed tool alone is all of the above
unchanged.

- ``/tf_static``: one ``scene_frame`` -> device frame per device frame in
  ``tools.device_frames`` (each tool's, '' = ``device_frame``): that tool's
  transform, ``device_to_scene.*`` with its ``tools.scene_offsets_m`` added to the
  translation. Tools sharing a frame share its transform; when their offsets
  differ, TF cannot carry both: the first such tool's is sent and a warning says
  to give each tool its own frame.
- ``/tf``: a named tool's frames are ``<name>/<tf.tool_frame>`` and
  ``<name>/<tf.proxy_frame>`` (``left/haptic_tool``, ``left/haptic_proxy``); the
  unnamed tool's are ``tf.tool_frame`` and ``tf.proxy_frame``. A released tool's
  frames are not sent; the other tools' still are.
- Markers: a named tool's in namespace ``<name>/tool``, the unnamed tool's in
  ``tool``, ids 0 to 2 each, all in one MarkerArray. A released tool's markers are
  removed with a DELETE of each of its (namespace, id) (a DELETEALL would clear
  every tool in viewers that ignore its namespace); one tool alone still gets the
  DELETEALL.
- ``tf.device_frame_from_tf``: each tool's device frame is looked up
  (``scene_frame`` <- that frame, through any static chain) and places that tool,
  its ``tools.scene_offsets_m`` added to the translation (leave the offsets zero
  when TF places each device). The scene's own transform is the first tool's. A
  tool is held released until its own frame has arrived, so one tool can work
  while another's frame is still awaited; the error after ``tf.wait_s`` names the
  frames still missing. A later frame of a tool other than the first moves that
  tool alone; a change of the first tool's frame releases every tool (as
  ``device_to_scene.*`` does).
"""
from __future__ import annotations

import copy
import dataclasses
from typing import Dict, Optional, Tuple

import numpy as np
from scipy.spatial.transform import Rotation

import ros_runtime as rt
from ros_runtime.msgs import Header, Marker, MarkerArray, Point, TFMessage, TransformStamped

from deformable_haptics_ros import contract
from deformable_haptics_ros import conversions as conv
from deformable_haptics_ros.input_gate import clip
from deformable_haptics_ros.node_parameters import Param
from deformable_sim.scene import Interaction
from deformable_sim.transform import DeviceToScene

__all__ = ['FRAME_PARAMETERS', 'TOPIC_TF', 'TOPIC_TF_STATIC', 'MARKER_IDS', 'transform_to_ros',
           'transform_from_ros', 'tool_frame_names', 'marker_namespace', 'StaticTransforms',
           'NodeFrames']

TOPIC_TF = '/tf'
TOPIC_TF_STATIC = '/tf_static'

FRAME_PARAMETERS = {
    'tf.publish_static': Param(True, 'publish scene_frame -> device_frame on /tf_static from '
                               'device_to_scene.* (not with tf.device_frame_from_tf)'),
    'tf.publish_tool': Param(False, 'publish scene_frame -> tf.tool_frame and tf.proxy_frame '
                             'on /tf at tf.rate_hz'),
    'tf.tool_frame': Param('haptic_tool', 'TF frame of the tool centre (tf.publish_tool)'),
    'tf.proxy_frame': Param('haptic_proxy', 'TF frame of the proxy (tf.publish_tool)'),
    'tf.rate_hz': Param(30.0, 'rate of /tf and of the tool markers [Hz]', lo=0.5, hi=1000.0),
    'tf.device_frame_from_tf': Param(
        False, 'take scene_frame <- device_frame from /tf_static (a robot stack publishes it) '
        'instead of device_to_scene.translation/rotation_xyzw; the tool is held released '
        'until it arrives'),
    'tf.wait_s': Param(5.0, 'tf.device_frame_from_tf: log an error when the transform has '
                       'not arrived after this long [s] (the node keeps waiting)',
                       lo=0.1, hi=3600.0),
    'markers.force_scale_m_per_n': Param(0.01, 'length of the force arrow per newton [m/N]',
                                         live=True, lo=0.0, hi=10.0),
    'markers.displacement_full_scale_m': Param(
        0.01, 'surface marker: the displacement from rest drawn with the last colour [m]',
        live=True, lo=1e-6, hi=10.0),
}
"""The simulator's TF and marker parameters (merged into its PARAMETERS)."""

REWARN_S = 30.0
"""How often the node repeats that it still waits for the transform [s]."""

STATIC_READER_DEPTH = 100
"""History of the /tf_static reader (tf2_ros's static listener keeps 100): one sample
per static broadcaster arrives at start, and keep-last 1 would keep only one of them."""


# --- messages -------------------------------------------------------------------------

def transform_to_ros(msg, parent: str, child: str, translation, rotation_xyzw, stamp):
    """Fill a geometry_msgs/TransformStamped: ``child``'s pose in ``parent``.

    ``translation`` [m] (3,) and ``rotation_xyzw`` (4,) map child coordinates to the
    parent's: p_parent = R p_child + t.
    """
    msg.header.frame_id, msg.header.stamp, msg.child_frame_id = parent, stamp, child
    conv.fill_point(msg.transform.translation, conv.check_finite('translation', translation))
    q = conv.check_finite('rotation', rotation_xyzw)
    r = msg.transform.rotation
    r.x, r.y, r.z, r.w = (float(v) for v in q)
    return msg


def transform_from_ros(msg) -> Tuple[str, str, np.ndarray, np.ndarray]:
    """TransformStamped -> (parent, child, translation [m] (3,), rotation xyzw (4,))."""
    r = msg.transform.rotation
    return (msg.header.frame_id, msg.child_frame_id,
            conv.point_from_ros(msg.transform.translation),
            np.array([r.x, r.y, r.z, r.w], dtype=np.float64))


def _frame(name: str) -> str:
    return name.lstrip('/')      # tf2 refuses a leading slash; accept one from old stacks


class StaticTransforms:
    """The static transform tree heard on ``/tf_static``: one parent per child frame."""

    MAX_DEPTH = 100

    def __init__(self):
        self.edges: Dict[str, Tuple[str, np.ndarray, np.ndarray]] = {}
        """child -> (parent, R (3, 3), t [m] (3,)): p_parent = R p_child + t."""

    def add(self, tf_message) -> int:
        """Take every finite, non-degenerate transform of a TFMessage; how many were taken."""
        taken = 0
        for ts in tf_message.transforms:
            parent, child, t, q = transform_from_ros(ts)
            norm = float(np.linalg.norm(q))
            if not (np.all(np.isfinite(t)) and np.isfinite(norm) and norm > 1e-9):
                continue
            if not parent or not child or _frame(parent) == _frame(child):
                continue
            self.edges[_frame(child)] = (_frame(parent), Rotation.from_quat(q / norm).as_matrix(),
                                         t)
            taken += 1
        return taken

    def _ancestors(self, frame: str) -> Dict[str, Tuple[np.ndarray, np.ndarray]]:
        """{ancestor (frame itself included): (R, t) of frame in that ancestor}."""
        rot, trans, out = np.eye(3), np.zeros(3), {frame: (np.eye(3), np.zeros(3))}
        for _ in range(self.MAX_DEPTH):
            if frame not in self.edges:
                break
            parent, r, t = self.edges[frame]
            rot, trans = r @ rot, r @ trans + t
            if parent in out:            # a loop in what peers sent: stop there
                break
            out[parent], frame = (rot, trans), parent
        return out

    def lookup(self, target: str, source: str) -> Optional[Tuple[np.ndarray, np.ndarray]]:
        """(translation [m] (3,), rotation xyzw (4,)) of ``source`` in ``target``, or None.

        Composed through the closest common ancestor: p_target = R p_source + t.
        """
        up_source, up_target = self._ancestors(_frame(source)), self._ancestors(_frame(target))
        common = next((f for f in up_target if f in up_source), None)
        if common is None:
            return None
        r_s, t_s = up_source[common]
        r_t, t_t = up_target[common]
        rot, trans = r_t.T @ r_s, r_t.T @ (t_s - t_t)
        return trans, Rotation.from_matrix(rot).as_quat()


def _deeper(profile, depth: int):
    """``profile`` with another history depth (ros_runtime's or rclpy's QoSProfile)."""
    if dataclasses.is_dataclass(profile):
        return dataclasses.replace(profile, depth=depth)
    deeper = copy.copy(profile)
    deeper.depth = depth
    return deeper


# --- names per tool -------------------------------------------------------------------

def tool_frame_names(tool_name: str, tool_frame: str, proxy_frame: str) -> Tuple[str, str]:
    """(tool, proxy) TF frames of one tool: as given for the unnamed tool ('').

    A named tool's are ``<name>/<tool_frame>`` and ``<name>/<proxy_frame>``.
    """
    if not tool_name:
        return tool_frame, proxy_frame
    return f'{tool_name}/{_frame(tool_frame)}', f'{tool_name}/{_frame(proxy_frame)}'


def marker_namespace(tool_name: str) -> str:
    """The marker namespace of one tool's markers: ``tool``, or ``<name>/tool``."""
    return f'{tool_name}/tool' if tool_name else 'tool'


MARKER_IDS = (0, 1, 2)
"""Ids of one tool's markers (tool sphere, proxy sphere, force arrow) in its namespace."""


# --- the node's part ------------------------------------------------------------------

class NodeFrames:
    """TF and tool markers of one simulator node (see the module docstring).

    The node calls :meth:`hold` and :meth:`on_step` in its step for each tool (its
    index in ``node.tools``), :meth:`on_parameters` after a parameter set, and
    :meth:`describe` for diagnostics; a timer at ``tf.rate_hz`` sends ``/tf`` and the
    markers.

    Attributes:
        names, device_frames: each tool's name and device frame, in the node's order.
        device_in_scene: {device frame: (t [m] (3,), q xyzw (4,))} taken from
            /tf_static (tf.device_frame_from_tf); empty until one arrives.
        held_steps: tool steps whose input was held while their frame was awaited.
        latest: per tool, (tool or None, proxy, force, in_contact) in its device
            frame, or None while it is released.
    """

    def __init__(self, node, p: dict):
        self.node, self._p = node, p
        self.from_tf = bool(p['tf.device_frame_from_tf'])
        self.static = StaticTransforms()
        self.names = [t.spec.name for t in node.tools]
        self.device_frames = [_frame(t.spec.device_frame) for t in node.tools]
        self.device_in_scene: Dict[str, Tuple[np.ndarray, np.ndarray]] = {}
        self.held_steps = 0
        self.latest: list = [None] * len(self.names)
        self._shown = [False] * len(self.names)   # markers on screen (a release clears once)
        self._started_ns = self._now_ns()
        self._waited_reported_ns = None
        pub = node.create_publisher
        self.pub_static = (pub(TFMessage, TOPIC_TF_STATIC, rt.QOS_LATCHED)
                           if p['tf.publish_static'] and not self.from_tf else None)
        self.pub_tf = pub(TFMessage, TOPIC_TF, rt.QOS_DEFAULT) if p['tf.publish_tool'] else None
        self.pub_markers = pub(MarkerArray, contract.TOPIC_TOOL_MARKERS, rt.QOS_DEFAULT)
        if self.from_tf:
            node.create_subscription(TFMessage, TOPIC_TF_STATIC, self._on_static,
                                     _deeper(rt.QOS_LATCHED, STATIC_READER_DEPTH))
            node.get_logger().info(
                f'tf.device_frame_from_tf: waiting for {self._edge()} on {TOPIC_TF_STATIC}; '
                f'the {self._tools_word()} held released until it arrives')
        self.timer = node.create_timer(1.0 / p['tf.rate_hz'], self._tick)
        self.publish_static()

    # --- called by the node --------------------------------------------------------
    @property
    def ready(self) -> bool:
        """Whether every tool's device-to-scene transform is known (always, unless from TF)."""
        return all(self.tool_ready(i) for i in range(len(self.names)))

    def tool_ready(self, tool: int = 0) -> bool:
        """Whether tool ``tool``'s (index) device-to-scene transform is known."""
        return not self.from_tf or self.device_frames[tool] in self.device_in_scene

    def hold(self, pose, wrench, tool: int = 0):
        """Tool ``tool``'s step inputs, or (None, None) while its frame from TF is awaited."""
        if self.tool_ready(tool):
            return pose, wrench
        if pose is not None or wrench is not None:
            self.held_steps += 1
        return None, None

    def on_step(self, pose, reply, tool: int = 0) -> None:
        """Keep what the markers and /tf show of tool ``tool``: its tool, proxy and force."""
        if not reply.answered:
            self.latest[tool] = None
            return
        contact = self.node.scene.interaction is Interaction.CONTACT
        self.latest[tool] = (pose[1] if contact and pose is not None else None,
                             reply.proxy_device, reply.force_device, reply.in_contact)

    def on_parameters(self, p: dict, names: set) -> None:
        """After a parameter set the scene took: re-apply the TF transforms, re-publish."""
        self._p = p
        if not names & {'scene_frame', 'device_to_scene.translation',
                        'device_to_scene.rotation_xyzw', 'device_to_scene.scale',
                        'device_to_scene.force_scale'}:
            return
        if self.from_tf:
            # configure_scene applied the parameters' translation and rotation: TF's win.
            if 'scene_frame' in names:
                self.device_in_scene = {}
                self._started_ns, self._waited_reported_ns = self._now_ns(), None
                self._apply_lookup()
            elif self.device_in_scene:
                self._apply(set(self.device_in_scene))
        else:
            self.publish_static()

    def describe(self) -> dict:
        """Diagnostics values: where the device transform comes from."""
        if not self.from_tf:
            return {'device_transform_source': 'parameters device_to_scene.*'}
        missing = [f for f in self._distinct_frames() if f not in self.device_in_scene]
        return {'device_transform_source': (
            f'{TOPIC_TF_STATIC} ({self._edge()})' if not missing else
            f'waiting for {self._edge(missing)} on {TOPIC_TF_STATIC}'),
            'tf_held_steps': self.held_steps}

    # --- TF out --------------------------------------------------------------------
    def _now_ns(self) -> int:
        return self.node.get_clock().now().nanoseconds

    def _distinct_frames(self) -> list:
        return list(dict.fromkeys(self.device_frames))

    def _edge(self, frames=None) -> str:
        frames = self._distinct_frames() if frames is None else frames
        return ', '.join(f'{self._p["scene_frame"]} -> {f}' for f in frames)

    def _tools_word(self) -> str:
        return 'tool is' if len(self.names) == 1 else 'tools are'

    def static_message(self):
        """The /tf_static message: scene_frame -> each device frame, from its tool's transform.

        One transform per distinct device frame, from the first tool that uses it.
        """
        stamp, scene_frame = self.node.get_clock().now().to_msg(), self._p['scene_frame']
        msg, first = TFMessage(), {}
        for i, frame in enumerate(self.device_frames):
            first.setdefault(frame, i)
        msg.transforms = [
            transform_to_ros(TransformStamped(), scene_frame, frame,
                             self.node.scene.tools[i].transform.translation,
                             self.node.scene.tools[i].transform.rotation_xyzw, stamp)
            for frame, i in first.items()]
        return msg

    def publish_static(self) -> None:
        """Send scene_frame -> the device frames on /tf_static (latched) when this node owns it."""
        if self.pub_static is None:
            return
        self.pub_static.publish(self.static_message())
        self._warn_scale()
        self._warn_shared_frames()

    def _warn_scale(self) -> None:
        scale = self.node.scene.transform.scale
        if scale != 1.0:
            self.node.get_logger().warning(
                f'device_to_scene.scale = {scale:g}: TF has no scale, so {self._edge()} on '
                f'{TOPIC_TF_STATIC} carries only the rotation and translation; haptic/* poses '
                'drawn in the device frame are not scaled (the tool frames and markers are)')

    def _warn_shared_frames(self) -> None:
        tools, first = self.node.scene.tools, {}
        for i, frame in enumerate(self.device_frames):
            j = first.setdefault(frame, i)
            if j != i and not np.array_equal(tools[i].scene_offset_m, tools[j].scene_offset_m):
                self.node.get_logger().warning(
                    f'tools {self.names[j]!r} and {self.names[i]!r} share device frame '
                    f'{frame} with different tools.scene_offsets_m: {TOPIC_TF_STATIC} carries '
                    f'the transform of {self.names[j]!r}, so poses of {self.names[i]!r} '
                    f'drawn in {frame} are not where it presses; give each tool its own '
                    'frame in tools.device_frames')

    def _tick(self) -> None:
        try:
            self._check_wait()
            self._publish_tool()
        except Exception as exc:  # noqa: BLE001 - a timer must never take the node down
            self.node.get_logger().error(f'tf/markers: {clip(exc)}',
                                         throttle_duration_sec=5.0)

    def _publish_tool(self) -> None:
        markers_wanted = self.pub_markers.get_subscription_count() > 0
        header = Header()
        header.frame_id = self._p['scene_frame']
        header.stamp = self.node.get_clock().now().to_msg()
        transforms, markers = [], []
        for i, latest in enumerate(self.latest):
            if latest is None:
                if self._shown[i] and markers_wanted:
                    markers.extend(self._cleared(i, header))
                self._shown[i] = False
            elif self.pub_tf is not None or markers_wanted:
                self._show(i, latest, header, transforms, markers if markers_wanted else None)
        if self.pub_tf is not None and transforms:
            msg = TFMessage()
            msg.transforms = transforms
            self.pub_tf.publish(msg)
        if markers:
            msg = MarkerArray()
            msg.markers = markers
            self.pub_markers.publish(msg)

    def _show(self, i: int, latest, header, transforms: list, markers) -> None:
        """Append tool ``i``'s /tf transforms, and its markers unless ``markers`` is None."""
        tool, proxy, force, in_contact = latest
        scene_tool = self.node.scene.tools[i]
        transform = scene_tool.transform
        proxy = transform.point_to_scene(proxy)
        tool = None if tool is None else transform.point_to_scene(tool)
        if self.pub_tf is not None:
            tool_frame, proxy_frame = tool_frame_names(
                self.names[i], self._p['tf.tool_frame'], self._p['tf.proxy_frame'])
            transforms.extend(
                transform_to_ros(TransformStamped(), header.frame_id, child, where,
                                 (0.0, 0.0, 0.0, 1.0), header.stamp)
                for child, where in ((tool_frame, tool), (proxy_frame, proxy))
                if where is not None)
        if markers is not None:
            markers.extend(conv.tool_markers_to_ros(
                MarkerArray(), Marker, Point, header, tool=tool, proxy=proxy,
                force=transform.rotation @ np.asarray(force, float),
                radius_m=scene_tool.contact.radius, in_contact=in_contact,
                force_scale_m_per_n=self._p['markers.force_scale_m_per_n'],
                ns=marker_namespace(self.names[i]),
                force_rgba=conv.TOOL_FORCE_RGBA[i % len(conv.TOOL_FORCE_RGBA)]).markers)
            self._shown[i] = True

    def _cleared(self, i: int, header) -> list:
        """Markers removing tool ``i``'s: a DELETEALL for one tool alone, else a DELETE each."""
        ns = marker_namespace(self.names[i])
        if len(self.names) == 1:
            return conv.clear_markers_to_ros(MarkerArray(), Marker, header, ns=ns).markers
        out = []
        for marker_id in MARKER_IDS:
            marker = Marker()
            marker.header.frame_id, marker.header.stamp = header.frame_id, header.stamp
            marker.ns, marker.id, marker.action = ns, marker_id, 2          # DELETE
            out.append(marker)
        return out

    # --- TF in ---------------------------------------------------------------------
    def _on_static(self, msg) -> None:
        try:
            if self.static.add(msg):
                self._apply_lookup()
        except Exception as exc:  # noqa: BLE001 - a callback must never take the node down
            self.node.get_logger().warning(f'{TOPIC_TF_STATIC}: dropped: {clip(exc)}',
                                           throttle_duration_sec=5.0)

    def _apply_lookup(self) -> None:
        changed = set()
        for frame in self._distinct_frames():
            found = self.static.lookup(self._p['scene_frame'], frame)
            if found is None:
                continue
            t, q = found
            known = self.device_in_scene.get(frame)
            if known is not None and np.allclose(t, known[0]) \
                    and np.allclose(np.abs(q @ known[1]), 1.0):
                continue
            self.device_in_scene[frame] = (t, q)
            changed.add(frame)
            self.node.get_logger().info(
                f'device_to_scene from {TOPIC_TF_STATIC}: {self._edge([frame])} translation '
                f'{np.round(t, 6).tolist()} m, rotation_xyzw {np.round(q, 6).tolist()} (scale '
                f'{self._p["device_to_scene.scale"]:g} and force_scale from the parameters)')
        if changed:
            self._apply(changed)

    def _transform(self, frame: str) -> DeviceToScene:
        t, q = self.device_in_scene[frame]
        p = self._p
        return DeviceToScene(t, q, p['device_to_scene.scale'], p['device_to_scene.force_scale'])

    def _apply(self, frames: set) -> None:
        """Place the tools of ``frames`` (device frames in device_in_scene) where TF says.

        The first tool's frame is the scene's transform: setting it places and
        releases every tool, so the other tools' known frames are applied again.
        """
        scene, first = self.node.scene, self.device_frames[0]
        if first in frames:
            scene.configure(transform=self._transform(first))
            frames = set(self.device_in_scene)
        for i, frame in enumerate(self.device_frames):
            if frame != first and frame in frames:
                scene.tools[i].place(self._transform(frame))
                scene.tools[i].release()

    def _check_wait(self) -> None:
        if self.ready:
            return
        now = self._now_ns()
        waited_s = (now - self._started_ns) * 1e-9
        if waited_s < self._p['tf.wait_s']:
            return
        last = self._waited_reported_ns
        if last is not None and (now - last) * 1e-9 < REWARN_S:
            return
        missing = [f for f in self._distinct_frames() if f not in self.device_in_scene]
        waiting = [n or '(unnamed)' for n, f in zip(self.names, self.device_frames)
                   if f in missing]
        who = 'the tool stays' if len(self.names) == 1 else \
            f'tools {", ".join(waiting)} stay'
        log = self.node.get_logger()
        (log.error if last is None else log.warning)(
            f'tf.device_frame_from_tf: no {self._edge(missing)} on {TOPIC_TF_STATIC} after '
            f'{waited_s:.0f} s; {who} released ({self.held_steps} steps held). '
            f'Publish it (e.g. ros2 run tf2_ros static_transform_publisher --frame-id '
            f'{self._p["scene_frame"]} --child-frame-id {missing[0]}), or set '
            'tf.device_frame_from_tf:=false to use device_to_scene.*')
        self._waited_reported_ns = now
