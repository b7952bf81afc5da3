"""
Recorded runs as rosbag2 bags (MCAP or sqlite3), without a ROS installation.

* :mod:`.bag` — the crash-safe :class:`~.bag.BagWriter` the metrics node and the offline
  exporter use, and :func:`~.bag.open_bag` / :func:`~.run.load_run` that read any rosbag2 bag
  (``ros2 bag record``'s too) into sample-aligned arrays, with clear errors for missing topics,
  wrong message types and gaps.
* :mod:`.messages` — the standard messages (``sensor_msgs/Imu`` per REP 145,
  ``geometry_msgs/WrenchStamped``, ``sensor_msgs/JointState``) built from and read into the
  core's signals; :func:`~.messages.export_simulation` writes an offline run as a bag.
* :mod:`.csv_recorder` — the metrics node's CSV record of a run (``record_format: csv``).
* :mod:`.events` — reference steps, disturbance pulses and sweeps found in a run.
* :mod:`.analyze` — ``flexbalance analyze``: the SPEC §4 measures of every event, identified
  G_d / G_r, spectrum, rates and latency; :mod:`.figures` draws them.

Built on ``rosbags`` (pure Python: rosbag2 in both storages, CDR, the standard message
definitions); only :mod:`.bag` touches its storage classes.  No rclpy here.
"""
