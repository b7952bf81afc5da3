"""
Parameter fields with units: :func:`param` and the checks of a value against its field.

A ``param()`` field carries its unit, description, range and tuning box in the dataclass
field metadata; every parameter dataclass of the package (schemes, safety, nodes) declares
its fields with it, and CLI, ROS descriptors and tuning read the metadata.
"""

from __future__ import annotations

from dataclasses import field
import math

import numpy as np

from .errors import SchemeParameterError


def param(
    default,
    unit: str,
    description: str,
    minimum=None,
    maximum=None,
    exclusive_minimum=False,
    *,
    tunable=False,
    tune_bounds=None,
    tune_scale='linear',
    tune_elements=None,
):
    """
    Return a scheme parameter field with units.

    Description and range (shown by ``flexbalance schemes`` and used for ROS parameter
    descriptors).  ``tunable=True`` offers the field to ``flexbalance tune`` (docs/TUNING.md)
    with its search box ``tune_bounds = (lo, hi)`` in the field's unit, searched on a
    ``tune_scale`` of ``'log'`` (gains, weights: lo > 0) or ``'linear'``; for a tuple field,
    ``tune_elements`` lists the indices tuned (default: all), the others keep their value.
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
            'tunable': bool(tunable),
            'tune_bounds': tuple(tune_bounds) if tunable else None,
            'tune_scale': tune_scale,
            'tune_elements': None if tune_elements is None else tuple(tune_elements),
        },
    )


def check_number(f, value):
    if isinstance(value, (bool, np.bool_)) or not isinstance(
        value, (int, float, np.integer, np.floating)
    ):
        raise SchemeParameterError(f'{f.name}: expected a number, got {value!r}')
    v = float(value)
    if not math.isfinite(v):
        raise SchemeParameterError(f'{f.name}: must be finite, got {value!r}')
    check_range(f.name, f.metadata, v)
    return v


def check_tuple(f, value, n):
    try:
        seq = tuple(value)
    except TypeError:
        raise SchemeParameterError(
            f'{f.name}: expected a list of {n} numbers, got {value!r}'
        ) from None
    if len(seq) != n:
        raise SchemeParameterError(f'{f.name}: expected {n} values, got {len(seq)}')
    out = []
    for i, x in enumerate(seq):
        if isinstance(x, (bool, np.bool_)) or not isinstance(
            x, (int, float, np.integer, np.floating)
        ):
            raise SchemeParameterError(f'{f.name}[{i}]: expected a number, got {x!r}')
        x = float(x)
        if not math.isfinite(x):
            raise SchemeParameterError(f'{f.name}[{i}]: must be finite, got {x!r}')
        check_range(f'{f.name}[{i}]', f.metadata, x)
        out.append(x)
    return tuple(out)


def check_range(name, md, v):
    lo, hi = md.get('min'), md.get('max')
    if lo is not None:
        if md.get('exclusive_min') and v <= lo:
            raise SchemeParameterError(f'{name}: must be > {lo}, got {v}')
        if v < lo:
            raise SchemeParameterError(f'{name}: must be ≥ {lo}, got {v}')
    if hi is not None and v > hi:
        raise SchemeParameterError(f'{name}: must be ≤ {hi}, got {v}')
