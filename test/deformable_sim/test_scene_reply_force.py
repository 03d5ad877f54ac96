"""Scene reply_force='body_reaction': the reply is the body's reaction after the step."""
import numpy as np
import pytest

from deformable_sim.model import Material
from deformable_sim.scene import BodySpec, ReplyForce, Scene, build_body, tool_reaction
from deformable_sim.transform import DeviceToScene

DT = 1.0 / 300.0
RADIUS = 0.05
OPTIONS = {'newton_iterations': 1, 'cg_tolerance': 1e-3}
LEFT_IN = np.array([-(RADIUS - 0.003), 0.0, 0.0])    # tool centre 8 mm into the -x side (r = 5 mm)
RIGHT_IN = -LEFT_IN


@pytest.fixture(scope='module')
def model():
    return build_body(BodySpec(subdivisions=2, size_m=RADIUS),
                      Material.tissue(gravity_m_s2=(0.0, 0.0, 0.0)))


def _springs_reaction(control, q):
    """-sum k_i (target_i - q_i) over the springs of ``control`` at q, written out."""
    total = np.zeros(3)
    for node, target, k in zip(control.attach_nodes, control.attach_target,
                               control.attach_stiffness):
        total -= k * (target - q[node])
    return total


def test_the_reply_is_the_springs_reaction_after_the_step_in_the_device_frame(model):
    # A turned, scaled device: the reply goes through force_to_device / point_to_device.
    transform = DeviceToScene((0.01, 0.0, 0.0), (0.0, 0.0, np.sin(0.3), np.cos(0.3)),
                              scale=2.0, force_scale=0.5)
    scene = Scene(model, integrator='implicit_euler', integrator_options=OPTIONS,
                  transform=transform, coupling_stiffness_n_per_m=5000.0,
                  reply_force='body_reaction')
    assert scene.reply_force is ReplyForce.BODY_REACTION
    device = transform.point_to_device(np.array([0.0, 0.0, RADIUS - 0.002]))   # 7 mm in
    for _ in range(10):
        reply = scene.step(device, None, DT)
    assert reply.in_contact
    q = scene.sim.state.particle_q                      # after the step
    reaction = _springs_reaction(scene.tools[0].control, q)
    np.testing.assert_allclose(reply.force_device, transform.force_to_device(reaction),
                               rtol=1e-12, atol=1e-15)
    assert reaction[2] > 0.5 * np.linalg.norm(reaction)   # out of the (irregular) top
    # The proxy is the tool point + force / k_c, in the reply and in its contact model.
    k_device = transform.force_scale * transform.scale * 5000.0
    np.testing.assert_allclose(reply.proxy_device - device, reply.force_device / k_device,
                               rtol=1e-9, atol=1e-15)
    np.testing.assert_allclose(reply.contact.proxy, reply.proxy_device, rtol=1e-12)
    assert reply.contact.coupling_stiffness_n_per_m == pytest.approx(k_device)
    # Not the god-object's pre-step reply.
    god = scene.tools[0].contact.proxy
    proxy_force = transform.force_to_device(5000.0 * (god - transform.point_to_scene(device)))
    assert not np.allclose(proxy_force, reply.force_device, rtol=1e-3)
    assert scene.describe()['reply_force'] == 'body_reaction'


def test_each_tool_gets_its_own_springs_reaction(model):
    scene = Scene(model, integrator='implicit_euler', integrator_options=OPTIONS,
                  tool_names=('left', 'right'), reply_force=ReplyForce.BODY_REACTION)
    for _ in range(12):
        left, right = scene.step_tools([(LEFT_IN, None), (RIGHT_IN + [0, 0, 0.001], None)], DT)
    q = scene.sim.state.particle_q
    for tool, reply, inward in ((scene.tools[0], left, 1.0), (scene.tools[1], right, -1.0)):
        np.testing.assert_allclose(reply.force_device, _springs_reaction(tool.control, q),
                                   rtol=1e-12, atol=1e-15)
        f = reply.force_device
        assert reply.in_contact and inward * f[0] < -0.9 * np.linalg.norm(f)   # opposes its press
    # Not the merged springs' total: each tool only its own.
    total = _springs_reaction(scene.sim.control, q)
    np.testing.assert_allclose(left.force_device + right.force_device, total, rtol=1e-9,
                               atol=1e-12)
    assert abs(total[0]) < 0.5 * abs(left.force_device[0])


def test_a_sudden_press_never_pulls_the_tool_in(model):
    # 3 mm in at once: the body rebounds, the springs pull for a step or two; the reply
    # does not (a contact cannot pull), and it settles where the proxy reply settles.
    replies = {}
    for reply_force in ('body_reaction', 'proxy'):
        scene = Scene(model, coupling_stiffness_n_per_m=5000.0, reply_force=reply_force)
        replies[reply_force] = [scene.step(np.array([0.0, 0.0, RADIUS + 0.002]), None, DT)
                                for _ in range(60)]
    forces = np.array([r.force_device for r in replies['body_reaction']])
    assert all(r.in_contact for r in replies['body_reaction'])
    assert np.all(forces[:, 2] >= 0.0) and forces[-1, 2] > 0.0
    assert forces[-1, 2] == pytest.approx(replies['proxy'][-1].force_device[2], rel=0.1)


def test_friction_holds_the_reply_as_in_the_proxy_reply(model):
    # The springs push along the normals only; friction's hold is the god-object's.
    pulls = {}
    for mu in (0.0, 0.8):
        scene = Scene(model, integrator='implicit_euler', integrator_options=OPTIONS,
                      reply_force='body_reaction')
        scene.set_friction(mu, 0.5 * mu)
        x = np.array([0.0, 0.0, RADIUS + 0.001])
        for _ in range(30):
            start = scene.step(x, None, DT).force_device
        for _ in range(5):
            end = scene.step(x + [0.0005, 0.0, 0.0], None, DT).force_device
        pulls[mu] = end[0] - start[0]
    assert -pulls[0.8] == pytest.approx(200.0 * 0.0005, rel=0.25)   # held: k_c x 0.5 mm
    assert abs(pulls[0.0]) < 0.2 * abs(pulls[0.8])


def test_a_free_tool_keeps_its_point_as_proxy(model):
    scene = Scene(model, integrator='implicit_euler', integrator_options=OPTIONS,
                  reply_force='body_reaction')
    out = np.array([0.0, 0.0, RADIUS + 0.05])
    reply = scene.step(out, None, DT)
    assert reply.answered and not reply.in_contact
    np.testing.assert_array_equal(reply.force_device, 0.0)
    np.testing.assert_array_equal(reply.proxy_device, out)


def test_an_unknown_reply_force_is_refused_naming_the_choices(model):
    with pytest.raises(ValueError, match=r"reply_force must be one of 'proxy', 'body_reaction'"):
        Scene(model, reply_force='reaction')
    assert Scene(model).reply_force is ReplyForce.PROXY


def test_a_quasi_static_horizon_gives_the_springs_stiffness_below_the_one_step_one(model):
    import math
    device = np.array([0.0, 0.0, RADIUS + 0.002])
    stiffness = {}
    for horizon in (None, DT, math.inf):
        scene = Scene(model, integrator='implicit_euler', integrator_options=OPTIONS,
                      reply_force='body_reaction', contact_stiffness_horizon_s=horizon)
        for _ in range(10):
            reply = scene.step(device, None, DT)
        stiffness[horizon] = reply.contact.tissue_stiffness_n_per_m
    # None is one step: the same as a horizon of dt.
    np.testing.assert_array_equal(stiffness[None], stiffness[DT])
    # No inertia (M / h^2) and no damping (beta / h): softer than over one step, still
    # positive definite.
    n = reply.contact.normal
    assert 0.0 < float(n @ stiffness[math.inf] @ n) < float(n @ stiffness[None] @ n)
    assert np.all(np.linalg.eigvalsh(stiffness[math.inf]) > 0.0)
    with pytest.raises(ValueError, match='contact_stiffness_horizon_s'):
        Scene(model, contact_stiffness_horizon_s=0.0)
    assert Scene(model).contact_stiffness_horizon_s is None


def _slide_drag(model, springs):
    """Mean tool reaction [N] (3,) over the last 2/3 of a 0.3 s, 2 cm/s slide along +x,
    2 mm into the top, at 300 Hz, with the Scene's ``contact_springs``.
    """
    scene = Scene(model, integrator='implicit_euler',
                  integrator_options={'newton_iterations': 2, 'cg_tolerance': 1e-6},
                  contact_springs=springs)
    assert scene.describe()['contact_springs'] == springs
    device = np.array([0.0, 0.0, RADIUS - 0.002])
    for _ in range(60):
        scene.step(device, None, DT)
    forces = []
    for _ in range(90):
        device = device + np.array([0.02 * DT, 0.0, 0.0])
        scene.step(device, None, DT)
        forces.append(tool_reaction(scene.tools[0].control, scene.sim.state.particle_q))
    return np.mean(forces[30:], axis=0)


def test_normal_contact_springs_drag_a_sliding_tool_less_and_press_the_same(model):
    """Isotropic springs re-targeted each step hold the touched nodes back across the
    normal (a damper of ~k_p dt): the sliding tool feels a drag against its motion.
    Targets that follow the nodes' motion across the normal ('normal') cut it, and
    leave the press (the force along z) as it was.
    """
    fixed = _slide_drag(model, 'isotropic')
    follow = _slide_drag(model, 'normal')
    assert fixed[0] < 0.0                                  # the drag opposes the slide
    assert abs(follow[0] / follow[2]) < 0.5 * abs(fixed[0] / fixed[2])
    assert follow[2] == pytest.approx(fixed[2], rel=0.05)


def test_contact_springs_refuses_an_unknown_mode(model):
    with pytest.raises(ValueError, match='contact_springs'):
        Scene(model, contact_springs='sideways')


def _press_forces(model, rate_hz, iterations, times, springs='isotropic'):
    """Tool reaction [N] (T, 3) at ``times`` [s] of a 2 cm/s press into the top (3 mm, then
    held), stepped at ``rate_hz`` with ``contact_iterations`` passes and ``springs``.
    """
    dt = 1.0 / rate_hz
    scene = Scene(model, coupling_stiffness_n_per_m=1e5, contact_iterations=iterations,
                  contact_springs=springs)
    assert scene.describe()['contact_iterations'] == iterations
    stamps, forces = [], []
    for k in range(int(round(times[-1] / dt))):
        t = (k + 1) * dt
        scene.step(np.array([0.0, 0.0, RADIUS + 0.005 - 0.02 * min(t, 0.15)]), None, dt)
        stamps.append(t)
        forces.append(tool_reaction(scene.tools[0].control, scene.sim.state.particle_q))
    forces = np.array(forces)
    return np.stack([np.interp(times, stamps, forces[:, c]) for c in range(3)], axis=1)


def test_contact_iterations_bring_a_coarse_step_press_close_to_a_fine_one(model):
    """At 300 Hz the springs set from the start-of-step surface drive the touched patch
    too hard (a press 40 % RMS off the same at 4 kHz on this sphere); passes that
    re-solve the contact against the step's end configuration remove most of it.
    """
    times = np.linspace(0.01, 0.2, 40)
    fine = _press_forces(model, 4000.0, 0, times)
    scale = np.sqrt((fine ** 2).sum(1).mean())

    def error(forces):
        return np.sqrt(((forces - fine) ** 2).sum(1).mean()) / scale
    explicit = error(_press_forces(model, 300.0, 0, times))
    implicit = error(_press_forces(model, 300.0, 4, times))
    assert implicit < 0.3 * explicit


def test_a_penalty_contact_brings_a_coarse_step_press_close_to_a_fine_one(model):
    """Point contacts (contact_springs='penalty') solve the contact within the step: measured
    on this sphere, the isotropic springs at 300 Hz are 45 % RMS off the same press at 4 kHz,
    the penalty 12 %; at 4 kHz the two agree within 4 %.
    """
    times = np.linspace(0.01, 0.2, 40)
    fine = _press_forces(model, 4000.0, 0, times, 'penalty')
    scale = np.sqrt((fine ** 2).sum(1).mean())

    def error(forces):
        return np.sqrt(((forces - fine) ** 2).sum(1).mean()) / scale
    assert error(_press_forces(model, 4000.0, 0, times)) < 0.1
    springs, penalty = (error(_press_forces(model, 300.0, 0, times, s))
                        for s in ('isotropic', 'penalty'))
    assert penalty < 0.4 * springs


def test_contact_iterations_and_penalty_change_nothing_in_free_space(model):
    """No contact: no pass runs, no contact is set, the step is the same to the bit."""
    runs = []
    for options in ({}, {'contact_iterations': 4}, {'contact_springs': 'penalty'}):
        scene = Scene(model, **options)
        for _ in range(5):
            reply = scene.step(np.array([0.0, 0.0, RADIUS + 0.02]), None, DT)
        assert not reply.in_contact
        runs.append(scene.sim.state.particle_q.copy())
    np.testing.assert_array_equal(runs[0], runs[1])
    np.testing.assert_array_equal(runs[0], runs[2])


@pytest.mark.parametrize('bad', [-1, 33, 1.5])
def test_contact_iterations_refuses_what_it_cannot_take(model, bad):
    with pytest.raises(ValueError, match='contact_iterations'):
        Scene(model, contact_iterations=bad)


def test_contact_iterations_refuse_a_two_step_integrator(model):
    with pytest.raises(ValueError, match='contact_iterations.*compiled_bdf2'):
        Scene(model, integrator='compiled_bdf2', contact_iterations=2)
