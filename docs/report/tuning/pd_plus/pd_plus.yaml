# flexbalance tune pd_plus: tuned parameters (seed 0, goals config/tune_goals.yaml (default), feasible).
# ros2 run flexbalance controller --ros-args --params-file pd_plus.yaml
controller:
  ros__parameters:
    scheme: pd_plus
    pd_plus: {bumpless_time_constant: 0.05, k_p: 2094.4613195985207, k_d: 404.1365787831283}
