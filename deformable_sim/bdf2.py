"""Second-order implicit time stepping (BDF2) on the compiled backward-Euler step.

BDF2 for M dv/dt = f(x, v), dx/dt = v, in velocity form, is backward Euler from
a shifted start state with a shorter step:

    backward Euler:  v = v0 + h M^-1 f(q0 + h v, v),     x = q0 + h v
    BDF2:            v = v_hat + h' M^-1 f(x_hat + h' v, v),  x = x_hat + h' v,
                     h' = 2 h / 3,  x_hat = (4 q_n - q_{n-1}) / 3,
                     v_hat = (4 v_n - v_{n-1}) / 3

(x_{n+1} - 4/3 x_n + 1/3 x_{n-1} = 2h/3 v_{n+1}, the same for v with the
acceleration). :class:`CompiledBDF2` therefore writes (x_hat, v_hat) into the
output state and runs :class:`~deformable_sim.integrators.CompiledImplicitEuler`'s
step (:func:`~deformable_sim.implicit_kernels.backward_euler_step`, unchanged) with
h'. Every term of that kernel fits the shifted form, checked against its code:
the forces (springs, inner anchors, Rayleigh damping alpha M + beta K, node
damping, gravity, the volume term, the attachment springs of a tool contact and
their targets) are evaluated at the end point (x_hat + h' v, v) at t_{n+1}, as
BDF2 asks; the Newton matrix M (1 + h' alpha) + h' D + h'^2 K is the Jacobian of
the shifted residual; the Newton iteration starts from v_hat. What does not fit
is handled here: fixed nodes keep their input positions and zero velocity (the
shift is applied to free nodes only; the kernel never writes fixed rows); the
step reports time t_n + h, step_count + 1 and the input work
``h P(x_{n+1}, v_{n+1})`` (the kernel reports h' P: it is rescaled by h / h'),
the same end-point rule as backward Euler's ``external_work_j``.

Measured 2026-12-16 (2 shared cores, load 3-5; commands in the session report):

* Order (test_bdf2, 162-node tissue sphere, gravity and a 0.5 N press, positions at
  20 ms against BDF2 at 31 us, converged Newton): BDF2's error falls 3.7-3.9x per
  halving of dt (1.03e-2, 2.80e-3, 7.66e-4, 1.98e-4 of the peak at 2, 1, 0.5 and
  0.25 ms), backward Euler's 1.7-1.9x (2.37e-2 ... 4.31e-3); with a 20 kPa volume
  term (bulk_modulus_pa 2e4, the same set-up) 3.7-3.9x against 1.7-1.9x.
* ``benchmarks work_precision`` (642-node bodies, 2 Newton x 50 PCG at dt = 1 ms,
  error against the explicit reference): BDF2 / backward Euler 0.08 / 0.52 % on
  sphere/paper/gravity, 0.80 / 9.6 % sphere/tissue/gravity, 0.05 / 0.82 %
  phantom/paper/press, 1.2 / 2.2 % phantom/tissue/press; below 1 % in 6 of the 9
  scenarios (backward Euler in 3; some BDF2 budget or dt in 7, backward Euler 3).
  Not on the tissue press (2.0 / 2.3 %; converged, BDF2 is 1.9, 1.6 and 0.13 % off
  at 1, 0.25 and 0.1 ms, backward Euler 2.3, 4.3 and 2.0 %: fast motion that only a
  step under 0.25 ms resolves) nor on the moving tool (3.1 / 3.1 %, whose explicit
  reference is itself 1.3 % from its run at twice the substep). The explicit
  integrator stays on every scenario's front: no implicit setting is both as fast and
  as accurate.
* The 2,194-node liver (tissue, gravity and a 0.5 N press, 150 steps; reference
  BDF2 with converged Newton at dt/16, 0.28 % from dt/8 and 0.31 % from the explicit
  integrator at 1 ms; at dt/32 for 1/300 s, 0.60 % from dt/16): at 1 ms BDF2 is
  1.05 % (default budget) and 0.84 % (converged) off against backward Euler's 2.04
  and 2.03 %; at 1/300 s 2.50 and 2.07 % against 3.62 and 3.46 %. The liver's
  converged BDF2 converges slowly in dt (2.07, 1.14, 1.00 and 0.60 % off at dt,
  dt/2, dt/4 and dt/16 of 1/300 s): most of its error there is not the smooth
  O(h^2) term. Time per step (interleaved, two rounds, the kernels of 2026-12-16
  22:25 UTC, load 2.5): at 1 ms as backward Euler's (min 2.09 / 1.97 ms against
  2.03 / 1.93, median 7.5 / 8.8 against 8.5 / 9.9; 43 PCG iterations per step
  against 52), at 1/300 s 12-24 % more at the min (1.69 / 1.84 ms against 1.51 /
  1.49; 48.5 PCG iterations against 42.9). The shift, the two comparisons and the
  copies cost about 50 us.
* A stiff tool contact at 300 Hz (Scene on the 642-node tissue sphere, coupling 1e5
  and 1e6 N/m, penalty 2e3 and 1e5 N/m; the tool pressed 10 mm below the top, held,
  released): no recovery, no divergence; peak kinetic energy 1.3-1.4x backward
  Euler's and below the explicit integrator's (which needed 10 recoveries with the
  1e5 N/m penalty); kinetic energy 0.1 s after the release 1-3e-7 J, explicit
  1.6-5.8e-7 J, backward Euler 3-9e-10 J (its numerical damping).

History rule: a step is BDF2 when the integrator holds the previous state
(q_{n-1}, v_{n-1}) of the state handed in, i.e. when all of these hold, else it is a
backward-Euler step that starts a new history:

* the integrator produced a state before (the first step is backward Euler);
* dt equals the last step's dt exactly (BDF2 with a varying step needs other
  coefficients; a dt change restarts);
* ``state_in.time`` and ``state_in.step_count`` equal those of the state it
  produced last (a caller who jumps the clock, or a Simulation that slept, restarts);
* ``state_in``'s positions and velocities equal, exactly, those it produced last
  (a caller who set the state, a Simulation that recovered a step with another
  integrator or reset the body, restarts). This is two O(N) comparisons, no
  allocation (8 us each on the 2,194-node liver, whose step takes 2.6 ms or more).

A new model (refinement, :meth:`with_model`) gets a new integrator, so an empty
history. :meth:`reset_history` drops it by hand. ``last_scheme`` says what the last
step was ('bdf2' or 'backward_euler'). The history costs four (N, 3) arrays,
allocated once; a step allocates nothing (test_bdf2's tracemalloc test).
"""
from __future__ import annotations

import numba as nb
import numpy as np

from . import kernels
from .integrators import CompiledImplicitEuler, IntegratorKind, StepStats, check_dt
from .kernels import JIT_FAST
from .model import Control, Model, State

__all__ = ['CompiledBDF2', 'bdf2_shift']

BDF2_STEP_FRACTION = 2.0 / 3.0
"""h' / h: the backward-Euler step BDF2 takes from its shifted start."""


@nb.njit(**JIT_FAST)
def bdf2_shift(nodes, count, q, qd, q_prev, qd_prev):
    """In place on the listed rows: q <- (4 q - q_prev) / 3, qd <- (4 qd - qd_prev) / 3, and
    q_prev, qd_prev <- the old q, qd (the history moves one step on).

    q, qd: positions [m] and velocities [m/s] at t_n, (N, 3); q_prev, qd_prev: those at
    t_{n-1}, (N, 3). Rows that are not listed are neither read nor written.
    """
    third = 1.0 / 3.0
    for t in range(count):
        i = nodes[t]
        for c in range(3):
            a = q[i, c]
            q[i, c] = (4.0 * a - q_prev[i, c]) * third
            q_prev[i, c] = a
            b = qd[i, c]
            qd[i, c] = (4.0 * b - qd_prev[i, c]) * third
            qd_prev[i, c] = b


class CompiledBDF2(CompiledImplicitEuler):
    """BDF2 (second-order backward differentiation) on the compiled backward-Euler step.

    A subclass, not a time-scheme option of CompiledImplicitEuler: it reuses that
    class's whole step (its Newton loop and PCG, and whatever speed-ups land there)
    through the public ``step`` on a shifted state, so the kernel is untouched; it
    adds only the history (module docstring: the equations and the history rule).
    Unconditionally stable like backward Euler (BDF2 is A- and L-stable) with
    second-order accuracy, so much less numerical damping at the same dt.

    Args:
        model: the body.
        newton_iterations, cg_tolerance, cg_max_iterations, step_relative: the Newton
            and PCG budget of each step, as :class:`CompiledImplicitEuler`'s (same
            defaults: 2 Newton iterations of at most 50 PCG iterations).

    Attributes:
        last_scheme: what the last step was: 'bdf2' or 'backward_euler' (no valid
            history); '' before the first step.
        bdf2_steps, history_starts: steps taken by BDF2, and backward-Euler steps that
            started a history (diagnostics).
    """

    kind = IntegratorKind.COMPILED_BDF2
    point_contacts = True       # the backward-Euler step's, like any force

    def __init__(self, model: Model, **options):
        super().__init__(model, **options)
        n = model.particle_count
        self._q_prev = np.zeros((n, 3))
        self._qd_prev = np.zeros((n, 3))
        self._q_out = np.zeros((n, 3))
        self._qd_out = np.zeros((n, 3))
        self._free = self.full_set.nodes
        self._free_count = self.full_set.node_count
        self.bdf2_steps = 0
        self.history_starts = 0
        self.last_scheme = ''
        self.reset_history()

    def reset_history(self) -> None:
        """Forget the previous state: the next step is backward Euler."""
        self._has_history = False
        self._last_dt = 0.0
        self._out_time = 0.0
        self._out_step_count = -1

    def history_valid(self, state_in: State, dt: float) -> bool:
        """Whether a step of dt [s] from ``state_in`` would be BDF2 (the history rule)."""
        return (self._has_history and dt == self._last_dt
                and state_in.step_count == self._out_step_count
                and state_in.time == self._out_time
                and kernels.arrays_equal(state_in.particle_q, self._q_out)
                and kernels.arrays_equal(state_in.particle_qd, self._qd_out))

    def step(self, state_in: State, state_out: State, dt: float,
             control: Control | None = None) -> StepStats:
        """One BDF2 step of dt [s] from state_in into state_out (may be the same object);
        backward Euler when there is no valid history (module docstring).
        """
        h = check_dt(dt)
        t_in, count_in = state_in.time, state_in.step_count
        if self.history_valid(state_in, h):
            if state_out is not state_in:
                np.copyto(state_out.particle_q, state_in.particle_q)
                np.copyto(state_out.particle_qd, state_in.particle_qd)
            # state_out <- (x_hat, v_hat) on free rows, history <- (q_n, v_n).
            bdf2_shift(self._free, self._free_count, state_out.particle_q,
                       state_out.particle_qd, self._q_prev, self._qd_prev)
            h_be = BDF2_STEP_FRACTION * h
            stats = super().step(state_out, state_out, h_be, control)
            stats.external_work_j *= h / h_be        # the kernel's h' P -> h P
            self.bdf2_steps += 1
            self.last_scheme = 'bdf2'
        else:
            np.copyto(self._q_prev, state_in.particle_q)
            np.copyto(self._qd_prev, state_in.particle_qd)
            stats = super().step(state_in, state_out, h, control)
            self._has_history = True
            self._last_dt = h
            self.history_starts += 1
            self.last_scheme = 'backward_euler'
        state_out.time = t_in + h
        state_out.step_count = count_in + 1
        self._out_time = state_out.time
        self._out_step_count = state_out.step_count
        np.copyto(self._q_out, state_out.particle_q)
        np.copyto(self._qd_out, state_out.particle_qd)
        return stats
