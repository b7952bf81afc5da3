# flexbalance tune pd_resonant: tuned parameters (seed 0, goals config/tune_goals.yaml (default), feasible).
# ros2 run flexbalance controller --ros-args --params-file pd_resonant.yaml
controller:
  ros__parameters:
    scheme: pd_resonant
    pd_resonant:
      bumpless_time_constant: 0.05
      k_p: 2616.0797470720786
      k_d: 628.9704425962988
      resonant_omega: [61.58, 86.71, 98.65]
      resonant_damping: [0.6658333456026915, 1.8283795352373668, 0.05505317457190648]
      resonant_gain: [14.845973094104092, 3.7946271071099282, 0.28673871584253896]
      acceleration_sign: -1.0
