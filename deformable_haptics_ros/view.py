"""A live 3D view of a running simulator in the browser, with live plots; no ROS install needed.

``python -m deformable_haptics_ros.view [--host 127.0.0.1] [--port 8080] [--ros-args ...]``
(or ``make view``: the demo with this view) prints a URL; open it in any browser.
It shows the deforming surface, every tool, its god-object proxy and its feedback
force as an arrow, and three live plots: |feedback force| [N] (one line per tool),
volume variation [%] and the simulator's step time [ms].

The view is a node of its own that subscribes to the simulator's topics through
:mod:`ros_runtime` (Cyclone DDS on the venv path, rclpy when ROS 2 is sourced):

- ``mesh/topology`` (shape_msgs/Mesh, latched): the rest surface (vertices and triangles);
- ``mesh/points`` (sensor_msgs/PointCloud2, at the simulator's ``mesh_rate_hz``): the
  node positions; the volume variation is computed from them against the rest
  surface (divergence theorem), so its plot moves at the mesh rate;
- ``mesh/tool_markers`` (visualization_msgs/MarkerArray): tool, proxy and force arrow,
  already in the scene frame (the simulator applies its device-to-scene transform,
  scale included); each tool's in its own namespace (``tool``, or ``<name>/tool``
  with several tools, ``tools.names``): the view shows each tool that has markers,
  named by a label, and removes it when they are deleted (a released tool);
- ``haptic/feedback`` (geometry_msgs/WrenchStamped): the force plot; for a named
  tool ``<name>/haptic/feedback``, subscribed when its markers first appear. The
  plot has one line per tool (a released tool's reads 0) and the status line each
  tool's |F|; with the one unnamed tool both are as they always were;
- ``/diagnostics``: the simulator's step time (median) for the step-time plot.

Why a separate subscriber rather than drawing inside the simulator: the view
works with any simulator on the domain (started by ``ros2 launch``, the demo or
a test), costs the 300 Hz step loop nothing beyond the publishing it already
does when someone subscribes, and a browser that stalls cannot slow the step.

The browser side is `viser <https://viser.studio>`_ (the ``view`` extra): its
Python package ships its built web client (one self-contained ``index.html``)
and serves it with the scene over one HTTP/websocket port, so the view works
with no internet access. Only :class:`BrowserView` imports viser; the state
(:class:`ViewState`) and the message decoding are plain numpy.
"""
from __future__ import annotations

import argparse
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field as dataclass_field

import numpy as np

__all__ = ['ViewState', 'BrowserView', 'TopicView', 'cloud_positions', 'mesh_arrays',
           'markers_from_ros', 'MarkerUpdate', 'ToolMarkers', 'tool_name_of', 'surface_volume',
           'main', 'DEFAULT_PORT']

DEFAULT_PORT = 8080
#: Surface colour (RGB 0..255): what the browser test looks for in the screenshot.
MESH_RGB = (232, 120, 96)
TOOL_RGB = (70, 110, 230)
PROXY_RGB = (60, 190, 90)
FORCE_RGB = (235, 40, 40)
FORCE_LABEL = '|feedback force| [N]'
FORCE_PLOT_COLOURS = ('red', 'purple', 'orange', 'brown')   # one per tool, in order
PLOT_SAMPLES = 600          # points per live plot (at 20 Hz: the last 30 s)


def surface_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Enclosed volume [m^3] of a closed, outward-oriented surface (divergence theorem).

    Args:
        vertices: (N, 3) positions [m].
        faces: (F, 3) vertex indices.
    """
    v0, v1, v2 = vertices[faces[:, 0]], vertices[faces[:, 1]], vertices[faces[:, 2]]
    return float(np.einsum('ij,ij->', v0, np.cross(v1, v2)) / 6.0)


def cloud_positions(msg) -> np.ndarray:
    """Positions (N, 3) float64 [m] from a sensor_msgs/PointCloud2 with float32 x, y, z fields.

    Raises:
        ValueError: the cloud has no float32 x, y and z fields, or its data is short.
    """
    offsets = {}
    for field in msg.fields:
        if field.name in ('x', 'y', 'z'):
            if int(field.datatype) != 7:
                raise ValueError(f'PointCloud2 field {field.name!r} is datatype '
                                 f'{field.datatype}, not FLOAT32 (7): cannot show it')
            offsets[field.name] = int(field.offset)
    if len(offsets) != 3:
        raise ValueError('PointCloud2 needs x, y and z fields; got '
                         f'{[f.name for f in msg.fields]}')
    n = int(msg.width) * int(msg.height)
    step = int(msg.point_step)
    raw = np.frombuffer(bytes(msg.data), dtype=np.uint8)
    if raw.size < n * step:
        raise ValueError(f'PointCloud2 data has {raw.size} bytes, {n} points of {step} need '
                         f'{n * step}')
    rows = raw[:n * step].reshape(n, step)
    out = np.empty((n, 3))
    for k, name in enumerate('xyz'):
        o = offsets[name]
        out[:, k] = rows[:, o:o + 4].copy().view('<f4' if not msg.is_bigendian else '>f4')[:, 0]
    return out


def mesh_arrays(msg) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (N, 3) [m], triangles (F, 3) int) from a shape_msgs/Mesh."""
    vertices = np.array([(p.x, p.y, p.z) for p in msg.vertices], dtype=np.float64)
    faces = np.array([tuple(t.vertex_indices) for t in msg.triangles], dtype=np.int64)
    return vertices.reshape(-1, 3), faces.reshape(-1, 3)


def tool_name_of(namespace: str) -> str | None:
    """The tool a marker namespace belongs to: ``tool`` -> '' (the unnamed tool),
    ``<name>/tool`` -> ``<name>``; None for a namespace that is no tool's.
    """
    if namespace == 'tool':
        return ''
    if namespace.endswith('/tool') and len(namespace) > len('/tool'):
        return namespace[:-len('/tool')]
    return None


@dataclass
class ToolMarkers:
    """One tool's markers, scene frame: centres (3,) [m] and the force arrow (2, 3)
    start, end [m]; None where not shown (no tool sphere in force mode).
    """

    tool: np.ndarray | None = None
    proxy: np.ndarray | None = None
    arrow: np.ndarray | None = None
    radius_m: float | None = None

    def empty(self) -> bool:
        """Nothing of the tool is shown."""
        return self.tool is None and self.proxy is None and self.arrow is None

    def delete(self, marker_id: int) -> None:
        """Remove marker ``marker_id`` (0 tool, 1 proxy, 2 arrow)."""
        attr = {0: 'tool', 1: 'proxy', 2: 'arrow'}.get(marker_id)
        if attr is not None:
            setattr(self, attr, None)


@dataclass
class MarkerUpdate:
    """What one ``mesh/tool_markers`` MarkerArray changes, applied by
    :meth:`ViewState.set_markers` in this order:

    - ``clear_all``: a DELETEALL came (before ``tools``): every tool shown goes;
    - ``deleted``: tool name -> marker ids removed by a DELETE (tools not redrawn here);
    - ``tools``: tool name -> its markers, whole (the simulator sends every shown
      tool's markers together each time, so a tool drawn here replaces what was shown).
    """

    clear_all: bool = False
    deleted: dict[str, set[int]] = dataclass_field(default_factory=dict)
    tools: dict[str, ToolMarkers] = dataclass_field(default_factory=dict)


def markers_from_ros(msg) -> MarkerUpdate:
    """The :class:`MarkerUpdate` of the simulator's ``mesh/tool_markers`` MarkerArray.

    Each tool's markers are in its namespace (``tool`` the unnamed tool, ``<name>/tool``
    a named one; see :func:`deformable_haptics_ros.tf_frames.marker_namespace`): id 0
    SPHERE the tool, id 1 SPHERE the proxy, id 2 an ARROW with two points the force
    (:func:`deformable_haptics_ros.conversions.tool_markers_to_ros`). A DELETE removes
    that (namespace, id) only (a released tool among several); a DELETEALL clears every
    tool (one tool released). Markers are taken in message order; those of other
    namespaces are not a tool's and are ignored.
    """
    update = MarkerUpdate()
    for m in msg.markers:
        action = int(m.action)
        if action == 3:                                          # DELETEALL
            update.clear_all = True
            update.deleted.clear()
            update.tools.clear()
            continue
        name = tool_name_of(str(m.ns))
        if name is None:
            continue
        if action == 2:                                          # DELETE
            if name in update.tools:
                update.tools[name].delete(int(m.id))
            else:
                update.deleted.setdefault(name, set()).add(int(m.id))
            continue
        if action != 0:                                          # ADD / MODIFY only
            continue
        tool = update.tools.get(name)
        if tool is None:                                         # drawn whole from here
            tool = update.tools[name] = ToolMarkers()
            update.deleted.pop(name, None)
        p = m.pose.position
        if int(m.type) == 2 and int(m.id) in (0, 1):             # SPHERE: tool, proxy
            centre = np.array([p.x, p.y, p.z], dtype=np.float64)
            if int(m.id) == 0:
                tool.tool = centre
            else:
                tool.proxy = centre
            tool.radius_m = 0.5 * float(m.scale.x)
        elif int(m.type) == 0 and len(m.points) == 2:             # ARROW start -> end
            tool.arrow = np.array([[q.x, q.y, q.z] for q in m.points], dtype=np.float64)
    return update


class ViewState:
    """The latest of everything the view shows, and the plot histories; thread-safe.

    Writers (the subscription callbacks) and the reader (the browser push) take
    ``lock``; ``version`` counts mesh changes so the push only sends new surfaces.
    Per tool (name '' the unnamed tool): ``tools`` its shown markers (a tool appears
    with its markers and goes when they are deleted), ``forces_n`` its latest
    |feedback force| [N] (0 once its markers are deleted: it was released), and
    ``seen`` every tool ever shown, in order of appearance (the view subscribes to each
    one's feedback). The force plot's history is per tool (``history['force_by_tool']``,
    NaN before a tool's first sample) and summed (``history['force']``: the sum of the
    tools' |F|, the one tool's |F| alone).
    """

    def __init__(self, samples: int = PLOT_SAMPLES):
        self.lock = threading.Lock()
        self.rest_vertices: np.ndarray | None = None
        self.faces: np.ndarray | None = None
        self.positions: np.ndarray | None = None
        self.rest_volume = 0.0
        self.volume_variation_pct = 0.0
        self.version = 0
        self.tools: dict[str, ToolMarkers] = {}      # scene frame [m]
        self.tool_radius_m = 0.005                   # the last radius seen, any tool [m]
        self.forces_n: dict[str, float] = {}
        self.seen: list[str] = []
        self.step_time_ms = float('nan')
        self.messages = dict.fromkeys(('topology', 'points', 'markers', 'feedback',
                                       'diagnostics'), 0)
        self.history = {k: deque(maxlen=samples) for k in ('t', 'force', 'volume', 'step')}
        self.history['force_by_tool'] = {}
        self._samples = samples
        self._t0 = time.monotonic()

    @property
    def force_n(self) -> float:
        """The sum of the tools' latest |feedback force| [N]."""
        return float(sum(self.forces_n.values()))

    def set_topology(self, vertices: np.ndarray, faces: np.ndarray) -> None:
        """The rest surface: vertices (N, 3) [m], faces (F, 3)."""
        vertices = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
        faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
        if faces.size and (faces.min() < 0 or faces.max() >= vertices.shape[0]):
            raise ValueError(f'mesh/topology: triangle indices outside 0..{vertices.shape[0] - 1}')
        with self.lock:
            self.rest_vertices, self.faces = vertices, faces
            self.rest_volume = surface_volume(vertices, faces) if faces.size else 0.0
            if self.positions is None or self.positions.shape != vertices.shape:
                self.positions = vertices.copy()
            self.version += 1
            self.messages['topology'] += 1

    def set_positions(self, positions: np.ndarray) -> None:
        """Node positions (N, 3) [m]; ignored until a topology of N nodes is known."""
        with self.lock:
            self.messages['points'] += 1
            if self.faces is None or positions.shape != self.rest_vertices.shape:
                return
            self.positions = positions
            if self.rest_volume != 0.0:
                self.volume_variation_pct = 100.0 * (
                    surface_volume(positions, self.faces) / self.rest_volume - 1.0)
            self.version += 1

    def set_markers(self, update: MarkerUpdate) -> None:
        """Apply one MarkerArray's :class:`MarkerUpdate` (see :func:`markers_from_ros`)."""
        with self.lock:
            gone = set(self.tools) if update.clear_all else set()
            if update.clear_all:
                self.tools = {}
            for name, ids in update.deleted.items():
                shown = self.tools.get(name)
                if shown is None:
                    continue
                for marker_id in ids:
                    shown.delete(marker_id)
                if shown.empty():
                    del self.tools[name]
                    gone.add(name)
            for name, markers in update.tools.items():
                if markers.empty():
                    self.tools.pop(name, None)
                    gone.add(name)
                    continue
                self.tools[name] = markers
                gone.discard(name)
                if name not in self.seen:
                    self.seen.append(name)
                if markers.radius_m is not None and markers.radius_m > 0:
                    self.tool_radius_m = float(markers.radius_m)
            for name in gone - set(self.tools):
                if name in self.forces_n:
                    self.forces_n[name] = 0.0
            self.messages['markers'] += 1

    def set_force(self, force, tool: str = '') -> None:
        """Tool ``tool``'s feedback force (3,) [N] ('' the unnamed tool)."""
        with self.lock:
            self.forces_n[tool] = float(np.linalg.norm(force))
            self.messages['feedback'] += 1

    def set_step_time(self, ms: float) -> None:
        """The simulator's step time [ms] (its diagnostics' median)."""
        with self.lock:
            self.step_time_ms = float(ms)
            self.messages['diagnostics'] += 1

    def sample(self) -> None:
        """Append the latest forces, volume variation and step time to the plot histories."""
        with self.lock:
            h = self.history
            h['t'].append(time.monotonic() - self._t0)
            h['force'].append(self.force_n)
            h['volume'].append(self.volume_variation_pct)
            h['step'].append(self.step_time_ms)
            by_tool = h['force_by_tool']
            for name in self.forces_n:
                if name not in by_tool:      # NaN before this tool's first sample
                    by_tool[name] = deque([float('nan')] * (len(h['t']) - 1),
                                          maxlen=self._samples)
            for name, values in by_tool.items():
                values.append(self.forces_n.get(name, float('nan')))


class TopicView:
    """A ros_runtime node feeding a :class:`ViewState` from the simulator's topics.

    Args:
        state: where the messages go.
        node_name: the view node's name.
    """

    def __init__(self, state: ViewState, node_name: str = 'browser_view'):
        import ros_runtime as rt
        from ros_runtime.msgs import (DiagnosticArray, MarkerArray, Mesh, PointCloud2,
                                      WrenchStamped)

        from . import contract
        self.rt, self.state = rt, state
        self.node = rt.Node(node_name)
        sub = self.node.create_subscription
        sub(Mesh, 'mesh/topology', self._on_topology, rt.QOS_LATCHED)
        sub(PointCloud2, 'mesh/points', self._on_points, rt.QOS_SENSOR_DATA)
        sub(MarkerArray, contract.TOPIC_TOOL_MARKERS, self._on_markers, rt.QOS_DEFAULT)
        sub(DiagnosticArray, '/diagnostics', self._on_diagnostics, rt.QOS_DEFAULT)
        self._wrench_cls, self._contract = WrenchStamped, contract
        self._feedback = {}
        self._subscribe_feedback('')

    def _subscribe_feedback(self, tool: str) -> None:
        """Subscribe to tool ``tool``'s ``haptic/feedback`` (``<tool>/haptic/feedback``)."""
        # The feedback comes at the step rate (300 Hz): a deeper queue between spins.
        self._feedback[tool] = self.node.create_subscription(
            self._wrench_cls, self._contract.tool_topic(tool, self._contract.TOPIC_FEEDBACK),
            lambda msg: self._on_feedback(msg, tool), self.rt.QOS_SENSOR_STREAM)

    def _warn(self, what: str, exc: Exception) -> None:
        self.node.get_logger().warning(f'view: {what}: {exc}', throttle_duration_sec=5.0)

    def _on_topology(self, msg) -> None:
        try:
            self.state.set_topology(*mesh_arrays(msg))
        except ValueError as exc:
            self._warn('mesh/topology ignored', exc)

    def _on_points(self, msg) -> None:
        try:
            self.state.set_positions(cloud_positions(msg))
        except ValueError as exc:
            self._warn('mesh/points ignored', exc)

    def _on_markers(self, msg) -> None:
        self.state.set_markers(markers_from_ros(msg))

    def _on_feedback(self, msg, tool: str = '') -> None:
        f = msg.wrench.force
        self.state.set_force((f.x, f.y, f.z), tool)

    def _on_diagnostics(self, msg) -> None:
        for status in msg.status:
            if not status.name.endswith(': simulation'):
                continue
            for kv in status.values:
                if kv.key == 'step_time_ms_median':
                    try:
                        self.state.set_step_time(float(kv.value))
                    except ValueError:
                        pass

    def spin_once(self, timeout_s: float) -> None:
        """Handle what has arrived, waiting at most ``timeout_s``; then subscribe to the
        feedback of each tool the markers showed for the first time.
        """
        self.rt.spin_once(self.node, timeout_sec=timeout_s)
        with self.state.lock:
            new = [name for name in self.state.seen if name not in self._feedback]
        for name in new:
            try:
                self._subscribe_feedback(name)
            except Exception as exc:  # noqa: BLE001 - a name no topic can carry: no plot
                self._feedback[name] = None
                self._warn(f'no feedback subscription for tool {name!r}', exc)

    def close(self) -> None:
        self.node.destroy_node()


class BrowserView:
    """The viser server: the scene and the live plots, updated by :meth:`push`.

    Args:
        host: interface to serve on ('127.0.0.1': this machine only; '0.0.0.0': all).
        port: HTTP/websocket port.
        low_power: no environment map (image-based lighting), default lights only;
            for software WebGL (a headless browser, a machine without a GPU).
    """

    def __init__(self, host: str = '127.0.0.1', port: int = DEFAULT_PORT, *,
                 low_power: bool = False):
        try:
            import viser
            import viser.uplot  # noqa: F401 - the plots (checked here, used by _add_plot)
        except ImportError as exc:
            raise ImportError('the browser view needs viser: pip install -e ".[view]" '
                              f'(or pip install viser) ({exc})') from None
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.server.scene.set_up_direction('+z')
        # Shadows show nothing here that shading does not, and cost a pass per light.
        self.server.scene.configure_default_lights(enabled=True, cast_shadow=False)
        if low_power:
            self.server.scene.configure_environment_map(hdri=None)
            self.server.scene.add_light_ambient('/ambient', intensity=0.8)
        self._sent_vertices = None
        self.server.gui.configure_theme(control_width='medium', dark_mode=False)
        self._mesh = None
        self._tool_handles: dict[str, dict] = {}     # tool name -> its scene handles
        self._version = -1
        self._framed = False
        self._status = self.server.gui.add_markdown("waiting for the simulator's mesh/topology")
        self._plots = {}
        self._force_series: tuple[str, ...] = ('',)
        for order, (key, label, colour) in enumerate(
                (('force', FORCE_LABEL, 'red'), ('volume', 'volume variation [%]', 'blue'),
                 ('step', 'step time [ms]', 'green'))):
            self._plots[key] = self._add_plot(label, ((label, colour),), order=10.0 + order)

    def _add_plot(self, title: str, series, *, order: float):
        """A live plot of ``series`` ((label, colour) each) against t [s]."""
        import viser.uplot as uplot
        empty = (np.zeros(1),) + tuple(np.zeros(1) for _ in series)
        return self.server.gui.add_uplot(
            data=empty, title=title, aspect=2.0, order=order,
            scales={'x': {'time': False, 'auto': True}},
            series=(uplot.Series(label='t [s]'),) + tuple(
                uplot.Series(label=label, stroke=colour, width=2) for label, colour in series))

    def _force_plot_for(self, tools: tuple[str, ...]) -> None:
        """Remake the force plot with one series per tool when the tools change."""
        if tools == self._force_series:
            return
        order = self._plots['force'].order
        self._plots['force'].remove()
        series = [(f'|F| {name or "tool"} [N]', FORCE_PLOT_COLOURS[k % len(FORCE_PLOT_COLOURS)])
                  for k, name in enumerate(tools)]
        self._plots['force'] = self._add_plot(FORCE_LABEL, series, order=order)
        self._force_series = tools

    @property
    def port(self) -> int:
        """The port it serves on."""
        return int(self.server.get_port())

    def url(self, host: str | None = None) -> str:
        """The address to open."""
        return f'http://{host or "localhost"}:{self.port}/'

    @property
    def shown_tools(self) -> tuple[str, ...]:
        """The tools with scene handles now ('' the unnamed tool)."""
        return tuple(self._tool_handles)

    @property
    def force_series(self) -> tuple[str, ...]:
        """The tools the force plot has a line for (('',): the one plot of one tool)."""
        return self._force_series

    def client_count(self) -> int:
        """Browsers connected now."""
        return len(self.server.get_clients())

    def push(self, state: ViewState) -> None:
        """Send what changed since the last push: the surface, each tool's spheres and
        arrow, the plots.
        """
        with state.lock:
            version, faces, positions = state.version, state.faces, state.positions
            tools = {name: ToolMarkers(t.tool, t.proxy, t.arrow, t.radius_m)
                     for name, t in state.tools.items()}
            default_radius = state.tool_radius_m
            history = {k: np.asarray(v, dtype=np.float64) for k, v in state.history.items()
                       if k != 'force_by_tool'}
            force_by_tool = {name: np.asarray(v, dtype=np.float64)
                             for name, v in state.history['force_by_tool'].items()}
            forces = dict(state.forces_n)
            volume, step = state.volume_variation_pct, state.step_time_ms
            counts = dict(state.messages)
        scene = self.server.scene
        if faces is not None and version != self._version:
            vertices = positions.astype(np.float32)
            if self._mesh is None or self._mesh.faces.shape != faces.shape:
                if self._mesh is not None:
                    self._mesh.remove()
                self._mesh = scene.add_mesh_simple('/body', vertices, faces.astype(np.uint32),
                                                   color=MESH_RGB, side='double',
                                                   cast_shadow=False, receive_shadow=False)
            elif not np.array_equal(vertices, self._sent_vertices):   # a body at rest: no resend
                self._mesh.vertices = vertices
            self._sent_vertices = vertices
            self._version = version
            if not self._framed:
                self._frame(positions)
        for name in [n for n in self._tool_handles if n not in tools]:   # released
            for handle in self._tool_handles.pop(name).values():
                if handle is not None:
                    handle.remove()
        for name, markers in tools.items():
            self._show_tool(name, markers, markers.radius_m or default_radius)
        if history['t'].size >= 2:
            t = history['t']
            named = tuple(force_by_tool) if set(force_by_tool) - {''} else ('',)
            self._force_plot_for(named)
            for key, plot in self._plots.items():
                ys = ([force_by_tool.get(name, history['force']) for name in named]
                      if key == 'force' else [history[key]])
                plot.data = (t,) + tuple(np.where(np.isfinite(y), y, 0.0) for y in ys)
        if set(forces) - {''}:
            force_text = ', '.join(f'{name or "tool"} {f:.3f}' for name, f in forces.items())
            force_text = f'|F| {force_text} N'
        else:
            force_text = f'|F| {sum(forces.values()):.3f} N'
        self._status.content = (
            f'**{0 if positions is None else positions.shape[0]} nodes** · '
            f'{force_text} · volume {volume:+.4f} % · step {step:.2f} ms  \n'
            f'tools: {", ".join(n or "tool" for n in tools) or "none"}  \n'
            f'messages: {", ".join(f"{k} {v}" for k, v in counts.items())}')

    def _show_tool(self, name: str, markers: ToolMarkers, radius: float) -> None:
        """Create or move tool ``name``'s spheres, arrow and label (its scene nodes are
        ``/tool``, ``/proxy``, ``/force`` for the unnamed tool, ``/<name>/...`` else).
        """
        handles = self._tool_handles.setdefault(
            name, dict.fromkeys(('tool', 'proxy', 'arrow', 'label')))
        root = f'/{name}' if name else ''
        # The tool sinks into the body (translucent); the proxy stays on the surface.
        handles['tool'] = self._sphere(handles['tool'], f'{root}/tool', markers.tool, radius,
                                       TOOL_RGB, opacity=0.45)
        handles['proxy'] = self._sphere(handles['proxy'], f'{root}/proxy', markers.proxy,
                                        radius, PROXY_RGB)
        arrow = markers.arrow
        if arrow is not None and np.linalg.norm(arrow[1] - arrow[0]) > 1e-6:
            pts = arrow.reshape(1, 2, 3).astype(np.float32)
            if handles['arrow'] is None:
                handles['arrow'] = self.server.scene.add_arrows(
                    f'{root}/force', pts, FORCE_RGB, shaft_radius=0.3 * radius,
                    head_radius=0.6 * radius, head_length=1.2 * radius)
            else:
                handles['arrow'].points = pts
                handles['arrow'].visible = True
        elif handles['arrow'] is not None:
            handles['arrow'].visible = False
        where = markers.proxy if markers.proxy is not None else markers.tool
        if name and where is not None:                    # which hand is which
            at = tuple(float(c) for c in where + np.array([0.0, 0.0, 2.0 * radius]))
            if handles['label'] is None:
                handles['label'] = self.server.scene.add_label(f'{root}/label', name,
                                                               position=at)
            handles['label'].position = at

    def _sphere(self, handle, name, centre, radius, rgb, opacity=None):
        if centre is None:
            if handle is not None:
                handle.visible = False
            return handle
        if handle is None:
            handle = self.server.scene.add_icosphere(name, radius=radius, color=rgb,
                                                     opacity=opacity, position=tuple(centre))
        handle.position = tuple(float(c) for c in centre)
        handle.visible = True
        return handle

    def _frame(self, positions: np.ndarray) -> None:
        """Point the initial camera at the body from the front-right, a little above."""
        lo, hi = positions.min(axis=0), positions.max(axis=0)
        centre, size = 0.5 * (lo + hi), float(np.linalg.norm(hi - lo))
        if size <= 0:
            return
        cam = self.server.initial_camera
        cam.look_at = tuple(float(c) for c in centre)
        cam.position = tuple(float(c) for c in centre + size * np.array([0.5, -0.6, 0.4]))
        cam.up = (0.0, 0.0, 1.0)
        self._framed = True

    def close(self) -> None:
        self.server.stop()


def run(host: str, port: int, *, duration_s: float | None = None, rate_hz: float = 20.0,
        low_power: bool = False, announce=print) -> int:
    """Serve the view until Ctrl-C / SIGTERM (or ``duration_s``); returns the exit status."""
    import signal

    import ros_runtime as rt
    view = BrowserView(host, port, low_power=low_power)
    state = ViewState()
    topics = TopicView(state)
    announce(f'view: open {view.url("localhost" if host in ("0.0.0.0", "127.0.0.1") else host)}'
             f' (serving on {host}:{view.port}; Ctrl-C stops)', flush=True)
    stop = threading.Event()

    def on_signal(*_):
        stop.set()
    signal.signal(signal.SIGTERM, on_signal)
    period = 1.0 / rate_hz
    end = None if duration_s is None else time.monotonic() + duration_s
    next_push = time.monotonic()
    try:
        while not stop.is_set() and rt.ok() and (end is None or time.monotonic() < end):
            topics.spin_once(max(0.0, min(period, next_push - time.monotonic())))
            now = time.monotonic()
            if now >= next_push:
                state.sample()
                view.push(state)
                next_push = now + period
    except KeyboardInterrupt:
        pass
    finally:
        topics.close()
        view.close()
        rt.try_shutdown()
    return 0


def main(argv=None) -> int:
    """Entry point: ``python -m deformable_haptics_ros.view [options] [--ros-args ...]``."""
    argv = list(sys.argv[1:] if argv is None else argv)
    ros_args = []
    if '--ros-args' in argv:
        k = argv.index('--ros-args')
        argv, ros_args = argv[:k], argv[k:]
    parser = argparse.ArgumentParser(prog='python -m deformable_haptics_ros.view',
                                     description=__doc__.splitlines()[0])
    parser.add_argument('--host', default='127.0.0.1',
                        help='interface to serve on (0.0.0.0: reachable from other machines)')
    parser.add_argument('--port', type=int, default=DEFAULT_PORT, help='HTTP/websocket port')
    parser.add_argument('--duration', type=float, default=None,
                        help='stop after this many seconds (default: until Ctrl-C)')
    parser.add_argument('--rate', type=float, default=20.0, help='browser update rate [Hz]')
    parser.add_argument('--low-power', action='store_true',
                        help='no environment lighting: for browsers without a GPU')
    args = parser.parse_args(argv)
    if not 0 < args.port < 65536:
        parser.error(f'--port must be 1..65535, got {args.port}')
    if not 0 < args.rate <= 100:
        parser.error(f'--rate must be in (0, 100] Hz, got {args.rate}')
    if args.duration is not None and args.duration <= 0:
        parser.error('--duration must be positive (or left out: until Ctrl-C)')
    import ros_runtime as rt
    rt.init(args=['browser_view'] + ros_args)
    try:
        return run(args.host, args.port, duration_s=args.duration, rate_hz=args.rate,
                   low_power=args.low_power)
    except ImportError as exc:
        print(f'view: {exc}', file=sys.stderr)
        return 2
    except OSError as exc:
        print(f'view: cannot serve on {args.host}:{args.port}: {exc}; choose another --port',
              file=sys.stderr)
        return 2


if __name__ == '__main__':
    sys.exit(main())
