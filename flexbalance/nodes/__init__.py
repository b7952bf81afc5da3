"""
ROS 2 nodes: thin shells around the pure core (the only package that imports rclpy).

* :mod:`.plant_node` — ``plant``: simulates the flexible pendulum, publishes ``sensor_msgs/Imu``.
* :mod:`.controller_node` — ``controller``: runs a balance scheme, publishes the torque command
  (its parameters: :mod:`.controller_settings`).
* :mod:`.metrics_node` — ``metrics``: drives step/impulse scenarios, records, computes measures.
* :mod:`.sim` — ``sim``: plant and metrics in one process.
* :mod:`.runner` — the one ``main()`` of every executable: executor, signals, exit codes;
  :mod:`.process_control` — real-time settings and dying with the launcher (no rclpy).
* :mod:`.ros_params` — ROS parameters ↔ dataclasses; :mod:`.messages` — message helpers;
  :mod:`.qos` — every topic's QoS profile; values scheduled by stamp are
  :class:`flexbalance.topics.Schedule`;
  :mod:`.rclpy_compat` — the rclpy internals used, with the reasons.

Their policy (timeouts, conflicts, statistics, status) is pure, in :mod:`flexbalance.runtime`.
* :mod:`.inprocess` — all of them in one process (tests, demo).

See docs/NODES.md for topics, message types, parameters and conventions.
"""
