# Two tools on one body, loaded after config/simulator.yaml (launch/bimanual.launch.py
# passes both files; the later file wins for the names it sets). Each tool has its own
# topic set: left/haptic/pose, wrench, coupling -> simulator -> left/haptic/proxy,
# feedback, contact (and the same under right/), so a bridge started in namespace /left
# (config/bimanual_bridges.yaml) talks to the left tool only; one step presses the body
# with both tools and each reply goes to the tool it answers (docs/ARCHITECTURE.md,
# "Several tools"). Both tools use device_frame (haptic_base) and device_to_scene as they
# are: the two mock devices share one device frame and press the default body from -x
# and +x. Two real devices side by side would set tools.scene_offsets_m (and, for
# different frame names, tools.device_frames and each bridge's device_frame).
simulator:
  ros__parameters:
    tools:
      # (read-only) the tools this simulator serves, one topic set each: <name>/haptic/pose ... <name>/haptic/contact (a bridge in namespace /<name> matches); '': the node's own haptic/* (the default: one tool); names are ROS name tokens, each used once
      names: [left, right]
      # (read-only) frame of each tool's haptic/* topics, one per tool in tools.names; '' (or the default, one empty entry, for every tool): device_frame
      device_frames: ['', '']
      # (read-only) each tool's device origin in the scene relative to device_to_scene.translation, x y z per tool in tools.names order [m]; the default, three zeros: no offset for any tool
      scene_offsets_m: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
