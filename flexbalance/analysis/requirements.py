"""
The SPEC §4 requirements: one table, one sense per limit, one place to change a limit.

Every evaluator (report, design helpers, adaptive comparison, tuner) reads its limits here.
A measure that is ``None`` or not finite (no settling, no crossing, a fall) never meets a
requirement.
"""

from dataclasses import dataclass
import math
import operator
from typing import Mapping, Optional

_OPERATORS = {'<=': operator.le, '<': operator.lt, '>=': operator.ge, '>': operator.gt}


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

    """

    name: str
    sense: str
    limit: float
    unit: str
    description: str

    def met(self, value: Optional[float]) -> bool:
        """Return True if ``value`` is finite and satisfies the requirement."""
        if value is None or not math.isfinite(value):
            return False
        return bool(_OPERATORS[self.sense](value, self.limit))

    @property
    def upper_bound(self) -> bool:
        """Return True for a maximum (``<``, ``<=``), False for a minimum."""
        return self.sense in ('<', '<=')


REQUIREMENTS: Mapping[str, Requirement] = {
    r.name: r
    for r in (
        Requirement('settling_time_s', '<=', 1.0, 's', '5 % settling time of the +1° step'),
        Requirement('overshoot_pct', '<', 20.0, '%', 'overshoot of the +1° step'),
        Requirement('impulse_min_deg', '>', -0.3, '°', 'minimum of φ after the impulse'),
        Requirement('impulse_max_deg', '<', 1.5, '°', 'maximum of φ after the impulse'),
        Requirement('bandwidth_hz', '>', 1.34, 'Hz', '−3 dB bandwidth of G_r'),
    )
}
