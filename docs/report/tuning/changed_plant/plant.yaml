# A changed robot for docs/TUNING.md: config/plant.yaml with the length × 1.2 and the mass × 0.8
# (l = 0.9 → 1.08 m, m = 60.885 → 48.708 kg); everything else nominal LOLA.
plant:
  ros__parameters:
    gravity: 9.81                 # m/s²
    mass: 48.708                  # kg (× 0.8)
    length: 1.08                  # m (× 1.2)
    inertia_cog: 10.66            # kg·m²
    resonance_freqs_hz: [9.8, 13.8, 15.7]
    resonance_damping: [0.015, 0.015, 0.015]
    antiresonance_freqs_hz: [11.0, 14.6, 16.5]
    antiresonance_damping: [0.015, 0.015, 0.015]
    torque_max: 120.0             # N·m
    actuator_time_constant: 0.035 # s
    sample_period: 0.001          # s
    imu:
      noise_variance: [5.7245e-9, 1.3231e-6, 1.6849e-3]
      quantisation: [1.7453e-4, 1.0e-12, 1.0e-5]
      ideal: false
