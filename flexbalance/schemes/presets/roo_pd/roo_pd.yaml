# flexbalance tune roo_pd: tuned parameters (seed 0, goals config/tune_goals.yaml (default), feasible).
# ros2 run flexbalance controller --ros-args --params-file roo_pd.yaml
controller:
  ros__parameters:
    scheme: roo_pd
    roo_pd: {bumpless_time_constant: 0.05, k_p: 3715.594678724824, k_d: 844.5443396559444, observer_pole_factor: 7.86177230891244,
      observer_pole_split: 0.07584885083576855, model_frequency_scale: 1.5999151230370359, model_damping_scale: 11.867986728967242}
