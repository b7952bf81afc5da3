"""
The search space of a tuning run: the tunable fields a scheme declares, as a unit box.

Each scheme marks the fields that may be tuned in its parameter dataclass (``param(...,
tunable=True, tune_bounds=(lo, hi), tune_scale='log'|'linear')``, see
:func:`flexbalance.units.param`).  A tuple field contributes one coordinate per tuned
element (``tune_elements``).  The search works on ``u ∈ [0, 1]^d``::

    linear:  x = lo + (hi − lo) u          log:  x = lo (hi / lo)^u

A goals file can change the box of a declared field, add a field the scheme does not declare
(with its bounds and scale) or leave a declared field out (docs/TUNING.md).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
import math
from typing import Any, Dict, List, Mapping, Optional, Sequence

import numpy as np

from ..schemes.base import SchemeParameterError, SchemeParameters


@dataclass(frozen=True)
class Coordinate:
    """
    One searched number: element ``index`` of field ``field`` (``index=None``: a scalar).

    Attributes
    ----------
    field : str
    index : int or None
    lower, upper : float
        The search box, in the field's unit.
    scale : str
        ``'log'`` or ``'linear'``.
    unit : str

    """

    field: str
    index: Optional[int]
    lower: float
    upper: float
    scale: str
    unit: str = ''

    @property
    def label(self) -> str:
        return self.field if self.index is None else f'{self.field}[{self.index}]'

    def to_value(self, u: float) -> float:
        """Return the parameter value at unit coordinate ``u`` (clipped to [0, 1])."""
        u = min(max(float(u), 0.0), 1.0)
        if self.scale == 'log':
            return float(self.lower * (self.upper / self.lower) ** u)
        return float(self.lower + (self.upper - self.lower) * u)

    def to_unit(self, value: float) -> float:
        """Return the unit coordinate of ``value`` (a value outside the box is clipped onto it)."""
        v = min(max(float(value), self.lower), self.upper)
        if self.scale == 'log':
            return math.log(v / self.lower) / math.log(self.upper / self.lower)
        return (v - self.lower) / (self.upper - self.lower)


def _check_box(name, lower, upper, scale):
    if scale not in ('log', 'linear'):
        raise ValueError(f'parameters: {name}: scale must be log or linear, got {scale!r}')
    lower, upper = float(lower), float(upper)
    if not (math.isfinite(lower) and math.isfinite(upper) and lower < upper):
        raise ValueError(f'parameters: {name}: bounds must be finite with lo < hi, got '
                         f'[{lower}, {upper}]')
    if scale == 'log' and lower <= 0:
        raise ValueError(f'parameters: {name}: a log scale needs bounds > 0, got {lower}')
    return lower, upper


class ParameterSpace:
    """
    The tunable coordinates of one scheme around a base parameter set.

    Parameters
    ----------
    base : SchemeParameters
        The values of every field that is not searched (normally the default preset).
    overrides : mapping, optional
        ``{field: {'bounds': [lo, hi], 'scale': 'log', 'elements': [0, 1]} | False}`` from a
        goals file: change or add a field's box, or ``False`` to keep the field fixed.

    Raises
    ------
    ValueError
        Unknown field, bad bounds, or nothing left to tune (the message names it).

    """

    def __init__(self, base: SchemeParameters, overrides: Optional[Mapping[str, Any]] = None):
        self.base = base
        overrides = dict(overrides or {})
        by_name = {f.name: f for f in fields(base)}
        unknown = sorted(set(overrides) - set(by_name))
        if unknown:
            raise ValueError(
                f'parameters: unknown field(s) {unknown} of {type(base).__name__}; '
                f'valid: {sorted(by_name)}'
            )
        coords: List[Coordinate] = []
        for f in fields(base):
            md = f.metadata
            spec = overrides.get(f.name)
            if spec is False or (spec is None and not md.get('tunable')):
                continue
            spec = dict(spec or {})
            extra = sorted(set(spec) - {'bounds', 'scale', 'elements'})
            if extra:
                raise ValueError(f'parameters: {f.name}: unknown key(s) {extra}')
            bounds = spec.get('bounds', md.get('tune_bounds'))
            if bounds is None:
                raise ValueError(f'parameters: {f.name} is not declared tunable; give bounds')
            scale = spec.get('scale', md.get('tune_scale') or 'linear')
            lower, upper = _check_box(f.name, *bounds, scale)
            value = getattr(base, f.name)
            if isinstance(value, bool) or not isinstance(value, (float, int, tuple)):
                raise ValueError(f'parameters: {f.name} is not numeric and cannot be tuned')
            unit = md.get('unit', '')
            if isinstance(value, tuple):
                elements = spec.get('elements', md.get('tune_elements'))
                elements = range(len(value)) if elements is None else elements
                for i in elements:
                    if not 0 <= int(i) < len(value):
                        raise ValueError(f'parameters: {f.name}: no element {i}')
                    coords.append(Coordinate(f.name, int(i), lower, upper, scale, unit))
            else:
                coords.append(Coordinate(f.name, None, lower, upper, scale, unit))
        if not coords:
            raise ValueError(f'parameters: {type(base).__name__} has nothing to tune')
        self.coordinates: Sequence[Coordinate] = tuple(coords)

    @property
    def dimension(self) -> int:
        return len(self.coordinates)

    @property
    def labels(self) -> List[str]:
        return [c.label for c in self.coordinates]

    def changes(self, u) -> Dict[str, Any]:
        """``{field: value}`` for unit point ``u`` (tuple fields whole, untuned elements kept)."""
        out: Dict[str, Any] = {}
        for c, ui in zip(self.coordinates, np.asarray(u, dtype=float)):
            value = c.to_value(ui)
            if c.index is None:
                out[c.field] = value
            else:
                current = list(out.get(c.field, getattr(self.base, c.field)))
                current[c.index] = value
                out[c.field] = tuple(current)
        return out

    def parameters(self, u) -> SchemeParameters:
        """Return the full parameter set at ``u``; raise SchemeParameterError if it is invalid."""
        return self.base.replace(**self.changes(u))

    def unit_point(self, params: SchemeParameters) -> np.ndarray:
        """Return the unit point of ``params`` (clipped into the box)."""
        out = []
        for c in self.coordinates:
            v = getattr(params, c.field)
            out.append(c.to_unit(v if c.index is None else v[c.index]))
        return np.array(out)

    def contains(self, params: SchemeParameters) -> bool:
        """Return True if every tuned value of ``params`` lies inside its box."""
        for c in self.coordinates:
            v = getattr(params, c.field)
            v = v if c.index is None else v[c.index]
            if not c.lower <= v <= c.upper:
                return False
        return True

    def describe(self) -> List[dict]:
        """JSON-ready description of the coordinates."""
        return [
            {'name': c.label, 'lower': c.lower, 'upper': c.upper, 'scale': c.scale,
             'unit': c.unit}
            for c in self.coordinates
        ]


__all__ = ['Coordinate', 'ParameterSpace', 'SchemeParameterError']
