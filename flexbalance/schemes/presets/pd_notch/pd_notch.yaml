# flexbalance tune pd_notch: tuned parameters (seed 0, goals config/tune_goals.yaml (default), feasible).
# ros2 run flexbalance controller --ros-args --params-file pd_notch.yaml
controller:
  ros__parameters:
    scheme: pd_notch
    pd_notch:
      bumpless_time_constant: 0.05
      k_p: 2408.039165097032
      k_d: 625.3891078491997
      notch_omega: [117.37180880994569, 92.33198538288278, 45.48130148407984]
      notch_damping: [0.3330381613631575, 0.3499471497667171, 0.16815194083828197]
      notch_depth: 0.005007567559237375
