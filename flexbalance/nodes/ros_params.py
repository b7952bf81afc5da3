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
  names as in ``config/plant.yaml`` (``mass``, ``imu.noise_variance``, ...); the mounting:
  :class:`~flexbalance.imu.mounting.MountingSettings` (``plane``, ``imu.axis``, ...).

Values coming from ROS (``array.array`` for arrays, None for an unset array) are converted to
the core's types here; validation is the core's (the dataclass constructors).

"""

from __future__ import annotations

import array
from dataclasses import fields, is_dataclass, MISSING
import math
from typing import Any, Dict, Iterable, List, Mapping, Tuple

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType
from rclpy.exceptions import ParameterUninitializedException
from rclpy.parameter import Parameter

from .rclpy_compat import closest, declared_names, parameter_overrides
from ..imu.mounting import MountingSettings, parameter_prefix
from ..model.parameters import ImuParameters, ParameterError, PlantParameters
from ..schemes.base import SchemeParameterError
from ..schemes.registry import scheme_class, scheme_names
from ..units import field_default, range_text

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


def dataclass_declarations(
    obj, prefix='', read_only: bool = True, writable: Iterable[str] = (), label: str = ''
) -> List[Tuple[str, Any, ParameterDescriptor]]:
    """
    Return ``[(ros_name, value, descriptor)]`` for the fields of the dataclass ``obj``.

    Parameters
    ----------
    obj : dataclass instance or class
        Values from the instance (or the field defaults of a class).  Fields holding another
        dataclass are skipped (declare them under their own prefix).
    prefix : str or callable
        Put before each field name (``'limits.'``); a callable returns the prefix of a field
        name (the mounting's ``plane`` at the top level, the others under ``imu.``).
    read_only : bool
        Descriptor ``read_only`` of every field except those in ``writable``.
    writable : iterable of str
        Field names declared writable (set at run time), besides the fields made with
        ``param(..., writable=True)``.
    label : str
        Put before each description (``'pd_plus: '``).

    """
    writable = set(writable)
    out = []
    for f in fields(obj):
        value = getattr(obj, f.name) if not isinstance(obj, type) else field_default(f)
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
            read_only=read_only and f.name not in writable and not md.get('writable'),
            type_=type_,
        )
        values = range_text(md)
        if values:  # what the range cannot say: a strict bound, an array's elements, choices
            array = type_ in _UNSET_ARRAY
            d.additional_constraints = f'each element {values}' if array else values
        if isinstance(value, tuple):
            value = list(value) if value else _UNSET_ARRAY[type_]
        out.append((_prefixed(prefix, f.name), value, d))
    return out


def _prefixed(prefix, name: str) -> str:
    return (prefix(name) if callable(prefix) else prefix) + name


def declare_dataclass(node, obj, prefix='', read_only: bool = True, writable=()) -> None:
    """Declare every field of the dataclass ``obj`` (see :func:`dataclass_declarations`)."""
    for name, value, d in dataclass_declarations(obj, prefix, read_only, writable):
        node.declare_parameter(name, value, d)


def dataclass_values(node, cls, prefix='') -> Dict[str, Any]:
    """Return the node's values of ``cls``'s (non-dataclass) fields, keyed by field name."""
    out = {}
    for f in fields(cls):
        default, name = field_default(f), _prefixed(prefix, f.name)
        if default is MISSING or is_dataclass(default) or not node.has_parameter(name):
            continue
        try:
            value = node.get_parameter(name).value
        except ParameterUninitializedException:  # an array declared without a value: unset
            value = None
        out[f.name] = from_ros_value(value, default)
    return out


def dataclass_from_node(node, cls, prefix='', **given):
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
def plant_declarations(
    defaults: PlantParameters | None = None, read_only=True
) -> List[Tuple[str, Any, ParameterDescriptor]]:
    """Return ``[(ros_name, value, descriptor)]`` of the plant's physical parameters."""
    p = defaults or PlantParameters()
    return dataclass_declarations(p, read_only=read_only) + dataclass_declarations(
        p.imu, 'imu.', read_only=read_only
    )


def declare_plant_parameters(
    node, defaults: PlantParameters | None = None, read_only=True
) -> None:
    """Declare the plant's physical parameters (names as in ``config/plant.yaml``)."""
    for name, value, d in plant_declarations(defaults, read_only):
        node.declare_parameter(name, value, d)


def plant_parameters_from_node(node) -> PlantParameters:
    """
    Return the validated PlantParameters from the node's parameters.

    Raises
    ------
    ParameterError
        Naming the parameter and the reason.

    """
    data = dataclass_values(node, PlantParameters)
    data['imu'] = dataclass_values(node, ImuParameters, 'imu.')
    return PlantParameters.from_dict(data)


# ---- mounting and plane -------------------------------------------------------------------
def mounting_declarations() -> List[Tuple[str, Any, ParameterDescriptor]]:
    """Return ``[(ros_name, default, descriptor)]`` of ``plane`` and ``imu.axis``, ``.sign``..."""
    return dataclass_declarations(MountingSettings, parameter_prefix)


def declare_mounting_parameters(node) -> None:
    """Declare ``plane`` and ``imu.axis``, ``.sign``, ``.up_axis``, ``.remove_gravity``."""
    for name, value, d in mounting_declarations():
        node.declare_parameter(name, value, d)


def mounting_from_node(node, length: float, gravity: float):
    """
    Return the :class:`~flexbalance.imu.frames.ImuMounting` and plane name from the parameters.

    Raises
    ------
    ImuFrameError
        Naming the parameter.

    """
    settings = dataclass_from_node(node, MountingSettings, parameter_prefix)
    return settings.mounting(length, gravity), settings.plane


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
    'mounting_declarations',
    'mounting_from_node',
    'ParameterError',
    'plant_declarations',
    'plant_parameters_from_node',
    'scheme_declarations',
    'scheme_parameters_from_values',
    'scheme_values_from_node',
    'to_ros_value',
    'unknown_parameter_names',
]
