# flexbalance tune pd_notch: tuned parameters (seed 0, goals config/tune_goals.yaml (default), feasible).
# ros2 run flexbalance controller --ros-args --params-file pd_notch.yaml
controller:
  ros__parameters:
    scheme: pd_notch
    pd_notch:
      bumpless_time_constant: 0.05
      k_p: 3335.297472420187
      k_d: 840.8166052065541
      notch_omega: [91.01223561856332, 100.98337399021702, 102.39901290105001]
      notch_damping: [0.3817279758836073, 0.41595780881261846, 0.38290437747064543]
      notch_depth: 0.00017172230893993144
