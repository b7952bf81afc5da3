# flexbalance tune roo_pd: tuned parameters (seed 0, goals config/tune_goals.yaml (default), feasible).
# ros2 run flexbalance controller --ros-args --params-file roo_pd.yaml
controller:
  ros__parameters:
    scheme: roo_pd
    roo_pd: {bumpless_time_constant: 0.05, k_p: 3365.306260884381, k_d: 794.8211607269435, observer_pole_factor: 9.228957604134413,
      observer_pole_split: 0.06535191302563317, model_frequency_scale: 1.2223047469693054, model_damping_scale: 1.1911698665882544}
