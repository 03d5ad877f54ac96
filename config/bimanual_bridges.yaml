# The two mock bridges of launch/bimanual.launch.py, one per tool of
# config/bimanual_simulator.yaml. Each runs in its own namespace (/left, /right), so its
# relative topics are left/haptic/pose ... and it only ever sees its own tool's replies.
# A params-file key names the node with its namespace: the `haptic_bridge:` section of
# config/haptic_bridge.yaml does not reach /left/haptic_bridge, so the settings of the
# bimanual bridges go here (every other parameter keeps the default that
# config/haptic_bridge.yaml lists; `/**/haptic_bridge:` would set one for both).
# With the default body (a 5 cm sphere at the origin, device_to_scene the identity)
# each press starts 1 cm outside the side it presses, tool clear of the surface, and
# ends 1.5 cm inside it (test/deformable_haptics_ros/test_sim_tools_launch.py checks the
# geometry).
/left/haptic_bridge:
  ros__parameters:
    mock:
      # (read-only) mock motion: hold, press, poke, circle, replay
      scenario: press
      # (read-only) mock: press start [m]: 1 cm outside the body's -x side
      point: [-0.06, 0.0, 0.0]
      # (read-only) mock: press direction: +x, into the body
      direction: [1.0, 0.0, 0.0]
      # (read-only) mock press travel [m] [0.0, 0.5]
      depth_m: 0.025
/right/haptic_bridge:
  ros__parameters:
    mock:
      # (read-only) mock motion: hold, press, poke, circle, replay
      scenario: press
      # (read-only) mock: press start [m]: 1 cm outside the body's +x side
      point: [0.06, 0.0, 0.0]
      # (read-only) mock: press direction: -x, into the body
      direction: [-1.0, 0.0, 0.0]
      # (read-only) mock press travel [m] [0.0, 0.5]
      depth_m: 0.025
      # (read-only) mock press delay before moving [s]: the right hand comes in after the
      # left one [0.0, 3600.0]
      start_delay_s: 2.0
