# flexbalance tune pd_resonant: tuned parameters (seed 0, goals config/tune_goals.yaml (default), feasible).
# ros2 run flexbalance controller --ros-args --params-file pd_resonant.yaml
controller:
  ros__parameters:
    scheme: pd_resonant
    pd_resonant:
      bumpless_time_constant: 0.05
      k_p: 3884.5152367790297
      k_d: 840.0395986391235
      resonant_omega: [61.58, 86.71, 98.65]
      resonant_damping: [0.21255213535798922, 0.04830551444504041, 0.2036044426404186]
      resonant_gain: [14.527859035447769, 1.4014183656292134, 5.782741742403363]
      acceleration_sign: -1.0
