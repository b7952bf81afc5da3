# Node-only parameters of the plant node (flexbalance/nodes/plant_node.py, docs/NODES.md).
# Use together with plant.yaml (physical parameters):
#   ros2 run flexbalance plant --ros-args --params-file config/plant.yaml --params-file config/plant_node.yaml
# (kept out of plant.yaml: PlantParameters.from_yaml rejects keys it does not know)
plant:
  ros__parameters:
    seed: 0                       # IMU noise seed
    lockstep: false               # true: one sample per answered command, sim time on /clock
    wait_for_controller: false    # real time: publish only once a controller is connected
    lockstep_resend_timeout: 0.2  # s (wall), lockstep: republish an unanswered sample
    initial_tilt: 0.0             # rad, phi(0)
    frame_id: imu_link            # header.frame_id of the Imu messages
    publish_ideal: true           # also publish noise-free signals on imu_ideal
    max_samples: 0                # stop after this many samples; 0 = run until shut down
    stats_file: ""                # loop statistics JSON written on stop; "" = none
    command_timeout: 0.02         # s, deadman: a command older than this is no longer applied
    command_timeout_action: zero  # zero | hold: the torque applied after command_timeout
    command_source: ""            # trusted commander: node name or writer GID; "" = first seen
    command_source_timeout: 1.0   # s the trusted one must be silent before another is trusted
    max_command_publishers: 1     # only without the per-sample source check: more → commands ignored
    diagnostics_period: 1.0       # s, the flexbalance/plant status on /diagnostics
    plane: frontal                # frontal | sagittal: axis of the command/disturbance torque
    imu:
      axis: ""                    # simulated mounting: "" = x frontal, y sagittal
      sign: 1
      up_axis: z
      remove_gravity: true        # (unused by the plant; declared for symmetry)
    # --- fault injection (flexbalance/simulation/fault_injection.py, docs/RELIABILITY.md); off by default ---
    faults:
      seed: 0                     # seed of random drops and noise bursts
      drop_probability: 0.0       # each IMU sample dropped with this probability
      burst_probability: 0.0      # per sample: a drop burst starts
      burst_length: 0             # samples per burst
      latency: 0.0                # s, extra delay of every IMU message (whole samples)
      bias_time: -1.0             # s, bias step time (< 0 = never)
      bias: [0.0, 0.0, 0.0]       # rad, rad/s, m/s²
      noise_time: -1.0            # s, noise burst start (< 0 = never)
      noise_duration: 0.0         # s
      noise_std: [0.0, 0.0, 0.0]  # rad, rad/s, m/s²
      stuck_time: -1.0            # s, sensor frozen from here (< 0 = never)
      stuck_duration: 0.0         # s
