# flexbalance tune kalman_pd: tuned parameters (seed 0, goals config/tune_goals.yaml (default), feasible).
# ros2 run flexbalance controller --ros-args --params-file kalman_pd.yaml
controller:
  ros__parameters:
    scheme: kalman_pd
    kalman_pd:
      bumpless_time_constant: 0.05
      process_noise: [7.286355387428757e-09, 1.000000016666057e-12, 1.0555749486055152e-10, 1.0e-20,
        1.0e-20, 1.0e-20, 1.0e-20, 1.0e-20, 1.0e-20]
      measurement_noise: [5.7245e-09, 1.3231e-06, 0.0016849]
      k_p: 29999.98963576996
      k_d: 3494.1189889217585
