"""deformable_sim.scene with several tools: one body, one step, a reply per tool."""
import numpy as np
import pytest

from deformable_sim.model import Control, Material
from deformable_sim.scene import BodySpec, Scene, build_body, merge_attachments

DT = 1.0 / 300.0
RADIUS = 0.05
OPTIONS = {'newton_iterations': 1, 'cg_tolerance': 1e-3}
LEFT_IN = np.array([-(RADIUS - 0.003), 0.0, 0.0])    # tool centre 8 mm into the -x side (r = 5 mm)
RIGHT_IN = -LEFT_IN                                   # the same on the +x side
LEFT_OUT = np.array([-(RADIUS + 0.05), 0.0, 0.0])
RIGHT_OUT = -LEFT_OUT


@pytest.fixture(scope='module')
def model():
    return build_body(BodySpec(subdivisions=2, size_m=RADIUS),
                      Material.tissue(gravity_m_s2=(0.0, 0.0, 0.0)))


def _scene(model, names=('left', 'right'), **kwargs):
    return Scene(model, integrator='implicit_euler', integrator_options=OPTIONS,
                 tool_names=names, **kwargs)


def _run(scene, inputs, steps=15):
    for _ in range(steps):
        replies = scene.step_tools([(p, None) for p in inputs], DT)
    return replies


def _opposes(reply, inward):
    """The reply's force pushes its tool back out: against the direction it pressed in."""
    f = reply.force_device
    return reply.in_contact and float(f @ inward) < -0.9 * float(np.linalg.norm(f)) < 0.0


def test_both_press_and_each_force_opposes_its_own_tool(model):
    scene = _scene(model)
    left, right = _run(scene, (LEFT_IN, RIGHT_IN))
    assert _opposes(left, np.array([1.0, 0.0, 0.0]))     # left pressed along +x
    assert _opposes(right, np.array([-1.0, 0.0, 0.0]))   # right along -x
    assert left.proxy_device[0] < LEFT_IN[0] and right.proxy_device[0] > RIGHT_IN[0]
    # Both sides are pressed in, in the one body.
    q, rest = scene.sim.state.particle_q, model.particle_rest_q
    assert q[:, 0].min() > rest[:, 0].min() and q[:, 0].max() < rest[:, 0].max()
    # The simulation's springs are both tools' together.
    nodes = scene.sim.control.attach_nodes
    assert np.any(q[nodes, 0] < 0.0) and np.any(q[nodes, 0] > 0.0)
    assert set(nodes) == set(scene.tools[0].control.attach_nodes) | set(
        scene.tools[1].control.attach_nodes)
    assert scene.counters.steps == 15 and scene.counters.contact_replies == 30
    assert scene.summary()['tools']['right']['contact_replies'] == 15


def test_a_free_tool_gets_no_force_while_the_other_presses(model):
    scene = _scene(model)
    left, right = _run(scene, (LEFT_IN, RIGHT_OUT))
    assert _opposes(left, np.array([1.0, 0.0, 0.0]))
    assert right.answered and not right.in_contact
    np.testing.assert_array_equal(right.force_device, 0.0)
    np.testing.assert_array_equal(right.proxy_device, RIGHT_OUT)      # the proxy is the tool
    assert right.contact is not None and not right.contact.in_contact


def test_releasing_one_tool_leaves_the_others_contact(model):
    scene = _scene(model)
    _run(scene, (LEFT_IN, RIGHT_IN))
    left, right = _run(scene, (LEFT_IN, None), steps=3)
    assert not right.answered and scene.tools[1].contact.proxy is None
    assert _opposes(left, np.array([1.0, 0.0, 0.0]))
    q = scene.sim.state.particle_q
    np.testing.assert_array_equal(scene.sim.control.attach_nodes,
                                  scene.tools[0].control.attach_nodes)
    assert np.all(q[scene.sim.control.attach_nodes, 0] < 0.0)     # only the left side's
    left, right = _run(scene, (None, None), steps=1)
    assert not left.answered and not right.answered
    assert scene.sim.control.attach_nodes.size == 0


def test_merged_springs_pull_as_the_springs_apart():
    n, q = 5, np.random.default_rng(0).normal(size=(5, 3))
    a, b, out = (Control(np.zeros((n, 3))) for _ in range(3))
    a.set_attachments([1, 2], [[0.1, 0.0, 0.0], [0.0, 0.2, 0.0]], [100.0, 50.0])
    b.set_attachments([2, 4], [[0.0, 0.0, 0.3], [0.4, 0.0, 0.0]], [150.0, 10.0])
    merge_attachments([a, b], out)
    assert list(out.attach_nodes) == [1, 2, 4]        # node 2 once, with both springs

    def force(*controls):
        f = np.zeros((n, 3))
        for c in controls:
            np.add.at(f, c.attach_nodes,
                      c.attach_stiffness[:, None] * (c.attach_target - q[c.attach_nodes]))
        return f

    np.testing.assert_allclose(force(out), force(a, b), atol=1e-12)
    np.testing.assert_allclose(out.attach_stiffness, [100.0, 200.0, 10.0])
    merge_attachments([a, Control(np.zeros((n, 3)))], out)     # one with springs: as is
    np.testing.assert_array_equal(out.attach_target, a.attach_target)
    merge_attachments([Control(np.zeros((n, 3)))], out)
    assert out.attach_nodes.size == 0


def test_one_tool_scene_steps_as_before(model):
    plain, listed = (Scene(model, integrator='implicit_euler', integrator_options=OPTIONS)
                     for _ in range(2))
    assert [t.name for t in plain.tools] == [''] and plain.tool is plain.tools[0].contact
    for device in (RIGHT_OUT, RIGHT_IN, RIGHT_IN, None, RIGHT_IN):
        a = plain.step(device, None, DT)
        (b,) = listed.step_tools([(device, None)], DT)
        assert a.answered == b.answered and a.in_contact == b.in_contact
        if a.answered:
            np.testing.assert_array_equal(a.force_device, b.force_device)
            np.testing.assert_array_equal(a.proxy_device, b.proxy_device)
    np.testing.assert_array_equal(plain.sim.state.particle_q, listed.sim.state.particle_q)


def test_each_tool_has_its_own_coupling_offset_and_settings(model):
    # The right device's origin sits 0.1 m along +x in the scene: it presses the +x side
    # from device x = RIGHT_IN - 0.1, and its reply comes back in its own device frame.
    scene = _scene(model, tool_offsets_m=[[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]])
    scene.set_coupling_stiffness(800.0, tool='right')
    assert [t.contact.k_coupling for t in scene.tools] == [200.0, 800.0]
    right_device = RIGHT_IN - np.array([0.1, 0.0, 0.0])
    left, right = _run(scene, (LEFT_OUT, right_device))
    assert _opposes(right, np.array([-1.0, 0.0, 0.0])) and not left.in_contact
    np.testing.assert_allclose(right.force_device, 800.0 * (right.proxy_device - right_device))
    assert right.contact.in_contact
    np.testing.assert_allclose(right.contact.tool_position, right_device, atol=1e-12)
    scene.configure(tool_radius_m=0.004)                 # the node's tool.* set: every tool
    assert [t.contact.radius for t in scene.tools] == [0.004, 0.004]
    assert all(t.contact.model is scene.model for t in scene.tools)
    scene.set_coupling_stiffness(300.0)                  # no tool named: every tool
    assert [t.contact.k_coupling for t in scene.tools] == [300.0, 300.0]


def test_bad_tool_arguments_are_refused(model):
    with pytest.raises(ValueError, match="'left' is used twice"):
        _scene(model, names=('left', 'left'))
    with pytest.raises(ValueError, match='at least one tool'):
        _scene(model, names=())
    with pytest.raises(ValueError, match='tool_offsets_m must be 2'):
        _scene(model, tool_offsets_m=[[0.0, 0.0, 0.0]])
    scene = _scene(model)
    with pytest.raises(ValueError, match='2 tools, 1 pairs'):
        scene.step_tools([(LEFT_IN, None)], DT)
    with pytest.raises(ValueError, match='use|step_tools'):
        scene.step(LEFT_IN, None, DT)
    with pytest.raises(ValueError, match="no tool named 'middle'"):
        scene.set_coupling_stiffness(300.0, tool='middle')


def test_refinement_keeps_every_tool_pressing(model):
    scene = _scene(model)
    _run(scene, (LEFT_IN, RIGHT_IN), steps=5)
    proxies = [t.contact.proxy.copy() for t in scene.tools]
    done = scene.refine(0.01, centre=[RADIUS, 0.0, 0.0])
    assert done.added > 0
    for tool, proxy in zip(scene.tools, proxies):
        assert tool.contact.model is scene.model
        assert tool.control.particle_f.shape == (scene.model.particle_count, 3)
        np.testing.assert_array_equal(tool.contact.proxy, proxy)    # kept across
    left, right = _run(scene, (LEFT_IN, RIGHT_IN), steps=2)
    assert _opposes(left, np.array([1.0, 0.0, 0.0]))
    assert _opposes(right, np.array([-1.0, 0.0, 0.0]))


def test_in_force_mode_each_tool_pushes_its_nearest_node(model):
    scene = _scene(model, interaction='force')
    push = np.array([0.2, 0.0, 0.0])
    left, right = scene.step_tools([(LEFT_OUT, push), (RIGHT_OUT, None)], DT)
    assert left.answered and not right.answered              # no force: nothing to answer
    np.testing.assert_array_equal(left.force_device, -push)
    left, right = scene.step_tools([(LEFT_OUT, push), (RIGHT_OUT, -push)], DT)
    np.testing.assert_array_equal(right.force_device, push)
    assert left.proxy_device[0] < 0.0 < right.proxy_device[0]    # the node of its own side
    pushed = scene.sim.control.active                          # both nodes, at once
    assert pushed.size == 2 and sorted(np.sign(model.particle_rest_q[pushed, 0])) == [-1, 1]
