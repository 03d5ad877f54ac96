# Defaults of the simulator node (deformable_haptics_ros/simulator_parameters.py declares
# each one with its type, description and range). Floats are written with a decimal point.
# (live): `ros2 param set` takes effect at once; (read-only): restart the node to change it.
# The coupling stiffness is the bridge's (coupling.stiffness_n_per_m in haptic_bridge.yaml),
# announced on haptic/coupling; tool.coupling_stiffness_n_per_m is ignored (one release).
# tool.solve_coupling_n_per_m > 0 has the simulator solve with its own k_c instead (sent on
# haptic/contact; for a bridge with coupling.local_model on, see docs/ARCHITECTURE.md).
# Work per step is bounded: with integrator semi_implicit_euler, a material and rate_hz
# whose stable explicit step needs more than max_substeps substeps per step are refused:
# at start the node exits 2 naming the parameters, the substeps needed and the rate that
# would keep within the cap; a live set is refused with the same reason. (Chosen over a
# silent switch to implicit_euler: the integrator asked for is the one that runs.) At run
# time a contact that needs more is stepped by backward Euler and counted in diagnostics
# (substep_cap_hits). compiled_implicit_euler's work is bounded by newton_iterations x
# cg_max_iterations PCG iterations, implicit_euler's by newton_iterations x 200 (and the
# recovery retries).
simulator:
  ros__parameters:
    # (read-only) mesh file (OBJ/STL/PLY/OFF); empty: the generated shape below
    mesh: ''
    # (read-only) file units to metres [1e-06, 1000.0]
    mesh_scale: 1.0
    # (read-only) how much loading may repair the mesh file (none: validate only; basic: weld, drop degenerate and duplicate faces, fix the winding; close: also fill holes, cut non-manifold edges, handle parts): none, basic, close
    mesh_repair: basic
    # (read-only) mesh_repair close with several parts: keep the largest, merge open parts, or reject: largest, merge, reject
    mesh_parts: largest
    # (read-only) generated shape when mesh is empty: irregular_sphere, irregular_ellipsoid, breast_phantom, icosphere
    shape: irregular_sphere
    # (read-only) icosphere level of the generated shape (3: 642 nodes) [1, 7]
    subdivisions: 3
    # (read-only) generated shape radius / base radius [m] [0.001, 10.0]
    size_m: 0.05
    # (read-only) property estimation scheme: A, B, C, C_barycentric
    scheme: C
    material:
      # (live) total mass M [kg] [1e-06, 1000.0]
      mass_kg: 0.2
      # (live) surface modulus E_surface [N/m^2] [0.0, 1000000000.0]
      surface_modulus_pa: 500.0
      # (live) inner elasticity E_inner [N/m^2] [0.0, 1000000000.0]
      inner_modulus_pa: 3000.0
      # (live) Rayleigh alpha [1/s] [0.0, 10000.0]
      mass_damping_per_s: 6.0
      # (live) Rayleigh beta [s] [0.0, 1.0]
      stiffness_damping_s: 0.001
      # (live) apply gravity (-9.81 m/s^2 along scene z)
      gravity: false
      # (live) volume preservation: bulk modulus [Pa], 0 = off (the paper's model); tissue is nearly incompressible [0.0, 1000000000.0]
      bulk_modulus_pa: 0.0
    # (read-only) integrator (compiled_implicit_euler: backward Euler in one compiled call per step, faster than implicit_euler at equal settings: benchmarks real_meshes; compiled_bdf2: second-order BDF2 on the same step, about half backward Euler's error on the liver at 1 ms at the same cost, its first step and any step after a state or rate change backward Euler; not with tool.contact_iterations > 0; active_region_compiled_implicit_euler: the compiled step on the nodes that move or touch the tool, and their neighbours, only (the rest do not move), for a local touch on a large mesh that starts at rest: benchmarks real_meshes, skip): compiled_implicit_euler, compiled_bdf2, active_region_compiled_implicit_euler, implicit_euler, semi_implicit_euler
    integrator: compiled_implicit_euler
    # (read-only) semi_implicit_euler: most substeps per step, a bound on its work (a material and rate_hz that need more are refused; 642 nodes: about 45 us a substep) [1, 10000]
    max_substeps: 100
    # (live) Newton iterations per implicit step (1: linearised backward Euler, about 1 % off the converged step on a real mesh) [1, 20]
    newton_iterations: 2
    # (read-only) the compiled integrators: PCG iterations per Newton iteration at most (a bound on its work per step) [1, 10000]
    cg_max_iterations: 50
    # (read-only) compiled_implicit_euler / compiled_bdf2: node groups of the two-level PCG preconditioner (0: block Jacobi alone; on the 2,194-node liver at 1 kHz, 8 groups with newton_iterations 1, cg_max_iterations 10 and warm_start velocity_change step in 0.89 ms, 0.91 % off the converged step: benchmarks real_meshes) [0, 64]
    coarse_groups: 0
    # (read-only) compiled_implicit_euler / compiled_bdf2: springs stronger than this at rest (their axial stiffness over their nodes' diagonals) have their two nodes solved together in the preconditioner (0: none; on the liver at the default budget 57 -> 40 PCG iterations a step) [0.0, 1.0]
    pair_threshold: 0.5
    # (read-only) the compiled integrators: where the first Newton solve starts (correction: the last step's last correction; velocity_change: the last step's whole velocity change, fewer iterations at a small budget on real meshes: benchmarks real_meshes): correction, velocity_change
    warm_start: correction
    # (live) relative CG residual of the implicit solve (tighter buys no accuracy: benchmarks work_precision) [1e-12, 0.1]
    cg_tolerance: 0.001
    # (live) simulation steps per second (dt = 1 / rate_hz) [1.0, 5000.0]
    rate_hz: 300.0
    # (read-only) how long each body step is (fixed: 1 / rate_hz; pose_stamps: the time between the stamps of the first tool's poses the steps answer, within [0.25, 2] / rate_hz, so the body keeps the device's time when poses arrive with jitter: on the 300 Hz liver slide the replies are 2.1 % RMS off a 4 kHz truth, 3.6 % with fixed (benchmarks transparency); backward-Euler integrators only; auto: pose_stamps with those, fixed with the others): fixed, pose_stamps, auto
    step_time: auto
    # (live) mesh-state publishing rate when subscribed [Hz] [0.1, 1000.0]
    mesh_rate_hz: 20.0
    # (live) diagnostics rate [Hz] [0.01, 100.0]
    diagnostics_rate_hz: 1.0
    # (live) frame of the mesh topics
    scene_frame: world
    # (read-only) frame of haptic/pose, haptic/wrench and the replies
    device_frame: haptic_base
    device_to_scene:
      # (live) device origin in the scene [m]
      translation: [0.0, 0.0, 0.0]
      # (live) device-to-scene rotation
      rotation_xyzw: [0.0, 0.0, 0.0, 1.0]
      # (live) scene metres per device metre [0.0001, 10000.0]
      scale: 1.0
      # (live) device newtons per scene newton [0.0, 1000.0]
      force_scale: 1.0
    # (read-only) anchors follow the body (it may move and turn as a whole); needs implicit_euler and no fixed base
    floating: false
    # Several tools on one body (docs/ARCHITECTURE.md, "Several tools"): each name gets its
    # own topic set <name>/haptic/pose, wrench, coupling, proxy, feedback, contact (a bridge
    # started in namespace /<name> matches); its own input gate, coupling and contact; the
    # replies go to the tool they answer. config/bimanual_simulator.yaml has two tools.
    tools:
      # (read-only) the tools this simulator serves, one topic set each: <name>/haptic/pose ... <name>/haptic/contact (a bridge in namespace /<name> matches); '': the node's own haptic/* (the default: one tool); names are ROS name tokens, each used once
      names: ['']
      # (read-only) frame of each tool's haptic/* topics, one per tool in tools.names; '' (or the default, one empty entry, for every tool): device_frame
      device_frames: ['']
      # (read-only) each tool's device origin in the scene relative to device_to_scene.translation, x y z per tool in tools.names order [m]; the default, three zeros: no offset for any tool
      scene_offsets_m: [0.0, 0.0, 0.0]
    # (read-only) contact (pose drives a tool) or force (wrench at nearest node): contact, force
    interaction: contact
    tool:
      # (live) tool sphere radius [m] [1e-05, 1.0]
      radius_m: 0.005
      # (live) contact penalty per triangle [N/m] [0.001, 10000000.0]
      contact_stiffness_n_per_m: 2000.0
      # (read-only) the coupling k_c the simulator solves its proxy with [N/m]: 0 (the contract): the k the bridge announces on haptic/coupling; > 0: this k_c, announcements are not solved with, and haptic/contact carries it as the k_c of the reply (a stiff k_c, e.g. 5000 with tool.reply_force body_reaction, keeps the device within a fraction of a mm of the proxy: benchmarks transparency). The bridge renders it through its local model (coupling.local_model, on by default); a bridge with it off renders k (proxy - device) with its own k, k / k_c of the reply force, nearly none, and reads a proxy within coupling.free_space_tolerance_m as free space [0.0, 1000000.0]
      solve_coupling_n_per_m: 0.0
      # (read-only) what a contact reply's force is: proxy: k_c (proxy - tool) with the god-object proxy solved before the body step (a moving tool adds about the penalty x dt of damping); body_reaction: the contact springs' reaction on the body at the end of the step, the proxy at tool + force / k_c: proxy, body_reaction
      reply_force: proxy
      # (read-only) how the contact springs pull the touched nodes: isotropic: to targets fixed for the step, which also holds the nodes back across the contact normal (a drag of about penalty x dt that grows with the step); normal: the targets follow each node's predicted motion across the normal (a frictionless slide is not held back: benchmarks transparency --contact-springs); penalty: no springs, each contact's own penalty, implicit in the step and along the normal only (at 300 Hz a press on the sphere 12 % RMS off the same at 4 kHz, against 45 % isotropic): isotropic, normal, penalty
      contact_springs: isotropic
      # (read-only) the tissue stiffness K_local in each reply's contact model (haptic/contact): one_step: the backward-Euler matrix over one step (mass and damping included); quasi_static: the springs only, what the bridge's local model needs to predict the force along the hand's path over a reply's age of several ms (benchmarks transparency): one_step, quasi_static
      contact_model_stiffness: one_step
      # (read-only) extra body steps per step that re-solve the contact against the end configuration (implicit contact: at 300 Hz the liver press is 27.7 % RMS off the same at 4 kHz with 0, 3.9 % with 8); each costs one more body step, so the rate must allow it (0: none) [0, 32]
      contact_iterations: 0
      # (live) answer each pose at the point the hand will be this long after its stamp, predicted from the last two poses (deformable_sim.step_clock.PosePredictor): a reply is felt 3-7 ms after its pose left, and the body's state then is what the hand feels; 0.004 with the transparent profile (benchmarks transparency: the 642-node sphere's slide 6.4 -> 4.4 % RMS off its 4 kHz truth) [s] (0: the pose's own point) [0.0, 0.05]
      lead_s: 0.0
    contact:
      # (read-only) static Coulomb friction mu_s at the proxy (0: frictionless) [0.0, 10.0]
      friction_static: 0.0
      # (read-only) kinetic Coulomb friction mu_k at the proxy, at most mu_s [0.0, 10.0]
      friction_kinetic: 0.0
    input:
      # (live) inputs older than this are dropped as stale [s] [0.001, 60.0]
      max_age_s: 0.5
      # (live) no fresh pose for this long: tool released [s] [0.001, 60.0]
      timeout_s: 0.1
      # (live) device poses farther from the device origin are dropped [0.001, 100.0]
      workspace_radius_m: 2.0
      # (live) wrenches above this magnitude are dropped [N] [0.001, 10000.0]
      max_force_n: 50.0
      # (live) messages beyond this rate per topic are dropped [1.0, 1000000.0]
      max_rate_hz: 5000.0
    refine:
      # (live) radius of a run-time refinement around the tool [m] [1e-05, 10.0]
      radius_m: 0.01
      # (live) a refinement that would leave more nodes is refused [4, 200000]
      max_nodes: 2562
      # (live) a refinement sooner than this after the previous one is refused [s] [0.0, 3600.0]
      min_interval_s: 1.0
    # (live) write a JSON summary here on exit (empty: none)
    summary_path: ''
    # TF and RViz (deformable_haptics_ros/tf_frames.py; rviz/teleop.rviz shows them).
    tf:
      # (read-only) publish scene_frame -> device_frame on /tf_static from device_to_scene.* (not with tf.device_frame_from_tf)
      publish_static: true
      # (read-only) publish scene_frame -> tf.tool_frame and tf.proxy_frame on /tf at tf.rate_hz
      publish_tool: false
      # (read-only) TF frame of the tool centre (tf.publish_tool)
      tool_frame: haptic_tool
      # (read-only) TF frame of the proxy (tf.publish_tool)
      proxy_frame: haptic_proxy
      # (read-only) rate of /tf and of the tool markers [Hz] [0.5, 1000.0]
      rate_hz: 30.0
      # (read-only) take scene_frame <- device_frame from /tf_static (a robot stack publishes it) instead of device_to_scene.translation/rotation_xyzw; the tool is held released until it arrives
      device_frame_from_tf: false
      # (read-only) tf.device_frame_from_tf: log an error when the transform has not arrived after this long [s] (the node keeps waiting) [0.1, 3600.0]
      wait_s: 5.0
    markers:
      # (live) length of the force arrow per newton [m/N] [0.0, 10.0]
      force_scale_m_per_n: 0.01
      # (live) surface marker: the displacement from rest drawn with the last colour [m] [1e-06, 10.0]
      displacement_full_scale_m: 0.01
