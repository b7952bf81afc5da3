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
    # acceleration_sign: +1 = a_m as the model defines it; −1 = flipped (docs/schemes_filters.md)
    # pd_daf (SPEC §2.2): no section, so its default preset "robust" applies — the tuner's
    # result on the ±20 % box, shipped in flexbalance/schemes/presets/pd_daf/ (docs/TUNING.md);
    # keys given here override it one by one
    # pd_resonant (SPEC §2.3): no section, so its default preset "robust" applies — the
    # tuner's result on the ±20 % box, shipped in flexbalance/schemes/presets/pd_resonant/
    # (docs/TUNING.md); keys given here override it one by one
    # pd_notch (SPEC §2.4): no section, so its default preset "robust" applies — the tuner's
    # result on the ±20 % box, shipped in flexbalance/schemes/presets/pd_notch/ (docs/TUNING.md);
    # keys given here override it one by one
    # pd_notch_daf (SPEC §2.5): no section, so its default preset "robust" applies — the
    # tuner's result on the ±20 % box, shipped in flexbalance/schemes/presets/pd_notch_daf/
    # (docs/TUNING.md); keys given here override it one by one
    # --- model-based schemes (SPEC §2.6–2.8) ---
    # roo_pd (SPEC §2.6): no section, so its default preset "robust" applies — the tuner's
    # result on the ±20 % box, shipped in flexbalance/schemes/presets/roo_pd/ (docs/TUNING.md);
    # keys given here override it one by one
    # kalman_pd (SPEC §2.7): no section, so its default preset "robust" applies — the tuner's
    # result on the ±20 % box, shipped in flexbalance/schemes/presets/kalman_pd/ (docs/TUNING.md);
    # keys given here override it one by one
    # kalman_lqr (SPEC §2.8): no section, so its default preset "robust" applies — the tuner's
    # result on the ±20 % box, shipped in flexbalance/schemes/presets/kalman_lqr/
    # (docs/TUNING.md); keys given here override it one by one
    # --- self-tuning notch schemes (SPEC §2.9–2.10, docs/ADAPTIVE_NOTCH.md) ---
    # pd_adaptive_notch, pd_adaptive_notch_daf: no section, so their default preset "tuned"
    # applies (docs/ADAPTIVE_NOTCH.md: the initial design, then notches and modal damping follow
    # the probe estimates); keys given here override it one by one. The tuner's "robust" presets
    # are shipped in flexbalance/schemes/presets/ (docs/TUNING.md)
    # --- controller node (flexbalance/nodes/controller_node.py, docs/NODES.md) ---
    plane: frontal          # 'frontal' (roll about x) | 'sagittal' (pitch about y); read-only
    imu:
      axis: ""              # IMU axis of the plane's rotation: x | y | z; "" = x frontal, y sagittal
      sign: 1               # +1 | -1 (e.g. IMU turned 180° about z)
      up_axis: z            # IMU axis along the torso, away from the joint
      remove_gravity: true  # a_m = f·t + g sin(phi_m) from the specific force
      frame_convention: auto  # auto (ned iff frame_id ends in _ned) | enu | ned
      mounting_rpy: [0.0, 0.0, 0.0]  # rad, IMU frame in the torso frame (URDF roll, pitch, yaw)
    # --- the IMU driver (docs/NODES.md "Connecting a real IMU"); read-only ---
    sample_rate: 1000.0     # Hz, the IMU's rate (100-1000): every scheme is designed at it
    orientation_source: auto  # message | estimate (tilt estimator) | auto (message if present)
    tilt:                   # the tilt estimator (flexbalance/imu/tilt.py)
      time_constant: 1.0    # s, crossover: accelerometer below 1/tau, gyro above
      bias_time_constant: 10.0  # s, gyro-bias estimate; 0 = none
    timeout: 0.1            # s without a valid IMU sample → timeout_action
    timeout_action: zero    # zero | hold
    frame_id: base_link     # header.frame_id of the command
    diagnostics_period: 0.5 # s, /diagnostics
    plant_config: ""        # plant file the schemes are designed for; "" = installed config/plant.yaml
    # --- reliability (flexbalance/safety/, docs/RELIABILITY.md); all read-only ---
    imu_frame_id: imu_link        # expected IMU header.frame_id; "" = accept any
    limits:
      max_angle: 1.5707963        # rad, |phi_m| above → sample rejected (torso below horizontal)
      max_rate: 10.0              # rad/s (fall from upright with full torque: 4.9 rad/s, ×2)
      max_acceleration: 50.0      # m/s² (rigid worst case 14 m/s², ×3.5 for the spine modes)
      quaternion_tolerance: 0.01  # | |q| − 1 | above → rejected (zero quaternion included)
      max_reference_angle: 0.1    # rad, |phi_des| above → reference rejected (54 N·m to hold)
      max_reference_rate: 0.5     # rad/s
    stamps:
      max_future: 0.05            # s ahead of the stream's clock offset → rejected
      max_latency: 0.02           # s later than the best seen → counted as late (still used)
      baseline_leak: 0.001        # s/s, the latency baseline follows drift / lasting changes
      resync_after: 200           # consecutive old/future stamps → follow the re-based stream
      baseline_samples: 20        # samples after a (re)start with a provisional latency baseline
      burst_window: 0.05          # s a bursty (USB) stream may lag its schedule
      rate_tolerance: 0.05        # refuse at start beyond this stamp-rate mismatch; 0 = no check
      rate_check_time: 0.5        # s of stamps the start rate check measures
      interleave_window: 64       # messages the interleaved-stream detector looks back over
    gap_fill_max: 50              # missed samples filled with the held measurement; more → restart
    min_rate_fraction: 0.5        # IMU rate below this × nominal → WARN
    rate_hysteresis: 0.2          # recovered only above min_rate_fraction × (1 + this)
    low_rate_action: warn         # warn | fallback (run fallback_scheme while the rate is low)
    state_margin: 2.0             # × the worst-case (ℓ1) state bound → state diverged → reset
    fault_window: 100             # samples; a second fault this soon after a reset → fallback
    fallback_scheme: pd_plus      # safe scheme after a scheme fault
    fallback_preset: nominal
    strict_parameters: true       # refuse to start on an unknown key (typo) in this file
    imu_source: ""                # trusted IMU publisher: node name or writer GID; "" = first seen
    imu_source_timeout: 1.0       # s the trusted one must be silent before another is trusted
    max_imu_publishers: 1         # only without the per-sample source check: more → safe state
    rate_window: 20               # stamp intervals averaged for the IMU rate
    # --- process (flexbalance/nodes/runner.py, docs/NODES.md "Process settings"); read-only ---
    executor: events              # events | single_threaded (events falls back if unavailable)
    realtime:                     # all off by default; refused with exit code 2 without the right
      priority: 0                 # SCHED_FIFO priority 1-99 of every thread; 0 = off
      cpu_affinity: []            # CPUs the threads may run on, e.g. [1]; [] = any
      lock_memory: false          # mlockall: no page fault stalls the loop
