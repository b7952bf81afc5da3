"""
``tune``: robust fixed-structure tuning of one scheme against a goal set on a plant set.

1. The search space is the scheme's tunable fields (:class:`ParameterSpace`), around its
   default preset; the preset is a start point of the search.
2. Global-then-local search (:func:`~flexbalance.tuning.search.search`) on the fast linear
   measures of every plant (:class:`LinearEvaluator`), scored by :meth:`GoalSet.score`.
3. The winner and the preset are verified on the nonlinear simulator (:func:`verify`).  If
   the winner misses a hard goal there that it met in the linear search, that goal's limit is
   tightened by the difference (nonlinear − linear) and the local search is run again from
   the winner; at most :data:`CORRECTIONS` times.
4. The result reports the verified figures, which goals are met, and — if no candidate met
   every hard goal — that the goal set is infeasible and which goals are violated.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
import sys
import time
from typing import Dict, List, Optional

import numpy as np

from .evaluator import LinearEvaluator
from .goals import Goal, GoalError, GoalSet, INFEASIBLE_OFFSET
from .linear_evaluation import FastSettings, MEASURES, PlantSet
from .parameters import ParameterSpace
from .robust import attach_joint_robustness, check_box, JOINT_DRAWS, robust_plants, ROUNDS
from .search import local_polish, search, SearchHistory, SearchSettings
from .verify import Verification, verify
from ..analysis.robustness import plant_variants, VARIATION
from ..model.linear import one_blas_thread
from ..schemes.base import SchemeParameterError
from ..schemes.registry import scheme_class

CORRECTIONS = 2
FAST_BUDGET = {'global_evaluations': 700, 'local_evaluations': 250, 'population': 8}
DESIGN_FAILURE = 2 * INFEASIBLE_OFFSET  # score of a parameter set the scheme cannot design


@dataclass
class TuneResult:
    """
    Outcome of :func:`tune` (see :meth:`as_dict` for the JSON layout).

    ``goals`` / ``baseline_goals``: one entry per goal on the verified run of the tuned
    parameters / of the default preset.
    """

    scheme: str
    preset: Optional[str]
    params: object
    baseline_params: object
    space: ParameterSpace
    goals: List[dict]
    baseline_goals: List[dict]
    feasible: bool
    violated: List[str]
    verification: Verification
    baseline_verification: Verification
    linear: Dict[str, np.ndarray]
    history: SearchHistory
    evaluations: int
    wall_time_s: float
    plant_names: List[str]
    fast: bool
    seed: int
    corrections: Dict[str, float] = field(default_factory=dict)
    goal_source: str = ''
    plant: dict = field(default_factory=dict)
    robust: dict = field(default_factory=dict)

    @staticmethod
    def robust_peaks(verification: Verification) -> List[float]:
        """
        Return the worst ``|G_d|`` peak per resonance over the stable plants.

        As the report's robustness summary; the unstable ones are listed apart
        (:meth:`unstable`).
        """
        out = []
        for i in range(3):
            values = np.asarray(verification.measures[f'resonance_peak_{i + 1}_db'])
            finite = values[np.isfinite(values)]
            out.append(float(np.max(finite)) if finite.size else math.nan)
        return out

    def unstable(self, verification: Verification) -> List[str]:
        """List the plants with an unstable loop, by linear eigenvalues or in the nonlinear run."""
        rho = np.asarray(verification.measures['spectral_radius'])
        return [n for n, r in zip(self.plant_names, rho) if not r < 1.0]

    def as_dict(self) -> dict:
        """Return the content of ``tune.json`` (docs/TUNING.md)."""
        ver, base = self.verification, self.baseline_verification
        return {
            'scheme': self.scheme,
            'params': self.params.to_dict(),
            'goals': self.goals,
            'robust_peaks_db_max': self.robust_peaks(ver),
            'baseline_robust_peaks_db_max': self.robust_peaks(base),
            'evaluations': self.evaluations,
            'wall_time_s': self.wall_time_s,
            'feasible': self.feasible,
            'violated_goals': self.violated,
            'baseline_preset': self.preset,
            'baseline_params': self.baseline_params.to_dict(),
            'baseline_goals': self.baseline_goals,
            'tuned_parameters': self.space.describe(),
            'plants': self.plant_names,
            'plant': self.plant,
            'robust_peaks_db': _per_plant(ver, self.plant_names),
            'baseline_robust_peaks_db': _per_plant(base, self.plant_names),
            'unstable_plants': self.unstable(ver),
            'baseline_unstable_plants': self.unstable(base),
            'nonlinear_stable': dict(zip(self.plant_names, ver.nonlinear_stable)),
            'baseline_nonlinear_stable': dict(zip(self.plant_names, base.nonlinear_stable)),
            'verification': 'fast' if self.fast else 'full',
            'sources': ver.sources,
            'seed': self.seed,
            'goals_file': self.goal_source,
            'corrections': self.corrections,
            'history': self.history.as_dict(),
            **self.robust,
        }


def _per_plant(ver, names):
    return {
        n: [float(ver.measures[f'resonance_peak_{i + 1}_db'][v]) for i in range(3)]
        for v, n in enumerate(names)
    }


def goal_report(goals: GoalSet, ver: Verification, linear=None) -> List[dict]:
    """``[{name, value, limit, met, hard, ...}]`` of every goal on a verified run."""
    out = []
    for g in goals.goals:
        value = goals.value(g, ver.measures)
        entry = {
            'name': g.name,
            'value': value if math.isfinite(value) else None,
            'limit': g.limit,
            'met': g.met(value),
            'hard': g.hard,
            'measure': g.measure,
            'sense': g.sense,
            'objective': g.objective,
            'over': g.over,
            'unit': MEASURES[g.measure][0],
            'source': ver.sources.get(g.measure, 'linear'),
        }
        if g.relative_to is not None:
            entry.update(relative_to=g.relative_to, reference=g.reference)
        if linear is not None:
            lv = goals.value(g, linear)
            entry['linear_value'] = lv if math.isfinite(lv) else None
        out.append(entry)
    return out


class _Objective:
    """``u → (score, feasible)`` for the search, on the fast linear measures."""

    def __init__(self, space, evaluator, goals, offsets):
        self.space, self.evaluator, self.goals, self.offsets = space, evaluator, goals, offsets

    def measures(self, u):
        try:
            return self.evaluator.measures(self.space.parameters(u))
        except (SchemeParameterError, np.linalg.LinAlgError, ValueError):
            return None

    def __call__(self, u):
        m = self.measures(u)
        if m is None:
            return DESIGN_FAILURE, False
        s = self.goals.score(m, self.offsets)
        return s.value, s.feasible


def _progress_bar(total, label, enabled):
    from tqdm import tqdm

    bar = tqdm(total=total, desc=label, unit='eval', disable=not enabled, file=sys.stderr,
               mininterval=0.5, dynamic_ncols=True, leave=True)

    def update(n, best, feasible):
        bar.update(n)
        if bar.n % 50 == 0:
            text = f'{best:.2f}' if best < INFEASIBLE_OFFSET else f'infeasible {best - 1e6:.3g}'
            bar.set_postfix_str(f'best {text}', refresh=False)

    return bar, update


def tune(
    name: str,
    goals: GoalSet,
    plants: PlantSet,
    *,
    fast: bool = False,
    seed: int = 0,
    settings: Optional[SearchSettings] = None,
    progress: bool = True,
    starts=(),
) -> TuneResult:
    """
    Tune scheme ``name`` (see the module docstring).

    Parameters
    ----------
    name : str
        Registered scheme name.
    goals : GoalSet
        Hard and soft goals, and optional parameter boxes and search settings.
    plants : PlantSet
        Nominal plant first; the scheme is designed for it, the goals are evaluated on all.
    fast : bool
        Smaller search budget (:data:`FAST_BUDGET`) and verification without the sweeps.
    seed : int
        Seed of the search and of the verification runs' IMU noise.
    settings : SearchSettings, optional
        Default: the goals file's ``search`` section, then :data:`FAST_BUDGET` if ``fast``.
    progress : bool
        Show a progress bar (tqdm, on stderr).
    starts : sequence of SchemeParameters
        Further start points of the search (besides the default preset).

    """
    # the matrices are ≤ 40×40: BLAS threads only add overhead (and contend on a busy machine)
    with one_blas_thread():
        return _tune(name, goals, plants, fast, seed, settings, progress, starts)


def _tune(name, goals, plants, fast, seed, settings, progress, starts=()):
    t0 = time.perf_counter()
    cls = scheme_class(name)
    baseline = cls.preset_parameters(cls.hand_default())
    goals = resolve_references(goals, cls, plants.nominal)
    space = ParameterSpace(baseline, goals.parameters.get(name))
    if settings is None:
        settings = SearchSettings.from_dict({**(FAST_BUDGET if fast else {}), **goals.search})
    settings = settings.replace(seed=seed)
    evaluator = LinearEvaluator(cls, plants, FastSettings(
        time_on_variants=goals.needs_time_on_variants,
        impulse_torque_nm=goals.scenarios.get('impulse_torque_nm')))
    offsets: Dict[str, float] = {}
    objective = _Objective(space, evaluator, goals, offsets)
    total = 1 + settings.global_evaluations + settings.local_evaluations
    bar, update = _progress_bar(total, f'tune {name}', progress)
    try:
        points = [space.unit_point(baseline)] + [space.unit_point(p) for p in starts]
        found = search(objective, space.dimension, points, settings, update)
        u = found.u
        params = space.parameters(u)
        linear = evaluator.measures(params)
        ver = _verify(cls, params, plants, linear, goals, fast, seed)
        evaluations = found.evaluations
        for _ in range(CORRECTIONS):
            missed = _missed_in_verification(goals, linear, ver, offsets)
            if not missed or not goals.score(linear, offsets).feasible:
                break
            for g, gap in missed:
                offsets[g.name] = offsets.get(g.name, 0.0) + gap
            bar.total += settings.local_evaluations + 1
            again = local_polish(objective, u, settings, found.history, update)
            evaluations += again.evaluations
            if again.u is None or again.score >= INFEASIBLE_OFFSET:
                break
            u = again.u
            params = space.parameters(u)
            linear = evaluator.measures(params)
            ver = _verify(cls, params, plants, linear, goals, fast, seed)
    finally:
        bar.close()
    base_linear, base_ver = _verify_baseline(cls, baseline, evaluator, plants, goals, fast, seed)
    report = goal_report(goals, ver, linear)
    violated = [e['name'] for e in report if e['hard'] and not e['met']]
    return TuneResult(
        name, cls.hand_default(), params, baseline, space, report,
        goal_report(goals, base_ver, base_linear), not violated, violated, ver, base_ver,
        linear, found.history, evaluations, time.perf_counter() - t0, list(plants.names),
        fast, seed, dict(offsets), goals.source, plants.nominal.to_dict(),
    )


def robust_tune(name, goals, nominal, *, fast=False, seed=0, settings=None, progress=True,
                variation=VARIATION, rounds=ROUNDS, joint_draws=JOINT_DRAWS,
                joint_draws_report=2000, plant_box=None, starts=()):
    """
    Tune ``name`` for the box (:mod:`.robust`); return the last round's result.

    Parameters are those of :func:`tune`, plus ``variation`` (the
    box half-width), ``rounds`` (at most), ``joint_draws`` (the first set's joint draws),
    ``joint_draws_report`` (those of the robustness in ``tune.json``) and ``plant_box`` (a
    per-field box, :class:`~flexbalance.tuning.plant_box.PlantBox`, instead of ±``variation``).

    The parametric margin is asked where the other goals allow it: if the result with the
    scaled box's plants misses a hard goal, the scheme is tuned again without them, that result
    is returned, and the first attempt is kept in ``robust['margin_box_attempt']`` (what it
    missed: the evidence of what binds the margin).
    """
    cls = scheme_class(name)
    goals = resolve_references(goals, cls, nominal, variation)
    kwargs = {'fast': fast, 'seed': seed, 'settings': settings, 'progress': progress,
              'plant_box': plant_box, 'starts': tuple(starts)}
    result, history = _box_rounds(cls, goals, nominal, variation, rounds, joint_draws, kwargs,
                                  scaled_plants=True)
    attempt = None
    if not result.feasible and any(r['scaled_added'] for r in history):
        attempt = {'violated_goals': list(result.violated), 'robust_rounds': history,
                   'params': result.params.to_dict()}
        result, history = _box_rounds(cls, goals, nominal, variation, rounds, joint_draws,
                                      kwargs, scaled_plants=False)
    last = history[-1]
    result.robust = {
        'robust_rounds': history,
        'box_goals_met': not last['draws_violating'] and not last['worst_case_violates'],
        'margin_box_goals_met': not last.get('margin_box_violates', False),
        'margin_box_attempt': attempt,
    }
    attach_joint_robustness(result, nominal, seed, variation, joint_draws_report, plant_box)
    return result


def _box_rounds(cls, goals, nominal, variation, rounds, joint_draws, kwargs, scaled_plants):
    """Tune → check the box → add the plants found → re-tune; ``(result, round records)``."""
    kwargs = dict(kwargs)
    seed, plant_box, starts = kwargs['seed'], kwargs.pop('plant_box'), kwargs.pop('starts')
    plants = robust_plants(nominal, variation, seed, joint_draws, plant_box)
    scaled = {}  # plants of the box at the margin goal's scale, after the box's plants
    history, result = [], None
    for r in range(rounds):
        result = tune(cls.name, goals.with_box_plants(len(plants)),
                      PlantSet.from_mapping({**plants, **scaled}), starts=starts, **kwargs)
        found, found_scaled, record = check_box(cls, result.params, nominal, goals, variation,
                                                seed, plant_box)
        if not scaled_plants:
            found_scaled = {}  # the margin only judged (recorded), not asked
        record.update(round=r + 1, plants=len(plants) + len(scaled), added=[],
                      scaled_added=bool(found_scaled))
        history.append(record)
        if not found and not found_scaled:
            break
        for into, new in ((plants, found), (scaled, found_scaled)):
            for label, plant in new.items():
                key = f'{label}{r + 1}'
                into[key] = plant
                record['added'].append(key)
        starts = (result.params,)
    return result, history


def resolve_references(goals: GoalSet, cls, nominal, variation=VARIATION) -> GoalSet:
    """
    Resolve the goals whose limit is relative to a reference (:attr:`Goal.relative_to`).

    ``hand_preset_corners``: the worst value of the goal's measure of the scheme's hand preset
    over the nominal plant and report §5's ten one-at-a-time variants (the stable ones), from
    the linear loops.
    """
    if not any(g.needs_reference for g in goals.goals):
        return goals
    hand = cls.preset_parameters(cls.hand_default())
    corners = PlantSet.from_mapping(plant_variants(nominal, variation))
    try:
        measures = LinearEvaluator(cls, corners).measures(hand)
    except (SchemeParameterError, np.linalg.LinAlgError) as exc:
        raise GoalError(f'{cls.name}: the hand preset {cls.hand_default()!r} cannot be designed '
                        f'for this plant, so a goal relative to it has no reference ({exc})'
                        ) from None
    out = []
    for g in goals.goals:
        if g.needs_reference:
            values = np.asarray(measures[g.measure], dtype=float)
            finite = values[np.isfinite(values)]
            worst = (np.max if g.upper_bound else np.min)(finite) if finite.size else math.nan
            g = g.resolved(float(worst))
        out.append(g)
    return goals.with_goals(out)


def _verify(cls, params, plants, linear, goals, fast, seed):
    """:func:`verify` with the goals' needs: the step on the variants, the impulse's size."""
    return verify(cls, params, plants, linear, fast=fast, seed=seed,
                  time_on_variants=goals.needs_time_on_variants,
                  impulse_torque_nm=goals.scenarios.get('impulse_torque_nm'))


def _verify_baseline(cls, baseline, evaluator, plants, goals, fast, seed):
    """Measure the preset, linear and verified; all NaN if it cannot be designed here."""
    try:
        linear = evaluator.measures(baseline)
    except (SchemeParameterError, np.linalg.LinAlgError) as exc:
        # e.g. a preset designed for another robot: report it as failing, not as a crash
        nan = {k: np.full(len(plants), math.nan) for k in MEASURES}
        sources = dict.fromkeys(MEASURES, f'preset not designable: {exc}')
        return nan, Verification(nan, sources, [False] * len(plants), fast, 0.0)
    ver = _verify(cls, baseline, plants, linear, goals, fast, seed)
    return linear, ver


def _missed_in_verification(goals: GoalSet, linear, ver, offsets):
    """Hard goals met linearly but missed verified, with the gap (nonlinear − linear)."""
    out = []
    for g in goals.hard:
        v_lin, v_ver = goals.value(g, linear), goals.value(g, ver.measures)
        if g.met(v_ver) or not math.isfinite(v_lin):
            continue
        if not math.isfinite(v_ver):
            continue  # a fall or no settling: no finite gap to learn from
        gap = (v_ver - v_lin) if g.upper_bound else (v_lin - v_ver)
        out.append((g, max(gap, 0.0) + 0.1 * g.margin * g.norm + 1e-3 * g.norm))
    return out


def tune_to_directory(name, out_dir, *, goals_path=None, variants=None, plant=None,
                      fast=False, seed=0, evaluations=None, progress=True, stream=None,
                      joint_draws=2000, plant_config=None):
    """
    Tune ``name`` and write ``<out>/<name>.yaml``, ``tune.json``, ``tune.md`` and the plot.

    Parameters
    ----------
    name : str
        Registered scheme name.
    out_dir : path
        Output directory (created if missing).
    goals_path : path, optional
        Goals file (default ``config/tune_goals.yaml``).
    variants : str, optional
        Plant set: ``robust`` (default; the box of SPEC §6, :func:`robust_tune`)
        or one of :func:`~flexbalance.tuning.variants.variant_set`.
    plant : PlantParameters, optional
        Nominal plant (default: nominal LOLA).
    fast, seed, progress
        As :func:`tune`.
    evaluations : int, optional
        Global search budget (the local one scales with it).
    stream : file, optional
        Where the summary is printed (default stdout).
    joint_draws : int
        Joint draws of the robustness written to ``tune.json`` (tuned and preset).
    plant_config : path, optional
        The file ``plant`` came from: the parameter file names it (``plant_config``).

    Returns
    -------
    (TuneResult, dict of written paths)

    """
    from .goals import load_goals
    from .output import write_outputs
    from .variants import ROBUST_VARIANTS, variant_set
    from ..model.parameters import nominal_parameters

    stream = stream or sys.stdout
    goals = load_goals(goals_path)
    plant = plant or nominal_parameters()
    settings = None
    if evaluations is not None:
        if evaluations < 10:
            raise ValueError(f'evaluations: need at least 10, got {evaluations}')
        base = SearchSettings.from_dict({**(FAST_BUDGET if fast else {}), **goals.search})
        ratio = base.local_evaluations / max(base.global_evaluations, 1)
        settings = base.replace(global_evaluations=int(evaluations),
                                local_evaluations=max(10, int(ratio * evaluations)))
    # one BLAS thread for the box checks and the joint robustness too, as in tune()
    with one_blas_thread():
        if variants in (None, '', ROBUST_VARIANTS):
            result = robust_tune(name, goals, plant, fast=fast, seed=seed, settings=settings,
                                 progress=progress, joint_draws_report=joint_draws)
        else:
            plants = PlantSet.from_mapping(variant_set(variants, plant, seed))
            result = tune(name, goals, plants, fast=fast, seed=seed, settings=settings,
                          progress=progress)
            attach_joint_robustness(result, plant, seed, draws=joint_draws)
    paths = write_outputs(result, out_dir, plant_config)
    summary(result, stream)
    for p in paths.values():
        print(f'wrote {p}', file=stream)
    return result, paths


def summary(result: TuneResult, stream):
    """Print the verified goals, before and after, to ``stream``."""
    data = result.as_dict()
    state = 'all hard goals met' if result.feasible else (
        'INFEASIBLE, violated: ' + ', '.join(result.violated))
    print(f'{result.scheme}: {state} ({result.evaluations} evaluations, '
          f'{result.wall_time_s:.1f} s)', file=stream)

    def fmt(v):
        return '—' if v is None else f'{v:.4g}'

    for g, b in zip(result.goals, result.baseline_goals):
        mark = ('ok' if g['met'] else 'MISSED') if g['hard'] else 'soft'
        print(f"  {g['name']:24s} preset {fmt(b['value']):>10s}  tuned {fmt(g['value']):>10s}"
              f'  {mark}', file=stream)
    before = [round(v, 2) for v in data['baseline_robust_peaks_db_max']]
    after = [round(v, 2) for v in data['robust_peaks_db_max']]
    print(f'  robust peaks [dB]: preset {before} → tuned {after}', file=stream)


__all__ = ['Goal', 'TuneResult', 'goal_report', 'resolve_references', 'robust_tune', 'summary',
           'tune', 'tune_to_directory']
