# flexbalance tune kalman_lqr: tuned parameters (seed 0, goals config/tune_goals.yaml (default), INFEASIBLE: stable).
# ros2 run flexbalance controller --ros-args --params-file kalman_lqr.yaml
controller:
  ros__parameters:
    scheme: kalman_lqr
    kalman_lqr:
      bumpless_time_constant: 0.05
      process_noise: [0.13530550708849012, 8.905750903019616e-12, 6.527611063802179e-05, 1.0e-12, 1.0e-12,
        1.0e-12, 1.0e-12, 1.0e-12, 1.0e-12]
      measurement_noise: [5.7245e-09, 1.3231e-06, 0.0016849]
      output_weight: [151077504.1921755, 565144.2888676554, 0.0]
      control_weight: 1.0
