"""rviz/teleop.rviz names our topics and frames; the surface marker is coloured by displacement.

The config is parsed as the YAML RViz2 reads: its displays must subscribe to the
simulator's topics with a QoS that matches the publishers (a reliable display never
hears the best-effort mesh/points), and its fixed frame must be the scene frame.
"""
import ast
import pathlib

import numpy as np
import pytest
import yaml

import ros_runtime as rt
from ros_runtime.msgs import ColorRGBA, Marker, MarkerArray, Point

from deformable_haptics_ros import contract
from deformable_haptics_ros import conversions as conv
from deformable_haptics_ros.simulator_parameters import PARAMETERS
from deformable_sim.shapes import irregular_sphere
from repo_paths import ROOT

RVIZ = pathlib.Path(ROOT) / 'rviz' / 'teleop.rviz'
OURS = 'rviz_default_plugins/'


@pytest.fixture(scope='module')
def config():
    return yaml.safe_load(RVIZ.read_text())


def _displays(config, kind):
    return [d for d in config['Visualization Manager']['Displays']
            if d['Class'] == OURS + kind]


def _one(config, kind):
    found = _displays(config, kind)
    assert len(found) == 1, f'{kind}: {len(found)} displays'
    assert found[0]['Enabled'] is True
    return found[0]


def test_fixed_frame_is_the_scene_frame(config):
    assert config['Visualization Manager']['Global Options']['Fixed Frame'] == \
        contract.SCENE_FRAME == PARAMETERS['scene_frame'].default


@pytest.mark.parametrize('kind, topic, reliability', [
    ('Marker', '/mesh/marker', {'Reliable', 'Best Effort'}),       # QOS_DEFAULT publisher
    ('PointCloud2', '/mesh/points', {'Best Effort'}),              # QOS_SENSOR_DATA publisher
    ('MarkerArray', '/' + contract.TOPIC_TOOL_MARKERS, {'Reliable', 'Best Effort'}),
])
def test_displays_read_our_topics_with_a_matching_qos(config, kind, topic, reliability):
    topic_qos = _one(config, kind)['Topic']
    assert topic_qos['Value'] == topic
    assert topic_qos['Reliability Policy'] in reliability
    assert topic_qos['Durability Policy'] == 'Volatile'   # the publishers are volatile


def test_marker_namespaces_are_the_ones_we_publish(config):
    assert _one(config, 'Marker')['Namespaces'] == {'deformable': True}
    assert _one(config, 'MarkerArray')['Namespaces'] == {'tool': True}


def test_tf_display_shows_the_device_and_tool_frames(config):
    tf = _one(config, 'TF')
    assert tf['Frames']['All Enabled'] is True
    tree = tf['Tree'][contract.SCENE_FRAME]
    assert {contract.DEVICE_FRAME, PARAMETERS['tf.tool_frame'].default,
            PARAMETERS['tf.proxy_frame'].default} == set(tree)


def test_setup_installs_the_rviz_folder():
    tree = ast.parse((pathlib.Path(ROOT) / 'setup.py').read_text())
    joined = [ast.unparse(node) for node in ast.walk(tree) if isinstance(node, ast.Tuple)]
    assert any("'rviz'" in text and "glob('rviz/*.rviz')" in text for text in joined), joined


# --- the surface marker's colours -------------------------------------------------------

@pytest.fixture(scope='module')
def surface():
    body = irregular_sphere(2)
    return np.asarray(body.vertices, float), np.asarray(body.faces)


def test_displacement_levels_run_from_rest_to_full_scale():
    rest = np.zeros((4, 3))
    moved = rest + np.array([[0, 0, 0], [0.005, 0, 0], [0, 0.01, 0], [0, 0, -0.5]])
    levels = conv.displacement_levels(moved, rest, full_scale_m=0.01)
    assert levels.tolist() == [0, 128, 255, 255]          # half way, full scale, clipped
    with pytest.raises(ValueError, match='full scale'):
        conv.displacement_levels(moved, rest, full_scale_m=0.0)
    with pytest.raises(ValueError, match='do not match'):
        conv.displacement_levels(moved, rest[:3], full_scale_m=0.01)


def test_palette_runs_dark_to_bright_and_is_opaque():
    palette = conv.displacement_palette(ColorRGBA)
    assert len(palette) == conv.DISPLACEMENT_LEVELS
    assert conv.displacement_palette(ColorRGBA) is palette               # made once
    luminance = [0.2126 * c.r + 0.7152 * c.g + 0.0722 * c.b for c in palette]
    assert all(b > a for a, b in zip(luminance, luminance[1:]))        # monotonic
    assert {c.a for c in palette} == {1.0}


def test_surface_colours_follow_each_corners_node(surface):
    rest, faces = surface
    q = rest.copy()
    pushed = int(np.argmax(rest[:, 2]))                  # the top node, 1 cm down
    q[pushed, 2] -= 0.01
    msg = conv.marker_to_ros(Marker(), q, faces, Point, rest_positions=rest,
                             full_scale_m=0.01, color_cls=ColorRGBA)
    palette = conv.displacement_palette(ColorRGBA)
    corners = faces.reshape(-1)
    assert len(msg.colors) == len(msg.points) == corners.size    # one colour per vertex
    for k, node in enumerate(corners):
        assert msg.colors[k] is palette[-1 if node == pushed else 0]
        np.testing.assert_allclose([msg.points[k].x, msg.points[k].y, msg.points[k].z], q[node])
    if rt.backend() == 'cyclonedds':     # and it survives the wire
        wire = Marker.deserialize(msg.serialize())
        assert len(wire.colors) == corners.size
        assert wire.colors[list(corners).index(pushed)].r == pytest.approx(palette[-1].r)


def test_refilling_a_marker_reuses_its_points(surface):
    rest, faces = surface
    msg = conv.marker_to_ros(Marker(), rest, faces, Point, rest_positions=rest,
                             color_cls=ColorRGBA)
    first = list(msg.points)
    moved = rest + 0.002
    conv.marker_to_ros(msg, moved, faces, Point, rest_positions=rest, color_cls=ColorRGBA)
    assert all(a is b for a, b in zip(msg.points, first))      # the same objects, refilled
    np.testing.assert_allclose([msg.points[0].x, msg.points[0].y, msg.points[0].z],
                               moved[faces[0, 0]])
    # A refined surface (more faces) gets new points; without rest positions, no colours.
    conv.marker_to_ros(msg, rest, np.vstack([faces, faces[:2]]), Point)
    assert len(msg.points) == 3 * (len(faces) + 2) and msg.colors == []
    with pytest.raises(ValueError, match='color_cls'):
        conv.marker_to_ros(msg, rest, faces, Point, rest_positions=rest)


def test_tool_markers_without_a_tool_show_the_proxy_and_arrow():
    header = Marker().header
    header.frame_id = 'world'
    msg = conv.tool_markers_to_ros(
        MarkerArray(), Marker, Point, header, tool=None, proxy=(0.0, 0.0, 0.05),
        force=(0.0, 0.0, 2.0), radius_m=0.004, in_contact=False, force_scale_m_per_n=0.01)
    proxy, arrow = msg.markers
    assert (proxy.id, arrow.id) == (1, 2)
    assert proxy.color.b > proxy.color.g                                 # blue: no contact
    assert [(p.x, p.y, p.z) for p in arrow.points] == [(0.0, 0.0, 0.05),
                                                       (0.0, 0.0, pytest.approx(0.07))]
    with pytest.raises(ValueError, match='force'):
        conv.tool_markers_to_ros(MarkerArray(), Marker, Point, header, tool=None,
                                 proxy=(0.0, 0.0, 0.0), force=(np.nan, 0.0, 0.0),
                                 radius_m=0.004, in_contact=False, force_scale_m_per_n=0.01)
