"""
Tuning for the plant box, not its corners: tune → search → add the worst plant → re-tune.

The ``robust`` plant set of ``flexbalance tune`` (its default) starts from SPEC §4's ten
one-at-a-time corners and :data:`JOINT_DRAWS` joint draws over the ±20 % box of the seven groups
(SPEC §6, :mod:`flexbalance.tuning.joint`). After each tuning round the winner's linear loop is
checked on the box: a joint Monte Carlo of :data:`CHECK_DRAWS` draws and the worst-case search
from its worst samples. If a plant found there violates a hard goal over the plants (``stable``,
``disk_margin``), that plant and the worst draw join the set. The search also runs on the box
scaled to the parametric-margin goal :data:`~flexbalance.tuning.joint.SCALE_GOAL`: a plant of
least merit found there that violates a hard goal ``over: margin_box`` (``stable``; not the disk
margin, which is asked on the ±20 % box only) joins the set as a plant of the scaled box. The
scheme is then tuned again from the last winner — at most :data:`ROUNDS` rounds
(:func:`flexbalance.tuning.tuner.robust_tune`). The result carries the final check, the plants
added and, in ``tune.json``, the joint robustness and the parametric margin of the tuned
parameters and of the preset (:func:`~flexbalance.tuning.joint.robustness_summary`).
"""

from __future__ import annotations

import math
from typing import Dict

import numpy as np

from .joint import (
    Box,
    joint_monte_carlo,
    joint_variants,
    PEAK_MEASURES,
    robustness_summary,
    SCALE_GOAL,
    worst_case_search,
)
from ..analysis.robustness import plant_variants, VARIATION

JOINT_DRAWS = 20  # joint draws in the first round's plant set
CHECK_DRAWS = 300  # joint draws of the check after each round
ROUNDS = 3  # tuning rounds at most
BOX_MEASURES = ('spectral_radius', 'disk_margin')  # the hard goals the box check can judge


def robust_plants(nominal, variation=VARIATION, seed=0, draws=JOINT_DRAWS, plant_box=None):
    """
    Nominal, the ten one-at-a-time corners and ``draws`` joint draws over the box.

    ``plant_box``: a per-field box (:class:`~flexbalance.tuning.plant_box.PlantBox`) instead of
    the ±``variation`` one: its own one-at-a-time corners and draws.
    """
    if plant_box is not None:
        return plant_box.plant_set(draws, seed)
    out = dict(plant_variants(nominal, variation))
    for name, plant in joint_variants(nominal, draws, variation, seed).items():
        out.setdefault(name, plant)
    return out


def box_violations(goals, measures, over=('variants', 'margin_box')) -> np.ndarray:
    """
    Per plant: True where a hard goal on a box measure is missed.

    ``over``: the goals judged (by their ``over``); the plants of the scaled box answer only to
    those ``over: margin_box``.
    """
    n = len(measures['spectral_radius'])
    bad = np.zeros(n, dtype=bool)
    for g in goals.hard:
        if g.over not in over or g.measure not in BOX_MEASURES:
            continue
        bad |= _missed(g, measures[g.measure])
    return bad


def _missed(goal, values) -> np.ndarray:
    """Per plant: True where ``goal`` is missed (a NaN or inf value misses it)."""
    values = np.asarray(values, dtype=float)
    return np.array([not (math.isfinite(v) and goal.met(float(v))) for v in values], dtype=bool)


def _violates(goals, worst, over=('variants', 'margin_box')) -> bool:
    measures = {k: np.array([v]) for k, v in worst.measures.items() if k in BOX_MEASURES}
    return bool(box_violations(goals, measures, over)[0])


def check_box(cls, params, nominal, goals, variation=VARIATION, seed=0, plant_box=None):
    """
    Check the tuned ``params`` on the box: ``(box plants, scaled-box plants, record)``.

    The box plants are the worst-case search's result and the draw of least merit, each only if
    it violates a hard goal; the scaled-box plant is the search's result on the box at
    :data:`~flexbalance.tuning.joint.SCALE_GOAL`, if it violates a hard goal
    ``over: margin_box`` (the search there runs only if the goals have one).  ``plant_box``: as
    :func:`robust_plants`.
    """
    scheme = cls(nominal, params)
    box = Box(scheme, nominal, variation) if plant_box is None else plant_box.loop(scheme)
    mc = joint_monte_carlo(box, CHECK_DRAWS, seed + 1)
    worst = worst_case_search(box, 1.0, samples=mc, seed=seed + 1)
    bad = box_violations(goals, mc.measures)
    wc_bad = _violates(goals, worst)
    found: Dict[str, object] = {}
    if wc_bad:
        found['worst_case'] = box.plant(worst.unit)
    if np.any(bad):
        j = int(np.argmin(np.where(bad, mc.merit, np.inf)))
        found['worst_draw'] = box.plant(mc.unit[j])
    for g in goals.hard:
        # a hard goal on a peak (e.g. relative to the hand preset): the draw of the worst peak
        if g.over == 'nominal' or g.measure not in PEAK_MEASURES:
            continue
        values = np.asarray(mc.measures[g.measure], dtype=float)
        missed = _missed(g, values)
        if np.any(missed & np.isfinite(values)):
            j = int(np.nanargmax(np.where(missed, values, -np.inf)))
            found[f'{g.name}_draw'] = box.plant(mc.unit[j])
        bad |= missed
    record = {
        'draws': mc.n,
        'draws_violating': int(np.sum(bad)),
        'worst_case': worst.as_dict(),
        'worst_case_violates': wc_bad,
    }
    scaled: Dict[str, object] = {}
    if any(g.over == 'margin_box' and g.measure in BOX_MEASURES for g in goals.hard):
        edge = worst_case_search(box, SCALE_GOAL, seed=seed + 1)
        edge_bad = _violates(goals, edge, over=('margin_box',))
        if edge_bad:
            scaled['margin_box'] = box.plant(edge.unit, SCALE_GOAL)
        record.update(margin_box_worst_case=edge.as_dict(), margin_box_violates=edge_bad)
    return found, scaled, record


def attach_joint_robustness(result, nominal, seed=0, variation=VARIATION, draws=2000,
                            plant_box=None):
    """
    Add the joint robustness and parametric margin of the tuned and preset parameters.

    ``draws``: joint draws of the Monte Carlo (the margin's search draws at most 200 per box);
    ``plant_box``: as :func:`robust_plants`.
    """
    from ..schemes.registry import scheme_class

    cls = scheme_class(result.scheme)

    def summary(params):
        return robustness_summary(cls(nominal, params), nominal, draws=draws, seed=seed,
                                  variation=variation, margin_draws=min(draws, 200),
                                  plant_box=plant_box)

    tuned = summary(result.params)
    try:
        base = summary(result.baseline_params)
    except ValueError:
        base = None  # a preset the scheme cannot design for this plant
    result.robust.update(
        joint_robustness=tuned,
        baseline_joint_robustness=base,
        parametric_margin=tuned['parametric_margin']['scale'],
        baseline_parametric_margin=None if base is None else base['parametric_margin']['scale'],
    )
    return result


__all__ = ['attach_joint_robustness', 'box_violations', 'check_box', 'robust_plants']
