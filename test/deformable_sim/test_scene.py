"""deformable_sim.scene: a step takes the latest device inputs and answers in the device frame."""
import numpy as np
import pytest

from deformable_sim.model import Material, Scheme
from deformable_sim.scene import (BodySpec, Interaction, Scene, Shape, StepReply, build_body)
from deformable_sim.transform import DeviceToScene

DT = 1.0 / 300.0
RADIUS = 0.05
OPTIONS = {'newton_iterations': 1, 'cg_tolerance': 1e-3}
INSIDE = np.array([0.0, 0.0, RADIUS - 0.003])       # tool centre 8 mm into the top (r = 5 mm)
ABOVE = np.array([0.0, 0.0, RADIUS + 0.05])


@pytest.fixture(scope='module')
def model():
    return build_body(BodySpec(subdivisions=2, size_m=RADIUS),
                      Material.tissue(gravity_m_s2=(0.0, 0.0, 0.0)))


def _scene(model, **kwargs):
    model.inner_anchor[:] = model.particle_rest_q       # a floating scene may have moved them
    return Scene(model, integrator='implicit_euler', integrator_options=OPTIONS, **kwargs)


def _press(scene, device=INSIDE, steps=20):
    for _ in range(steps):
        reply = scene.step(device, None, DT)
    return reply


def test_contact_pushes_the_tool_back_out_along_the_normal(model):
    scene = _scene(model, coupling_stiffness_n_per_m=200.0)
    free = scene.step(ABOVE, None, DT)
    assert free.answered and not free.in_contact
    np.testing.assert_array_equal(free.force_device, 0.0)
    np.testing.assert_allclose(free.proxy_device, ABOVE, atol=1e-12)   # the proxy is the tool
    reply = _press(scene)
    assert isinstance(reply, StepReply) and reply.answered and reply.in_contact
    assert reply.problem == '' and reply.stats is not None
    # The god-object stays outside: the force opposes the penetration (+z, up).
    assert reply.proxy_device[2] > INSIDE[2]
    assert reply.force_device[2] > 0.0
    assert reply.force_device[2] / np.linalg.norm(reply.force_device) > 0.9
    # haptic/feedback is k (proxy - tool), with the coupling the bridge announced.
    np.testing.assert_allclose(reply.force_device, 200.0 * (reply.proxy_device - INSIDE))
    # The surface under the tool moved in.
    assert scene.sim.state.particle_q[:, 2].max() < model.particle_rest_q[:, 2].max()
    assert scene.counters.steps == 21 and scene.counters.contact_replies == 20


def test_coupling_stiffness_scales_the_reply(model):
    soft, stiff = _scene(model), _scene(model)
    stiff.set_coupling_stiffness(800.0)
    assert stiff.coupling_stiffness_n_per_m == 800.0
    f_soft, f_stiff = _press(soft, steps=1), _press(stiff, steps=1)
    assert f_stiff.force_device[2] > f_soft.force_device[2] > 0.0
    for bad in (0.0, -5.0, float('nan')):
        with pytest.raises(ValueError, match='coupling_stiffness'):
            stiff.set_coupling_stiffness(bad)
    assert stiff.coupling_stiffness_n_per_m == 800.0


def test_no_fresh_pose_releases_the_tool(model):
    scene = _scene(model)
    _press(scene)
    assert scene.sim.control.attach_nodes.size > 0
    released = scene.step(None, None, DT)
    assert not released.answered and released.proxy_device is None
    assert scene.sim.control.attach_nodes.size == 0 and scene.tool.proxy is None
    for _ in range(100):
        scene.step(None, None, DT)
    # Back out of contact, the next pose above the body feels nothing.
    reply = scene.step(ABOVE, None, DT)
    assert not reply.in_contact
    np.testing.assert_array_equal(reply.force_device, 0.0)


def test_refine_keeps_the_state_and_the_contact_near_the_tool(model):
    scene = _scene(model)
    before = _press(scene)
    q = scene.sim.state.particle_q.copy()
    n_old = scene.model.particle_count
    done = scene.refine(0.012)
    assert done.added > 0 and scene.model.particle_count == n_old + done.added
    np.testing.assert_allclose(done.centre, scene.tool.proxy)      # around the proxy
    assert np.array_equal(scene.sim.state.particle_q[:n_old], q)   # old nodes: bit for bit
    assert scene.tool.model is scene.model and scene.sim.model is scene.model
    assert scene.sim.control.particle_f.shape == (scene.model.particle_count, 3)
    after = scene.step(INSIDE, None, DT)
    assert after.in_contact
    np.testing.assert_allclose(after.force_device, before.force_device, rtol=0.2)
    assert scene.counters.refinements == 1
    assert np.all(np.isfinite(scene.sim.state.particle_q))


def test_refine_far_from_the_body_adds_nothing(model):
    scene = _scene(model)
    done = scene.refine(0.001, centre=(1.0, 1.0, 1.0))
    assert done.added == 0 and scene.model is model


def test_reset_puts_the_body_back_at_rest(model):
    scene = _scene(model)
    _press(scene)
    scene.reset()
    np.testing.assert_array_equal(scene.sim.state.particle_q, model.particle_rest_q)
    np.testing.assert_array_equal(scene.sim.state.particle_qd, 0.0)
    assert scene.sim.control.attach_nodes.size == 0 and scene.tool.proxy is None
    assert scene.last_proxy is None


def test_force_mode_pushes_the_nearest_node(model):
    scene = _scene(model, interaction='force')
    assert scene.interaction is Interaction.FORCE
    top = int(np.argmax(model.particle_rest_q[:, 2]))
    push = np.array([0.0, 0.0, -0.3])
    first = scene.step(ABOVE, push, DT)
    assert first.answered and first.in_contact
    np.testing.assert_array_equal(first.force_device, -push)        # the reaction on the hand
    np.testing.assert_array_equal(first.proxy_device, model.particle_rest_q[top])  # where
    for _ in range(20):
        scene.step(ABOVE, push, DT)
    assert scene.sim.state.particle_q[:, 2].max() < model.particle_rest_q[top, 2] - 1e-4
    # A force with no pose says nowhere to push: nothing applied, nothing answered.
    assert not scene.step(None, push, DT).answered
    assert scene.sim.control.empty


def test_replies_are_in_the_device_frame(model):
    # Device frame turned 90 degrees about z, half scale, 10 cm below the scene origin.
    transform = DeviceToScene(translation=(0.0, 0.0, 0.1),
                              rotation_xyzw=(0.0, 0.0, np.sqrt(0.5), np.sqrt(0.5)), scale=0.5)
    device = transform.point_to_device(INSIDE)
    scene = _scene(model, transform=transform)
    reply = _press(scene, device)
    plain = _press(_scene(model))
    np.testing.assert_allclose(transform.point_to_scene(reply.proxy_device), plain.proxy_device,
                               atol=1e-9)
    np.testing.assert_allclose(transform.force_to_scene(reply.force_device), plain.force_device,
                               rtol=1e-6, atol=1e-9)


def test_configure_applies_all_or_nothing(model):
    scene = _scene(model)
    _press(scene, steps=5)
    tool, sim, q = scene.tool, scene.sim, scene.sim.state.particle_q.copy()
    with pytest.raises(ValueError, match='radius_m'):
        scene.configure(material=Material.tissue(inner_modulus_pa=9000.0), tool_radius_m=-1.0)
    with pytest.raises(ValueError, match='cg_tolerance'):
        scene.configure(contact_stiffness_n_per_m=10.0, integrator_options={'cg_tolerance': 2.0})
    assert scene.tool is tool and scene.sim is sim
    assert scene.model.material.inner_modulus_pa == 3000.0
    scene.configure(material=Material.tissue(inner_modulus_pa=9000.0,
                                             gravity_m_s2=(0.0, 0.0, 0.0)),
                    tool_radius_m=0.004, integrator_options={'newton_iterations': 2})
    assert scene.model.material.inner_modulus_pa == 9000.0
    np.testing.assert_array_equal(scene.sim.state.particle_q, q)    # the body stays put
    assert scene.tool.radius == 0.004 and scene.tool.model is scene.model
    assert scene.describe()['newton_iterations'] == 2
    assert scene.describe()['tool'] == {'radius_m': 0.004, 'contact_stiffness_n_per_m': 2000.0}


def test_floating_scene_needs_an_implicit_integrator(model):
    with pytest.raises(ValueError, match='floating'):
        Scene(model, integrator='semi_implicit_euler', floating=True)
    scene = _scene(model, floating=True)
    assert _press(scene, steps=3).in_contact and scene.anchors is not None
    model.inner_anchor[:] = model.particle_rest_q


@pytest.mark.parametrize('shape, fixed', [(Shape.IRREGULAR_SPHERE, False),
                                          (Shape.IRREGULAR_ELLIPSOID, False),
                                          (Shape.ICOSPHERE, False), ('breast_phantom', True)])
def test_build_body_generated_shapes(shape, fixed):
    body = build_body(BodySpec(shape=shape, subdivisions=1, size_m=0.04, scheme=Scheme.B),
                      Material.tissue())
    assert body.scheme is Scheme.B and body.particle_count >= 42
    assert bool(body.particle_fixed.any()) == fixed
    assert np.ptp(body.particle_rest_q, axis=0).max() <= 2 * 0.04 + 1e-9


def test_build_body_refuses_an_unknown_shape():
    with pytest.raises(ValueError, match='shape'):
        build_body(BodySpec(shape='cube'), Material.tissue())
