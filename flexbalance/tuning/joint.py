"""
Joint robustness over the plant box (SPEC §6): Monte Carlo, worst-case search, parametric margin.

The **box** scales seven groups of the physical parameters a real robot's model gets wrong,
each by an independent factor in ``[1 − s·V, 1 + s·V]`` (``V`` the variation, 0.2 for ±20 %;
``s`` the box scale, 1 for the ±20 % box), jointly:

==================  ==================================================================
group               fields scaled (:class:`~flexbalance.model.parameters.PlantParameters`)
==================  ==================================================================
``frequencies``     every entry of ``resonance_freqs_hz`` and ``antiresonance_freqs_hz``
``first_pair``      entry 0 of both (on top of ``frequencies``)
``damping``         ``resonance_damping`` and ``antiresonance_damping``
``length``          ``length`` (l)
``inertia``         ``inertia_cog`` (I_CoG)
``mass``            ``mass`` (m)
``actuator``        ``actuator_time_constant`` (T_act)
==================  ==================================================================

Every plant is measured on the linear closed loop of the scheme's nominal design
(:class:`~flexbalance.tuning.evaluator.LinearEvaluator`, all plants of a batch at once).  Its
**robustness merit** is the balanced disk margin α at the plant input if the loop is stable,
else ``1 − ρ`` (ρ the spectral radius, so ≤ 0): both tend to 0 at the stability boundary, and a
merit ≤ 0 is an unstable plant.

* :func:`joint_monte_carlo` — ``N`` seeded uniform draws over the box;
* :func:`worst_case_search` — from the samples of least merit, a bounded local optimiser
  (``scipy.optimize.minimize``, Powell) minimises the merit over the box; the result is the
  worst plant found (an unstable one if the search finds any);
* :func:`parametric_margin` — the largest box scale ``s`` inside which the search (draws plus
  local optimisation on the ±s·V box) finds no unstable plant, by bisection.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
from typing import Dict, List, Optional

import numpy as np

from .box_models import box_measures, discrete_plants, factor_measures, PEAK_MEASURES
from .linear_evaluation import FastSettings
from ..analysis.robustness import NOMINAL, VARIATION
from ..cache import cached
from ..model.linear import one_blas_thread
from ..model.parameters import PlantParameters

GROUPS = ('frequencies', 'first_pair', 'damping', 'length', 'inertia', 'mass', 'actuator')
SPEC_GROUPS = GROUPS[:5]  # the five groups of report §5's one-at-a-time variants
MARGIN_GOAL = 0.3  # disk margin α every plant of the box keeps (the goal of tune_goals.yaml)
SCALE_GOAL = 1.25  # parametric margin a default should reach (docs/TUNING.md)
SCALE_MAX = 2.5  # largest box scale the margin bisection tries (factors 1 ± 0.5 at V = 0.2)


def _scale_first(values, factor):
    return (values[0] * factor,) + tuple(values[1:])


def scaled_plant(nominal: PlantParameters, factors) -> PlantParameters:
    """
    Return ``nominal`` with the seven groups of :data:`GROUPS` scaled by ``factors``.

    Parameters
    ----------
    nominal : PlantParameters
        The plant to scale.
    factors : sequence of 5 or 7 floats
        One factor per group, in the order of :data:`GROUPS` (5: mass and actuator kept).

    """
    k = [float(f) for f in factors] + [1.0] * (len(GROUPS) - len(factors))
    if len(k) != len(GROUPS):
        raise ValueError(f'factors: expected {len(SPEC_GROUPS)} or {len(GROUPS)}, got {factors}')
    freqs = tuple(f * k[0] for f in nominal.resonance_freqs_hz)
    anti = tuple(f * k[0] for f in nominal.antiresonance_freqs_hz)
    return nominal.replace(
        resonance_freqs_hz=_scale_first(freqs, k[1]),
        antiresonance_freqs_hz=_scale_first(anti, k[1]),
        resonance_damping=tuple(d * k[2] for d in nominal.resonance_damping),
        antiresonance_damping=tuple(d * k[2] for d in nominal.antiresonance_damping),
        length=nominal.length * k[3],
        inertia_cog=nominal.inertia_cog * k[4],
        mass=nominal.mass * k[5],
        actuator_time_constant=nominal.actuator_time_constant * k[6],
    )


def unit_draws(n: int, dimension: int, seed: int = 0) -> np.ndarray:
    """``n`` seeded uniform points of the unit box ``[-1, 1]^dimension``."""
    if n < 1:
        raise ValueError(f'draws: need at least 1, got {n}')
    return np.random.default_rng(seed).uniform(-1.0, 1.0, (n, dimension))


def joint_variants(nominal: PlantParameters, n: int, variation: float = VARIATION,
                   seed: int = 0, groups=GROUPS) -> Dict[str, PlantParameters]:
    """Nominal + ``n`` joint draws (``joint1`` …) over the box, as a plant-set mapping."""
    if not 0.0 < variation < 1.0:
        raise ValueError(f'variation: must be in (0, 1), got {variation}')
    columns = [GROUPS.index(g) for g in groups]
    out = {NOMINAL: nominal}
    for i, x in enumerate(unit_draws(n, len(columns), seed)):
        k = np.ones(len(GROUPS))
        k[columns] = 1.0 + variation * x
        out[f'joint{i + 1}'] = scaled_plant(nominal, k)
    return out


def merit(measures) -> np.ndarray:
    """Robustness merit per plant: disk margin if stable, else ``1 − ρ`` (module docstring)."""
    rho = np.asarray(measures['spectral_radius'], dtype=float)
    alpha = np.asarray(measures['disk_margin'], dtype=float)
    return np.where(rho < 1.0, np.where(np.isfinite(alpha), alpha, 0.0), 1.0 - rho)


class Box:
    """
    The plant box around a nominal plant, and one scheme's linear loop on its plants.

    Parameters
    ----------
    scheme : Scheme
        Designed for ``nominal``; its linear form is closed around every plant of the box.
    nominal : PlantParameters
    variation : float
        Half-width V of the box at scale 1 (0.2: ±20 %).
    groups : sequence of str
        The groups that vary (default all of :data:`GROUPS`; the others stay nominal).

    """

    def __init__(self, scheme, nominal: Optional[PlantParameters] = None,
                 variation: float = VARIATION, groups=GROUPS):
        if not 0.0 < variation < 1.0:
            raise ValueError(f'variation: must be in (0, 1), got {variation}')
        groups = tuple(groups)
        unknown = sorted(set(groups) - set(GROUPS))
        if unknown or not groups or len(set(groups)) != len(groups):
            raise ValueError(f'groups: expected distinct names of {GROUPS}, got {groups}')
        self.controller = scheme.linear_form()
        self.nominal = nominal or scheme.plant
        self.variation = variation
        self.groups = groups
        self._columns = [GROUPS.index(g) for g in groups]
        self.settings = FastSettings()
        self.evaluations = 0

    @property
    def dimension(self) -> int:
        return len(self.groups)

    def factors(self, unit, scale: float = 1.0) -> np.ndarray:
        """Group factors ``1 + s·V·x`` of unit points ``x`` ``(n, dimension)`` → ``(n, 7)``."""
        unit = np.atleast_2d(np.asarray(unit, dtype=float))
        k = np.ones((len(unit), len(GROUPS)))
        k[:, self._columns] = 1.0 + scale * self.variation * unit
        return k

    factor_labels = GROUPS  # what the columns of :meth:`factors` are

    def plant(self, unit, scale: float = 1.0) -> PlantParameters:
        """Return the plant at one unit point of the box at ``scale``."""
        return scaled_plant(self.nominal, self.factors(unit, scale)[0])

    def plants(self, unit, scale: float = 1.0):
        """Return the plants at the unit points ``unit`` ``(n, groups)``."""
        return [scaled_plant(self.nominal, k) for k in self.factors(unit, scale)]

    def vertices(self) -> np.ndarray:
        """Return the unit points of the vertices the worst-case search starts from."""
        return corners(self.dimension)

    def check_scale(self, scale_max: float) -> None:
        """Raise ValueError if the box at ``scale_max`` leaves the physical range."""
        if scale_max * self.variation >= 1.0:
            raise ValueError(f'scale_max: factors 1 ± {scale_max * self.variation:g} leave '
                             'the physical range')

    def measures(self, unit, scale: float = 1.0, peaks=True) -> Dict[str, np.ndarray]:
        """:func:`box_measures` of the plants at the unit points ``unit`` ``(n, groups)``."""
        factors = self.factors(unit, scale)
        self.evaluations += len(factors)
        return factor_measures(self.controller, self.nominal, factors, self.settings, peaks)

    def merit(self, unit, scale: float = 1.0) -> np.ndarray:
        """Return the robustness merit of the plants at the unit points ``unit``."""
        return merit(self.measures(unit, scale, peaks=False))


def _percentiles(values, worst):
    """``{p50, p95, worst}`` of ``values``; p95 is taken towards the worse side."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if not v.size:
        return {'p50': None, 'p95': None, 'worst': None}
    high = worst == 'max'
    return {
        'p50': float(np.percentile(v, 50)),
        'p95': float(np.percentile(v, 95 if high else 5)),
        'worst': float(np.max(v) if high else np.min(v)),
    }


@dataclass
class MonteCarlo:
    """
    Joint Monte Carlo over the box (:func:`joint_monte_carlo`).

    Attributes
    ----------
    unit : ndarray (n, groups)
        The draws, as unit points of the box.
    measures : dict measure → ndarray (n,)
    scale, variation : float
    seed : int
    groups : tuple of str
        The groups the columns of ``unit`` vary.

    """

    unit: np.ndarray
    measures: Dict[str, np.ndarray]
    scale: float
    variation: float
    seed: int
    groups: tuple = GROUPS

    @property
    def n(self) -> int:
        return len(self.unit)

    @property
    def merit(self) -> np.ndarray:
        return merit(self.measures)

    @property
    def unstable(self) -> np.ndarray:
        return ~(self.measures['spectral_radius'] < 1.0)

    def summary(self) -> dict:
        """N, unstable count and fraction, disk margin and peaks at p50 / p95 / worst."""
        n_unstable = int(np.sum(self.unstable))
        alpha = self.measures['disk_margin']
        return {
            'draws': self.n,
            'groups': list(self.groups),
            'variation': self.variation and self.variation * self.scale,
            'seed': self.seed,
            'unstable': n_unstable,
            'unstable_fraction': n_unstable / self.n,
            'below_margin_goal': int(np.sum(~(np.nan_to_num(alpha, nan=-1.0) >= MARGIN_GOAL))),
            'disk_margin': _percentiles(alpha, 'min'),
            **{f'peak_{i + 1}_db': _percentiles(self.measures[k], 'max')
               for i, k in enumerate(PEAK_MEASURES)},
        }


def joint_monte_carlo(box: Box, n: int = 2000, seed: int = 0, scale: float = 1.0,
                      peaks: bool = True) -> MonteCarlo:
    """``n`` seeded uniform draws over the box at ``scale``, measured in one batch."""
    unit = unit_draws(n, box.dimension, seed)
    return MonteCarlo(unit, box.measures(unit, scale, peaks), scale, box.variation, seed,
                      box.groups)


def corners(groups: int) -> np.ndarray:
    """Return the ``2^groups`` vertices of the unit box, ``(2^groups, groups)``."""
    bits = (np.arange(2 ** groups)[:, None] >> np.arange(groups)) & 1
    return 2.0 * bits - 1.0


@dataclass
class WorstCase:
    """
    Worst plant a search found.

    Attributes
    ----------
    unit : ndarray (groups,)
        Its unit point in the box.
    factors : ndarray (7,)
        Its group factors.
    merit : float
        Disk margin if stable, else ``1 − ρ`` (≤ 0).
    measures : dict measure → float
    scale : float
    evaluations : int
        Plants evaluated by the search (draws, corners and the local optimiser).

    """

    unit: np.ndarray
    factors: np.ndarray
    merit: float
    measures: Dict[str, float]
    scale: float
    evaluations: int
    labels: tuple = GROUPS  # what the factors are

    @property
    def unstable(self) -> bool:
        return not self.measures['spectral_radius'] < 1.0

    def as_dict(self) -> dict:
        return {
            'scale': self.scale,
            'factors': dict(zip(self.labels, (float(k) for k in self.factors))),
            'merit': self.merit,
            'unstable': self.unstable,
            'spectral_radius': self.measures['spectral_radius'],
            'disk_margin': _finite_or_none(self.measures['disk_margin']),
            'peak_1_db': _finite_or_none(self.measures['resonance_peak_1_db']),
            'evaluations': self.evaluations,
        }


def _finite_or_none(v):
    return float(v) if v is not None and math.isfinite(v) else None


def worst_case_search(box: Box, scale: float = 1.0, samples: Optional[MonteCarlo] = None,
                      starts: int = 3, max_evaluations: int = 150, draws: int = 200,
                      seed: int = 0, stop_when_unstable: bool = False) -> WorstCase:
    """
    Minimise the robustness merit over the box at ``scale`` (see the module docstring).

    The candidates are ``samples`` (or ``draws`` new seeded draws) and the box's vertices; a
    bounded Powell search (``scipy.optimize.minimize``) starts from each of the ``starts``
    candidates of least merit.

    Parameters
    ----------
    box : Box
        The scheme's loop and the box.
    scale : float
        Box scale s (factors in ``[1 − s·V, 1 + s·V]``).
    samples : MonteCarlo, optional
        Draws already measured at ``scale``.
    starts : int
        Local searches, from the worst candidates.
    max_evaluations : int
        Plant evaluations per local search.
    draws, seed : int
        Draws made when ``samples`` is not given.
    stop_when_unstable : bool
        Return at the first unstable plant (all the margin bisection needs).

    """
    from scipy.optimize import minimize

    used = box.evaluations
    if samples is None:
        samples = joint_monte_carlo(box, draws, seed, scale, peaks=False)
    vertices = box.vertices()
    unit = np.vstack([samples.unit, vertices])
    measures = {k: np.concatenate([samples.measures[k], v])
                for k, v in box.measures(vertices, scale, peaks=False).items()}
    m = merit(measures)
    best = {'merit': math.inf}

    def keep(u, value, meas):
        if value < best['merit']:
            best.update(merit=float(value), unit=np.array(u, dtype=float), measures=meas)

    order = np.argsort(m)
    j = int(order[0])
    keep(unit[j], m[j], {k: float(v[j]) for k, v in measures.items()})

    class _Unstable(Exception):
        pass

    def objective(u):
        meas = box.measures(u[None, :], scale, peaks=False)
        value = float(merit(meas)[0])
        keep(u, value, {k: float(v[0]) for k, v in meas.items()})
        if stop_when_unstable and value <= 0.0:
            raise _Unstable
        return value

    if not (stop_when_unstable and best['merit'] <= 0.0):
        bounds = [(-1.0, 1.0)] * box.dimension
        for j in order[:starts]:
            try:
                minimize(objective, unit[j], method='Powell', bounds=bounds,
                         options={'maxfev': max_evaluations, 'xtol': 1e-3, 'ftol': 1e-4})
            except _Unstable:
                break
    full = box.measures(best['unit'][None, :], scale)  # the worst plant's peaks, too
    return WorstCase(best['unit'], box.factors(best['unit'], scale)[0], best['merit'],
                     {k: float(v[0]) for k, v in full.items()}, scale, box.evaluations - used,
                     tuple(box.factor_labels))


@dataclass
class Margin:
    """
    Parametric stability margin (:func:`parametric_margin`).

    Attributes
    ----------
    scale : float
        Largest box scale s found without an unstable plant (a lower bound of the true one).
    bounded : bool
        False if no unstable plant was found even at ``scale_max`` (the margin is ≥ that).
    unstable_at : float or None
        Smallest scale where the search found an unstable plant.
    worst : WorstCase or None
        The unstable plant found at ``unstable_at``.
    evaluations : int

    """

    scale: float
    bounded: bool
    unstable_at: Optional[float]
    worst: Optional[WorstCase]
    evaluations: int
    history: List[tuple] = field(default_factory=list)

    def as_dict(self) -> dict:
        return {
            'scale': self.scale,
            'variation': None,
            'bounded': self.bounded,
            'unstable_at': self.unstable_at,
            'unstable_plant': self.worst.as_dict() if self.worst is not None else None,
            'evaluations': self.evaluations,
        }


def parametric_margin(box: Box, tolerance: float = 0.02, scale_max: float = SCALE_MAX,
                      draws: int = 200, seed: int = 0, starts: int = 2,
                      max_evaluations: int = 120) -> Margin:
    """
    Largest box scale s inside which the search finds no unstable plant, by bisection.

    At each trial scale the search of :func:`worst_case_search` runs (``draws`` seeded draws —
    the same unit points at every scale — the vertices, and ``starts`` local searches) and
    stops at the first unstable plant.  The bracket ``[safe, unstable]`` starts at
    ``[0, scale_max]`` and is halved until it is narrower than ``tolerance``.
    """
    box.check_scale(scale_max)
    used = box.evaluations
    history = []

    def unstable_found(scale):
        wc = worst_case_search(box, scale, starts=starts, max_evaluations=max_evaluations,
                               draws=draws, seed=seed, stop_when_unstable=True)
        history.append((scale, wc.unstable))
        return wc

    top = unstable_found(scale_max)
    if not top.unstable:
        return Margin(scale_max, False, None, None, box.evaluations - used, history)
    safe, bad, worst = 0.0, scale_max, top
    if not box.merit(np.zeros((1, box.dimension)))[0] > 0.0:
        return Margin(0.0, True, 0.0, top, box.evaluations - used, history)
    while bad - safe > tolerance:
        mid = 0.5 * (safe + bad)
        wc = unstable_found(mid)
        if wc.unstable:
            bad, worst = mid, wc
        else:
            safe = mid
    return Margin(safe, True, bad, worst, box.evaluations - used, history)


def robustness_summary(scheme, nominal: Optional[PlantParameters] = None, draws: int = 2000,
                       seed: int = 0, variation: float = VARIATION, margin: bool = True,
                       margin_draws: int = 200, plant_box=None) -> dict:
    """
    Joint Monte Carlo, worst-case search and parametric margin of a designed scheme.

    The content of report §5's joint rows, of ``tune.json``'s ``joint_robustness`` and of
    ``flexbalance schemes --robustness``.  ``margin_draws``: the search's draws per box scale
    in the parametric margin; ``plant_box``: a per-field box
    (:class:`~flexbalance.tuning.plant_box.PlantBox`) instead of the ±``variation`` one.
    The result comes from the user's cache (:mod:`flexbalance.cache`) when the same loop,
    box and settings were computed by the same code before.
    """
    box = Box(scheme, nominal, variation) if plant_box is None else plant_box.loop(scheme)
    inputs = {
        'controller': list(box.controller),
        'nominal': box.nominal.to_dict(),
        'variation': variation,
        'plant_box': None if plant_box is None else {
            'nominal': plant_box.nominal.to_dict(), 'intervals': plant_box.as_dict(),
            'coordinates': [list(c) for c in plant_box.coordinates]},
        'draws': draws, 'seed': seed, 'margin': margin, 'margin_draws': margin_draws,
        'blas_threads': _blas_threads(),
    }
    return cached('joint_robustness', inputs,
                  lambda: _summary(box, draws, seed, margin, margin_draws))


def _blas_threads() -> list:
    """Return the BLAS libraries' thread counts (the sums' order, so the bits, may follow them)."""
    from threadpoolctl import threadpool_info

    return sorted([lib.get('internal_api', ''), lib.get('num_threads', 0)]
                  for lib in threadpool_info() if lib.get('user_api') == 'blas')


def _summary(box: Box, draws, seed, margin, margin_draws) -> dict:
    """:func:`robustness_summary` computed on ``box``."""
    mc = joint_monte_carlo(box, draws, seed)
    worst = worst_case_search(box, 1.0, samples=mc, seed=seed)
    summary = mc.summary()
    out = {
        'monte_carlo': summary,
        'worst_case': worst.as_dict(),
        'goals': {'disk_margin': MARGIN_GOAL, 'parametric_margin': SCALE_GOAL},
        'box_goals_met': bool(summary['unstable'] == 0 and summary['below_margin_goal'] == 0
                              and not worst.unstable),
    }
    if margin:
        pm = parametric_margin(box, seed=seed, draws=margin_draws)
        out['parametric_margin'] = {**pm.as_dict(), 'variation': box.variation}
        out['scale_goal_met'] = pm.scale >= SCALE_GOAL
    out['evaluations'] = box.evaluations
    return out


def preset_robustness(name: str, preset: Optional[str] = None,
                      plant: Optional[PlantParameters] = None, draws: int = 2000,
                      seed: int = 0) -> dict:
    """
    :func:`robustness_summary` of scheme ``name`` with ``preset``, designed for ``plant``.

    A module-level function of plain arguments, so that the report's worker processes can run
    it (the report takes it as a parameter: the report layer does not import the tuner's).
    """
    from ..model.parameters import nominal_parameters
    from ..schemes import make_scheme

    plant = plant or nominal_parameters()
    with one_blas_thread():
        return robustness_summary(make_scheme(name, plant, preset), plant, draws, seed)


__all__ = ['Box', 'GROUPS', 'MARGIN_GOAL', 'Margin', 'MonteCarlo', 'SCALE_GOAL', 'SPEC_GROUPS',
           'WorstCase', 'box_measures', 'corners', 'discrete_plants', 'factor_measures',
           'joint_monte_carlo', 'joint_variants', 'merit', 'parametric_margin',
           'preset_robustness', 'robustness_summary', 'scaled_plant', 'unit_draws',
           'worst_case_search']
