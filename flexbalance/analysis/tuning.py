"""
Design search over scheme parameters, ranked by the SPEC §4 tuning cost.

The cost of a design is :func:`~flexbalance.analysis.requirements.requirement_margin` of its
:func:`~flexbalance.analysis.measures.spec_measures`: the largest normalised requirement
measure, below 1 when every requirement is met.
"""

from __future__ import annotations

import itertools
from typing import Callable, Mapping, Optional, Sequence

from .measures import spec_measures
from ..errors import SchemeParameterError
from ..model.parameters import PlantParameters


def grid_search(
    scheme_factory: Callable,
    grid: Mapping[str, Sequence],
    plant: Optional[PlantParameters] = None,
) -> list:
    """
    Evaluate :func:`~flexbalance.analysis.measures.spec_measures` on a parameter grid.

    Parameters
    ----------
    scheme_factory : callable
        ``scheme_factory(**point) -> Scheme``; points whose design fails
        (:class:`~flexbalance.errors.SchemeParameterError`) are skipped.
    grid : mapping name -> sequence
        The full Cartesian product is evaluated.
    plant : PlantParameters, optional
        The plant to measure on (default: each scheme's nominal plant).

    Returns
    -------
    list of (point dict, measures dict)
        Sorted by the tuning cost ``margin`` (below 1 meets every requirement).

    """
    names = list(grid)
    results = []
    for values in itertools.product(*(grid[n] for n in names)):
        point = dict(zip(names, values))
        try:
            scheme = scheme_factory(**point)
        except SchemeParameterError:
            continue
        results.append((point, spec_measures(scheme, plant, resonances=False)))
    results.sort(key=lambda pm: pm[1]['margin'])
    return results
