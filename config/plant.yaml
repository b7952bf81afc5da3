# Nominal LOLA frontal-plane plant (SPEC §1.6). SI units; structure frequencies are damped
# frequencies in Hz. Read by the plant node (--ros-args --params-file) and by
# flexbalance.model.PlantParameters.from_yaml.
plant:
  ros__parameters:
    gravity: 9.81                 # m/s²
    mass: 60.885                  # kg, upper body
    length: 0.9                   # m, joint to CoG (and IMU)
    inertia_cog: 10.66            # kg·m², about the CoG
    resonance_freqs_hz: [9.8, 13.8, 15.7]
    resonance_damping: [0.015, 0.015, 0.015]
    antiresonance_freqs_hz: [11.0, 14.6, 16.5]
    antiresonance_damping: [0.015, 0.015, 0.015]
    torque_max: 120.0             # N·m, actuator saturation
    actuator_time_constant: 0.035 # s, first-order lag
    sample_period: 0.001          # s, IMU and controller rate 1 kHz
    imu:
      noise_variance: [5.7245e-9, 1.3231e-6, 1.6849e-3]  # rad², (rad/s)², (m/s²)²
      quantisation: [1.7453e-4, 1.0e-12, 1.0e-5]        # rad, rad/s, m/s²
      ideal: false                                      # true: no noise, no quantisation
