# flexbalance tune pd_daf: tuned parameters (seed 0, goals config/tune_goals.yaml (default), INFEASIBLE: impulse_max_deg).
# ros2 run flexbalance controller --ros-args --params-file pd_daf.yaml
controller:
  ros__parameters:
    scheme: pd_daf
    pd_daf: {bumpless_time_constant: 0.05, k_p: 1671.3392240968926, k_d: 364.02697115382693, k_a: 14.159726163989516,
      acceleration_sign: -1.0}
