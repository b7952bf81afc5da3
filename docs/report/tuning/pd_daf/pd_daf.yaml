# flexbalance tune pd_daf: tuned parameters (seed 0, goals config/tune_goals.yaml (default), feasible).
# ros2 run flexbalance controller --ros-args --params-file pd_daf.yaml
controller:
  ros__parameters:
    scheme: pd_daf
    pd_daf: {bumpless_time_constant: 0.05, k_p: 7310.60407927932, k_d: 853.0340986945415, k_a: 15.73158953114646,
      acceleration_sign: -1.0}
