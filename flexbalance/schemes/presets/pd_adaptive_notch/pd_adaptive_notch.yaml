# flexbalance tune pd_adaptive_notch: tuned parameters (seed 0, goals config/tune_goals.yaml (default), feasible).
# ros2 run flexbalance controller --ros-args --params-file pd_adaptive_notch.yaml
controller:
  ros__parameters:
    scheme: pd_adaptive_notch
    pd_adaptive_notch:
      bumpless_time_constant: 0.05
      k_p: 2417.1139791006913
      k_d: 634.9078744896865
      notch_omega: [61.58, 86.71, 98.65]
      notch_damping: [0.1, 0.15, 0.15]
      notch_depth: 0.28660222126908563
      k_a: 0.0
      acceleration_sign: -1.0
      wide_notch_damping: [0.3, 0.4, 0.4]
      prior_notch_damping: [0.3879643592508416, 0.2453314585868991, 0.6158264665755419]
      adaptation_enabled: true
      damping_gain: [70.0, 40.0, 60.0]
      damping_width: [0.25, 0.1, 0.1]
      damping_phase_offset_deg: [-30.0, 0.0, 0.0]
      damping_highpass: 40.0
      damping_notch_damping: 0.25
      max_retune_rate: 0.3
      retune_tolerance: 0.005
      confirm_time: 25.0
      probe_rms: 4.0
      estimator_averaging: 0.1
      estimator_sigma: 0.006
      estimator_detection: 25.0
