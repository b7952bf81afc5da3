# flexbalance tune kalman_lqr: tuned parameters (seed 0, goals config/tune_goals.yaml (default), feasible).
# ros2 run flexbalance controller --ros-args --params-file kalman_lqr.yaml
controller:
  ros__parameters:
    scheme: kalman_lqr
    kalman_lqr:
      bumpless_time_constant: 0.05
      process_noise: [0.00042390359021323104, 1.8706393812912363e-07, 8.254299333775129e-06, 1.0e-12,
        1.0e-12, 1.0e-12, 1.0e-12, 1.0e-12, 1.0e-12]
      measurement_noise: [5.7245e-09, 1.3231e-06, 0.0016849]
      output_weight: [647122704.0852039, 127.35257129122317, 0.0]
      control_weight: 1.0
