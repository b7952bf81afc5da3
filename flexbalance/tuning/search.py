"""
Global-then-local search on the unit box: scipy's differential evolution, then Nelder–Mead.

The score of a point is :meth:`GoalSet.score`'s: the soft objective where every hard goal is
met, otherwise a constant above every feasible score plus the normalised hard violations
(a feasibility-first ranking, as constrained evolutionary search does it).  Both stages run a
fixed number of evaluations, so a run is reproducible for its seed: differential evolution
draws from ``numpy.random.default_rng(seed)``; Nelder–Mead is deterministic.  The start
points (the scheme's current preset) join the first population, so the search can only
improve on them.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
import math
import time
from typing import Callable, List, Optional, Sequence

import numpy as np
from scipy.optimize import differential_evolution, minimize


@dataclass(frozen=True)
class SearchSettings:
    """
    Budget and settings of one search.

    Attributes
    ----------
    global_evaluations : int
        Evaluations of differential evolution (rounded up to whole generations).
    local_evaluations : int
        Evaluations of the Nelder–Mead polish.
    population : int
        Population size multiplier of differential evolution (members = population × d).
    strategy, recombination
        Of scipy's differential evolution; a crossover of 0.9 suits parameters that act
        together (a non-separable objective; see docs/TUNING.md).
    seed : int
    time_limit_s : float or None
        Stop a stage early once this wall time has passed (then the run is no longer
        reproducible; a safety net only).

    """

    global_evaluations: int = 4000
    local_evaluations: int = 600
    population: int = 15
    strategy: str = 'best1bin'
    recombination: float = 0.9
    seed: int = 0
    time_limit_s: Optional[float] = None

    @classmethod
    def from_dict(cls, data) -> 'SearchSettings':
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f'search: unknown setting(s) {unknown}; valid: {sorted(known)}')
        return cls(**data)

    def replace(self, **changes) -> 'SearchSettings':
        import dataclasses

        return dataclasses.replace(self, **changes)


@dataclass
class SearchHistory:
    """Every evaluation: its score, whether it was feasible, and the stage it belonged to."""

    scores: List[float] = field(default_factory=list)
    feasible: List[bool] = field(default_factory=list)
    stages: List[tuple] = field(default_factory=list)  # (name, first evaluation index)

    def best_so_far(self) -> np.ndarray:
        return np.minimum.accumulate(np.asarray(self.scores, dtype=float))

    def as_dict(self) -> dict:
        """Return the history for JSON (scores to 7 significant digits: a plot's worth)."""
        return {
            'scores': [float(f'{s:.7g}') for s in self.scores],
            'feasible': [int(f) for f in self.feasible],
            'stages': [[name, int(i)] for name, i in self.stages],
        }


@dataclass(frozen=True)
class SearchResult:
    """The best point found, its score and the history."""

    u: np.ndarray
    score: float
    evaluations: int
    history: SearchHistory
    wall_time_s: float


class _Counted:
    """The objective with a counter, the history, the best point and a progress callback."""

    def __init__(self, objective, history, progress):
        self.objective = objective
        self.history = history
        self.progress = progress
        self.count = 0
        self.best_u = None
        self.best = math.inf

    def __call__(self, u):
        u = np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
        score, feasible = self.objective(u)
        score = float(score) if math.isfinite(score) else math.inf
        self.count += 1
        self.history.scores.append(score)
        self.history.feasible.append(bool(feasible))
        if score < self.best:
            self.best, self.best_u = score, u.copy()
        if self.progress is not None:
            self.progress(1, self.best, feasible)
        return score


class _Stop(Exception):
    pass


def search(
    objective: Callable[[np.ndarray], tuple],
    dimension: int,
    starts: Sequence[np.ndarray] = (),
    settings: SearchSettings = SearchSettings(),
    progress: Optional[Callable[[int, float, bool], None]] = None,
    history: Optional[SearchHistory] = None,
) -> SearchResult:
    """
    Minimise ``objective(u) -> (score, feasible)`` over ``[0, 1]^dimension``.

    Parameters
    ----------
    objective : callable
        ``u → (score, feasible)``; lower scores are better.
    dimension : int
        Number of coordinates of ``u``.
    starts : sequence of points
        Put into the first population (they replace its first members) and evaluated first.
    settings : SearchSettings
        Budgets and seed.
    progress : callable(n_new, best_score, feasible), optional
        Called after every evaluation.
    history : SearchHistory, optional
        Appended to (a re-polish continues the history of a first search).

    """
    t0 = time.perf_counter()
    history = history if history is not None else SearchHistory()
    f = _Counted(objective, history, progress)
    d = int(dimension)
    starts = [np.clip(np.asarray(s, dtype=float), 0, 1) for s in starts]
    for s in starts:
        f(s)
    if settings.global_evaluations > 0:
        history.stages.append(('global', len(history.scores)))
        _global(f, d, starts, settings, t0)
    if settings.local_evaluations > 0 and f.best_u is not None:
        history.stages.append(('local', len(history.scores)))
        _local(f, f.best_u, settings.local_evaluations, settings, t0)
    return SearchResult(f.best_u, f.best, f.count, history, time.perf_counter() - t0)


def _global(f, d, starts, settings, t0):
    members = max(5, settings.population * d)
    generations = max(1, math.ceil(settings.global_evaluations / members) - 1)
    rng = np.random.default_rng(settings.seed)
    init = _initial_population(members, d, starts, rng)
    budget_end = f.count + settings.global_evaluations

    def callback(intermediate_result=None):
        if f.count >= budget_end or _late(settings, t0):
            raise _Stop

    try:
        differential_evolution(
            f, [(0.0, 1.0)] * d, maxiter=generations, init=init, rng=rng, tol=0.0,
            atol=1e-6, polish=False, updating='immediate', callback=callback,
            strategy=settings.strategy, recombination=settings.recombination,
        )
    except _Stop:
        pass


def _initial_population(members, d, starts, rng):
    """Latin hypercube of ``members`` points, its first rows replaced by the start points."""
    cut = (np.arange(members)[:, None] + rng.random((members, d))) / members
    pop = np.empty_like(cut)
    for j in range(d):
        pop[:, j] = cut[rng.permutation(members), j]
    for i, s in enumerate(starts[:members]):
        pop[i] = s
    return pop


def local_polish(f_objective, u0, settings, history, progress=None) -> SearchResult:
    """Nelder–Mead from ``u0`` only (used after a verification tightened a goal)."""
    t0 = time.perf_counter()
    f = _Counted(f_objective, history, progress)
    history.stages.append(('polish', len(history.scores)))
    f(u0)
    _local(f, np.clip(u0, 0, 1), settings.local_evaluations, settings, t0)
    return SearchResult(f.best_u, f.best, f.count, history, time.perf_counter() - t0)


def _local(f, u0, budget, settings, t0):
    """
    Run Nelder–Mead from ``u0``, restarted from the best point while budget is left.

    Each restart has a fresh simplex, smaller after a restart without progress (a collapsed
    simplex stalls on the kinks of a worst-case objective).
    """
    budget_end = f.count + budget
    step = 0.05

    def limited(u):
        if f.count >= budget_end or _late(settings, t0):
            raise _Stop
        return f(u)

    while f.count < budget_end and step > 1e-3:
        start = f.best_u.copy() if f.best_u is not None else np.asarray(u0, dtype=float)
        before = f.best
        try:
            minimize(
                limited, start, method='Nelder-Mead', bounds=[(0.0, 1.0)] * len(start),
                options={'maxfev': budget_end - f.count, 'xatol': 1e-5, 'fatol': 1e-5,
                         'initial_simplex': _simplex(start, step),
                         'adaptive': len(start) > 3},
            )
        except _Stop:
            return
        if not f.best < before - 1e-9:
            step /= 3.0  # no progress from this scale: look closer


def _simplex(u0, step):
    simplex = [u0]
    for i in range(len(u0)):
        v = u0.copy()
        v[i] = v[i] + step if v[i] + step <= 1.0 else v[i] - step
        simplex.append(v)
    return np.array(simplex)


def _late(settings, t0):
    return settings.time_limit_s is not None and time.perf_counter() - t0 > settings.time_limit_s


__all__ = ['SearchHistory', 'SearchResult', 'SearchSettings', 'local_polish', 'search']
