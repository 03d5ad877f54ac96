"""Stepping an integrator in tests: one helper for the physics-core test modules."""


def run_steps(integ, model, steps, dt, ctl=None, state=None):
    """The state after ``steps`` steps of ``dt`` [s] under ``ctl`` from ``state`` (copied: it
    is left as it was) or from rest.
    """
    s0, s1 = model.state(), model.state()
    if state is not None:
        s0.particle_q[:] = state.particle_q
        s0.particle_qd[:] = state.particle_qd
    for _ in range(steps):
        integ.step(s0, s1, dt, ctl)
        s0, s1 = s1, s0
    return s0
