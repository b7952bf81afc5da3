"""
``/diagnostics`` for the nodes, and who publishes on a topic.

A :class:`~flexbalance.runtime.status.Status` is published as a
``diagnostic_msgs/DiagnosticStatus``.
"""

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from ..safety.sources import GID_BYTES

UNKNOWN_NODE = '_NODE_NAME_UNKNOWN_'  # rmw's node name of an endpoint whose node is not known
PUBLISHER_CHECK_PERIOD_S = 0.05  # s, the graph polled: a silent publisher is named within 0.1 s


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


def writers(node, topic: str) -> list:
    """
    Return (GID bytes, ``namespace/name``) of every publisher on ``topic`` (the ROS graph).

    The name is '' while the graph knows the endpoint but not yet its node.
    """
    return [
        (
            bytes(i.endpoint_gid)[:GID_BYTES],
            '' if i.node_name == UNKNOWN_NODE else f'{i.node_namespace.rstrip("/")}/{i.node_name}',
        )
        for i in node.get_publishers_info_by_topic(topic)
    ]


def writer_name(node, topic: str, gid: bytes) -> str:
    """Return ``namespace/name`` of the node of writer ``gid`` on ``topic`` ('' if none)."""
    return next((name for g, name in writers(node, topic) if g == gid), '')
