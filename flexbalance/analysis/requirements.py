"""
The SPEC §4 requirements: one table, one sense per limit, one place to change a limit.

Every evaluator (report, design helpers, adaptive comparison, tuner) reads its limits here
and judges measures with :func:`check_requirements`, :func:`requirements_met` and
:func:`requirement_margin`.

Conventions, stated once:

* A measure that is ``None`` or not finite never meets a requirement.  Non-finite values
  mean: ``inf`` — the step never settles within the record, or the pendulum fell
  (:func:`flexbalance.analysis.measures.step_impulse_measures`); ``NaN`` — not measured.
* Bandwidth: where ``|G_r|`` never falls 3 dB below its static value in the searched band
  ("no crossing"), the bandwidth is ``NaN`` (not measured), never ``inf``
  (:func:`flexbalance.analysis.frequency_response.analytic_bandwidth`,
  :func:`~flexbalance.analysis.frequency_response.identified_bandwidth`); ``results.json`` writes
  it as ``null``.
"""

from dataclasses import dataclass
import math
import operator
from typing import Dict, Mapping, Optional

_OPERATORS = {'<=': operator.le, '<': operator.lt, '>=': operator.ge, '>': operator.gt}
_SYMBOLS = {'<=': '≤', '<': '<', '>=': '≥', '>': '>'}


@dataclass(frozen=True)
class Requirement:
    """
    One SPEC §4 requirement: ``value <sense> limit``.

    Attributes
    ----------
    name : str
        Measure name, as in ``results.json`` (e.g. ``settling_time_s``).
    sense : str
        Comparison: ``'<='``, ``'<'``, ``'>='`` or ``'>'``.
    limit : float
        The limit, in :attr:`unit`.
    unit : str
        Unit of the measure and the limit.
    description : str
        What is measured, in words.
    symbol : str
        The measure's symbol in tables and figures (e.g. ``T_5%``).

    """

    name: str
    sense: str
    limit: float
    unit: str
    description: str
    symbol: str = ''

    def __post_init__(self):
        if self.sense not in _OPERATORS:
            raise ValueError(f'{self.name}: sense must be one of {sorted(_OPERATORS)}')
        if not (math.isfinite(self.limit) and self.limit != 0):
            raise ValueError(f'{self.name}: the limit must be finite and non-zero')

    def met(self, value: Optional[float]) -> bool:
        """Return True if ``value`` is finite and satisfies the requirement."""
        if value is None or not math.isfinite(value):
            return False
        return bool(_OPERATORS[self.sense](value, self.limit))

    @property
    def upper_bound(self) -> bool:
        """Return True for a maximum (``<``, ``<=``), False for a minimum."""
        return self.sense in ('<', '<=')

    def limit_text(self) -> str:
        """Return the limit with its unit as text, e.g. ``1 s`` or ``−0.3°``."""
        limit = f'{self.limit:g}'.replace('-', '−')
        return limit + (self.unit if self.unit == '°' else ' ' + self.unit)

    def text(self) -> str:
        """Return the requirement as text, e.g. ``T_5% ≤ 1 s`` or ``φ_i,min > −0.3°``."""
        return f'{self.symbol} {_SYMBOLS[self.sense]} {self.limit_text()}'

    def ratio(self, value: Optional[float]) -> float:
        """
        Return ``value`` normalised by the limit: below 1 inside it, above 1 beyond it.

        ``value / limit`` where a larger magnitude is worse (a maximum with a positive limit,
        e.g. ``T_5% / 1 s``; a minimum with a negative limit, ``φ_i,min / −0.3°``), else
        ``limit / value`` (``1.34 Hz / ω_c``); ``inf`` for a value that is ``None``, not
        finite or of the wrong sign for that form.
        """
        if value is None or not math.isfinite(value):
            return math.inf
        if self.upper_bound == (self.limit > 0):
            return float(value / self.limit)
        if value / self.limit <= 0:
            return math.inf
        return float(self.limit / value)


REQUIREMENTS: Mapping[str, Requirement] = {
    r.name: r
    for r in (
        Requirement(
            'settling_time_s', '<=', 1.0, 's', '5 % settling time of the +1° step', 'T_5%'
        ),
        Requirement('overshoot_pct', '<', 20.0, '%', 'overshoot of the +1° step', 'Δh'),
        Requirement(
            'impulse_min_deg', '>', -0.3, '°', 'minimum of φ after the impulse', 'φ_i,min'
        ),
        Requirement(
            'impulse_max_deg', '<', 1.5, '°', 'maximum of φ after the impulse', 'φ_i,max'
        ),
        Requirement('bandwidth_hz', '>', 1.34, 'Hz', '−3 dB bandwidth of G_r', 'ω_c'),
    )
}


def check_requirements(measures: Mapping[str, Optional[float]]) -> Dict[str, dict]:
    """
    Return each requirement judged on ``measures``.

    Parameters
    ----------
    measures : mapping
        Measure name → value, in the units of :data:`REQUIREMENTS` (missing means not
        measured).

    Returns
    -------
    dict
        ``{name: {"value", "op", "limit", "met"}}`` in the order of :data:`REQUIREMENTS`.

    """
    out = {}
    for name, req in REQUIREMENTS.items():
        value = measures.get(name)
        out[name] = {'value': value, 'op': req.sense, 'limit': req.limit, 'met': req.met(value)}
    return out


def requirements_met(measures: Mapping[str, Optional[float]]) -> bool:
    """Return True if ``measures`` meet every requirement."""
    return all(req.met(measures.get(name)) for name, req in REQUIREMENTS.items())


def requirement_margin(measures: Mapping[str, Optional[float]]) -> float:
    """
    Return the tuning cost: the largest :meth:`Requirement.ratio` over the requirements.

    Below 1 means every limit is kept with room to spare; ``inf`` if a measure is missing or
    not finite.  (A value exactly on a ``<=`` limit gives 1 and meets it.)
    """
    return max(req.ratio(measures.get(name)) for name, req in REQUIREMENTS.items())


def requirements_table() -> Dict[str, dict]:
    """Return ``{name: {"op", "limit"}}``, the requirements as ``results.json`` states them."""
    return {name: {'op': req.sense, 'limit': req.limit} for name, req in REQUIREMENTS.items()}
