# flexbalance tune pd_plus: tuned parameters (seed 0, goals config/tune_goals.yaml (default), feasible).
# ros2 run flexbalance controller --ros-args --params-file pd_plus.yaml
controller:
  ros__parameters:
    scheme: pd_plus
    pd_plus: {bumpless_time_constant: 0.05, k_p: 2319.664651268662, k_d: 437.1178466165075}
