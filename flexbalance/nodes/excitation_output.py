"""
The controller node's identification excitation (``excitation.*``, topic ``excitation``).

The signal and its bounds are the pure core's (:mod:`flexbalance.simulation.excitation`); here
it is only indexed by the sample's stamp (counted from the first answered sample, so a dropped
sample does not shift it), added to the command, clamped to ``±T_max`` and published with the
sample's stamp on ``excitation`` (``geometry_msgs/WrenchStamped``, the torque about the plane's
axis), so that a recording holds it next to ``command``.
"""

from __future__ import annotations

from geometry_msgs.msg import WrenchStamped

from .ros_params import dataclass_from_node
from ..simulation.excitation import Excitation, ExcitationSettings


class ExcitationOutput:
    """
    Adds the excitation to the node's commands and publishes it.

    Parameters
    ----------
    node : rclpy.node.Node
        The controller node (``excitation.*`` declared).
    plant : PlantParameters
        T_max and the sample period.
    encode : callable
        ``encode(sec, nanosec, torque)`` → the WrenchStamped to publish (the node's own).
    qos : QoSProfile
        Of the ``excitation`` publisher.

    Raises
    ------
    ParameterError
        An excitation outside its safe bounds (the message names the bound).

    """

    def __init__(self, node, plant, encode, qos):
        settings = dataclass_from_node(node, ExcitationSettings, 'excitation.')
        self.excitation = Excitation(settings, plant.torque_max, plant.sample_period)
        self.enabled = settings.enabled
        self.torque_max = plant.torque_max
        self.dt_ns = int(round(plant.sample_period * 1e9))
        self._encode = encode
        self._first_ns = None
        self.publisher = node.create_publisher(WrenchStamped, 'excitation', qos) if (
            self.enabled) else None

    def add(self, stamp_ns: int, u: float, sec: int, nanosec: int) -> float:
        """Return the command with this sample's excitation added and clamped; publish it."""
        if not self.enabled:
            return u
        if self._first_ns is None:
            self._first_ns = stamp_ns
        e = self.excitation.at((stamp_ns - self._first_ns + self.dt_ns // 2) // self.dt_ns)
        self.publisher.publish(self._encode(sec, nanosec, e))
        return min(max(u + e, -self.torque_max), self.torque_max)
