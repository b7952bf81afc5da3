"""
What the metrics node's run asks the ROS graph about its peers (a ``runtime.metrics.Graph``).

The loop must be running (commands recorded), the scenario's subscriber (the controller for
``reference``, the plant for ``disturbance``) matched with the scenario's publisher, and one
node alone may publish on ``imu``.
"""

from __future__ import annotations


class ScenarioGraph:
    """
    The peers of a metrics node in the ROS graph.

    Parameters
    ----------
    node : rclpy.node.Node
        The metrics node (its graph queries).
    run : MetricsRun
        Its run: the commands counted, the scenario's plan.
    publisher : rclpy.publisher.Publisher or None
        The scenario's publisher (None: nothing is driven).
    command_topic, imu_topic : str
        The resolved topic names.

    """

    def __init__(self, node, run, publisher, command_topic: str, imu_topic: str):
        self.node, self.run, self.publisher = node, run, publisher
        self.command_topic, self.imu_topic = command_topic, imu_topic

    def not_ready(self):
        """Return what the scenario still waits for, or None if it can be sent."""
        if self.run.counts['command'] == 0:
            return f'a command on {self.command_topic} (is the controller running?)'
        topic = self.publisher.topic_name
        endpoints = self.node.get_subscriptions_info_by_topic(topic)
        me = (self.node.get_name(), self.node.get_namespace())
        others = [e for e in endpoints if (e.node_name, e.node_namespace) != me]
        if not others:
            return f'a subscriber of {topic} besides this node ({self.run.plan.subscriber})'
        if self.publisher.get_subscription_count() < len(endpoints):
            return f'the match with the subscribers of {topic} ({", ".join(_names(others))})'
        return None

    def imu_publisher_problem(self):
        """Return a reason if more than one node publishes on ``imu``, else None."""
        endpoints = self.node.get_publishers_info_by_topic(self.imu_topic)
        if len(endpoints) > 1:
            return (
                f'{len(endpoints)} publishers on {self.imu_topic} '
                f'({", ".join(_names(endpoints))}): interleaved streams, no result'
            )
        return None


def _names(endpoints):
    return [f'{e.node_namespace.rstrip("/")}/{e.node_name}' for e in endpoints]
