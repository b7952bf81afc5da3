"""
Parameters of the ``plant`` node besides the physical ones: the node's own and ``faults.*``.

Declared read-only (set at start) from their dataclasses (:class:`PlantNodeSettings`,
:class:`~flexbalance.simulation.fault_injection.FaultConfig`, :class:`FaultSeed`), which
state each one's unit, range and description.  The physical parameters are
:func:`flexbalance.nodes.ros_params.declare_plant_parameters`.
"""

from dataclasses import dataclass

from .ros_params import dataclass_declarations, dataclass_from_node, declare_dataclass
from ..runtime.plant_loop import PlantNodeSettings
from ..simulation.fault_injection import FaultConfig
from ..units import param

FAULTS = 'faults.'


@dataclass(frozen=True)
class FaultSeed:
    """The fault model's seed (``faults.seed``): FaultModel's argument, not a FaultConfig field."""

    seed: int = param(0, '', 'seed of the random drops and noise bursts', 0)


def fault_declarations():
    """Return ``[(ros_name, default, descriptor)]`` of the ``faults.*`` parameters."""
    return dataclass_declarations(FaultSeed, FAULTS) + dataclass_declarations(FaultConfig, FAULTS)


def declare_node_parameters(node) -> None:
    """Declare the plant node's own and its ``faults.*`` parameters (read-only)."""
    declare_dataclass(node, PlantNodeSettings)
    for name, value, d in fault_declarations():
        node.declare_parameter(name, value, d)


def fault_config_from_node(node) -> FaultConfig:
    """Return the validated :class:`FaultConfig` of the node's ``faults.*`` parameters."""
    return dataclass_from_node(node, FaultConfig, FAULTS)
