"""
ROS parameters ↔ core parameter objects, shared by the nodes.

* Any dataclass whose fields are made with :func:`flexbalance.units.param` (unit,
  description, range in the field metadata) is declared field by field
  (:func:`declare_dataclass`) and read back into an instance (:func:`dataclass_from_node`):
  the scheme gains, the controller's safety settings, the node and process settings.  A field
  is described once, in its dataclass.
* Scheme gains: every registered scheme's fields are declared as ``<scheme>.<field>``, with
  defaults from the scheme's default preset.
* Plant: the fields of :class:`~flexbalance.model.parameters.PlantParameters` under the same
  names as in ``config/plant.yaml`` (``mass``, ``imu.noise_variance``, ...).

Values coming from ROS (``array.array`` for arrays, None for an unset array) are converted to
the core's types here; validation is the core's (the dataclass constructors).

The message helpers (:mod:`.messages`) used by the nodes' tests are re-exported here.
"""

from __future__ import annotations

import array
from dataclasses import fields, is_dataclass, MISSING
import math
from typing import Any, Dict, Iterable, List, Mapping, Tuple

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType
from rclpy.exceptions import ParameterUninitializedException
from rclpy.parameter import Parameter

from .messages import fill_imu_message, ns_to_stamp, set_torque
from .rclpy_compat import closest, declared_names, parameter_overrides
from ..imu.frames import ImuFrameError, ImuMounting
from ..model.parameters import ImuParameters, ParameterError, PlantParameters
from ..schemes.base import SchemeParameterError
from ..schemes.registry import scheme_class, scheme_names
from ..topics import PLANE_TORQUE_AXIS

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
_INT64 = (-(2**63), 2**63 - 1)
_UNSET_ARRAY = {
    ParameterType.PARAMETER_INTEGER_ARRAY: Parameter.Type.INTEGER_ARRAY,
    ParameterType.PARAMETER_DOUBLE_ARRAY: Parameter.Type.DOUBLE_ARRAY,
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
    an IntegerRange for integers (``type_`` = ``ParameterType.PARAMETER_INTEGER``; an open side
    is the int64 limit).
    """
    text = f'{description} [{unit}]' if unit else description
    d = ParameterDescriptor(description=text, read_only=read_only)
    if type_ is not None:
        d.type = type_
    if minimum is not None or maximum is not None:
        if type_ == ParameterType.PARAMETER_INTEGER:
            lo = _INT64[0] if minimum is None else int(minimum)
            hi = _INT64[1] if maximum is None else int(maximum)
            d.integer_range = [IntegerRange(from_value=lo, to_value=hi, step=1)]
        else:
            lo = -math.inf if minimum is None else float(minimum)
            hi = math.inf if maximum is None else float(maximum)
            d.floating_point_range = [FloatingPointRange(from_value=lo, to_value=hi, step=0.0)]
    return d


def to_ros_value(value):
    """Return a core value as rclpy declares it (tuples → list of floats, ints → float)."""
    if isinstance(value, tuple):
        return [float(v) for v in value]
    if isinstance(value, bool):
        return value
    if isinstance(value, int):
        return float(value)  # the core stores numbers as float; keep ROS type DOUBLE
    return value


def from_ros_value(value, default):
    """Return a ROS value as the core's type, guided by the field's default (arrays → tuple)."""
    if isinstance(default, tuple):
        if value is None:  # an array parameter declared without a value
            return ()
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


# ---- dataclasses made with param() --------------------------------------------------------
def _field_type(f, value) -> int:
    """ROS type of a dataclass field: ints stay INTEGER, empty tuples typed by annotation."""
    if isinstance(value, int) and not isinstance(value, bool):
        return ParameterType.PARAMETER_INTEGER
    if isinstance(value, tuple):
        ints = all(isinstance(v, int) for v in value) if value else 'int' in str(f.type)
        if ints:
            return ParameterType.PARAMETER_INTEGER_ARRAY
        return ParameterType.PARAMETER_DOUBLE_ARRAY
    return _ros_type(value)


def _field_default(f):
    if f.default is not MISSING:
        return f.default
    if f.default_factory is not MISSING:
        return f.default_factory()
    return MISSING


def dataclass_declarations(
    obj, prefix: str = '', read_only: bool = True, writable: Iterable[str] = (), label: str = ''
) -> List[Tuple[str, Any, ParameterDescriptor]]:
    """
    Return ``[(ros_name, value, descriptor)]`` for the fields of the dataclass ``obj``.

    Parameters
    ----------
    obj : dataclass instance or class
        Values from the instance (or the field defaults of a class).  Fields holding another
        dataclass are skipped (declare them under their own prefix).
    prefix : str
        Put before each field name (``'limits.'``).
    read_only : bool
        Descriptor ``read_only`` of every field except those in ``writable``.
    writable : iterable of str
        Field names declared writable (set at run time).
    label : str
        Put before each description (``'pd_plus: '``).

    """
    writable = set(writable)
    out = []
    for f in fields(obj):
        value = getattr(obj, f.name) if not isinstance(obj, type) else _field_default(f)
        if value is MISSING or is_dataclass(value):
            continue
        try:
            type_ = _field_type(f, value)
        except TypeError:
            continue  # a field type ROS parameters cannot carry; it keeps its value
        md = f.metadata
        scalar = type_ in (ParameterType.PARAMETER_DOUBLE, ParameterType.PARAMETER_INTEGER)
        lo, hi = md.get('min'), md.get('max')
        d = descriptor(
            label + md.get('description', f.name.replace('_', ' ')),
            md.get('unit', ''),
            *((lo, hi) if scalar else (None, None)),
            read_only=read_only and f.name not in writable,
            type_=type_,
        )
        if type_ in _UNSET_ARRAY and (lo is not None or hi is not None):
            d.additional_constraints = f'each element in [{lo}, {hi}]'
        if isinstance(value, tuple):
            value = list(value) if value else _UNSET_ARRAY[type_]
        out.append((prefix + f.name, value, d))
    return out


def declare_dataclass(node, obj, prefix: str = '', read_only: bool = True, writable=()) -> None:
    """Declare every field of the dataclass ``obj`` (see :func:`dataclass_declarations`)."""
    for name, value, d in dataclass_declarations(obj, prefix, read_only, writable):
        node.declare_parameter(name, value, d)


def dataclass_values(node, cls, prefix: str = '') -> Dict[str, Any]:
    """Return the node's values of ``cls``'s (non-dataclass) fields, keyed by field name."""
    out = {}
    for f in fields(cls):
        default = _field_default(f)
        if default is MISSING or is_dataclass(default) or not node.has_parameter(prefix + f.name):
            continue
        try:
            value = node.get_parameter(prefix + f.name).value
        except ParameterUninitializedException:  # an array declared without a value: unset
            value = None
        out[f.name] = from_ros_value(value, default)
    return out


def dataclass_from_node(node, cls, prefix: str = '', **given):
    """Build ``cls`` from the node's parameters; ``given`` supplies the other fields."""
    return cls(**dataclass_values(node, cls, prefix), **given)


def unknown_parameter_names(node, also_declared: Iterable[str] = ()) -> List[str]:
    """
    Return the overrides (params file, ``-p``) naming no declared parameter, with hints.

    Each name carries the closest declared name ("did you mean ..."): rclpy silently ignores
    such an override, so a typo would go unnoticed.  ``also_declared`` adds the names of other
    nodes of the same process (a global ``-p`` reaches every node).
    """
    declared = set(declared_names(node)) | set(also_declared)
    return [
        closest(name, declared)
        for name in sorted(parameter_overrides(node))
        if name not in declared and not name.startswith('qos_overrides.')
    ]


# ---- schemes ------------------------------------------------------------------------------
def scheme_declarations(name: str) -> List[Tuple[str, Any, ParameterDescriptor]]:
    """
    Return ``[(ros_name, default, descriptor)]`` for every field of scheme ``name``.

    Defaults are the values of the scheme's default preset (numbers are doubles).
    """
    cls = scheme_class(name)
    preset = cls.preset_parameters(cls.default_preset)
    return dataclass_declarations(
        preset, prefix=f'{name}.', read_only=False, label=f'{cls.name}: '
    )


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
    """Return the current ROS values of scheme ``name``'s parameters, keyed ``<name>.<field>``."""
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


# ---- mounting and plane -------------------------------------------------------------------
def declare_mounting_parameters(node) -> None:
    """Declare ``plane`` and ``imu.axis``, ``.sign``, ``.up_axis``, ``.remove_gravity``."""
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
    Return the :class:`~flexbalance.imu.frames.ImuMounting` and plane name from the parameters.

    Raises
    ------
    ImuFrameError
        Naming the parameter.

    """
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


__all__ = [
    'dataclass_declarations',
    'dataclass_from_node',
    'dataclass_values',
    'declare_dataclass',
    'declare_mounting_parameters',
    'declare_plant_parameters',
    'declare_scheme_parameters',
    'descriptor',
    'from_ros_value',
    'mounting_from_node',
    'ParameterError',
    'plant_parameters_from_node',
    'scheme_declarations',
    'scheme_parameters_from_values',
    'scheme_values_from_node',
    'to_ros_value',
    'unknown_parameter_names',
    # moved to .messages / flexbalance.topics; re-exported for the nodes that import them here
    'fill_imu_message',
    'ns_to_stamp',
    'set_torque',
]
