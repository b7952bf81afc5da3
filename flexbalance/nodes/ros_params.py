"""
ROS parameters ↔ core parameter objects, shared by the three nodes.

* Scheme gains: every registered scheme's fields are declared as ``<scheme>.<field>``, with a
  :class:`rcl_interfaces.msg.ParameterDescriptor` built from ``SchemeParameters.describe()``
  (description with unit, ``FloatingPointRange`` where the field has a minimum or maximum;
  tuples are double arrays).  Defaults are the scheme's default preset.
* Plant: the fields of :class:`~flexbalance.model.parameters.PlantParameters` under the same
  names as in ``config/plant.yaml`` (``mass``, ``imu.noise_variance``, ...).

Values coming from ROS (``array.array`` for arrays) are converted to the core's types here;
validation is the core's (``SchemeParameters`` / ``PlantParameters`` constructors).
"""

from __future__ import annotations

import array
from dataclasses import fields
import math
from typing import Any, Dict, Iterable, List, Mapping, Tuple

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType

from ..model.parameters import ImuParameters, ParameterError, PlantParameters
from ..schemes.base import SchemeParameterError
from ..schemes.registry import scheme_class, scheme_names

_PLANT_UNITS = {
    'gravity': ('m/s²', 'gravitational acceleration g'),
    'mass': ('kg', 'upper-body mass m'),
    'length': ('m', 'joint to CoG (and IMU) length l'),
    'inertia_cog': ('kg·m²', 'inertia about the CoG, I_CoG'),
    'resonance_freqs_hz': ('Hz', 'damped resonance frequencies f_d,p of the spine (3)'),
    'resonance_damping': ('1', 'resonance damping ratios D_p (3)'),
    'antiresonance_freqs_hz': ('Hz', 'damped anti-resonance frequencies f_d,z (3)'),
    'antiresonance_damping': ('1', 'anti-resonance damping ratios D_z (3)'),
    'torque_max': ('N·m', 'actuator saturation T_max'),
    'actuator_time_constant': ('s', 'first-order actuator lag T_act'),
    'sample_period': ('s', 'IMU and controller sample period'),
}
_IMU_UNITS = {
    'noise_variance': ('rad², (rad/s)², (m/s²)²', 'IMU noise variances of (φ_m, φ̇_m, a_m)'),
    'quantisation': (
        'rad, rad/s, m/s²',
        'IMU quantisation intervals of (φ_m, φ̇_m, a_m); 0 = none',
    ),
    'ideal': ('', 'true: no IMU noise and no quantisation'),
}


def descriptor(
    description: str,
    unit: str = '',
    minimum=None,
    maximum=None,
    read_only: bool = False,
    type_: int | None = None,
) -> ParameterDescriptor:
    """
    Return a ParameterDescriptor; the unit is appended to the description in brackets.

    ``minimum``/``maximum`` become a FloatingPointRange (an open side is ±inf) for doubles or
    an IntegerRange for integers (``type_`` = ``ParameterType.PARAMETER_INTEGER``).
    """
    text = f'{description} [{unit}]' if unit else description
    d = ParameterDescriptor(description=text, read_only=read_only)
    if type_ is not None:
        d.type = type_
    if minimum is not None or maximum is not None:
        if type_ == ParameterType.PARAMETER_INTEGER:
            d.integer_range = [
                IntegerRange(from_value=int(minimum), to_value=int(maximum), step=1)
            ]
        else:
            lo = -math.inf if minimum is None else float(minimum)
            hi = math.inf if maximum is None else float(maximum)
            d.floating_point_range = [FloatingPointRange(from_value=lo, to_value=hi, step=0.0)]
    return d


def to_ros_value(value):
    """Core value → something rclpy declares with the right type (tuples → list of floats)."""
    if isinstance(value, tuple):
        return [float(v) for v in value]
    if isinstance(value, bool):
        return value
    if isinstance(value, int):
        return float(value)  # the core stores numbers as float; keep ROS type DOUBLE
    return value


def from_ros_value(value, default):
    """ROS value → the core's type, guided by the field's default (arrays → tuple of floats)."""
    if isinstance(default, tuple):
        if isinstance(value, (array.array, list, tuple)):
            return tuple(value)
        return value
    if isinstance(value, array.array):
        return tuple(value)
    return value


def _ros_type(default) -> int:
    if isinstance(default, bool):
        return ParameterType.PARAMETER_BOOL
    if isinstance(default, (int, float)):
        return ParameterType.PARAMETER_DOUBLE
    if isinstance(default, tuple):
        return ParameterType.PARAMETER_DOUBLE_ARRAY
    if isinstance(default, str):
        return ParameterType.PARAMETER_STRING
    raise TypeError(f'no ROS parameter type for {default!r}')


# ---- schemes ------------------------------------------------------------------------------
def scheme_declarations(name: str) -> List[Tuple[str, Any, ParameterDescriptor]]:
    """
    ``[(ros_name, default, descriptor)]`` for every field of scheme ``name``.

    Defaults are the values of the scheme's default preset.
    """
    cls = scheme_class(name)
    preset = cls.preset_parameters(cls.default_preset)
    out = []
    for field_name, _default, unit, text, lo, hi in cls.Parameters.describe():
        value = getattr(preset, field_name)
        try:
            type_ = _ros_type(value)
        except TypeError:
            continue  # a field type ROS parameters cannot carry; it keeps its preset value
        rng = (lo, hi) if type_ == ParameterType.PARAMETER_DOUBLE else (None, None)
        d = descriptor(f'{cls.name}: {text}', unit, *rng, type_=type_)
        if type_ == ParameterType.PARAMETER_DOUBLE_ARRAY and (lo is not None or hi is not None):
            d.additional_constraints = f'each element in [{lo}, {hi}]'
        out.append((f'{name}.{field_name}', to_ros_value(value), d))
    return out


def declare_scheme_parameters(node, names: Iterable[str] | None = None) -> None:
    """Declare ``<scheme>.<field>`` for each scheme in ``names`` (default: all registered)."""
    for name in scheme_names() if names is None else names:
        for ros_name, value, d in scheme_declarations(name):
            node.declare_parameter(ros_name, value, d)


def scheme_parameters_from_values(name: str, values: Mapping[str, Any]):
    """
    Build scheme ``name``'s parameter set from ROS values keyed ``<name>.<field>``.

    Fields missing from ``values`` keep the default preset's value.

    Raises
    ------
    SchemeParameterError
        Naming the ROS parameter (``<scheme>.<field>``) and the reason.

    """
    cls = scheme_class(name)
    preset = cls.preset_parameters(cls.default_preset)
    changes = {}
    for f in fields(cls.Parameters):
        key = f'{name}.{f.name}'
        if key in values:
            changes[f.name] = from_ros_value(values[key], getattr(preset, f.name))
    try:
        return preset.replace(**changes)
    except SchemeParameterError as exc:
        raise SchemeParameterError(f'{name}.{exc}') from None


def scheme_values_from_node(node, name: str) -> Dict[str, Any]:
    """Return current ROS values of scheme ``name``'s parameters, keyed ``<name>.<field>``."""
    return {f'{name}.{k}': p.value for k, p in node.get_parameters_by_prefix(name).items()}


# ---- plant --------------------------------------------------------------------------------
def declare_plant_parameters(
    node, defaults: PlantParameters | None = None, read_only=True
) -> None:
    """Declare the plant's physical parameters (names as in ``config/plant.yaml``)."""
    p = defaults or PlantParameters()
    for f in fields(PlantParameters):
        if f.name == 'imu':
            continue
        unit, text = _PLANT_UNITS.get(f.name, ('', f.name))
        value = getattr(p, f.name)
        node.declare_parameter(
            f.name,
            to_ros_value(value),
            descriptor(text, unit, read_only=read_only, type_=_ros_type(value)),
        )
    for f in fields(ImuParameters):
        unit, text = _IMU_UNITS.get(f.name, ('', f.name))
        value = getattr(p.imu, f.name)
        node.declare_parameter(
            f'imu.{f.name}',
            to_ros_value(value),
            descriptor(text, unit, read_only=read_only, type_=_ros_type(value)),
        )


def plant_parameters_from_node(node) -> PlantParameters:
    """
    Return the validated PlantParameters from the node's parameters.

    Raises
    ------
    ParameterError
        Naming the parameter and the reason.

    """
    data = {}
    for f in fields(PlantParameters):
        if f.name == 'imu':
            continue
        data[f.name] = from_ros_value(node.get_parameter(f.name).value, f.default)
    imu = {
        f.name: from_ros_value(node.get_parameter(f'imu.{f.name}').value, f.default)
        for f in fields(ImuParameters)
    }
    data['imu'] = imu
    return PlantParameters.from_dict(data)


# ---- mounting, plane and messages -----------------------------------------------------------
PLANE_TORQUE_AXIS = {'frontal': 'x', 'sagittal': 'y'}


def declare_mounting_parameters(node) -> None:
    """``plane`` and ``imu.axis``/``imu.sign``/``imu.up_axis``/``imu.remove_gravity`` (read-only)."""
    S, I, B = (
        ParameterType.PARAMETER_STRING,
        ParameterType.PARAMETER_INTEGER,
        ParameterType.PARAMETER_BOOL,
    )
    node.declare_parameter(
        'plane',
        'frontal',
        descriptor(
            "balance plane: 'frontal' (roll about x) or 'sagittal' (pitch about y)",
            read_only=True,
            type_=S,
        ),
    )
    node.declare_parameter(
        'imu.axis',
        '',
        descriptor(
            "IMU axis the plane's rotation is about: 'x', 'y', 'z'; empty = x for frontal, y for "
            'sagittal',
            read_only=True,
            type_=S,
        ),
    )
    node.declare_parameter(
        'imu.sign',
        1,
        descriptor(
            '+1 if a positive model angle is a positive rotation about imu.axis, -1 if negative '
            '(e.g. IMU turned 180 deg about z)',
            '',
            -1,
            1,
            read_only=True,
            type_=I,
        ),
    )
    node.declare_parameter(
        'imu.up_axis',
        'z',
        descriptor(
            'IMU axis pointing along the torso away from the joint', read_only=True, type_=S
        ),
    )
    node.declare_parameter(
        'imu.remove_gravity',
        True,
        descriptor(
            'decode a_m = f·t + g sin(phi_m) (the IMU reports specific force incl. gravity)',
            read_only=True,
            type_=B,
        ),
    )


def mounting_from_node(node, length: float, gravity: float):
    """
    The :class:`~flexbalance.imu_frames.ImuMounting` and plane name from the node's parameters.

    Raises
    ------
    ImuFrameError
        Naming the parameter.

    """
    from ..imu_frames import ImuFrameError, ImuMounting

    plane = node.get_parameter('plane').value
    if plane not in PLANE_TORQUE_AXIS:
        raise ImuFrameError(f"plane: expected 'frontal' or 'sagittal', got {plane!r}")
    kwargs = {
        'sign': node.get_parameter('imu.sign').value,
        'length': float(length),
        'gravity': float(gravity),
        'remove_gravity': node.get_parameter('imu.remove_gravity').value,
        'up_axis': node.get_parameter('imu.up_axis').value,
    }
    axis = node.get_parameter('imu.axis').value
    if axis:
        kwargs['axis'] = axis
    return ImuMounting.for_plane(plane, **kwargs), plane


def stamp_to_ns(stamp) -> int:
    """builtin_interfaces/Time → integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(ns: int):
    """Integer nanoseconds → builtin_interfaces/Time."""
    from builtin_interfaces.msg import Time

    ns = int(ns)
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def set_torque(wrench_stamped, plane: str, value: float) -> None:
    """Put ``value`` (N·m) on the plane's axis of a WrenchStamped's torque."""
    setattr(wrench_stamped.wrench.torque, PLANE_TORQUE_AXIS[plane], float(value))


def get_torque(wrench_stamped, plane: str) -> float:
    """Return the torque (N·m) about the plane's axis of a WrenchStamped."""
    return float(getattr(wrench_stamped.wrench.torque, PLANE_TORQUE_AXIS[plane]))


def fill_imu_message(msg, imu_fields) -> None:
    """Copy :class:`~flexbalance.imu_frames.ImuFields` into a ``sensor_msgs/Imu``."""
    q = imu_fields.orientation
    msg.orientation.w, msg.orientation.x, msg.orientation.y, msg.orientation.z = (
        float(v) for v in q
    )
    w = imu_fields.angular_velocity
    msg.angular_velocity.x, msg.angular_velocity.y, msg.angular_velocity.z = (float(v) for v in w)
    f = imu_fields.linear_acceleration
    msg.linear_acceleration.x, msg.linear_acceleration.y, msg.linear_acceleration.z = (
        float(v) for v in f
    )
    msg.orientation_covariance = [float(v) for v in imu_fields.orientation_covariance]
    msg.angular_velocity_covariance = [float(v) for v in imu_fields.angular_velocity_covariance]
    msg.linear_acceleration_covariance = [
        float(v) for v in imu_fields.linear_acceleration_covariance
    ]


def imu_message_vectors(msg):
    """``(q (w,x,y,z), ω, f)`` as tuples of floats from a ``sensor_msgs/Imu``."""
    o, w, a = msg.orientation, msg.angular_velocity, msg.linear_acceleration
    return (o.w, o.x, o.y, o.z), (w.x, w.y, w.z), (a.x, a.y, a.z)


class Schedule:
    """
    Values that take effect at a time stamp (ns); stamp 0 means "at the next sample".

    Used for the reference (controller) and the disturbance (plant), so a scenario can be sent
    ahead of time and applied at exactly the sample it names, whatever the topic latency.
    """

    def __init__(self, initial):
        self.value = initial
        self._pending: List[Tuple[int, int, Any]] = []
        self._count = 0

    def add(self, stamp_ns: int, value) -> None:
        self._count += 1  # arrival order breaks ties between equal stamps
        self._pending.append((int(stamp_ns), self._count, value))
        self._pending.sort(key=lambda p: (p[0], p[1]))

    def at(self, stamp_ns: int):
        """The value in force at ``stamp_ns``: every pending change with stamp ≤ it applied."""
        while self._pending and self._pending[0][0] <= stamp_ns:
            self.value = self._pending.pop(0)[2]
        return self.value

    def __len__(self):
        return len(self._pending)


__all__ = [
    'descriptor',
    'to_ros_value',
    'from_ros_value',
    'scheme_declarations',
    'declare_scheme_parameters',
    'scheme_parameters_from_values',
    'scheme_values_from_node',
    'declare_plant_parameters',
    'plant_parameters_from_node',
    'ParameterError',
    'PLANE_TORQUE_AXIS',
    'declare_mounting_parameters',
    'mounting_from_node',
    'stamp_to_ns',
    'ns_to_stamp',
    'set_torque',
    'get_torque',
    'fill_imu_message',
    'imu_message_vectors',
    'Schedule',
]
