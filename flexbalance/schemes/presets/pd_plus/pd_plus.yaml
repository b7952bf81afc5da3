# flexbalance tune pd_plus: tuned parameters (seed 0, goals config/tune_goals.yaml (default), INFEASIBLE: settling_time_s, impulse_min_deg, impulse_max_deg, bandwidth_hz, disk_margin).
# ros2 run flexbalance controller --ros-args --params-file pd_plus.yaml
controller:
  ros__parameters:
    scheme: pd_plus
    pd_plus: {bumpless_time_constant: 0.05, k_p: 1169.5634378350853, k_d: 295.80034500548277}
