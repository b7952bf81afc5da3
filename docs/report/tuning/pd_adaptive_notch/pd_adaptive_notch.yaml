# flexbalance tune pd_adaptive_notch: tuned parameters (seed 0, goals config/tune_goals.yaml (default), feasible).
# ros2 run flexbalance controller --ros-args --params-file pd_adaptive_notch.yaml
controller:
  ros__parameters:
    scheme: pd_adaptive_notch
    pd_adaptive_notch:
      bumpless_time_constant: 0.05
      k_p: 4514.195512291796
      k_d: 1036.3724933731066
      notch_omega: [61.58, 86.71, 98.65]
      notch_damping: [0.30957153150777644, 0.26492733122831025, 0.30825972821006453]
      notch_depth: 0.008732053336384802
      k_a: 0.0
      acceleration_sign: -1.0
      adaptation_enabled: true
      damping_gain: 28.214605633095765
      damping_width: 0.9577775466559171
      damping_phase_offset_deg: -18.34558794339827
      damping_highpass: 23.54896710024384
      damping_notch_damping: 0.25
      max_retune_rate: 0.3
      retune_tolerance: 0.005
      estimator_fft_size: 256.0
      estimator_decimation: 20.0
      estimator_averaging: 0.2
      confidence_low_db: 6.0
      confidence_high_db: 12.0
