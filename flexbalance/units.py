"""
Parameter fields with units: :func:`param` and the checks of a value against its field.

A ``param()`` field carries its unit, description, range, allowed values, whether it may change
at run time and its tuning box in the dataclass field metadata; every parameter dataclass of
the package (plant, IMU, faults, mounting, schemes, safety, nodes) declares its fields with
it, and validation (:func:`check_fields`), CLI help, ROS descriptors, the generated parameter
files and tables, and tuning read the metadata.
"""

from __future__ import annotations

from dataclasses import field, fields, MISSING
import math

import numpy as np


def param(
    default,
    unit: str,
    description: str,
    minimum=None,
    maximum=None,
    exclusive_minimum=False,
    *,
    exclusive_maximum=False,
    choices=None,
    writable=False,
    tunable=False,
    tune_bounds=None,
    tune_scale='linear',
    tune_elements=None,
):
    """
    Return a parameter field with units.

    Description and range (shown by ``flexbalance schemes`` and used for ROS parameter
    descriptors); ``minimum``/``maximum`` apply to a number and to each element of a tuple,
    ``exclusive_minimum``/``exclusive_maximum`` make a bound strict.  An ``int`` default makes
    an integer field; ``choices`` lists the values the field takes; ``writable=True`` marks a
    ROS parameter that may be set at run time (all others are read-only).  ``tunable=True``
    offers the field to ``flexbalance tune`` (docs/TUNING.md) with its search box
    ``tune_bounds = (lo, hi)`` in the field's unit, searched on a ``tune_scale`` of ``'log'``
    (gains, weights: lo > 0) or ``'linear'``; for a tuple field, ``tune_elements`` lists the
    indices tuned (default: all), the others keep their value.
    """
    if tunable:
        lo, hi = tune_bounds
        if tune_scale not in ('log', 'linear') or not lo < hi or (tune_scale == 'log' and lo <= 0):
            raise ValueError(f'param: bad tuning box {tune_bounds} on a {tune_scale!r} scale')
    return field(
        default=default,
        metadata={
            'unit': unit,
            'description': description,
            'min': minimum,
            'max': maximum,
            'exclusive_min': exclusive_minimum,
            'exclusive_max': exclusive_maximum,
            'choices': None if choices is None else tuple(choices),
            'writable': bool(writable),
            'tunable': bool(tunable),
            'tune_bounds': tuple(tune_bounds) if tunable else None,
            'tune_scale': tune_scale,
            'tune_elements': None if tune_elements is None else tuple(tune_elements),
        },
    )


def field_default(f):
    """Return the default of the dataclass field ``f`` (built by its factory), or MISSING."""
    if f.default is not MISSING:
        return f.default
    if f.default_factory is not MISSING:
        return f.default_factory()
    return MISSING


def range_text(md) -> str:
    """Return the values a field takes, for people: ``'> 0'``, ``'[0, 1)'``, ``'one of …'``, ''."""
    if md.get('choices'):
        return 'one of ' + ', '.join(repr(c) for c in md['choices'])
    lo, hi = md.get('min'), md.get('max')
    if lo is None and hi is None:
        return ''
    if hi is None:
        return f'{"> " if md.get("exclusive_min") else "≥ "}{lo:g}'
    if lo is None:
        return f'{"< " if md.get("exclusive_max") else "≤ "}{hi:g}'
    left, right = '(' if md.get('exclusive_min') else '[', ')' if md.get('exclusive_max') else ']'
    return f'{left}{lo:g}, {hi:g}{right}'


def writable_names(cls):
    """Return the names of the fields of ``cls`` made with ``param(..., writable=True)``."""
    return tuple(f.name for f in fields(cls) if f.metadata.get('writable'))


def check_fields(obj, error, prefix=''):
    """
    Validate every ``param()`` field of the frozen dataclass ``obj`` and store it normalised.

    Numbers become ``float`` (integers of an integer field stay ``int``), tuples tuples of
    floats, booleans ``bool``.  A bad value raises ``error`` with a message that starts with the
    field's name after ``prefix`` (``'imu.'``, ``'faults.'``, or a function of the field's name
    that returns its prefix) and says why.
    """
    for f in fields(obj):
        if 'unit' in f.metadata:
            name_prefix = prefix(f.name) if callable(prefix) else prefix
            value = check_value(f, getattr(obj, f.name), error, name_prefix)
            object.__setattr__(obj, f.name, value)


def check_value(f, value, error, prefix=''):
    """Return ``value`` checked against the declaration of the ``param()`` field ``f``."""
    default = field_default(f)
    name = prefix + f.name
    if isinstance(default, tuple):
        return check_tuple(f, value, len(default), error, prefix)
    if isinstance(default, bool):
        if not isinstance(value, (bool, np.bool_)):
            raise error(f'{name}: expected true/false, got {value!r}')
        return bool(value)
    if isinstance(default, int):
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
            raise error(f'{name}: expected an integer, got {value!r}')
        check_range(name, f.metadata, int(value), error)
        return _check_choice(name, f.metadata, int(value), error)
    if isinstance(default, float):
        return check_number(f, value, error, prefix)
    if isinstance(default, str) and not isinstance(value, str):
        raise error(f'{name}: expected a string, got {value!r}')
    return _check_choice(name, f.metadata, value, error)


def _check_choice(name, md, value, error):
    choices = md.get('choices')
    if choices and value not in choices:
        allowed = ', '.join(repr(c) for c in choices)
        raise error(f'{name}: expected one of {allowed}, got {value!r}')
    return value


def check_number(f, value, error, prefix=''):
    """Return ``value`` as a finite float within the range of the field ``f``."""
    return _number(prefix + f.name, f.metadata, value, error)


def check_tuple(f, value, n, error, prefix=''):
    """Return ``value`` as a tuple of ``n`` finite floats, each within the field's range."""
    name = prefix + f.name
    try:
        seq = tuple(value)
    except TypeError:
        raise error(f'{name}: expected a list of {n} numbers, got {value!r}') from None
    if len(seq) != n:
        raise error(f'{name}: expected {n} values, got {len(seq)}')
    return tuple(_number(name, f.metadata, x, error, i) for i, x in enumerate(seq))


def _number(name, md, value, error, index=None):
    # plant variants and designs build many parameter sets: the plain float's path is short,
    # and the name is only formatted for an error
    if type(value) is not float:
        if isinstance(value, np.ndarray) and value.ndim == 0:  # a scalar numpy computed
            value = value.item()
        if isinstance(value, (bool, np.bool_)) or not isinstance(
            value, (int, float, np.integer, np.floating)
        ):
            raise error(f'{_label(name, index)}: expected a number, got {value!r}')
        value = float(value)
    if not math.isfinite(value):
        raise error(f'{_label(name, index)}: must be finite, got {value!r}')
    lo, hi = md.get('min'), md.get('max')
    if (lo is not None and value <= lo) or (hi is not None and value >= hi):
        check_range(_label(name, index), md, value, error)
    return value


def _label(name, index):
    return name if index is None else f'{name}[{index}]'


def check_range(name, md, v, error):
    """Raise ``error`` naming ``name`` if ``v`` lies outside the range of the metadata ``md``."""
    lo, hi = md.get('min'), md.get('max')
    if lo is not None:
        if md.get('exclusive_min') and v <= lo:
            raise error(f'{name}: must be > {lo}, got {v}')
        if v < lo:
            raise error(f'{name}: must be ≥ {lo}, got {v}')
    if hi is not None:
        if md.get('exclusive_max') and v >= hi:
            raise error(f'{name}: must be < {hi}, got {v}')
        if v > hi:
            raise error(f'{name}: must be ≤ {hi}, got {v}')
