# flexbalance tune roo_pd: tuned parameters (seed 0, goals config/tune_goals.yaml (default), feasible).
# ros2 run flexbalance controller --ros-args --params-file roo_pd.yaml
controller:
  ros__parameters:
    scheme: roo_pd
    roo_pd: {bumpless_time_constant: 0.05, k_p: 6530.308309991278, k_d: 1396.764666888635, observer_pole_factor: 2.9920635448439388,
      observer_pole_split: 0.021332622794609003, model_frequency_scale: 3.9613294704039013, model_damping_scale: 0.7758084884595232}
