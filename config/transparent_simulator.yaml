# Overlay on config/simulator.yaml: the simulator's side of the transparent profile, the
# scheme static_k_b0_penalty_lead of `python -m benchmarks transparency` (measured
# 2026-12-17 against a 4 kHz truth: liver press-and-hold 2.74 % RMS, slide 2.22 %; the
# 642-node sphere 2.83 and 4.39 %; the defaults' scheme, local_model, is further off:
# see the benchmark's report). Load it
# after simulator.yaml (a later file wins):
#   ros2 launch deformable_haptics teleop.launch.py profile:=transparent
#   ros2 run deformable_haptics simulator --ros-args --params-file simulator.yaml \
#     --params-file transparent_simulator.yaml
# For a low-latency link: with 50 ms of reply delay a stylus held with a relaxed grip does
# not settle on the soft sphere (22-51 mm/s RMS in the hold, the defaults 1.7-2.6 mm/s;
# up to 25 ms, 0.04-0.42 mm/s); the passivity controller keeps the net energy at about
# zero (at most +0.009 mJ over a press; benchmarks passivity_delay, scheme transparent).
# Pair it with transparent_bridge.yaml: the bridge must keep coupling.local_model on (its
# default) to render the stiff k_c below through its own coupling.
simulator:
  ros__parameters:
    tool:
      # The simulator solves its proxy with its own stiff coupling k_c (sent with each
      # reply on haptic/contact), not the bridge's announced 200 N/m: the device does not
      # sink millimetres into the tissue.
      solve_coupling_n_per_m: 100000.0
      # Each reply is the body's reaction on the tool at the end of the step.
      reply_force: body_reaction
      # Point contacts: each contact's penalty and its stiffness along the normal are in
      # the step itself (one body step), one-sided.
      contact_springs: penalty
      # The local model's K_local is the tissue's quasi-static stiffness.
      contact_model_stiffness: quasi_static
      # Each step answers the point the hand will be 4 ms after the pose's stamp (about
      # when its reply is felt), predicted from the last two poses; the bridge's local
      # model corrects for the hand's deviation from it.
      lead_s: 0.004
    # Each body step is the time between the stamps of the poses it answers (the default,
    # auto, with the default backward-Euler integrator; written out here).
    step_time: auto
