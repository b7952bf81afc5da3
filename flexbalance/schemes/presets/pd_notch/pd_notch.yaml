# flexbalance tune pd_notch: tuned parameters (seed 0, goals config/tune_goals.yaml (default), feasible).
# ros2 run flexbalance controller --ros-args --params-file pd_notch.yaml
controller:
  ros__parameters:
    scheme: pd_notch
    pd_notch:
      bumpless_time_constant: 0.05
      k_p: 2406.3340282842914
      k_d: 626.8735508902761
      notch_omega: [43.55199380628504, 83.98999893935218, 55.009658167816745]
      notch_damping: [0.09983315728464191, 0.43939878205774685, 0.18212211967293312]
      notch_depth: 0.05838909394531593
