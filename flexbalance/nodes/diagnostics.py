"""
``/diagnostics`` for the nodes, and who publishes on a topic.

A :class:`~flexbalance.runtime.status.Status` is published as a
``diagnostic_msgs/DiagnosticStatus``.
"""

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue


def to_diagnostic(status, name: str, hardware_id: str = '') -> DiagnosticStatus:
    """Return ``status`` (level, message, values) as a DiagnosticStatus named ``name``."""
    out = DiagnosticStatus(
        name=name, hardware_id=hardware_id, level=bytes([status.level]), message=status.message
    )
    out.values = [KeyValue(key=k, value=v) for k, v in status.values.items()]
    return out


class DiagnosticsPublisher:
    """Publishes a node's status on ``/diagnostics``, with its suppressed warnings logged first."""

    def __init__(self, node, warnings):
        self.node, self.warnings = node, warnings
        self.publisher = node.create_publisher(DiagnosticArray, '/diagnostics', 10)

    def publish(self, status: DiagnosticStatus) -> None:
        """Log the warnings whose suppression period is over, then publish ``status``."""
        for line in self.warnings.flush():
            self.node.get_logger().warn(line)
        arr = DiagnosticArray()
        arr.header.stamp = self.node.get_clock().now().to_msg()
        arr.status = [status]
        self.publisher.publish(arr)


def publisher_names(node, topic: str) -> list:
    """Return ``namespace/name`` of every node publishing on ``topic`` (from the ROS graph)."""
    return [
        f'{i.node_namespace.rstrip("/")}/{i.node_name}'
        for i in node.get_publishers_info_by_topic(topic)
    ]
