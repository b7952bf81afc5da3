"""
ROS 2 nodes: thin shells around the pure core (the only package that imports rclpy).

* :mod:`.plant_node` — ``plant``: simulates the flexible pendulum, publishes ``sensor_msgs/Imu``.
* :mod:`.controller_node` — ``controller``: runs a balance scheme, publishes the torque command.
* :mod:`.metrics_node` — ``metrics``: drives step/impulse scenarios, records, computes measures.
* :mod:`.inprocess` — all of them in one process (tests, demo).

See docs/NODES.md for topics, message types, parameters and conventions.
"""
