# flexbalance tune roo_pd: tuned parameters (seed 0, goals config/tune_goals.yaml (default), feasible).
# ros2 run flexbalance controller --ros-args --params-file roo_pd.yaml
controller:
  ros__parameters:
    scheme: roo_pd
    roo_pd: {bumpless_time_constant: 0.05, k_p: 7937.3659797949595, k_d: 1602.9654320365048, observer_pole_factor: 1.5000337640354655,
      observer_pole_split: 0.04588469062265763}
