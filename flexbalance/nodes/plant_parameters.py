"""
Parameters of the ``plant`` node besides the physical ones: the node's own and ``faults.*``.

Declared read-only (set at start) with descriptors; the ROS type follows the default.  The
physical parameters are :func:`flexbalance.nodes.ros_params.declare_plant_parameters`.
"""

from rcl_interfaces.msg import ParameterType

from .ros_params import declare_dataclass, descriptor
from ..runtime.plant_loop import PlantNodeSettings
from ..simulation.fault_injection import FaultConfig

FAULT_FLOATS = (
    ('drop_probability', '', 'probability of dropping each IMU sample'),
    ('burst_probability', '', 'probability per sample that a drop burst starts'),
    ('latency', 's', 'extra delay of every IMU message (whole samples)'),
    ('bias_time', 's', 'time of a sensor bias step (< 0 = never)'),
    ('noise_time', 's', 'start of a noise burst (< 0 = never)'),
    ('noise_duration', 's', 'length of the noise burst'),
    ('stuck_time', 's', 'time the sensor freezes at its value (< 0 = never)'),
    ('stuck_duration', 's', 'how long it stays stuck'),
)
FAULT_TRIPLES = (
    ('bias', 'bias step added to (phi_m, dphi_m, a_m)'),
    ('noise_std', 'std of the noise burst on (phi_m, dphi_m, a_m)'),
)


def declare_node_parameters(node) -> None:
    """Declare the plant node's own and its ``faults.*`` parameters (read-only)."""
    declare_dataclass(node, PlantNodeSettings)
    node.declare_parameter(
        'faults.seed',
        0,
        descriptor(
            'seed of the random drops and noise bursts',
            read_only=True,
            type_=ParameterType.PARAMETER_INTEGER,
        ),
    )
    defaults = FaultConfig()
    for name, unit, text in FAULT_FLOATS:
        node.declare_parameter(
            f'faults.{name}',
            float(getattr(defaults, name)),
            descriptor(text, unit, read_only=True, type_=ParameterType.PARAMETER_DOUBLE),
        )
    node.declare_parameter(
        'faults.burst_length',
        0,
        descriptor(
            'samples per drop burst',
            'samples',
            0,
            10**9,
            read_only=True,
            type_=ParameterType.PARAMETER_INTEGER,
        ),
    )
    for name, text in FAULT_TRIPLES:
        node.declare_parameter(
            f'faults.{name}',
            [0.0, 0.0, 0.0],
            descriptor(
                text,
                'rad, rad/s, m/s²',
                read_only=True,
                type_=ParameterType.PARAMETER_DOUBLE_ARRAY,
            ),
        )


def fault_config_from_node(node) -> FaultConfig:
    """Return the validated :class:`FaultConfig` of the node's ``faults.*`` parameters."""
    values = {name: node.get_parameter(f'faults.{name}').value for name, _, _ in FAULT_FLOATS}
    values.update(
        {name: tuple(node.get_parameter(f'faults.{name}').value) for name, _ in FAULT_TRIPLES}
    )
    values['burst_length'] = int(node.get_parameter('faults.burst_length').value)
    return FaultConfig(**values)
