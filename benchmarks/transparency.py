"""``transparency``: what the hand feels at 1 kHz against the simulated tissue's force.

Scripted device trajectories (press and hold; slide across the surface; tap; press at
a sharp tip) on the simulator's default sphere (irregular sphere, 642 nodes, 5 cm) and
on the real liver (``liver-smooth.obj`` in cm, scaled by 0.01, 2,194 nodes), each
played through the teleoperation loop (:mod:`benchmarks.teleop_cosim`: the bridge's
ServoCore at 1 kHz, the simulator's Scene at 300 Hz with its default integrator, poses
and replies delayed 0.5 ms + U(0, 0.5 ms) each way and 1.5 ms of step time, so a reply
is 2.5-3.5 ms old when it arrives, as measured between the nodes: median 2.2 ms, p99
4.4 ms) for each rendering scheme:

- ``today``: ``coupling.local_model`` off: the reply's proxy as it comes, F = k (proxy
  - x) - b v, a staircase at the simulator's rate;
- ``local_model``: the default: the reply's contact model rendered every tick and
  blended to the next reply (:mod:`haptic_bridge.local_model`);
- ``local_model_stiff_sim``: the local model, with the simulator's proxy solved with a
  stiff coupling k_c (``STIFF_SIM_COUPLING_N_PER_M``) instead of the bridge's k, the
  bridge rendering the reply's force law ``k_c (p - x)`` through its own k. Not today's
  contract (the simulator solves with the k the bridge announces on haptic/coupling):
  the row says what the done-when needs;
- ``body_reaction_stiff_sim``: the product option for it: the simulator's
  ``Scene(reply_force='body_reaction')`` (the node's ``tool.reply_force``) with the proxy
  solved at k_c = ``STIFF_SIM_COUPLING_N_PER_M`` (the node's ``tool.solve_coupling_n_per_m``):
  the reply is the contact springs' reaction on the body at the end of the step, the
  proxy the tool point + force / k_c, rendered by the local model through the servo's k;
- ``body_reaction_stiff_sim_b0``: the same with servo damping b = 0 (the truth has no
  coupling damper).

Ground truth: the same device trajectory simulated at 1 kHz with the converged
reference integrator (PrefactoredImplicitEuler, 4 Newton iterations to a relative
residual of 1e-10; quick mode 2 to 1e-6) and rendered without any coupling: the tool
held at the device point (a coupling of ``TRUTH_COUPLING_N_PER_M``, so the proxy sits
within F / 1e6 of the device) and the force is the tissue's reaction on it, what the
user should feel: the contact's attachment springs' force on the body at the end of
each step (:func:`deformable_sim.scene.tool_reaction`, what ``reply_force='body_reaction'``
answers). Not the step's reply force ``k_c (p - d)``: the
proxy is solved against the surface before the body step (``contact.ToolContact``), so
a moving tool's reply carries, on top of the tissue's force, the penalty stiffness
times the tool's advance in one step (a numerical damper of about ``k_pen_total h``;
measured on the sphere pressed at 1 cm/s with the tool at the device: 0.12 N of a
0.16 N reply at h = 1 ms, 0.48 N of 0.53 N at h = 1/300 s, the end-of-step reaction
0.045 and 0.057 N, 0.043 N static at both). The reply-force figures are in
results.json (``vs_reply_truth``). The tool's contact penalty (2000 N/m per touched
feature) is part of the simulated tissue in both.

Per trajectory, mesh and scheme: the rendered force's RMS and peak error against the
ground truth (vector norm per tick over the contact window, N and % of the truth's
peak; also RMS error / RMS truth), the felt stiffness against the tissue's (least-squares
slope of the normal force against the depth below the rest surface while pressing in;
press and tip only), the spectral RMS of the rendered normal force at the simulator rate
(300 +- 20 Hz: the staircase) beside the truth's, the penetration (the device point's
depth beyond the simulator's proxy, max over the simulator's replies; the truth's is
that of the tool at the device point), and the energy the device injected (sum of
F . v dt; > 0: into the hand).

Measured (2026-12-16, ``python -m benchmarks transparency --out DIR``, 2-core shared
machine, 7.5-11.5 min): on the liver's press_hold the rendered force is 95 % (local_model) and
100 % (today) RMS off the truth (67 / 71 % of its peak), felt 108 / 106 N/m against the
tissue's 51 N/m; slide 220 / 235 %. The error is the simulator's reply, not the servo:
the reply force is the proxy's penalty against the surface *before* the body step, a
damper of about k_pen_total h at 300 Hz on top of the tissue (the reply at 1 kHz with the
tool at the device is 0.39 N where the body is pushed with 0.15 N). The local model
takes the 300 Hz band from 0.74 mN (today) to 0.065 mN (truth 0.09 mN). Penetration on
the liver 1.6 mm (press_hold) and 1.15 mm (slide) at k = 200 N/m; 0.2 / 0.15 mm with the
simulator's proxy solved at k_c = 5000 N/m (whose pre-step reply is then 3.4x worse,
342 %). With the product option, ``body_reaction_stiff_sim`` (``Scene(reply_force=
'body_reaction')``, k_c = 5000 N/m; ``--trajectories press_hold slide``, 9.9 min beside
other jobs), the liver's press_hold is 7.2 % RMS off (5.1 % of peak; 6.7 % with servo
damping 0), felt 50.0 N/m against 51.1, penetration 0.03 mm, 300 Hz band 0.067 mN; slide
36 % (17 % of peak; 26 % with b = 0), felt 36 against 34 N/m, 0.015 mm; the sphere
(642 nodes, 0.03 N at 3 mm) press_hold 30 % (15 % with b = 0), slide 99 % (41 %).

Where the rest of the error comes from (2026-12-16 evening, liver, the best scheme
``body_reaction_stiff_sim_b0``: 6.69 % of RMS on press_hold, 25.7 % on slide; one thing
switched at a time in the co-simulation, each against the same 1 kHz truth; % of the
truth's RMS):

- *The servo's damping b v*: b = 0.5 (the default) 7.18 / 35.8 %, b = 0: 6.69 / 25.7 %.
- *Reply age and jitter* (2.5-3.5 ms): zero delays 6.81 / 21.5 %; *the blend*: 0.1 ms
  instead of 10 ms 7.86 / 29.3 % (the blend helps); *the rendered side's integrator*
  (the reference instead of the compiled one) 6.73 %; passivity controller off, slew
  1000 N/s: no change. None of these is the bulk.
- *The simulator's 300 Hz step*, measured without any loop (the Scene alone, the tool held
  at the device point at each step, k_c = 1e6, the same integrator, against the truth
  at the same tick): 12.5 % on press_hold (2.3 % along the normal, 12.3 % across it) and
  54.5 % on slide (19 % / 51 %); at 1 kHz with k_c 1e6 it is the truth (0.01 %: the
  compiled integrator is converged), with k_c = 5000 7.4 / 15.4 % (the soft simulator
  coupling). The replies against the truth at their poses' stamps: 13.5 / 49 %. The local
  model renders the reply along the god-object's normal only, which drops most of the
  reply's tangential part: that is why the rendered force (6.7 %) is closer than the
  replies (13.5 %).
- *Why the step matters: the contact springs glue the touched nodes across the normal.*
  The attachment springs are zero-rest-length, isotropic and re-targeted every step at
  the start-of-step positions pushed out of the proxy, so across the normal each resists
  its node's motion within the step: a tangential damper of about k_p h per touched
  node (2 N s/m per contact at 1 ms, 6.7 at 300 Hz; the mass damping alpha m of a liver
  node is 5e-4 N s/m). It is in the body's dynamics and in its reaction, and it scales with h.
  So the ground truth is itself not converged in its step: the same truth at 2 and 4 kHz
  (``--truth-substeps 2``, ``4``) on the liver's press_hold: 1 kHz is 16.4 % RMS off
  the 4 kHz truth, 2 kHz 8.7 % (first order in h); the hold force is 0.147 N at 1 kHz,
  0.131 N at 4 kHz; on slide 1 kHz is 17.3 % off the 2 kHz truth. A prototype that
  advances each spring's target by h v_t (its node's velocity across its push direction)
  brings 1 kHz within 2.5 % of 4 kHz (300 Hz: 11.3 %,
  3.4 % along the normal). The 5 % goal against the 1 kHz truth is below that truth's own
  step error: the fix is in the contact springs (normal-only attachment springs, in the
  kernels), not in the rendering.
- *The local model's stiffness*: n^T K_local n over one step (mass / h^2 and damping /
  h included) over-predicts the force along the hand's path over a reply's age: with the
  simulator at 1 kHz the rendered error grows to 24 / 42 % (the replies themselves 7.4 /
  15 %); with the quasi-static K (``Scene(contact_stiffness_horizon_s=math.inf)``) and
  k_c = 1e5 (``body_reaction_static_k_b0``): 6.34 / 23.6 % at 300 Hz (normal error 1.8 %
  on press_hold, the rest across the normal); with the simulator at 1 kHz 7.7 / 20.4 %
  (its replies 0.16 / 19.6 % off: on slide even k_c 1e5 against the truth's 1e6 moves
  the sliding contact's switching).
  Measured in the benchmark (``--trajectories press_hold slide --schemes
  body_reaction_static_k_b0``, 8.7 min beside other jobs): liver press_hold 6.34 % of RMS,
  4.88 % of peak (the 5 %-of-peak goal met), felt 51.0 N/m against 51.1, penetration
  0.0015 mm, 300 Hz band 0.013 mN; slide 23.5 % (11.8 % of peak), 0.0008 mm; the sphere
  press_hold 9.0 % (14.7 % for ``body_reaction_stiff_sim_b0``), slide 30.3 % (41.0 %).
  The full run (all four trajectories, six schemes, 10.4 min): the liver's tap 65.2 %
  (76.0 %), tip 45.7 % (83.1 %), the sphere's tap 91.3 % (118.5 %): the best scheme on
  every case.
- *The full 3x3 and the reply's tangential part*: not taken. The reply's part across the
  normal is the springs' glue at 300 Hz (3.3 times the truth's at 1 kHz); rendering it
  gives the replies' 13.5 / 49 %.
- *The contact's linearisation* (2026-12-16, second pass): the springs are set from the
  start-of-step surface, every vertex of a touched triangle pulled to the contact's full
  penetration (a per-vertex stand-in for the penalty's rank-one Jacobian). Normal-only
  springs (``--contact-springs normal``, or exactly, by fixed point) cut the slide's drag
  but not the press's step error; solving the contact against the step's end
  configuration (``Scene(contact_iterations=8)``) does: the scheme
  ``static_k_b0_implicit_contact`` against the 4 kHz truth (``--truth-substeps 4``;
  ``--trajectories press_hold slide --schemes body_reaction_static_k_b0
  static_k_b0_implicit_contact``, 13 min at load 1-2): liver press_hold 5.77 % of RMS
  (4.2 % of peak; ``body_reaction_static_k_b0`` 15.4 %), its replies 3.86 % (27.6 %);
  slide 14.5 % (22.8 %); the sphere 3.54 % (9.78 %) and 12.5 % (24.6 %). Nine body steps
  per simulator step: not real time on the liver (102 ms against 13 ms median a step at
  300 Hz); the rank-one Jacobian in the integrators would reach it in one.
- *Point contacts* (2026-12-17): ``Scene(contact_springs='penalty')`` puts each contact's
  penalty and its rank-one stiffness in the step itself (one body step), and, frictionless
  with the body reaction, the reply's contact model lies along the reaction, so the local
  model renders the tissue's force across the god-object's normal too. Scheme
  ``static_k_b0_penalty`` against a point-contact truth at 4 kHz (``--contact-springs
  penalty --truth-substeps 4``, 4.1 min): liver press_hold 3.19 % of RMS (2.50 % of peak),
  slide 6.12 % (3.29 %), sphere 4.59 % and 13.47 %; its replies 2.54 % and 14.5 % on the
  liver. Before the contact model followed the reaction, the same run gave 13.3 % and
  10.8 % on the liver (the tangential part, dropped by the normal-only model, 13 points of
  it). ``static_k_b0_penalty_bdf2`` steps BDF2 instead.
- *Which truth* (2026-12-17, the same run with ``--trajectories press_hold --schemes
  static_k_b0_penalty``, liver): the point-contact truth is converged in time at 4 kHz
  (peak 0.1313 N at 4 and at 16 kHz, ``--truth-substeps 16``, 4.4 min; the scheme 3.19
  and 3.18 % RMS against them); the springs' truth goes to the same force, slowly (peak
  0.144 N at 4 kHz, 0.1367 N at 16 kHz, 7.7 min; the scheme 9.74 and 3.35 % against
  them). The two truths are one penalty, the springs' linearisation converging as about
  h^0.6.
- *Sliding with point contacts* (same day): with the tool held at the device (coupling
  1e6 N/m, no servo) and the body stepped at 300 Hz, the sphere's slide is 55 % RMS off
  the 4 kHz point-contact truth in its sliding phase (1 kHz: 22 %; the press phase 2.5
  and 1.1 %), the liver's 16.7 % (1 kHz: 16.5 %). The force chatters: the contact is
  lost every second or third step. The step's implicit penalty leaves the touched
  triangle F / k_n deep in the tool (11.6 mN / 2,000 N/m = 5.8 um); a contact is set
  from what the tool overlaps at the start of the step, and on the sphere's flank the
  tool moves out along the normal by 2.5 to 5.7 um a step at 300 Hz (that depth less
  the next start's overlap; a quarter of it at 4 kHz). The next start then finds no
  overlap, the body is free for a step and rises 130-170 um
  into the tool, and is pushed back. ``contact_iterations`` 1, 2 or 4 leave it (8 of
  36 steps of 0.78-0.9 s without a contact either way); detecting against the
  predicted surface q + h v makes it a two-step cycle. The springs do not chatter
  (their targets hold the nodes).
  Fixed the same day: point contacts are one-sided (a contact counts from a step's start
  where it presses, and from the Newton iterate that brings it in) and include the
  surface within 0.1 tool radii of the tool, so a surface rising into the leaving tool
  meets it within the step; where only those count, the body-reaction reply is in
  contact. With the tool held at the device, 300 Hz against the 4 kHz truth: sphere
  slide 3.89 % RMS (sliding phase 4.52 %; 1 kHz 1.75 %), liver 2.20 % (2.33 %; 1 kHz
  0.98 %). The benchmark (``--trajectories press_hold slide --schemes
  static_k_b0_penalty --truth-substeps 4 --contact-springs penalty``, 4.4 min): liver
  press_hold 3.28 % of RMS (2.57 % of peak), slide 3.24 % (1.75 %; replies 3.57 %,
  before 6.12 and 13.5 %), the sphere 4.59 % and 14.6 % (replies 12.2 %; before 13.5
  and 44.7 %). The sphere's slide error is now mostly its press-in (13.5 % within that
  phase, as before) and the end of its slide. Tried and dropped: only the nearest
  feature within the margin, and only when the god-object touches nothing (liver slide
  5.78 %, at the device 11.8 %: a lost feature beside one still touching stays lost;
  the sphere 8.67 %). The cost: a cone apex pressed with one-Newton ``implicit_euler``
  (``benchmarks contact_tip``'s settings) and point contacts takes 30 energy recoveries
  (1 with the nearest feature only); with two Newton iterations 4 either way.
- *Step time* (2026-12-17): most of the sphere slide's reply error was the pose timing,
  not the contact. Poses at 1 kHz reach the 300 Hz simulator 0.5-1 ms late, so the pose
  a step answers is 2-5 ms newer than the previous step's while the body advanced a
  fixed 3.33 ms. Stepped with the device position at each step's own time the sphere
  slide is 2.9 % RMS off the 4 kHz truth; with jittered poses and a fixed dt, 14.2 %;
  stepped by the poses' stamps (:mod:`deformable_sim.step_clock`), 3.8 %. Scheme
  ``static_k_b0_penalty_stamps`` (the node's default ``step_time``; same command with
  it beside ``static_k_b0_penalty``, 1.8 min): sphere slide 14.6 -> 8.50 % of RMS
  (replies 12.2 -> 3.63 %; press-in 13.0 %, hold 4.58, slide 6.66), sphere press_hold
  4.59 -> 4.49 %, liver press_hold 3.28 -> 3.15 %, liver slide 3.24 -> 2.76 % (replies
  3.57 -> 2.12 %). What was left of the sphere slide was its press-in: the rendered
  force overshot the replies (up to 4.9 mN against a 2.6 mN truth at 0.75 mm) while the
  first features came into contact. The reply's model turns its normal to the reaction's
  direction (17 degrees off the surface there) and the local model's stiffness was
  n^T K n along it, which took in the membrane's in-plane stiffness (250-500 N/m against
  a 2-10 N/m normal one): 36 N/m. With the tissue's normal answer along n instead
  (:func:`deformable_sim.contact_model.turned_stiffness`; same command, 2.7 min):
  ``static_k_b0_penalty_stamps`` sphere press_hold 3.45 % of RMS (2.44 % of peak), slide
  6.38 % (4.13 %; press-in 6.39, hold 4.58, slide 6.67), liver press_hold 3.13 % (2.45 %),
  slide 2.77 % (1.49 %); ``static_k_b0_penalty`` 3.44, 12.56, 3.29 and 3.27 %. The
  servo's blend (``coupling.local_model_blend_s``, 10 ms) is the next part of it: with
  5 / 3 / 2 ms the sphere slide is 5.83 / 5.56 / 5.40 % of RMS (3.78 / 3.60 / 3.50 % of
  peak), the sphere press 3.08 / 2.93 / 2.86, the liver press 2.75 / 2.63 / 2.59 and
  slide 2.38 / 2.27 / 2.25 %, the 300 Hz band 0.02-0.045 % of peak (10 ms: 0.006-0.013;
  the limit 1 %). Not taken as the default: a shorter blend passes a late or jittered
  reply's jump on to the hand sooner, and the passivity harness (``benchmarks
  passivity_delay``) has not been run with it. The sphere slide's replies alone are
  3.63 % off (300 Hz backward Euler with the device's position at each step: 2.9 %).
- *Lead* (2026-12-17): what was left was the replies' age, not their error. A reply is
  felt 3-7 ms after its pose left (5.2 ms on average on the sphere slide: the pose's
  transport, the wait for a step, the 1.5 ms step, the reply's transport, the hold to
  the next reply). Even the truth itself, held from each reply's pose stamp the way the
  replies are, is 5.31 % RMS off the sphere slide's truth; held from 4 / 5 ms after the
  stamp, 2.20 / 1.64 %. No local model can take that age out along a path it does not
  predict (the slide's force changes as the tool crosses the facets, and rings at about
  50 Hz after each). Scheme ``static_k_b0_penalty_lead`` has the simulator answer the
  point the hand will be ``LEAD_S`` after the stamp (:class:`~deformable_sim.step_clock.
  PosePredictor`, the node's ``tool.lead_s``): fed the device path shifted by the lead,
  the body's state is the unshifted path's a lead later. Scanned on the sphere slide
  (lead / blend: RMS %): 0 / 10 ms 6.38, 0 / 2 ms 5.40, 3 / 2 ms 4.42, 4 / 2 ms 4.33,
  5 / 2 ms 4.37, 6 / 2 ms 4.51, 7 / 2 ms 4.70, 5 / 1, 3, 5, 10 ms 4.52, 4.37, 4.53,
  5.18. With 4 ms and 3 ms, same command as above with ``static_k_b0_penalty_stamps
  static_k_b0_penalty_lead`` (3.2 min): sphere press_hold 3.45 -> 2.83 % of RMS, slide
  6.38 -> 4.39 % (2.84 % of peak), liver press_hold 3.13 -> 2.70 %, slide 2.77 -> 2.15 %,
  the 300 Hz band at most 0.07 % of peak, the liver's penetration 0.0013 mm. The
  ``transparent`` profile is this scheme. Against the issue's 1 kHz truth (no
  ``--truth-substeps``): 2.78, 3.99, 2.70 and 2.11 %. The 1.5 ms step time assumed
  here is not what this machine gives the liver: a contact step of the scheme there
  takes about 10 ms (2 Newton, 61 PCG iterations), so the node runs it at about 100
  Hz. Modelled so (``--sim-rate-hz 100 --sim-compute-s 0.008``, same lead and blend,
  3.2 min): liver press_hold 3.91 % of RMS, slide 4.59 % (``static_k_b0_penalty_stamps``
  4.67 and 37.3 %, a 0.13 N spike in its slide); the sphere, which runs at 300 Hz, would
  be 8.49 and 8.16 % there.
- *Side contacts* (2026-12-17): the 0.13 N spike came as the slide's contact left: the
  god-object touched nothing and took the point contacts' push, which points along the
  surface there, as its normal, and :func:`~deformable_sim.contact_model.turned_stiffness`
  turned from that normal to itself: the plane across the slide had the membrane's
  in-plane stiffness (433 N/m against 34 N/m along the normal), and the local model
  pressed the hand into it for 10 ms. The scene now turns from the surface's own normal
  (:meth:`~deformable_sim.contact.ToolContact.vertex_normal` at the node nearest the tool,
  the contact query's angle-weighted pseudonormal). Same commands: at 300 Hz
  ``static_k_b0_penalty_lead`` sphere 2.83 / 4.39 %, liver 2.74 / 2.22 % (2.67 with a
  LAPACK local solve, since reverted) (``static_k_b0_penalty_stamps`` 3.45, 6.36, 2.81,
  2.73 %; 2.0 min); at 100 Hz with
  8 ms steps the liver 3.79 / 4.75 % (stamps 4.29 / 7.10 %, its peak error 10.5 mN
  instead of 127 mN), the sphere 8.49 / 7.60 %; against the 1 kHz truth at 300 Hz 2.78,
  3.98, 2.67 and 2.16 % (sphere press, slide, liver press, slide; with the LAPACK solve).
- *A smaller simulator step* (2026-12-17, session 26): the scene alone steps the liver's
  transparent contact at 300 Hz in 2.8 ms median with one Newton iteration of at most 10
  PCG iterations, 8 node groups and the velocity-change warm start, against 6.3 ms at the
  defaults (2 x 50), its force 3.8 % RMS off the converged step either way. In the loop
  it is not good enough: as ``static_k_b0_penalty_lead`` with those options (same command,
  2.2 min) sphere 8.01 / 7.88 %, liver 8.82 / 9.20 % of RMS, the holds 11-12 % and the
  peak errors 30-73 % of the peak, against the scheme's 2.83, 4.39, 2.65, 2.22 % in the
  same run: not taken (not examined further; the suspect is one Newton iteration
  against the one-sided point contacts).
"""
from __future__ import annotations

import dataclasses
import math
import os
import warnings
from typing import Optional

import numpy as np

from deformable_sim import load_mesh
from deformable_sim.model import Material, build_model
from deformable_sim.scene import (BodySpec, ContactSprings, ReplyForce, Scene, build_body,
                                  tool_reaction)
from deformable_sim.step_clock import StepTime
from haptic_bridge.servo_core import ServoConfig

from .common import (BenchmarkOutput, finish_axes, finite_or_none, md_table, series_style,
                     subplots)
from .teleop_cosim import CosimConfig, DelayConfig, PrescribedDevice, TeleopCosim

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DEFAULT_MESHES = os.path.normpath(os.path.join(REPO, '..', 'shared', 'data', 'meshes'))
LIVER = 'liver-smooth.obj'

PERIOD_S = 1e-3
SIM_RATE_HZ = 300.0
TOOL_RADIUS_M = 0.005
TRUTH_COUPLING_N_PER_M = 1e6
STIFF_SIM_COUPLING_N_PER_M = 5000.0
STIFFER_SIM_COUPLING_N_PER_M = 1e5
LEAD_S = 0.004
"""The lead of scheme static_k_b0_penalty_lead (and the profile transparent) [s]."""
LEAD_BLEND_S = 0.003
"""Its servo blend time [s]."""
IMPLICIT_CONTACT_ITERATIONS = 8
"""Scene contact_iterations of the implicit-contact scheme."""
STAIRCASE_BAND_HZ = (280.0, 320.0)
"""The simulator's rate's band [Hz] at the default 300 Hz (at another rate, the same
share of it: :func:`staircase_band`)."""
STAIRCASE_LIMIT_PCT = 1.0
"""No staircase: the 300 Hz band RMS of the rendered force below this % of the truth's peak."""
POSE_DELAY = DelayConfig(latency_s=0.0005, jitter_s=0.0005)
REPLY_DELAY = DelayConfig(latency_s=0.0005, jitter_s=0.0005)
SIM_COMPUTE_S = 0.0015

#: (name, what it is, servo settings, simulator coupling [N/m] or None: the servo's k
#: (the node's tool.solve_coupling_n_per_m), the Scene's reply_force (tool.reply_force)[,
#: further Scene options of the simulator: contact_stiffness_horizon_s (default None:
#: one step), integrator (default the Scene's), contact_iterations (default 0)])
SCHEMES = [
    ('today', "reply's proxy as it comes (coupling.local_model off)",
     ServoConfig(local_model=False), None, ReplyForce.PROXY),
    ('local_model', 'local model at 1 kHz, blended (the default)', ServoConfig(), None,
     ReplyForce.PROXY),
    ('local_model_stiff_sim',
     f'local model, simulator proxy solved with k_c = {STIFF_SIM_COUPLING_N_PER_M:g} N/m',
     ServoConfig(), STIFF_SIM_COUPLING_N_PER_M, ReplyForce.PROXY),
    ('body_reaction_stiff_sim',
     "as local_model_stiff_sim, the simulator's reply the body's end-of-step reaction "
     "(Scene reply_force='body_reaction'; the node's tool.reply_force: body_reaction, "
     f'tool.solve_coupling_n_per_m: {STIFF_SIM_COUPLING_N_PER_M:g})',
     ServoConfig(), STIFF_SIM_COUPLING_N_PER_M, ReplyForce.BODY_REACTION),
    ('body_reaction_stiff_sim_b0', 'as body_reaction_stiff_sim, servo damping b = 0 (the truth '
     'has no coupling damper)', ServoConfig(damping_ns_per_m=0.0), STIFF_SIM_COUPLING_N_PER_M,
     ReplyForce.BODY_REACTION),
    ('body_reaction_static_k_b0',
     'as body_reaction_stiff_sim_b0 with the simulator solving at k_c = '
     f'{STIFFER_SIM_COUPLING_N_PER_M:g} N/m and its contact model carrying the quasi-static '
     "tissue stiffness (Scene contact_stiffness_horizon_s=inf): the local model's prediction "
     "over a reply's age", ServoConfig(damping_ns_per_m=0.0), STIFFER_SIM_COUPLING_N_PER_M,
     ReplyForce.BODY_REACTION, {'contact_stiffness_horizon_s': math.inf}),
    ('static_k_b0_implicit_contact',
     'as body_reaction_static_k_b0 with the simulator re-solving the contact against each '
     f"step's end configuration (Scene contact_iterations={IMPLICIT_CONTACT_ITERATIONS}: "
     f'{IMPLICIT_CONTACT_ITERATIONS + 1} body steps per step, not real time on the liver)',
     ServoConfig(damping_ns_per_m=0.0), STIFFER_SIM_COUPLING_N_PER_M,
     ReplyForce.BODY_REACTION, {'contact_stiffness_horizon_s': math.inf,
                                'contact_iterations': IMPLICIT_CONTACT_ITERATIONS}),
    ('static_k_b0_penalty',
     'as body_reaction_static_k_b0 with the contact implicit in the step itself (Scene '
     "contact_springs='penalty': each contact's own penalty, its rank-one stiffness along "
     "the normal in the step's matrix; one body step per step)",
     ServoConfig(damping_ns_per_m=0.0), STIFFER_SIM_COUPLING_N_PER_M,
     ReplyForce.BODY_REACTION, {'contact_stiffness_horizon_s': math.inf,
                                'contact_springs': ContactSprings.PENALTY}),
    ('static_k_b0_penalty_stamps',
     'as static_k_b0_penalty with each body step as long as the time between the stamps '
     "of the poses it answers (the node's step_time: pose_stamps), not 1 / 300 s",
     ServoConfig(damping_ns_per_m=0.0), STIFFER_SIM_COUPLING_N_PER_M,
     ReplyForce.BODY_REACTION, {'contact_stiffness_horizon_s': math.inf,
                                'contact_springs': ContactSprings.PENALTY,
                                'step_time': StepTime.POSE_STAMPS}),
    ('static_k_b0_penalty_lead',
     f'as static_k_b0_penalty_stamps with the simulator answering each pose '
     f'{1e3 * LEAD_S:g} ms after its stamp (tool.lead_s: the point predicted from the last '
     f'two poses, deformable_sim.step_clock.PosePredictor) and the servo blending to a '
     f'reply in {1e3 * LEAD_BLEND_S:g} ms (coupling.local_model_blend_s; the profile '
     f'transparent)',
     ServoConfig(damping_ns_per_m=0.0, local_model_blend_s=LEAD_BLEND_S),
     STIFFER_SIM_COUPLING_N_PER_M,
     ReplyForce.BODY_REACTION, {'contact_stiffness_horizon_s': math.inf,
                                'contact_springs': ContactSprings.PENALTY,
                                'step_time': StepTime.POSE_STAMPS, 'lead_s': LEAD_S}),
    ('static_k_b0_penalty_bdf2',
     'as static_k_b0_penalty with the simulator stepping BDF2 (integrator compiled_bdf2)',
     ServoConfig(damping_ns_per_m=0.0), STIFFER_SIM_COUPLING_N_PER_M,
     ReplyForce.BODY_REACTION, {'contact_stiffness_horizon_s': math.inf,
                                'contact_springs': ContactSprings.PENALTY,
                                'integrator': 'compiled_bdf2'}),
    ('static_k_b0_bdf2',
     'as body_reaction_static_k_b0 with the simulator stepping BDF2 (integrator '
     'compiled_bdf2, second order in time) instead of backward Euler',
     ServoConfig(damping_ns_per_m=0.0), STIFFER_SIM_COUPLING_N_PER_M,
     ReplyForce.BODY_REACTION, {'contact_stiffness_horizon_s': math.inf,
                                'integrator': 'compiled_bdf2'}),
]


@dataclasses.dataclass
class Trajectory:
    """A scripted device path: positions and velocities per tick, the phases' ticks.

    Attributes:
        name: trajectory name.
        positions, velocities: (N, 3) [m], [m/s].
        depth: depth of the device's tool surface below the rest surface along n [m], (N,).
        pressing: ticks of the press-in phase (stiffness fit), bool (N,).
        normal: outward rest normal at the press point, (3,).
    """

    name: str
    positions: np.ndarray
    velocities: np.ndarray
    depth: np.ndarray
    pressing: np.ndarray
    normal: np.ndarray


def _profile(segments):
    """Piecewise-linear profile: [(duration [s], end value)], from the first value."""
    start = segments[0][1]
    values, rates = [], []
    for duration, end in segments[1:]:
        n = max(int(round(duration / PERIOD_S)), 1)
        values.append(np.linspace(start, end, n, endpoint=False) + (end - start) / n)
        rates.append(np.full(n, (end - start) / (n * PERIOD_S)))
        start = end
    lead = int(round(segments[0][0] / PERIOD_S))
    return (np.concatenate([np.full(lead, segments[0][1])] + values),
            np.concatenate([np.zeros(lead)] + rates))


def make_trajectory(name: str, point, normal, tangent, *, quick: bool) -> Trajectory:
    """The device path of ``name`` at a surface point [m] (3,) with outward normal n and a
    tangent t (unit, (3,)): x = point + n (r_tool - depth) + t s.
    """
    lead = 0.25       # the servo ramps in over ramp_time_s = 0.2 s; free space meanwhile
    scale = 0.5 if quick else 1.0
    if name in ('press_hold', 'tip'):
        d, v = _profile([(lead, -0.001), (0.4, 0.003), (0.3 * scale, 0.003)])
        s, w = np.zeros_like(d), np.zeros_like(d)
        if name == 'tip':
            d, v = _profile([(lead, -0.001), (0.3, 0.002), (0.3 * scale, 0.002)])
            s, w = np.zeros_like(d), np.zeros_like(d)
    elif name == 'slide':
        d, v = _profile([(lead, -0.001), (0.3, 0.002), (0.5 * scale + 0.1, 0.002)])
        s, w = _profile([(lead + 0.3, 0.0), (0.5 * scale, 0.01 * scale), (0.1, 0.01 * scale)])
    elif name == 'tap':
        d, v = _profile([(lead, -0.001), (0.05, 0.0015), (0.05, -0.001), (0.1, -0.001)])
        s, w = np.zeros_like(d), np.zeros_like(d)
    else:
        raise ValueError(f'unknown trajectory {name!r}; choose from {TRAJECTORIES}')
    n, t = np.asarray(normal, float), np.asarray(tangent, float)
    positions = point[None] + np.outer(TOOL_RADIUS_M - d, n) + np.outer(s, t)
    velocities = np.outer(-v, n) + np.outer(w, t)
    pressing = (v > 0.0) & (d > 0.0)
    return Trajectory(name, positions, velocities, d, pressing, n)


TRAJECTORIES = ('press_hold', 'slide', 'tap', 'tip')


def vertex_normal(model, node: int) -> np.ndarray:
    """Area-weighted outward rest normal at ``node``, (3,)."""
    v, f = model.particle_rest_q, model.tri_indices
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n = fn[np.any(f == node, axis=1)].sum(axis=0)
    return n / np.linalg.norm(n)


def sharpest_node(model) -> int:
    """The surface node with the largest angle deficit (2 pi - its triangles' angles)."""
    v, f = model.particle_rest_q, model.tri_indices
    deficit = np.full(len(v), 2.0 * math.pi)
    for k in range(3):
        a, b, c = v[f[:, k]], v[f[:, (k + 1) % 3]], v[f[:, (k + 2) % 3]]
        e1, e2 = b - a, c - a
        cos = np.einsum('ij,ij->i', e1, e2) / (np.linalg.norm(e1, axis=1)
                                                 * np.linalg.norm(e2, axis=1))
        np.subtract.at(deficit, f[:, k], np.arccos(np.clip(cos, -1.0, 1.0)))
    return int(np.argmax(deficit))


def _tangent(n):
    t = np.cross(n, [0.0, 1.0, 0.0] if abs(n[1]) < 0.9 else [1.0, 0.0, 0.0])
    return t / np.linalg.norm(t)


def bodies(quick: bool, meshes_dir: str):
    """[(name, model, {trajectory: (point, normal)})] and the skip messages."""
    material = Material.tissue(gravity_m_s2=(0.0, 0.0, 0.0))
    out, skipped = [], []
    sphere = build_body(BodySpec(subdivisions=2 if quick else 3, size_m=0.05), material)
    top = int(np.argmax(sphere.particle_rest_q[:, 2]))
    out.append(('sphere', sphere, {'top': top}))
    if quick:
        return out, skipped
    path = os.path.join(meshes_dir, LIVER)
    if not os.path.exists(path):
        skipped.append(f'liver: {path} not found, skipped')
        return out, skipped
    with warnings.catch_warnings():
        warnings.simplefilter('ignore', UserWarning)          # not star-shaped: local centres
        liver = build_model(load_mesh(path, scale=0.01), material=material)
    out.append(('liver', liver, {'top': int(np.argmax(liver.particle_rest_q[:, 2])),
                                 'tip': sharpest_node(liver)}))
    return out, skipped


def _truth_options(quick: bool, substeps: int = 1) -> dict:
    h = PERIOD_S / substeps
    if quick:
        return {'dt': h, 'newton_iterations': 2, 'tolerance': 1e-6, 'max_iterations': 100}
    return {'dt': h, 'newton_iterations': 4, 'tolerance': 1e-10, 'max_iterations': 200}


def _truth_integrator(quick: bool, substeps: int, springs: ContactSprings) -> tuple:
    """The truth's (integrator, options): the prefactored one, or, for point contacts
    (which it does not take), the compiled backward Euler solved to the same tolerance.
    """
    options = _truth_options(quick, substeps)
    if springs is not ContactSprings.PENALTY:
        return 'prefactored_implicit_euler', options
    return 'compiled_implicit_euler', {
        'newton_iterations': options['newton_iterations'],
        'cg_tolerance': options['tolerance'], 'cg_max_iterations': 10 * options['max_iterations'],
        'step_relative': False}


def ground_truth(model, traj: Trajectory, quick: bool, substeps: int = 1,
                 springs: ContactSprings = ContactSprings.ISOTROPIC,
                 contact_iterations: int = 0) -> dict:
    """The tissue's force on the tool held at the device point, stepped at 1 kHz.

    ``substeps`` > 1 steps the body ``substeps`` times per tick (the device point
    interpolated linearly between ticks) and reads the force at each tick: the truth's
    own time-step convergence (the benchmark's truth is 1 kHz, ``substeps`` = 1).
    ``springs``, ``contact_iterations``: the Scene's contact_springs and contact_iterations.
    """
    substeps = int(substeps)
    if substeps < 1:
        raise ValueError(f'substeps must be an integer >= 1, got {substeps}')
    h = PERIOD_S / substeps
    integrator, options = _truth_integrator(quick, substeps, ContactSprings(springs))
    scene = Scene(model, integrator=integrator, integrator_options=options,
                  tool_radius_m=TOOL_RADIUS_M,
                  coupling_stiffness_n_per_m=TRUTH_COUPLING_N_PER_M, contact_springs=springs,
                  contact_iterations=contact_iterations)
    n = len(traj.positions)
    force, reply_force, gap = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros(n)
    for i in range(n):
        for k in range(1, substeps + 1):
            a = k / substeps
            x = traj.positions[i] if i == 0 or k == substeps else \
                (1.0 - a) * traj.positions[i - 1] + a * traj.positions[i]
            reply = scene.step(x, None, h)
        reply_force[i] = reply.force_device
        force[i] = tool_reaction(scene.tools[0].control, scene.sim.state.particle_q)
        gap[i] = float(np.linalg.norm(reply.proxy_device - traj.positions[i])) \
            if reply.in_contact else 0.0
    return {'force_n': force, 'reply_force_n': reply_force, 'penetration_m': float(gap.max())}


def rendered(model, traj: Trajectory, servo: ServoConfig, sim_coupling,
             reply: ReplyForce = ReplyForce.PROXY, seed: int = 0,
             springs: ContactSprings = ContactSprings.ISOTROPIC, *,
             sim_rate_hz: float = SIM_RATE_HZ, sim_compute_s: float = SIM_COMPUTE_S,
             **scene_options):
    """The teleoperation loop's record for one scheme (``reply``: the Scene's reply_force,
    ``springs``: its contact_springs, ``scene_options``: further Scene options, e.g.
    contact_stiffness_horizon_s, integrator, contact_iterations; ``step_time``
    goes to the co-simulation's :class:`CosimConfig`).
    """
    scene_options.setdefault('contact_springs', springs)   # a scheme's own wins
    step_time = scene_options.pop('step_time', StepTime.FIXED)
    lead_s = scene_options.pop('lead_s', 0.0)
    scene = Scene(model, tool_radius_m=TOOL_RADIUS_M, reply_force=reply, **scene_options)
    config = CosimConfig(servo=servo, sim_rate_hz=sim_rate_hz, pose_delay=POSE_DELAY,
                         reply_delay=REPLY_DELAY, sim_compute_s=sim_compute_s, seed=seed,
                         step_time=step_time, lead_s=lead_s)
    cosim = TeleopCosim(scene, PrescribedDevice(traj.positions, traj.velocities), config,
                        sim_coupling_n_per_m=sim_coupling)
    return cosim.run(len(traj.positions))


def _options(scheme) -> dict:
    """A scheme's further Scene options (contact_stiffness_horizon_s, integrator, ...)."""
    return dict(scheme[5]) if len(scheme) > 5 else {}


def _horizon(scheme):
    """A scheme's contact_stiffness_horizon_s (None: one step)."""
    return _options(scheme).get('contact_stiffness_horizon_s')


def band_rms(signal: np.ndarray, band_hz, rate_hz: float = 1.0 / PERIOD_S) -> float:
    """RMS of ``signal`` (N,) in ``band_hz`` (lo, hi) [Hz]: Hann window, linear trend out."""
    x = np.asarray(signal, float)
    if x.size < 16:
        return 0.0
    t = np.arange(x.size)
    x = x - np.polyval(np.polyfit(t, x, 1), t)
    w = np.hanning(x.size)
    spectrum = np.fft.rfft(w * x)
    freq = np.fft.rfftfreq(x.size, 1.0 / rate_hz)
    sel = (freq >= band_hz[0]) & (freq <= band_hz[1])
    power = 2.0 * float(np.sum(np.abs(spectrum[sel]) ** 2)) / (x.size * float(np.sum(w * w)))
    return math.sqrt(power)


def _slope(depth, force):
    if depth.size < 5 or float(np.ptp(depth)) < 1e-5:
        return math.nan
    return float(np.polyfit(depth, force, 1)[0])


PHASES = ('press', 'hold', 'slide')
"""The phases the error is split by: pressing in, held still in contact, sliding."""


def phases(traj: Trajectory) -> np.ndarray:
    """Per tick: 'free' (above the rest surface), 'press' (pressing in), 'slide' (moving
    along the surface) or 'hold' (still, in contact), (N,) str.
    """
    vn = traj.velocities @ traj.normal
    vt = np.linalg.norm(traj.velocities - np.outer(vn, traj.normal), axis=1)
    out = np.full(len(traj.depth), 'free', dtype=object)
    inside = traj.depth > 0.0
    out[inside & (vn < 0.0)] = 'press'
    out[inside & (vn == 0.0) & (vt == 0.0)] = 'hold'
    out[inside & (vt > 0.0)] = 'slide'
    return out


def _window(force, truth):
    touching = (np.linalg.norm(truth, axis=1) > 1e-6) | (np.linalg.norm(force, axis=1) > 1e-6)
    idx = np.flatnonzero(touching)
    mask = np.zeros(len(force), dtype=bool)
    if idx.size:
        mask[idx[0]:idx[-1] + 1] = True
    return mask


def staircase_band(sim_rate_hz: float) -> tuple:
    """The band [Hz] the staircase of a simulator at ``sim_rate_hz`` falls in."""
    scale = sim_rate_hz / SIM_RATE_HZ
    return (STAIRCASE_BAND_HZ[0] * scale, STAIRCASE_BAND_HZ[1] * scale)


def measures(traj: Trajectory, force: np.ndarray, truth: np.ndarray,
             penetration_m: float, band_hz=STAIRCASE_BAND_HZ) -> dict:
    """The figures of one rendered force (N, 3) against the truth (N, 3); ``band_hz``: the
    simulator's rate's band (the staircase).
    """
    inside = _window(force, truth)
    window = np.flatnonzero(inside)
    window = slice(window[0], window[-1] + 1) if window.size else slice(0, 0)
    err = np.linalg.norm(force[window] - truth[window], axis=1)
    mag = np.linalg.norm(truth[window], axis=1)
    peak = float(mag.max()) if mag.size else 0.0
    rms = float(np.sqrt(np.mean(err ** 2))) if err.size else 0.0
    rms_truth = float(np.sqrt(np.mean(mag ** 2))) if mag.size else 0.0
    of_rms = 100.0 / rms_truth if rms_truth > 0.0 else math.nan
    fn, tn = force @ traj.normal, truth @ traj.normal
    # The error split along the rest normal and across it, and by phase (each phase's
    # RMS error in % of the whole window's RMS truth).
    en = (force - truth)[window] @ traj.normal
    et = np.sqrt(np.maximum(err ** 2 - en ** 2, 0.0))
    phase = phases(traj)[window]
    by_phase = {p: float(np.sqrt(np.mean(err[phase == p] ** 2))) * of_rms
                for p in PHASES if np.any(phase == p)}
    press = traj.pressing
    energy = float(np.sum(np.einsum('ij,ij->i', force, traj.velocities)) * PERIOD_S)
    energy_truth = float(np.sum(np.einsum('ij,ij->i', truth, traj.velocities)) * PERIOD_S)
    pct = 100.0 / peak if peak > 0.0 else math.nan
    stair = band_rms(fn[window], band_hz)
    out = {k: finite_or_none(v) for k, v in {
        'truth_peak_n': peak,
        'rms_error_n': rms, 'rms_error_pct_of_peak': rms * pct,
        'rms_error_pct_of_rms': rms * of_rms,
        'normal_rms_error_pct_of_rms': float(np.sqrt(np.mean(en ** 2))) * of_rms
        if en.size else 0.0,
        'tangential_rms_error_pct_of_rms': float(np.sqrt(np.mean(et ** 2))) * of_rms
        if et.size else 0.0,
        'peak_error_n': float(err.max()) if err.size else 0.0,
        'peak_error_pct_of_peak': (float(err.max()) if err.size else 0.0) * pct,
        'felt_stiffness_n_per_m': _slope(traj.depth[press], fn[press]),
        'tissue_stiffness_n_per_m': _slope(traj.depth[press], tn[press]),
        'staircase_rms_n': stair, 'staircase_pct_of_peak': stair * pct,
        'truth_staircase_rms_n': band_rms(tn[window], band_hz),
        'penetration_mm': 1e3 * penetration_m,
        'energy_injected_mj': 1e3 * energy, 'truth_energy_mj': 1e3 * energy_truth,
    }.items()}
    out['rms_error_pct_of_rms_by_phase'] = {p: finite_or_none(v) for p, v in by_phase.items()}
    return out


def reply_error_pct(traj: Trajectory, record, truth: np.ndarray,
                    lead_s: float = 0.0) -> Optional[float]:
    """The simulator's replies against the truth at the times they answer, the stamps of
    their poses plus the simulator's ``lead_s`` (time-aligned: no reply age, no servo): RMS
    of |F_reply - F_truth(stamp + lead)| in % of the truth's RMS over the contact window;
    None without a reply in it.
    """
    ok = record.sim_answered & np.isfinite(record.sim_pose_time_s)
    tick = np.clip(np.rint((record.sim_pose_time_s[ok] + lead_s) / PERIOD_S).astype(int), 0,
                   len(truth) - 1)
    inside = _window(truth, truth)
    keep = inside[tick]
    if not keep.any():
        return None
    err = np.linalg.norm(record.sim_force_n[ok][keep] - truth[tick[keep]], axis=1)
    rms_truth = float(np.sqrt(np.mean(np.sum(truth[inside] ** 2, axis=1))))
    return finite_or_none(100.0 * float(np.sqrt(np.mean(err ** 2))) / rms_truth)


def held_truth_pct(record, truth: np.ndarray, lead_s: float = 0.0) -> Optional[float]:
    """The age floor: the truth itself held as the replies are, each tick the truth at the
    time the reply in the servo answers (its pose's stamp plus ``lead_s``), against the
    truth at the tick: RMS in % of the truth's RMS over the contact window (None without a
    reply in it). A perfect simulator behind the same delays, without a local model, is
    this far off.
    """
    stamps = record.sim_pose_time_s                 # a reply's sequence is its step's index
    seq = record.reply_sequence.astype(int)
    have = (seq >= 0) & (seq < stamps.size)
    have[have] = np.isfinite(stamps[seq[have]])
    inside = _window(truth, truth)
    keep = inside & have
    if not keep.any():
        return None
    tick = np.clip(np.rint((stamps[seq[keep]] + lead_s) / PERIOD_S).astype(int), 0,
                   len(truth) - 1)
    err = np.linalg.norm(truth[tick] - truth[keep], axis=1)
    rms_truth = float(np.sqrt(np.mean(np.sum(truth[inside] ** 2, axis=1))))
    return finite_or_none(100.0 * float(np.sqrt(np.mean(err ** 2))) / rms_truth)


def _penetration(record) -> float:
    ok = ~np.isnan(record.sim_tool_m[:, 0])
    gap = np.linalg.norm(record.sim_proxy_m[ok] - record.sim_tool_m[ok], axis=1)
    contact = np.linalg.norm(record.sim_force_n[ok], axis=1) > 0.0
    return float(gap[contact].max()) if contact.any() else 0.0


def run(out: str, quick: bool, meshes_dir: str = DEFAULT_MESHES, trajectories=None,
        schemes=None, truth_substeps: int = 1,
        springs: ContactSprings | str = ContactSprings.ISOTROPIC,
        truth_contact_iterations: int = 0, sim_rate_hz: float = SIM_RATE_HZ,
        sim_compute_s: float = SIM_COMPUTE_S) -> BenchmarkOutput:
    springs = ContactSprings(springs)
    bo = BenchmarkOutput('transparency', out, quick=quick)
    names = list(trajectories or (('press_hold', 'tap') if quick else TRAJECTORIES))
    chosen = [s for s in SCHEMES if schemes is None or s[0] in schemes]
    meshes, skipped = bodies(quick, meshes_dir)
    cases = [(m, t) for m in meshes for t in names if t != 'tip' or 'tip' in m[2]]
    na = [f'{m[0]}: tip (no sharp tip on a sphere)' for m in meshes for t in names
          if t == 'tip' and 'tip' not in m[2]]
    progress = bo.progress(len(cases), cases=len(cases))
    bo.results.update(
        meshes_dir=meshes_dir, skipped=skipped, not_applicable=na,
        servo_period_s=PERIOD_S, sim_rate_hz=sim_rate_hz, tool_radius_m=TOOL_RADIUS_M,
        pose_delay=dataclasses.asdict(POSE_DELAY), reply_delay=dataclasses.asdict(REPLY_DELAY),
        sim_compute_s=sim_compute_s,
        truth_integrator=_truth_integrator(quick, truth_substeps, springs)[0],
        truth_options=_truth_integrator(quick, truth_substeps, springs)[1],
        truth_substeps=truth_substeps,
        truth_coupling_n_per_m=TRUTH_COUPLING_N_PER_M, contact_springs=springs.value,
        truth_contact_iterations=truth_contact_iterations,
        staircase_band_hz=list(staircase_band(sim_rate_hz)),
        staircase_limit_pct=STAIRCASE_LIMIT_PCT,
        schemes=[{'name': s[0], 'description': s[1], 'servo': dataclasses.asdict(s[2]),
                  'sim_coupling_n_per_m': s[3], 'reply_force': s[4].value,
                  'contact_stiffness_horizon_s': (
                      'inf (quasi-static)' if _horizon(s) == math.inf else _horizon(s)),
                  'integrator': _options(s).get('integrator', 'compiled_implicit_euler'),
                  'contact_iterations': _options(s).get('contact_iterations', 0),
                  'step_time': StepTime(_options(s).get('step_time', StepTime.FIXED)).value,
                  'contact_springs': ContactSprings(
                      _options(s).get('contact_springs', springs)).value}
                 for s in chosen],
        cases=[])
    traces = {}
    for (mesh_name, model, points), traj_name in cases:
        node = points['tip' if traj_name == 'tip' else 'top']
        normal = vertex_normal(model, node)
        traj = make_trajectory(traj_name, model.particle_rest_q[node], normal, _tangent(normal),
                               quick=quick)
        truth = ground_truth(model, traj, quick, truth_substeps, springs,
                             truth_contact_iterations)
        case = {'mesh': mesh_name, 'nodes': int(model.particle_count), 'trajectory': traj_name,
                'ticks': len(traj.positions), 'truth_penetration_mm':
                1e3 * truth['penetration_m'], 'schemes': {}}
        traces[(mesh_name, traj_name)] = {'truth': truth['force_n'] @ traj.normal,
                                          'reply_truth': truth['reply_force_n'] @ traj.normal,
                                          'time': np.arange(len(traj.positions)) * PERIOD_S}
        for scheme in chosen:
            name, _, servo, k_sim, reply = scheme[:5]
            rec = rendered(model, traj, servo, k_sim, reply, springs=springs,
                           sim_rate_hz=sim_rate_hz, sim_compute_s=sim_compute_s,
                           **_options(scheme))
            band = staircase_band(sim_rate_hz)
            m = measures(traj, rec.force_n, truth['force_n'], _penetration(rec), band)
            m['rendered_stiffness_n_per_m'] = rec.stiffness_n_per_m
            lead_s = _options(scheme).get('lead_s', 0.0)
            m['reply_error_pct_of_rms'] = reply_error_pct(traj, rec, truth['force_n'], lead_s)
            m['held_truth_pct_of_rms'] = held_truth_pct(rec, truth['force_n'], lead_s)
            m['vs_reply_truth'] = measures(traj, rec.force_n, truth['reply_force_n'],
                                           _penetration(rec), band)
            case['schemes'][name] = m
            traces[(mesh_name, traj_name)][name] = rec.force_n @ traj.normal
        bo.results['cases'].append(case)
        progress.done(f'{mesh_name} {traj_name}')
    _report(bo, chosen, skipped, na)
    _figure(bo, traces, chosen)
    return bo


def _report(bo, chosen, skipped, na):
    r = bo.results
    bo.md('Device trajectories played through the teleoperation loop '
          '(`benchmarks.teleop_cosim`: ServoCore at 1 kHz, Scene at '
          f'{r["sim_rate_hz"]:g} Hz with its default integrator, each step 1 / '
          f'{r["sim_rate_hz"]:g} s long unless the scheme says otherwise (step_time fixed; '
          "the node's default is pose_stamps, scheme static_k_b0_penalty_stamps), "
          'poses and replies '
          f'{1e3 * POSE_DELAY.latency_s:g} ms + U(0, {1e3 * POSE_DELAY.jitter_s:g} ms) each way, '
          f'{1e3 * r["sim_compute_s"]:g} ms step time) against the ground truth: the same '
          f'trajectory at {1e-3 * r["truth_substeps"] / PERIOD_S:g} kHz with '
          f'{r["truth_integrator"]} ({r["truth_options"]["newton_iterations"]} Newton, '
          'tolerance '
          f'{r["truth_options"].get("tolerance", r["truth_options"].get("cg_tolerance")):g}, '
          f'contact springs {r["contact_springs"]}) and the tool held at the device point '
          f"(coupling {TRUTH_COUPLING_N_PER_M:g} N/m): the tissue's force at the device.\n")
    bo.md('Schemes:\n' + ''.join(
        f'- `{s[0]}`: {s[1]}; ServoConfig(stiffness_n_per_m={s[2].stiffness_n_per_m:g}, '
        f'damping_ns_per_m={s[2].damping_ns_per_m:g}, local_model={s[2].local_model}, '
        f'local_model_blend_s={s[2].local_model_blend_s:g}, slew_rate_n_per_s='
        f'{s[2].slew_rate_n_per_s:g}, ramp_time_s={s[2].ramp_time_s:g}, '
        f"max_injected_power_w={s[2].max_injected_power_w:g}); device: the mock's "
        '(0.88 N continuous, 4 N s/m damping, 400 N/m nominal stiffness)\n' for s in chosen))
    header = ['mesh', 'trajectory', 'scheme', 'truth peak [N]', 'RMS err [N]',
              'RMS err [% peak]', 'RMS err [% RMS]', 'peak err [N]', 'peak err [% peak]',
              'felt k [N/m]', 'tissue k [N/m]', f'{r["sim_rate_hz"]:g} Hz RMS [mN]',
              f'truth {r["sim_rate_hz"]:g} Hz [mN]',
              'penetration [mm]', 'energy [mJ]', 'truth energy [mJ]']
    rows = []
    for case in r['cases']:
        for name, m in case['schemes'].items():
            rows.append([case['mesh'], case['trajectory'], name, m['truth_peak_n'],
                         m['rms_error_n'], m['rms_error_pct_of_peak'],
                         m['rms_error_pct_of_rms'], m['peak_error_n'],
                         m['peak_error_pct_of_peak'], m['felt_stiffness_n_per_m'],
                         m['tissue_stiffness_n_per_m'], 1e3 * m['staircase_rms_n'],
                         1e3 * m['truth_staircase_rms_n'], m['penetration_mm'],
                         m['energy_injected_mj'], m['truth_energy_mj']])
    bo.md(md_table(header, rows))
    bo.md('Felt and tissue stiffness: slope of the normal force against the depth below '
          'the rest surface while pressing in (a viscous tissue pressed at 1 cm/s: the '
          'slope includes its rate-dependent part). Penetration: the device point beyond '
          "the simulator's proxy (the truth: beyond the tool held at it). Energy: sum of "
          'F . v dt over the trajectory (> 0: the device pushed energy into the hand).\n')
    bo.md(_decomposition(r))
    bo.md(_verdict(r))
    for line in skipped + na:
        bo.md(f'- {line}')


def _pct(value) -> str:
    return '-' if value is None else f'{value:.2f}'


def _decomposition(r) -> str:
    """Where the error is: by phase, along / across the normal, and in the replies."""
    rows = []
    for case in r['cases']:
        for name, m in case['schemes'].items():
            ph = m['rms_error_pct_of_rms_by_phase']
            rows.append([case['mesh'], case['trajectory'], name, _pct(m['rms_error_pct_of_rms']),
                         *(_pct(ph.get(p)) for p in PHASES),
                         _pct(m['normal_rms_error_pct_of_rms']),
                         _pct(m['tangential_rms_error_pct_of_rms']),
                         _pct(m['reply_error_pct_of_rms']),
                         _pct(m.get('held_truth_pct_of_rms'))])
    return ("Error decomposition, each in % of the truth's RMS over the contact window: "
            'the RMS error within each phase (press-in, hold, slide), its part along the '
            "rest normal and across it, and the simulator's replies against the truth at "
            'the times they answer (the stamps of their poses, plus the lead of a scheme '
            'with one; time-aligned: no reply age, no servo); held truth: the truth itself '
            'held as the replies are (each tick, the truth at the time the reply in the '
            'servo answers), the age floor of a perfect simulator behind the same delays '
            'without a local model.\n'
            + md_table(['mesh', 'trajectory', 'scheme', 'RMS err [% RMS]', 'press', 'hold',
                        'slide', 'normal', 'tangential', 'replies', 'held truth'], rows))


def _yes(value, limit) -> str:
    return 'n/a' if value is None else ('yes' if value <= limit else 'no')


def _verdict(r) -> str:
    """The issue's done-when on press_hold and slide, per scheme."""
    lines = ["Done-when (press_hold and slide): RMS error <= 5 % (of the truth's RMS and of "
             f'its peak), {r["sim_rate_hz"]:g} Hz band below {STAIRCASE_LIMIT_PCT:g} % of the '
             'peak, penetration '
             '< 1 mm on the liver.\n']
    rows = []
    for case in r['cases']:
        if case['trajectory'] not in ('press_hold', 'slide'):
            continue
        for name, m in case['schemes'].items():
            liver = case['mesh'] == 'liver'
            rows.append([case['mesh'], case['trajectory'], name,
                         _yes(m['rms_error_pct_of_rms'], 5.0),
                         _yes(m['rms_error_pct_of_peak'], 5.0),
                         _yes(m['staircase_pct_of_peak'], STAIRCASE_LIMIT_PCT),
                         _yes(m['penetration_mm'], 1.0) if liver else '-'])
    return lines[0] + md_table(['mesh', 'trajectory', 'scheme', '<= 5 % of RMS',
                                '<= 5 % of peak', 'no staircase', 'penetration < 1 mm'], rows)


def _figure(bo, traces, chosen):
    keys = list(traces)
    if not keys:
        return
    cols = min(2, len(keys))
    rows = int(math.ceil(len(keys) / cols))
    fig, axes = subplots(rows, cols, figsize=(6.5 * cols, 3.4 * rows), squeeze=False)
    rate = f'{1e-3 * bo.results["truth_substeps"] / PERIOD_S:g} kHz'   # the truth's steps
    for ax, key in zip(axes.flat, keys):
        tr = traces[key]
        t = tr['time']
        ax.plot(t, tr['truth'], label=f'ground truth (tissue reaction, {rate})', color='k',
                linewidth=3.0)
        ax.plot(t, tr['reply_truth'], label=f'reply force k_c (p - d) at {rate}, tool at device',
                color='0.5', linewidth=1.0, linestyle=':')
        for k, (name, *_rest) in enumerate(chosen):
            style = series_style(k + 1, points=len(t))
            ax.plot(t, tr[name], label=name, **style)
        finish_axes(ax, f'{key[0]}: {key[1]}', 'time [s]', 'normal force [N]')
    for ax in list(axes.flat)[len(keys):]:
        ax.set_visible(False)
    bo.figure(fig, 'transparency.png')


def main(argv=None) -> int:
    import argparse
    p = argparse.ArgumentParser(prog='python -m benchmarks transparency',
                                description=__doc__.splitlines()[0])
    p.add_argument('--out', required=True, help='output directory (created)')
    p.add_argument('--quick', action='store_true', help='CI-sized run (the small sphere)')
    p.add_argument('--meshes', default=DEFAULT_MESHES, help='directory holding ' + LIVER)
    p.add_argument('--trajectories', nargs='*', choices=TRAJECTORIES, default=None)
    p.add_argument('--schemes', nargs='*', choices=[s[0] for s in SCHEMES], default=None)
    p.add_argument('--truth-substeps', type=int, default=1,
                   help="body steps per 1 ms tick in the ground truth (default 1: the issue's "
                        '1 kHz truth; 2, 4: its own time-step convergence)')
    p.add_argument('--contact-springs', choices=[c.value for c in ContactSprings],
                   default=ContactSprings.ISOTROPIC.value,
                   help="the Scene's contact_springs, in the truth and every scheme but one "
                        'that sets its own (default isotropic; with penalty the truth steps '
                        'compiled_implicit_euler at the same tolerance, as the prefactored '
                        'integrator does not take point contacts)')
    p.add_argument('--truth-contact-iterations', type=int, default=0,
                   help="the truth Scene's contact_iterations (default 0: the issue's truth; "
                        "8: its contact solved against each step's end configuration)")
    p.add_argument('--sim-rate-hz', type=float, default=SIM_RATE_HZ,
                   help="the simulator's step rate in every scheme (default 300: the node's "
                        'rate_hz; lower: the rate a machine sustains on a mesh)')
    p.add_argument('--sim-compute-s', type=float, default=SIM_COMPUTE_S,
                   help="time from a step's start to its reply leaving [s] (default 0.0015; "
                        'the liver in contact takes about 0.01 here: use 100 Hz with 0.008)')
    args = p.parse_args(argv)
    if not 1.0 <= args.sim_rate_hz <= 1000.0:
        p.error(f'--sim-rate-hz must be in [1, 1000], got {args.sim_rate_hz:g}')
    if not 0.0 <= args.sim_compute_s < 1.0 / args.sim_rate_hz:
        p.error(f'--sim-compute-s must be in [0, 1 / --sim-rate-hz), got {args.sim_compute_s:g}')
    if args.truth_contact_iterations < 0:
        p.error(f'--truth-contact-iterations must be >= 0, got {args.truth_contact_iterations}')
    if args.truth_substeps < 1:
        p.error(f'--truth-substeps must be >= 1, got {args.truth_substeps}')
    bo = run(args.out, args.quick, args.meshes, args.trajectories, args.schemes,
             args.truth_substeps, args.contact_springs, args.truth_contact_iterations,
             args.sim_rate_hz, args.sim_compute_s)
    bo.write()
    print('\n'.join(bo.report))
    return 0
