"""
Development tools of a source checkout, not installed with the package.

The deployed-shape harness (colcon builds, installed executables as processes, host probes),
ROS domain leases for the tests and benchmarks, and one-off studies such as the IMU-rate
table.  The test suite (``pythonpath = .`` in setup.cfg) and the benchmarks (run from the
repository root) import them; ``setup.py`` leaves them out of the installed package.
"""
