# flexbalance tune pd_notch_daf: tuned parameters (seed 0, goals config/tune_goals.yaml (default), feasible).
# ros2 run flexbalance controller --ros-args --params-file pd_notch_daf.yaml
controller:
  ros__parameters:
    scheme: pd_notch_daf
    pd_notch_daf:
      bumpless_time_constant: 0.05
      k_p: 2462.9457235719383
      k_d: 619.0644031047941
      notch_omega: [87.54770326821682, 46.692859897196435, 112.39962399505166]
      notch_damping: [0.24518527026448603, 0.30929752509680647, 0.25386303727577153]
      notch_depth: 0.21138956070184595
      k_a: 1.3765227794033104
      acceleration_sign: -1.0
