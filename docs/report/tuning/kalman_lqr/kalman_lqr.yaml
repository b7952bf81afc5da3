# flexbalance tune kalman_lqr: tuned parameters (seed 0, goals config/tune_goals.yaml (default), feasible).
# ros2 run flexbalance controller --ros-args --params-file kalman_lqr.yaml
controller:
  ros__parameters:
    scheme: kalman_lqr
    kalman_lqr:
      bumpless_time_constant: 0.05
      process_noise: [18.05555512830897, 1.5587500217387128e-08, 2.0797537549101658e-05, 1.0e-12, 1.0e-12,
        1.0e-12, 1.0e-12, 1.0e-12, 1.0e-12]
      measurement_noise: [5.7245e-09, 1.3231e-06, 0.0016849]
      output_weight: [239335150.07945234, 2948395.9156206134, 0.0]
      control_weight: 1.0
