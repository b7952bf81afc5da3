# Metrics node (flexbalance/nodes/metrics_node.py, docs/NODES.md): scenario driver, recorder, measures.
#   ros2 run flexbalance metrics --ros-args --params-file config/metrics.yaml -p scenario:=impulse
metrics:
  ros__parameters:
    scenario: step                  # step | impulse | none (record only)
    drive: true                     # publish the scenario's reference / disturbance itself
    step_deg: 1.0                   # deg, reference step (SPEC §3)
    step_time: 1.0                  # s after the first IMU sample
    impulse_torque: 280.0           # N·m (SPEC §3: 280 N·m for 50 ms = 14 N·m·s)
    impulse_width: 0.05             # s
    impulse_start: 1.0              # s after the first IMU sample
    observe: 5.0                    # s after the event
    signal: auto                    # auto (ideal if imu_ideal exists) | ideal | measured
    record_format: mcap             # mcap: rosbag2 bag at bag_path | csv: csv_file
    bag_path: ""                    # "" = flexbalance_<date>-<time> in the working directory
    csv_file: flexbalance_record.csv       # every message, one line each, flushed line by line
    report_file: flexbalance_metrics.json  # measures, written atomically
    plant_config: ""                # "" = installed config/plant.yaml (T_max, l, g)
    exit_when_done: true
    discovery_timeout: 10.0         # s: no IMU stream / loop / scenario subscriber by then → error report
    data_timeout: 2.0               # s: IMU stream silent this long within the window → error report
    plane: frontal
    imu:
      axis: ""
      sign: 1
      up_axis: z
      remove_gravity: true
