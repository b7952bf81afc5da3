"""
flexbalance — vibration-aware balance control of a flexible inverted pendulum.

Layout: ``model`` (plant), ``schemes`` (controllers), ``simulation`` (offline closed loop),
``analysis`` (performance measures, identification, robustness), ``report`` (tables and
plots), ``nodes`` (the thin ROS 2 wrappers; the only part that imports rclpy), ``cli``.
"""

__version__ = '0.1.0'
