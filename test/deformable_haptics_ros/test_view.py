"""The browser view (deformable_haptics_ros.view): message decoding, state, and the page
itself in headless Chromium.

The browser test publishes a dented sphere, tool, proxy, force and diagnostics on the
simulator's topics over ros_runtime (Cyclone DDS: no ROS install), lets the view
subscribe to them and serve viser's web client, loads the page in headless Chromium
(Debian's ``chromium``, driven over the DevTools protocol with the ``websockets``
client viser already depends on; WebGL through SwiftShader), writes the screenshot
to the test's tmp dir (``view_screenshot.png``) and checks its pixels: the surface's
colour covers a good part of the 3D canvas, the proxy's green is there, and the page
text shows the node count and the messages received. Without chromium or viser the
browser test skips with the command that installs them (``make browser``).
"""
import base64
import io
import json
import os
import shutil
import socket
import subprocess
import tempfile
import threading
import time
import urllib.request

import numpy as np
import pytest

from deformable_haptics_ros import conversions as conv
from deformable_haptics_ros import view
from deformable_sim import shapes

msgs = pytest.importorskip('ros_runtime.msgs')

CHROMIUM_NAMES = ('chromium', 'chromium-browser', 'google-chrome')
PAGE_WAIT_S = 600.0   # software WebGL on a loaded 2-core machine renders a frame in minutes
CALL_WAIT_S = 600.0   # one DevTools call (a screenshot waits for a frame)


def dented_sphere():
    """An icosphere of 642 nodes (5 cm) with its top pressed 1.5 cm flat; rest and deformed."""
    mesh = shapes.icosphere(3, 0.05)
    rest = mesh.vertices.copy()
    deformed = rest.copy()
    top = deformed[:, 2] > 0.02
    deformed[top, 2] -= 0.5 * (deformed[top, 2] - 0.02)
    return rest, mesh.faces, deformed


def cloud_msg(positions):
    return conv.cloud_to_ros(msgs.PointCloud2(), positions, msgs.PointField)


def test_cloud_positions_reads_what_cloud_to_ros_wrote():
    rest, _, deformed = dented_sphere()
    back = view.cloud_positions(cloud_msg(deformed))
    np.testing.assert_allclose(back, deformed, atol=1e-7)      # float32 on the wire


def test_cloud_without_float_xyz_is_refused():
    msg = cloud_msg(np.zeros((4, 3)))
    msg.fields[2].datatype = 8                                  # FLOAT64
    with pytest.raises(ValueError, match="field 'z' is datatype 8, not FLOAT32"):
        view.cloud_positions(msg)
    msg = cloud_msg(np.zeros((4, 3)))
    msg.fields = msg.fields[:2]
    with pytest.raises(ValueError, match='needs x, y and z'):
        view.cloud_positions(msg)
    msg = cloud_msg(np.zeros((4, 3)))
    msg.data = bytes(msg.data)[:20]
    with pytest.raises(ValueError, match='data has 20 bytes'):
        view.cloud_positions(msg)


def test_mesh_arrays_and_volume_variation():
    rest, faces, deformed = dented_sphere()
    msg = conv.mesh_to_ros(msgs.Mesh(), rest, faces, msgs.Point, msgs.MeshTriangle)
    vertices, triangles = view.mesh_arrays(msg)
    np.testing.assert_allclose(vertices, rest)
    np.testing.assert_array_equal(triangles, faces)
    # An inscribed polyhedron: a little under 4/3 pi r^3.
    v = view.surface_volume(rest, faces)
    assert 0.97 * (4 / 3) * np.pi * 0.05 ** 3 < v < (4 / 3) * np.pi * 0.05 ** 3
    state = view.ViewState()
    state.set_topology(vertices, triangles)
    state.set_positions(deformed)
    expected = 100.0 * (view.surface_volume(deformed, faces) / v - 1.0)
    assert state.volume_variation_pct == pytest.approx(expected)
    assert state.volume_variation_pct < -1.0                  # the dent took volume
    state.set_positions(deformed[:10])                         # another mesh's points
    assert state.volume_variation_pct == pytest.approx(expected)
    assert state.messages['points'] == 2


def test_topology_with_bad_indices_is_refused():
    state = view.ViewState()
    with pytest.raises(ValueError, match=r'triangle indices outside 0..2'):
        state.set_topology(np.zeros((3, 3)), np.array([[0, 1, 3]]))


def tool_markers(name='', *, tool=(0.0, 0.0, 0.04), proxy=(0.0, 0.0, 0.05), force=(0, 0, 2.0),
                 radius_m=0.005):
    """One tool's markers as the simulator sends them (tf_frames.NodeFrames): a list."""
    from deformable_haptics_ros.tf_frames import marker_namespace
    header = msgs.Header()
    header.frame_id = 'world'
    return conv.tool_markers_to_ros(
        msgs.MarkerArray(), msgs.Marker, msgs.Point, header,
        tool=None if tool is None else np.array(tool, float), proxy=np.array(proxy, float),
        force=np.array(force, float), radius_m=radius_m, in_contact=True,
        force_scale_m_per_n=0.01, ns=marker_namespace(name)).markers


def deleted_markers(name):
    """What the simulator sends when tool ``name`` of several is released: a DELETE per id."""
    from deformable_haptics_ros.tf_frames import MARKER_IDS, marker_namespace
    out = []
    for marker_id in MARKER_IDS:
        marker = msgs.Marker()
        marker.ns, marker.id, marker.action = marker_namespace(name), marker_id, 2
        out.append(marker)
    return out


def marker_array(*parts):
    msg = msgs.MarkerArray()
    msg.markers = [m for part in parts for m in part]
    return msg


def test_markers_from_the_simulators_marker_array():
    update = view.markers_from_ros(marker_array(tool_markers()))
    assert not update.clear_all and not update.deleted and list(update.tools) == ['']
    one = update.tools['']
    np.testing.assert_allclose(one.tool, [0, 0, 0.04])
    np.testing.assert_allclose(one.proxy, [0, 0, 0.05])
    np.testing.assert_allclose(one.arrow, [[0, 0, 0.04], [0, 0, 0.06]])
    assert one.radius_m == pytest.approx(0.005)
    state = view.ViewState()
    state.set_markers(update)
    assert list(state.tools) == [''] and state.tool_radius_m == pytest.approx(0.005)
    state.set_force((0.0, 0.0, 2.0))
    header = msgs.Header()
    cleared = view.markers_from_ros(
        conv.clear_markers_to_ros(msgs.MarkerArray(), msgs.Marker, header))
    assert cleared.clear_all and not cleared.tools
    state.set_markers(cleared)
    assert state.tools == {} and state.force_n == 0.0    # released: nothing shown, no force
    # Force mode: no tool sphere, the arrow from the proxy.
    state.set_markers(view.markers_from_ros(marker_array(tool_markers(tool=None))))
    assert state.tools[''].tool is None
    np.testing.assert_allclose(state.tools[''].arrow[0], [0, 0, 0.05])


def test_two_tools_markers_are_two_tools_and_a_delete_removes_one():
    msg = marker_array(tool_markers('left', proxy=(-0.05, 0, 0.05)),
                       tool_markers('right', tool=(0.05, 0, 0.04), proxy=(0.05, 0, 0.05),
                                    radius_m=0.008))
    update = view.markers_from_ros(msg)
    assert set(update.tools) == {'left', 'right'}
    np.testing.assert_allclose(update.tools['left'].proxy, [-0.05, 0, 0.05])
    np.testing.assert_allclose(update.tools['right'].tool, [0.05, 0, 0.04])
    assert update.tools['right'].radius_m == pytest.approx(0.008)
    state = view.ViewState()
    state.set_markers(update)
    state.set_force((0.0, 0.0, 1.0), 'left')
    state.set_force((0.0, 3.0, 4.0), 'right')
    assert state.seen == ['left', 'right'] and state.force_n == pytest.approx(6.0)
    # Left released: its DELETEs and right's markers in one array, as NodeFrames sends them.
    state.set_markers(view.markers_from_ros(
        marker_array(deleted_markers('left'), tool_markers('right', proxy=(0.05, 0, 0.06)))))
    assert list(state.tools) == ['right']
    np.testing.assert_allclose(state.tools['right'].proxy, [0.05, 0, 0.06])
    assert state.forces_n == {'left': 0.0, 'right': 5.0}
    # The next arrays carry right only: left stays gone, right stays shown.
    state.set_markers(view.markers_from_ros(marker_array(tool_markers('right'))))
    assert list(state.tools) == ['right'] and state.seen == ['left', 'right']
    # Left back; a DELETEALL clears both.
    state.set_markers(view.markers_from_ros(marker_array(tool_markers('left'),
                                                         tool_markers('right'))))
    assert set(state.tools) == {'left', 'right'}
    header = msgs.Header()
    state.set_markers(view.markers_from_ros(
        conv.clear_markers_to_ros(msgs.MarkerArray(), msgs.Marker, header, ns='left/tool')))
    assert state.tools == {}


def test_marker_order_and_foreign_namespaces():
    header = msgs.Header()
    deleteall = conv.clear_markers_to_ros(msgs.MarkerArray(), msgs.Marker, header).markers
    # Markers after a DELETEALL in the same array are kept; those before it are not.
    update = view.markers_from_ros(marker_array(tool_markers('left'), deleteall,
                                                tool_markers('right')))
    assert update.clear_all and list(update.tools) == ['right']
    # A DELETE of one id (the proxy) leaves that tool's other markers.
    state = view.ViewState()
    state.set_markers(view.markers_from_ros(marker_array(tool_markers('left'))))
    state.set_markers(view.markers_from_ros(marker_array(deleted_markers('left')[1:2])))
    assert state.tools['left'].proxy is None and state.tools['left'].tool is not None
    # A namespace that is no tool's is not a tool.
    other = tool_markers('left')
    for m in other:
        m.ns = 'surface'
    assert view.markers_from_ros(marker_array(other)).tools == {}
    assert [view.tool_name_of(ns) for ns in ('tool', 'left/tool', 'a/b/tool', '/tool', 'x')] \
        == ['', 'left', 'a/b', None, None]


def test_plot_history_keeps_the_latest_samples():
    state = view.ViewState(samples=3)
    for k in range(5):
        state.set_force((0.0, 0.0, float(k)))
        state.set_step_time(0.5 * k)
        state.sample()
    assert list(state.history['force']) == [2.0, 3.0, 4.0]
    assert list(state.history['step']) == [1.0, 1.5, 2.0]
    assert list(state.history['force_by_tool']) == ['']


def test_plot_history_per_tool_and_summed():
    state = view.ViewState(samples=4)
    state.set_force((0.0, 0.0, 1.0), 'left')
    state.sample()
    state.set_force((0.0, 0.0, 2.0), 'right')
    state.sample()
    state.set_force((0.0, 0.0, 3.0), 'left')
    state.sample()
    by_tool = state.history['force_by_tool']
    assert list(by_tool['left']) == [1.0, 1.0, 3.0]
    np.testing.assert_array_equal(by_tool['right'], [np.nan, 2.0, 2.0])   # before: NaN
    assert list(state.history['force']) == [1.0, 3.0, 5.0]
    assert len(state.history['t']) == 3


def test_scene_has_handles_per_tool_and_drops_a_released_one():
    """BrowserView.push, no browser: each tool's spheres, arrow and label, and the
    force plot's line per tool; a released tool's handles go, the other's stay.
    """
    pytest.importorskip('viser', reason='no viser: pip install -e ".[view]"')
    rest, faces, deformed = dented_sphere()
    state = view.ViewState()
    state.set_topology(rest, faces)
    state.set_positions(deformed)
    server = view.BrowserView('127.0.0.1', free_port(), low_power=True)
    try:
        state.set_markers(view.markers_from_ros(marker_array(
            tool_markers('left'), tool_markers('right', proxy=(0.05, 0, 0.05)))))
        state.set_force((0.0, 0.0, 1.0), 'left')
        state.set_force((0.0, 0.0, 2.0), 'right')
        for _ in range(2):
            state.sample()
            server.push(state)
        assert server.shown_tools == ('left', 'right')
        assert server.force_series == ('left', 'right')
        assert server._status.content.count('|F| left 1.000, right 2.000 N') == 1
        state.set_markers(view.markers_from_ros(
            marker_array(deleted_markers('left'), tool_markers('right'))))
        state.sample()
        server.push(state)
        assert server.shown_tools == ('right',)
        assert 'tools: right' in server._status.content
    finally:
        server.close()


def test_topic_view_subscribes_to_each_tools_feedback(domain_id):
    """Over DDS: two tools' markers make the view subscribe to left/ and right/haptic/
    feedback, and each tool's force lands under its name.
    """
    import ros_runtime as rt
    from ros_graph import joined_domain, spin_until

    from deformable_haptics_ros import contract
    state = view.ViewState()
    with joined_domain(domain_id, 'view_tools_test'):
        node = rt.Node('fake_bimanual_simulator')
        markers = node.create_publisher(msgs.MarkerArray, contract.TOPIC_TOOL_MARKERS,
                                        rt.QOS_DEFAULT)
        feedback = {name: node.create_publisher(
            msgs.WrenchStamped, contract.tool_topic(name, contract.TOPIC_FEEDBACK),
            rt.QOS_SENSOR_DATA) for name in ('left', 'right')}
        topics = view.TopicView(state)
        try:
            def send():
                topics.spin_once(0.01)
                markers.publish(marker_array(tool_markers('left'), tool_markers('right')))
                for name, fz in (('left', 1.0), ('right', 2.0)):
                    wrench = msgs.WrenchStamped()
                    conv.wrench_to_ros(wrench, (0.0, 0.0, fz))
                    feedback[name].publish(wrench)
            both = lambda: {'left', 'right'} <= set(state.forces_n)
            assert spin_until(node, both, timeout_s=60.0, each=send), \
                f'forces {state.forces_n}, {state.messages}'
        finally:
            topics.close()
            node.destroy_node()
    assert state.forces_n['left'] == 1.0 and state.forces_n['right'] == 2.0
    assert {'left', 'right'} <= set(state.tools)


def test_bad_command_line_is_refused(capsys):
    with pytest.raises(SystemExit) as exc:
        view.main(['--port', '0'])
    assert exc.value.code == 2
    assert '--port must be 1..65535' in capsys.readouterr().err


# --- the page in headless Chromium ------------------------------------------------------

def find_chromium():
    for name in (os.environ.get('CHROMIUM'),) + CHROMIUM_NAMES:
        if name and shutil.which(name):
            return shutil.which(name)
    return None


def free_port() -> int:
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


class DevTools:
    """One page of a headless Chromium, driven over the DevTools protocol (a websocket)."""

    def __init__(self, executable, user_dir, log_path, size=(960, 600)):
        from websockets.sync.client import connect
        self.log = open(log_path, 'w')
        self.proc = subprocess.Popen(
            [executable, '--headless=new', '--no-sandbox', '--disable-dev-shm-usage',
             '--use-angle=swiftshader', '--enable-unsafe-swiftshader', '--ignore-gpu-blocklist',
             '--no-first-run', '--no-default-browser-check', '--disable-extensions',
             '--disable-background-networking', f'--user-data-dir={user_dir}',
             '--remote-debugging-port=0', f'--window-size={size[0]},{size[1]}', 'about:blank'],
            stdout=self.log, stderr=subprocess.STDOUT, start_new_session=True)
        port_file = os.path.join(user_dir, 'DevToolsActivePort')
        deadline = time.monotonic() + 120.0
        while not (os.path.exists(port_file) and open(port_file).read().strip()):
            if self.proc.poll() is not None or time.monotonic() > deadline:
                self.close()
                raise RuntimeError(f'chromium did not start; its log: {log_path}')
            time.sleep(0.2)
        port = int(open(port_file).read().split()[0])
        with urllib.request.urlopen(f'http://127.0.0.1:{port}/json/list', timeout=30) as r:
            page = next(t for t in json.load(r) if t['type'] == 'page')
        self.ws = connect(page['webSocketDebuggerUrl'], max_size=None, open_timeout=60)
        self.count = 0

    def call(self, method, timeout_s=CALL_WAIT_S, **params):
        self.count += 1
        self.ws.send(json.dumps({'id': self.count, 'method': method, 'params': params}))
        deadline = time.monotonic() + timeout_s
        while True:
            reply = json.loads(self.ws.recv(timeout=max(0.1, deadline - time.monotonic())))
            if reply.get('id') == self.count:
                if 'error' in reply:
                    raise RuntimeError(f'{method}: {reply["error"]}')
                return reply['result']

    def screenshot(self) -> bytes:
        return base64.b64decode(self.call('Page.captureScreenshot', format='png')['data'])

    def text(self) -> str:
        result = self.call('Runtime.evaluate', expression='document.body.innerText')
        return result['result'].get('value', '')

    def close(self):
        if getattr(self, 'ws', None) is not None:
            self.ws.close()
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.log.close()


def colour_share(png: bytes, rgb, *, region=(0.0, 0.55), hue_tol_deg=9.0, min_sat=0.3):
    """Share of the pixels in the horizontal band ``region`` (fractions of the width)
    whose hue is within ``hue_tol_deg`` of ``rgb``'s, saturation >= min_sat (lit surfaces
    keep their hue while shading changes brightness), and the pixel count.
    """
    import matplotlib.colors as mcolors
    import matplotlib.image as mpimg
    image = mpimg.imread(io.BytesIO(png), format='png')[..., :3]
    w = image.shape[1]
    band = image[:, int(region[0] * w):int(region[1] * w)]
    hsv = mcolors.rgb_to_hsv(band)
    target = mcolors.rgb_to_hsv(np.array(rgb, dtype=float) / 255.0)
    dh = np.abs(hsv[..., 0] - target[0])
    dh = np.minimum(dh, 1.0 - dh) * 360.0
    hit = (dh <= hue_tol_deg) & (hsv[..., 1] >= min_sat) & (hsv[..., 2] >= 0.2)
    return float(hit.mean()), int(hit.sum())


@pytest.fixture
def browser(tmp_path):
    exe = find_chromium()
    if exe is None:
        pytest.skip('no chromium: install it with `make browser` '
                    '(apt-get install -y chromium, as root)')
    pytest.importorskip('viser', reason='no viser: pip install -e ".[view]"')
    user_dir = tempfile.mkdtemp(prefix='chromium-', dir=tmp_path)
    tools = DevTools(exe, user_dir, tmp_path / 'chromium.log')
    yield tools
    tools.close()


def publish_scene(node, rest, faces, deformed):
    """Publishers of the simulator's view topics; returns a function that sends one round."""
    import ros_runtime as rt
    from deformable_haptics_ros import contract
    topology = node.create_publisher(msgs.Mesh, 'mesh/topology', rt.QOS_LATCHED)
    topology.publish(conv.mesh_to_ros(msgs.Mesh(), rest, faces, msgs.Point, msgs.MeshTriangle))
    points = node.create_publisher(msgs.PointCloud2, 'mesh/points', rt.QOS_SENSOR_DATA)
    markers = node.create_publisher(msgs.MarkerArray, contract.TOPIC_TOOL_MARKERS,
                                    rt.QOS_DEFAULT)
    feedback = node.create_publisher(msgs.WrenchStamped, contract.TOPIC_FEEDBACK,
                                     rt.QOS_SENSOR_DATA)
    diagnostics = node.create_publisher(msgs.DiagnosticArray, '/diagnostics', rt.QOS_DEFAULT)
    top = float(deformed[:, 2].max())

    def send():
        header = msgs.Header()
        header.frame_id = 'world'
        points.publish(cloud_msg(deformed))
        markers.publish(conv.tool_markers_to_ros(
            msgs.MarkerArray(), msgs.Marker, msgs.Point, header,
            tool=np.array([0.0, 0.0, top - 0.004]), proxy=np.array([0.0, 0.0, top + 0.008]),
            force=np.array([0.0, 0.0, 1.5]), radius_m=0.008, in_contact=True,
            force_scale_m_per_n=0.02))
        wrench = msgs.WrenchStamped()
        conv.wrench_to_ros(wrench, (0.0, 0.0, 1.5))
        feedback.publish(wrench)
        status = msgs.DiagnosticStatus()
        status.name = 'simulator: simulation'
        conv.diagnostic_values_to_ros(status, {'step_time_ms_median': 0.8}, msgs.KeyValue)
        array = msgs.DiagnosticArray()
        array.status = [status]
        diagnostics.publish(array)
    return send


@pytest.mark.slow
def test_page_shows_the_deformed_mesh_tool_and_plots(browser, tmp_path, domain_id):
    from ros_graph import joined_domain
    rest, faces, deformed = dented_sphere()
    state = view.ViewState()
    with joined_domain(domain_id, 'view_test'):
        import ros_runtime as rt
        node = rt.Node('fake_simulator')
        send = publish_scene(node, rest, faces, deformed)
        topics = view.TopicView(state)
        server = view.BrowserView('127.0.0.1', free_port(), low_power=True)
        stop = threading.Event()

        def pump():              # what view.run does (spin, sample, push), at 4 Hz
            last = 0.0
            while not stop.is_set():
                topics.spin_once(0.02)
                rt.spin_once(node, timeout_sec=0.0)
                if time.monotonic() - last > 0.25:
                    last = time.monotonic()
                    send()
                    state.sample()
                    server.push(state)
        worker = threading.Thread(target=pump, daemon=True)
        worker.start()
        try:
            deadline = time.monotonic() + 120.0
            while state.messages['points'] == 0 or state.messages['topology'] == 0:
                assert time.monotonic() < deadline, f'no mesh over DDS: {state.messages}'
                time.sleep(0.1)
            browser.call('Page.enable')
            browser.call('Page.navigate', url=server.url('127.0.0.1'))
            shot, share, green, text = b'', 0.0, 0, ''
            deadline = time.monotonic() + PAGE_WAIT_S
            while time.monotonic() < deadline:
                time.sleep(0.5)
                shot = browser.screenshot()
                share, _ = colour_share(shot, view.MESH_RGB)
                _, green = colour_share(shot, view.PROXY_RGB, hue_tol_deg=15.0)
                text = browser.text()
                # The scene first, the panel's plots after it: until both are on the page.
                if share > 0.02 and green > 30 and '642 nodes' in text \
                        and 'volume variation [%]' in text and 'step time [ms]' in text \
                        and server.client_count() > 0:
                    break
            path = tmp_path / 'view_screenshot.png'
            path.write_bytes(shot)
            print(f'screenshot: {path}')
        finally:
            stop.set()
            worker.join(timeout=10)
            server.close()
            topics.close()
            node.destroy_node()
    assert shot[:8] == b'\x89PNG\r\n\x1a\n', 'Chromium returned no PNG'
    assert '642 nodes' in text, f'page text without the mesh status: {text[:400]!r}'
    assert 'volume variation [%]' in text and 'step time [ms]' in text, text[:400]
    # The surface (lit: same hue, varying brightness) fills a good part of the canvas...
    assert share > 0.02, f'mesh colour on {100 * share:.2f} % of the canvas; see {path}'
    # ...and the proxy sphere (green) sits on it.
    assert green > 30, f'{green} proxy-green pixels; see {path}'
    assert state.volume_variation_pct < -1.0
