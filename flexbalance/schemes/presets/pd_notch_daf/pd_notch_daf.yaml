# flexbalance tune pd_notch_daf: tuned parameters (seed 0, goals config/tune_goals.yaml (default), feasible).
# ros2 run flexbalance controller --ros-args --params-file pd_notch_daf.yaml
controller:
  ros__parameters:
    scheme: pd_notch_daf
    pd_notch_daf:
      bumpless_time_constant: 0.05
      k_p: 2444.148303749588
      k_d: 629.1227404631397
      notch_omega: [46.780021274688856, 61.65578794556739, 109.24828963602097]
      notch_damping: [0.23126684458979607, 0.4409292901826359, 0.1493745516120566]
      notch_depth: 0.3200179204186401
      k_a: 2.0925207076121994
      acceleration_sign: -1.0
