# flexbalance tune pd_adaptive_notch_daf: tuned parameters (seed 0, goals config/tune_goals.yaml (default), INFEASIBLE: impulse_max_deg, disk_margin).
# ros2 run flexbalance controller --ros-args --params-file pd_adaptive_notch_daf.yaml
controller:
  ros__parameters:
    scheme: pd_adaptive_notch_daf
    pd_adaptive_notch_daf:
      bumpless_time_constant: 0.05
      k_p: 2929.7228330712096
      k_d: 632.7456949399456
      notch_omega: [61.58, 86.71, 98.65]
      notch_damping: [0.1, 0.15, 0.15]
      notch_depth: 0.3317469242156415
      k_a: 5.0
      acceleration_sign: -1.0
      wide_notch_damping: [0.3, 0.4, 0.4]
      prior_notch_damping: [0.5411948045697319, 0.060239068580899946, 0.050495818186417143]
      adaptation_enabled: true
      damping_gain: [40.0, 20.0, 30.0]
      damping_width: [0.15, 0.1, 0.1]
      damping_phase_offset_deg: [-15.0, 0.0, 0.0]
      damping_highpass: 40.0
      damping_notch_damping: 0.25
      max_retune_rate: 0.3
      retune_tolerance: 0.005
      confirm_time: 25.0
      probe_rms: 4.0
      estimator_averaging: 0.1
      estimator_sigma: 0.006
      estimator_detection: 25.0
