"""
Parameters of the ``plant`` node besides the physical ones: the node's own and ``faults.*``.

Declared read-only (set at start) with descriptors; the ROS type follows the default.  The
physical parameters are :func:`flexbalance.nodes.ros_params.declare_plant_parameters`.
"""

from rcl_interfaces.msg import ParameterType

from .ros_params import descriptor
from ..safety_checks import COMMAND_TIMEOUT
from ..simulation.fault_injection import FaultConfig

# Node-only parameters (read-only; ROS type from the default): name, default, description,
# unit, minimum, maximum
NODE_PARAMETERS = (
    ('seed', 0, 'IMU noise seed', '', None, None),
    (
        'lockstep',
        False,
        'advance one sample only when the command for the previous one arrived;'
        ' stamps are simulated time, published on /clock',
        '',
        None,
        None,
    ),
    (
        'wait_for_controller',
        False,
        'real time: start publishing only once a controller is '
        'connected (imu subscribed, command published); lockstep always waits',
        '',
        None,
        None,
    ),
    (
        'lockstep_resend_timeout',
        0.2,
        'lockstep: republish the current sample if its command has '
        'not come back after this long (wall time)',
        's',
        0.001,
        60.0,
    ),
    ('initial_tilt', 0.0, 'initial rigid angle phi(0), at rest', 'rad', -0.5, 0.5),
    ('frame_id', 'imu_link', 'header.frame_id of the Imu messages', '', None, None),
    (
        'publish_ideal',
        True,
        'also publish the noise-free IMU signals on imu_ideal (for measures)',
        '',
        None,
        None,
    ),
    ('max_samples', 0, 'stop after this many samples (0 = run until shut down)', '', 0, 2**62),
    (
        'command_timeout',
        COMMAND_TIMEOUT,
        'deadman: a command older than this is no longer applied (command_timeout_action);'
        ' steady time, lockstep: simulated time',
        's',
        0.0005,
        10.0,
    ),
    (
        'command_timeout_action',
        'zero',
        'torque applied once the latest command is older than command_timeout: zero | hold',
        '',
        None,
        None,
    ),
    (
        'max_command_publishers',
        1,
        'more publishers than this on command: commands ignored, command_timeout_action'
        ' (0 = not checked)',
        '',
        0,
        1000,
    ),
    (
        'diagnostics_period',
        1.0,
        'period of the flexbalance/plant status on /diagnostics',
        's',
        0.05,
        60.0,
    ),
    (
        'stats_file',
        '',
        'write loop statistics (JSON) here when stopping; empty = no file',
        '',
        None,
        None,
    ),
)
_ROS_TYPES = {
    bool: ParameterType.PARAMETER_BOOL,
    int: ParameterType.PARAMETER_INTEGER,
    float: ParameterType.PARAMETER_DOUBLE,
    str: ParameterType.PARAMETER_STRING,
}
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
    for name, default, text, unit, lo, hi in NODE_PARAMETERS:
        type_ = _ROS_TYPES[type(default)]
        node.declare_parameter(
            name, default, descriptor(text, unit, lo, hi, read_only=True, type_=type_)
        )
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
