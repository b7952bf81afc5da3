# flexbalance tune kalman_pd: tuned parameters (seed 0, goals config/tune_goals.yaml (default), feasible).
# ros2 run flexbalance controller --ros-args --params-file kalman_pd.yaml
controller:
  ros__parameters:
    scheme: kalman_pd
    kalman_pd:
      bumpless_time_constant: 0.05
      process_noise: [0.02076939240175018, 34.6239502089161, 1.0e-12, 1.0e-20, 1.0e-20, 1.0e-20, 1.0e-20,
        1.0e-20, 1.0e-20]
      measurement_noise: [5.7245e-09, 1.3231e-06, 0.0016849]
      k_p: 3293.170748393542
      k_d: 709.389430892467
