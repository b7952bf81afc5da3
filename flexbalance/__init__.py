"""
flexbalance — vibration-aware balance control of a flexible inverted pendulum.

The package is a pure core in layers that only point down, with thin ROS 2 nodes on top (the
only part that imports rclpy).  The layer order is stated once, in ``test/test_architecture.py``
(which enforces it); docs/ARCHITECTURE.md describes the layers.
"""

__version__ = '0.1.0'
