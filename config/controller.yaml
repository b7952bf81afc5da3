# Balance controller: the active scheme and every scheme's parameters (<scheme>.<name>).
# Read by the controller node (--ros-args --params-file) and by
# flexbalance.schemes.scheme_parameters_from_config. SI units.
controller:
  ros__parameters:
    scheme: pd_plus
    pd_plus:            # SPEC §2.1, preset "nominal" (LOLA's previous tuning)
      k_p: 1250.0       # N·m/rad
      k_d: 260.0        # N·m·s/rad
      bumpless_time_constant: 0.05  # s
    # --- filter-based schemes (SPEC §2.2–2.5) ---
    # --- model-based schemes (SPEC §2.6–2.8) ---
