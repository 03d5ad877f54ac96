# Overlay on config/haptic_bridge.yaml: the bridge's side of the transparent profile (see
# transparent_simulator.yaml). Load it after haptic_bridge.yaml (a later file wins).
haptic_bridge:
  ros__parameters:
    coupling:
      # No virtual-coupling damper: tissue forces are millinewtons, and b v at 0.5 N s/m
      # and 1-2 cm/s is 5-10 mN (with it, the liver slide is 23.9 % RMS off instead of
      # 2.8 %). The device's own damping and the passivity layer (safety.passivity_controller,
      # safety.max_injected_power_w) keep the loop passive.
      damping_ns_per_m: 0.0
      # Blend to each new reply in 3 ms, not 10: the replies answer the time they are felt
      # (transparent_simulator.yaml's tool.lead_s), so a slow blend only adds lag.
      local_model_blend_s: 0.003
