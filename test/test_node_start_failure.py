"""A node that cannot start (a refused parameter) leaves nothing of itself in the ROS graph."""

import pytest

pytest.importorskip('rclpy')

from flexbalance.nodes.controller_node import ControllerNode  # noqa: E402, I100 (after the skip)
from flexbalance.nodes.metrics_node import MetricsNode  # noqa: E402
from flexbalance.nodes.plant_node import PlantNode  # noqa: E402
from rclpy.exceptions import ParameterException  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

NODES = {  # node class, its name, a parameter it refuses at start
    'controller': (ControllerNode, Parameter('scheme', value='no_such_scheme')),
    'plant': (PlantNode, Parameter('command_timeout', value=-1.0)),
    'metrics': (MetricsNode, Parameter('scenario', value='no_such_scenario')),
}


def _names(harness):
    return {name for name, _ in harness.node.get_node_names_and_namespaces()}


@pytest.mark.parametrize('name', sorted(NODES))
def test_a_node_refused_at_start_is_destroyed(harness, name):
    cls, refused = NODES[name]
    with pytest.raises((ValueError, ParameterException)) as failure:
        cls(context=harness.context, parameter_overrides=[refused])
    # the error (and its traceback, which holds the half-built node) is kept alive here
    assert failure.value is not None
    harness.spin_until(lambda: name not in _names(harness), timeout=5.0)
    started = harness.add(cls(context=harness.context))  # the check sees a node that runs
    harness.spin_until(lambda: name in _names(harness), timeout=5.0)
    assert started.get_name() == name
