# flexbalance tune pd_notch_daf: tuned parameters (seed 0, goals config/tune_goals.yaml (default), feasible).
# ros2 run flexbalance controller --ros-args --params-file pd_notch_daf.yaml
controller:
  ros__parameters:
    scheme: pd_notch_daf
    pd_notch_daf:
      bumpless_time_constant: 0.05
      k_p: 4636.455839688209
      k_d: 965.4664655603212
      notch_omega: [49.799525722794556, 66.07656671019681, 124.29840487702134]
      notch_damping: [0.03382455423380862, 0.1482063070157332, 0.16558759271529236]
      notch_depth: 0.002324432392432723
      k_a: 11.118249848889599
      acceleration_sign: -1.0
