# Defaults of the haptic_bridge node (deformable_haptics_ros/bridge_parameters.py declares each
# one with its type, description and range). Floats are written with a decimal point.
# (live): `ros2 param set` takes effect at once; (read-only): restart the node to change it.
# Names before the dotted groups (stiffness_n_per_m, scenario_point, ...) are still accepted
# at start-up, with a warning, until the next release.
haptic_bridge:
  ros__parameters:
    # (read-only) device back end: mock, openhaptics
    device: mock
    # (read-only) frame of the published pose/wrench and of accepted proxy/feedback
    device_frame: haptic_base
    # (live) haptic/pose (and haptic/wrench) publish rate [Hz] [1.0, 1000.0]
    pose_rate_hz: 1000.0
    # (live) haptic/buttons rate [Hz]; changes are published at once [0.1, 1000.0]
    buttons_rate_hz: 10.0
    # (live) /diagnostics rate [Hz] [0.1, 10.0]
    diagnostics_rate_hz: 1.0
    # (live) publish the user force on haptic/wrench when the device reports one
    publish_wrench: true
    # (live) write the exit summary (ticks, rates, peak force) as JSON here
    summary_path: ''
    openhaptics:
      # (read-only) OpenHaptics: path or soname of libHD
      library_path: libHD.so
      # (read-only) OpenHaptics: device name ("" = HD_DEFAULT_DEVICE, e.g. "Default PHANToM")
      device_name: ''
    servo:
      # (read-only) where the 1 kHz servo loop runs: process, thread
      mode: process
      # (read-only) SCHED_FIFO priority of the servo loop, 0 = normal scheduling; if refused
      # (no CAP_SYS_NICE / rtprio limit) the loop runs at normal priority with a warning.
      # benchmarks/servo_loop.py: without it the loop misses its p99 goal on a loaded machine.
      # [0, 99]
      realtime_priority: 50
      # (read-only) mock: write every force the servo loop wrote to this CSV at exit
      force_record_path: ''
    input:
      # (live) proxy/feedback stamped further than this from now are dropped [s] [0.001, 10.0]
      max_age_s: 0.5
      # (live) proxy/feedback beyond this sustained rate per topic are dropped [Hz]
      # [1.0, 1000000.0]
      max_rate_hz: 5000.0
      # (live) proxy/feedback age after which the force ramps to zero [s] [0.001, 1.0]
      timeout_s: 0.05
    coupling:
      # (live) virtual coupling stiffness k [N/m] (clamped to the passivity bound; the
      # rendered k is announced on haptic/coupling) [0.0, 10000.0]
      stiffness_n_per_m: 200.0
      # (live) virtual coupling damping b [N s/m] (clamped to the passivity bound)
      # [-100.0, 100.0]
      damping_ns_per_m: 0.5
      # (live) fraction of haptic/feedback added to the coupling force [0.0, 1.0]
      feedforward_gain: 0.0
      # (read-only) render the simulator's local contact model (haptic/contact) every servo
      # tick between replies, blended to each new reply; false: the reply's proxy as it comes
      local_model: true
      # (read-only) time constant of the blend from one reply's contact model to the next
      # [s] [0.0001, 1.0]
      local_model_blend_s: 0.01
      # (live) fraction of the device damping the coupling may use [0.05, 0.99]
      passivity_margin: 0.9
      # (live) a proxy within this distance of the pose it answers (matched by stamp) means
      # no contact: no spring is rendered, so the stylus does not drag the delayed proxy
      # through free space; 0 = always render the spring [m] [0.0, 0.01]
      free_space_tolerance_m: 0.0001
    safety:
      # (live) extra force clamp [N]; 0 = the device nominal continuous force (a larger
      # value never raises the clamp) [0.0, 100.0]
      max_force_n: 0.0
      # (live) force ramp-in / ramp-out time [s] [0.001, 10.0]
      ramp_time_s: 0.2
      # (live) largest force change per second [N/s] [0.01, 1000.0]
      slew_rate_n_per_s: 200.0
      # (live) most net energy per second the device may inject into the hand, whatever
      # proxy arrives (a passivity observer on the device port shortens the force along
      # the motion beyond it) [W] [0.001, 1.0]
      max_injected_power_w: 0.05
      # (live) most force reversals per second; a further one is held at zero, not
      # flipped [1/s] [0.5, 50.0]
      max_force_reversals_hz: 20.0
      # (read-only) time-domain passivity controller (Hannaford and Ryu 2002): the device
      # injects no net energy over a contact, however late the replies (it adds damping along
      # the motion when the contact would give back more than it took); false: only
      # safety.max_injected_power_w bounds it
      passivity_controller: true
    mock:
      # (read-only) mock motion: hold, press, poke, circle, replay
      scenario: hold
      # (read-only) mock: hold point / press start / poke and circle centre [m]
      point: [0.0, 0.0, 0.06]
      # (read-only) mock: press and poke direction, circle normal
      direction: [0.0, 0.0, -1.0]
      # (read-only) mock press travel [m] [0.0, 0.5]
      depth_m: 0.025
      # (read-only) mock press speed [m/s] [0.0001, 5.0]
      speed_m_per_s: 0.02
      # (read-only) mock press hold time [s] [0.0, 3600.0]
      hold_time_s: 1.0
      # (read-only) mock press delay before moving [s] [0.0, 3600.0]
      start_delay_s: 0.5
      # (read-only) mock: hold the start pose until the first haptic/proxy reply, then start
      # the motion
      start_on_reply: false
      # (read-only) mock poke amplitude [m] [0.0, 0.5]
      amplitude_m: 0.005
      # (read-only) mock poke / circle frequency [Hz] [0.0, 100.0]
      frequency_hz: 1.0
      # (read-only) mock circle radius [m] [0.0, 0.5]
      radius_m: 0.02
      # (read-only) mock press user force along the direction [N] [0.0, 100.0]
      user_force_n: 1.0
      # (read-only) mock replay CSV (t,x,y,z[,fx,fy,fz])
      replay_path: ''
      # (read-only) mock replay: a rosbag2 MCAP bag (directory or .mcap) whose haptic/pose
      # drives the device (with mock.scenario replay)
      replay_bag: ''
      # (read-only) mock: inject HD_DEVICE_FAULT after this time [s], < 0 = never
      # [-1.0, 1000000.0]
      fault_after_s: -1.0
