"""
The nodes' policy, pure (no rclpy): what each node decides, testable without DDS.

The nodes translate messages and parameters and call these: :mod:`.plant_loop` (the plant's
loop bookkeeping, its statistics, the actuator's status), :mod:`.controller` (the controller's
timeout and publisher-conflict policy, its status), :mod:`.metrics` (the metrics node's
settings, scenarios, records and verdict), :mod:`.status` (status levels and the diagnostic
values' formatting).
"""
