"""
The tuning box from the data: per field of plant.yaml an interval, not ±20 % around a guess.

:func:`box_from_identification` builds it from what ``flexbalance identify`` wrote (its
``parameters``: per field ``value``, ``ci95`` — the half-width, per mode a list — and, where
the identification says so, ``identified``):

* an identified field: ``value ± max(ci95, floor · |value|)``, the floor
  (:data:`MODEL_ERROR_FLOOR`, relative) standing for the model error the interval cannot see;
* a field not identified (``identified`` false, or ``ci95`` null): prior-wide — a damping
  ratio spans :data:`PRIOR_DAMPING_RANGE` (and its value), any other field
  ``value · (1 ± PRIOR_WIDTH)``.

:class:`PlantBox` maps a unit point ``x ∈ [-1, 1]^d`` (one coordinate per field entry) to a
plant: ``x = 0`` is the identified plant, ``x = ±1`` the interval's ends, geometrically in
between (``value · (high / value)^(s x)``), so a box scaled by ``s > 1`` stays physical.  A
drawn anti-resonance is kept above its resonance (the plant's ordering).  Its corners are those
of the groups of entries that move together in a real robot's model error (all resonances, all
anti-resonances, each damping kind, and l, I_CoG, m, T_act): :data:`VERTEX_GROUPS`.
:class:`IntervalBox` is the scheme's linear loop on it, with the interface of
:class:`~flexbalance.tuning.joint.Box` that the Monte Carlo, the worst-case search and the
parametric margin use.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Dict, List, Mapping, Optional, Tuple

import numpy as np

from .joint import Box, box_measures, corners, unit_draws
from ..analysis.robustness import NOMINAL
from ..model.parameters import PlantParameters

BOX_FIELDS = ('resonance_freqs_hz', 'antiresonance_freqs_hz', 'resonance_damping',
              'antiresonance_damping', 'length', 'inertia_cog', 'mass', 'actuator_time_constant')
DAMPING_FIELDS = ('resonance_damping', 'antiresonance_damping')
# relative half-width every identified field keeps at least: the model error a fit's
# interval does not see, as large as the identification's accuracy goals (docs/IDENTIFY.md)
MODEL_ERROR_FLOOR = {'resonance_freqs_hz': 0.01, 'antiresonance_freqs_hz': 0.01,
                     'resonance_damping': 0.3, 'antiresonance_damping': 0.3, 'length': 0.03,
                     'inertia_cog': 0.05, 'mass': 0.05, 'actuator_time_constant': 0.1}
PRIOR_WIDTH = 0.4  # a field not identified: value · (1 ± PRIOR_WIDTH), twice the SPEC box
PRIOR_DAMPING_RANGE = (0.002, 0.1)  # a damping ratio not identified: any structural damping
ORDER_GAP = 1.0e-3  # a drawn anti-resonance stays this fraction above its resonance
VERTEX_GROUPS = (('resonance_freqs_hz',), ('antiresonance_freqs_hz',), ('resonance_damping',),
                 ('antiresonance_damping',), ('length',), ('inertia_cog',), ('mass',),
                 ('actuator_time_constant',))


def _entries(value):
    return list(value) if isinstance(value, (list, tuple)) else [value]


def _field_interval(name, value, ci95, identified):
    """``(low, high, source)`` lists of one field's entries (see the module docstring)."""
    values = _entries(value)
    n = len(values)
    ci = _entries(ci95) if ci95 is not None else [None] * n
    known = _entries(identified) if identified is not None else [True] * n
    if len(ci) != n or len(known) != n:
        raise ValueError(f'box: {name}: value, ci95 and identified need {n} entries each')
    low, high, source = [], [], []
    for v, c, ok in zip(values, ci, known):
        v = float(v)
        if not (math.isfinite(v) and v > 0.0):
            raise ValueError(f'box: {name}: value must be a positive number, got {v!r}')
        if ok and c is not None and math.isfinite(float(c)):
            half = max(abs(float(c)), MODEL_ERROR_FLOOR[name] * v)
            lo, hi = v - half, v + half
            kind = 'ci95' if abs(float(c)) >= MODEL_ERROR_FLOOR[name] * v else 'floor'
        elif name in DAMPING_FIELDS:
            lo, hi, kind = min(PRIOR_DAMPING_RANGE[0], v), max(PRIOR_DAMPING_RANGE[1], v), 'prior'
        else:
            lo, hi, kind = v * (1.0 - PRIOR_WIDTH), v * (1.0 + PRIOR_WIDTH), 'prior'
        if name in DAMPING_FIELDS:
            hi = min(hi, 0.95)  # a damping ratio stays below 1
        low.append(max(lo, 0.05 * v))  # the interval stays positive: the log map needs it
        high.append(hi)
        source.append(kind)
    return low, high, source


@dataclass(frozen=True)
class PlantBox:
    """
    Per-field intervals around a plant (see the module docstring).

    Attributes
    ----------
    nominal : PlantParameters
        The identified plant (the unit point 0).
    low, high : dict field → tuple of floats
        The interval of every entry of the fields of :data:`BOX_FIELDS` (scalars: one entry).
    source : dict field → tuple of str
        Where each interval came from: ``ci95``, ``floor`` or ``prior``.

    """

    nominal: PlantParameters
    low: Mapping[str, tuple]
    high: Mapping[str, tuple]
    source: Mapping[str, tuple]

    @property
    def coordinates(self) -> List[Tuple[str, Optional[int]]]:
        """``(field, index)`` of every coordinate (``index`` None for a scalar field)."""
        out = []
        for name in BOX_FIELDS:
            scalar = not isinstance(getattr(self.nominal, name), tuple)
            out += [(name, None if scalar else i) for i in range(len(self.low[name]))]
        return out

    @property
    def dimension(self) -> int:
        return len(self.coordinates)

    def _bounds(self):
        lo, hi, mid = [], [], []
        for name, i in self.coordinates:
            j = 0 if i is None else i
            lo.append(self.low[name][j])
            hi.append(self.high[name][j])
            mid.append(_entries(getattr(self.nominal, name))[j])
        return np.array(lo), np.array(hi), np.array(mid)

    def values(self, unit, scale: float = 1.0) -> np.ndarray:
        """Entry values at unit points ``unit`` ``(n, dimension)`` → ``(n, dimension)``."""
        x = np.clip(np.atleast_2d(np.asarray(unit, dtype=float)), -1.0, 1.0) * scale
        lo, hi, mid = self._bounds()
        up = mid * (hi / mid) ** np.maximum(x, 0.0)
        return up * (lo / mid) ** np.maximum(-x, 0.0)

    def plant(self, unit, scale: float = 1.0) -> PlantParameters:
        """Return the plant at one unit point (anti-resonances kept above their resonances)."""
        row = self.values(unit, scale)[0]
        changes: Dict[str, list] = {}
        for (name, i), v in zip(self.coordinates, row):
            if i is None:
                changes[name] = float(v)
            else:
                changes.setdefault(name, []).append(float(v))
        changes['antiresonance_freqs_hz'] = [
            max(fz, fp * (1.0 + ORDER_GAP))
            for fp, fz in zip(changes['resonance_freqs_hz'], changes['antiresonance_freqs_hz'])]
        changes['resonance_damping'] = [min(d, 0.95) for d in changes['resonance_damping']]
        changes['antiresonance_damping'] = [min(d, 0.95)
                                            for d in changes['antiresonance_damping']]
        return self.nominal.replace(**{k: tuple(v) if isinstance(v, list) else v
                                       for k, v in changes.items()})

    def vertices(self) -> np.ndarray:
        """Corners of :data:`VERTEX_GROUPS` as unit points ``(2^groups, dimension)``."""
        names = [name for name, _ in self.coordinates]
        group_of = [next(g for g, members in enumerate(VERTEX_GROUPS) if n in members)
                    for n in names]
        return corners(len(VERTEX_GROUPS))[:, group_of]

    def contains(self, plant: PlantParameters) -> Dict[str, bool]:
        """Per field: True if every entry of ``plant``'s field lies in its interval."""
        tol = 1e-9  # relative: the map's ends are the interval's to rounding
        return {name: all(lo * (1 - tol) <= v <= hi * (1 + tol) for v, lo, hi in zip(
            _entries(getattr(plant, name)), self.low[name], self.high[name]))
            for name in BOX_FIELDS}

    def plant_set(self, draws: int, seed: int = 0) -> Dict[str, PlantParameters]:
        """Nominal, each group's low and high corner alone, and ``draws`` joint draws."""
        out = {NOMINAL: self.nominal}
        names = [name for name, _ in self.coordinates]
        for members in VERTEX_GROUPS:
            columns = np.array([n in members for n in names])
            for sign, label in ((-1.0, 'low'), (1.0, 'high')):
                out[f'{members[0]}_{label}'] = self.plant(sign * columns)
        for i, x in enumerate(unit_draws(draws, self.dimension, seed)):
            out[f'joint{i + 1}'] = self.plant(x)
        return out

    def loop(self, scheme) -> 'IntervalBox':
        """Return the scheme's linear loop on this box (designed for :attr:`nominal`)."""
        return IntervalBox(scheme, self)

    def as_dict(self) -> dict:
        """``{field: {low, high, source}}``: lists per mode, numbers for a scalar field."""
        out = {}
        for name in BOX_FIELDS:
            scalar = not isinstance(getattr(self.nominal, name), tuple)
            pick = (lambda v: v[0]) if scalar else list  # noqa: E731
            out[name] = {'low': pick(self.low[name]), 'high': pick(self.high[name]),
                         'source': pick(self.source[name])}
        return out


def box_from_identification(parameters: Mapping[str, Mapping], plant: PlantParameters
                            ) -> PlantBox:
    """
    Return the tuning box of an identification's ``parameters`` around ``plant``.

    Parameters
    ----------
    parameters : mapping field → {value, ci95[, identified]}
        ``identify.json``'s ``parameters`` (a missing ``identified`` counts as identified, a
        null ``ci95`` as not identified); a field of :data:`BOX_FIELDS` it lacks is taken from
        ``plant`` as not identified.
    plant : PlantParameters
        The identified plant (its values are the box's centre).

    """
    low, high, source = {}, {}, {}
    for name in BOX_FIELDS:
        entry = parameters.get(name) or {}
        value = getattr(plant, name)
        low[name], high[name], source[name] = (tuple(v) for v in _field_interval(
            name, value, entry.get('ci95'), entry.get('identified')))
    return PlantBox(plant, low, high, source)


class IntervalBox(Box):
    """
    A scheme's linear loop on a :class:`PlantBox` (the interface of :class:`Box`).

    Parameters
    ----------
    scheme : Scheme
        Designed for ``plant_box.nominal``.
    plant_box : PlantBox

    """

    def __init__(self, scheme, plant_box: PlantBox):
        super().__init__(scheme, plant_box.nominal)
        self.plant_box = plant_box
        self.groups = tuple(f'{n}[{i}]' if i is not None else n
                            for n, i in plant_box.coordinates)
        self.factor_labels = self.groups  # its factors are the entries' values
        self.variation = None  # the box is per field, not one relative half-width

    @property
    def dimension(self) -> int:
        return self.plant_box.dimension

    def factors(self, unit, scale: float = 1.0) -> np.ndarray:
        """Return the entry values at the unit points (the box's own coordinates)."""
        return self.plant_box.values(unit, scale)

    def plant(self, unit, scale: float = 1.0) -> PlantParameters:
        return self.plant_box.plant(np.atleast_2d(unit)[0], scale)

    def plants(self, unit, scale: float = 1.0):
        return [self.plant_box.plant(x, scale) for x in np.atleast_2d(unit)]

    def vertices(self) -> np.ndarray:
        return self.plant_box.vertices()

    def measures(self, unit, scale: float = 1.0, peaks=True) -> Dict[str, np.ndarray]:
        """:func:`box_measures` of the plants at the unit points (not group factors here)."""
        plants = self.plants(unit, scale)
        self.evaluations += len(plants)
        return box_measures(self.controller, plants, self.settings, peaks)

    def check_scale(self, scale_max: float) -> None:
        """Every scale is physical here (the geometric map keeps each entry positive)."""


__all__ = ['BOX_FIELDS', 'IntervalBox', 'MODEL_ERROR_FLOOR', 'PRIOR_DAMPING_RANGE',
           'PRIOR_WIDTH', 'PlantBox', 'box_from_identification']
