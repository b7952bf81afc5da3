"""
flexbalance — vibration-aware balance control of a flexible inverted pendulum.

Layers, lowest first (each imports only from its own and lower layers; docs/ARCHITECTURE.md):
``errors``, ``model`` (plant), ``imu_frames``, ``design`` (linear algebra), ``estimation``
(resonance tracker), ``schemes`` (controllers), ``safety`` (supervisor), ``simulation``
(offline closed loop, fault injection), ``analysis`` (SPEC §4 measures, identification,
robustness), ``report`` (tables and plots), ``nodes`` (the thin ROS 2 wrappers; the only part
that imports rclpy), ``demo``, ``cli``.
"""

__version__ = '0.1.0'
