"""
A node's status, pure: a level and a message, with ``key → text`` values.

The nodes turn a :class:`Status` into a ``diagnostic_msgs/DiagnosticStatus`` (the levels are
DiagnosticStatus's OK, WARN, ERROR).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict

import numpy as np

from .log_limiter import cut_line, quoted

OK, WARN, ERROR = 0, 1, 2


@dataclass
class Status:
    """A level (:data:`OK`, :data:`WARN`, :data:`ERROR`), a message, values as text."""

    level: int
    message: str
    values: Dict[str, str] = field(default_factory=dict)


def percentile_values(name: str, values, scale: float = 1.0) -> Dict[str, float]:
    """
    Return ``{name_median_us, name_p99_us, name_max_us}`` of ``values`` times ``scale``.

    Percentiles by linear interpolation (``numpy.percentile``), the one rule of every node's
    statistics; nothing for an empty ``values``.
    """
    v = np.asarray(values, dtype=float) * scale
    if not len(v):
        return {}
    return {
        f'{name}_median_us': float(np.median(v)),
        f'{name}_p99_us': float(np.percentile(v, 99)),
        f'{name}_max_us': float(np.max(v)),
    }


def publisher_conflict(topic: str, count: int, names, limit: int, consequence: str) -> str:
    """
    Return why a topic with ``count`` > ``limit`` publishers (``names``) is not trusted.

    The names came from the network: escaped and cut (:func:`~.log_limiter.quoted`), four at
    most, the line bounded (:func:`~.log_limiter.cut_line`).
    """
    shown = sorted(quoted(n) for n in names)
    more = f' and {len(shown) - 4} more' if len(shown) > 4 else ''
    return cut_line(
        f'{count} publishers on {topic} ({", ".join(shown[:4])}{more}; at most {limit} '
        f'allowed): {consequence}'
    )
