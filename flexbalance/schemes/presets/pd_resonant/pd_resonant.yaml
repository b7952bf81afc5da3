# flexbalance tune pd_resonant: tuned parameters (seed 0, goals config/tune_goals.yaml (default), feasible).
# ros2 run flexbalance controller --ros-args --params-file pd_resonant.yaml
controller:
  ros__parameters:
    scheme: pd_resonant
    pd_resonant:
      bumpless_time_constant: 0.05
      k_p: 2942.073063018327
      k_d: 632.8895736816875
      resonant_omega: [61.58, 86.71, 98.65]
      resonant_damping: [0.3639950852625076, 1.0449428293934364, 0.6969017839232383]
      resonant_gain: [13.126447929303291, 2.2586375744722496, 0.05746248837269516]
      acceleration_sign: -1.0
