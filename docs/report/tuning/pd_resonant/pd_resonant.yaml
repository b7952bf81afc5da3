# flexbalance tune pd_resonant: tuned parameters (seed 0, goals config/tune_goals.yaml (default), feasible).
# ros2 run flexbalance controller --ros-args --params-file pd_resonant.yaml
controller:
  ros__parameters:
    scheme: pd_resonant
    pd_resonant:
      bumpless_time_constant: 0.05
      k_p: 4339.57923350633
      k_d: 881.145433183003
      resonant_omega: [61.58, 86.71, 98.65]
      resonant_damping: [0.22583517575383125, 0.24892576304214903, 0.10854314306827219]
      resonant_gain: [14.210815039119948, 3.8914463253324802, 3.501641280398149]
      acceleration_sign: -1.0
