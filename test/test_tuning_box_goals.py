"""
The goals the robust tuner asks of the box beyond ±20 %: the parametric margin and the joint peak.

* the box check searches the box scaled to the parametric-margin goal; for a gain set whose
  margin is below the goal the plant it adds is unstable by the project's closed loop (plain
  eigenvalues, plant by plant), lies inside the scaled box and outside the ±20 % one, and the
  goals judge it by ``stable`` only;
* a goal relative to the hand preset's one-at-a-time peak resolves to the worst first peak of
  report §5's variants computed by a second method (the batched box measures, another
  discretisation), and the check adds the draw of the worst joint peak where it is missed;
* ``extends`` makes a goals file the default's goals plus its own.
"""

import math
from types import SimpleNamespace

from flexbalance.analysis.closed_loop import closed_loop
from flexbalance.analysis.robustness import plant_variants
from flexbalance.model.parameters import nominal_parameters
from flexbalance.schemes import make_scheme, scheme_class
from flexbalance.tuning.goals import (
    default_goals_path,
    goal_from_dict,
    GoalError,
    goals_from_dict,
    load_goals,
)
from flexbalance.tuning.joint import box_measures, SCALE_GOAL
from flexbalance.tuning.robust import check_box
import flexbalance.tuning.tuner as tuner
from flexbalance.tuning.tuner import resolve_references
import numpy as np
import pytest

PLANT = nominal_parameters()
PEAK_GOALS = default_goals_path().parent / 'tune_goals_joint_peak.yaml'


def _spectral_radius(scheme, plant):
    return float(np.max(np.abs(np.linalg.eigvals(closed_loop(scheme, plant).A))))


def test_the_check_adds_an_unstable_plant_of_the_scaled_box_judged_by_stable_only():
    # pd_plus `nominal`: no unstable plant on the ±20 % box, but one inside ±25 %
    cls = scheme_class('pd_plus')
    params = cls.preset_parameters('nominal')
    scheme = cls(PLANT, params)
    goals = load_goals()
    found, scaled, record = check_box(cls, params, PLANT, goals)
    # on the ±20 % box it misses only the disk margin (its worst plant is stable)
    assert not record['worst_case']['unstable']
    assert all(_spectral_radius(scheme, p) < 1.0 for p in found.values())
    assert record['margin_box_violates'] and set(scaled) == {'margin_box'}
    plant = scaled['margin_box']
    assert _spectral_radius(scheme, plant) >= 1.0
    factors = np.array(list(record['margin_box_worst_case']['factors'].values()))
    assert np.all(np.abs(factors - 1.0) <= SCALE_GOAL * 0.2 + 1e-12)
    assert np.max(np.abs(factors - 1.0)) > 0.2
    # in a plant set, the scaled box's plant answers to `stable` only, not to the disk margin
    over = {g.name: g.over for g in goals.hard}
    assert over['stable'] == 'margin_box' and over['disk_margin'] == 'variants'
    measures = {'spectral_radius': np.array([0.99, 0.99, 1.01]),
                'disk_margin': np.array([0.5, 0.4, math.nan])}
    in_box = goals.with_box_plants(2)
    stable, margin = (g for g in goals.hard if g.name in ('stable', 'disk_margin'))
    assert in_box.value(stable, measures) == pytest.approx(1.01)
    assert in_box.value(margin, measures) == pytest.approx(0.4)


def test_a_peak_goal_relative_to_the_hand_preset_resolves_to_its_worst_one_at_a_time_peak():
    goals = load_goals(PEAK_GOALS)
    assert [g.name for g in load_goals().goals] == [g.name for g in goals.goals][:-1]
    (goal,) = [g for g in goals.hard if g.relative_to is not None]
    assert goal.needs_reference and goal.limit == 1.0
    with pytest.raises(GoalError, match='resolve it first'):
        goal.met(-80.0)
    cls = scheme_class('pd_notch')
    resolved = resolve_references(goals, cls, PLANT)
    (peak,) = [g for g in resolved.hard if g.relative_to is not None]
    hand = make_scheme('pd_notch', PLANT, cls.hand_default())
    variants = list(plant_variants(PLANT).values())
    second = box_measures(hand.linear_form(), variants)['resonance_peak_1_db']
    assert peak.reference == pytest.approx(float(np.nanmax(second)), abs=0.05)
    assert peak.limit == pytest.approx(peak.reference + 1.0)
    # the joint box is harsher than the corners: the check adds the draw of the worst peak
    found, _, record = check_box(cls, cls.preset_parameters(cls.hand_default()), PLANT,
                                 resolved)
    assert 'joint_peak_1_draw' in found and record['draws_violating'] > 0
    worst = box_measures(hand.linear_form(), [found['joint_peak_1_draw']])
    assert worst['resonance_peak_1_db'][0] > peak.limit


def test_relative_goals_and_extends_refuse_bad_input(tmp_path):
    with pytest.raises(GoalError, match='relative_to must be one of'):
        goal_from_dict({'measure': 'resonance_peak_1_db', 'sense': '<=', 'limit': 1.0,
                        'over': 'variants', 'relative_to': 'tuned'})
    with pytest.raises(GoalError, match='needs a hard goal'):
        goal_from_dict({'requirement': 'overshoot_pct', 'relative_to': 'hand_preset_corners'})
    with pytest.raises(GoalError, match='not finite'):
        goal_from_dict({'measure': 'resonance_peak_1_db', 'sense': '<=', 'limit': 1.0,
                        'relative_to': 'hand_preset_corners'}).resolved(math.nan)
    with pytest.raises(GoalError, match='unknown section'):
        goals_from_dict({'extends': 'tune_goals.yaml', 'goals': []})
    nested = tmp_path / 'a.yaml'
    nested.write_text('extends: b.yaml\ngoals: []\n')
    (tmp_path / 'b.yaml').write_text('extends: a.yaml\ngoals: []\n')
    with pytest.raises(GoalError, match='extends none'):
        load_goals(nested)
    (tmp_path / 'c.yaml').write_text('extends: missing.yaml\ngoals: []\n')
    with pytest.raises(GoalError, match='missing.yaml'):
        load_goals(tmp_path / 'c.yaml')


def test_the_margin_is_asked_only_where_the_other_goals_allow_it(monkeypatch):
    """Policy: a result that misses a hard goal with the scaled plants is tuned again without."""
    calls = []

    def fake_tune(name, goals, plants, starts=(), **kwargs):
        scaled = any(label.startswith('margin_box') for label in plants.names)
        calls.append(scaled)
        params = scheme_class(name).preset_parameters('nominal')
        return SimpleNamespace(params=params, feasible=not scaled,
                               violated=['stable'] if scaled else [], robust={})

    def fake_check(cls, params, nominal, goals, variation, seed, plant_box=None):
        record = {'draws_violating': 0, 'worst_case_violates': False,
                  'margin_box_violates': True}
        return {}, {'margin_box': nominal}, record  # the scaled box always has one

    monkeypatch.setattr(tuner, 'tune', fake_tune)
    monkeypatch.setattr(tuner, 'check_box', fake_check)
    monkeypatch.setattr(tuner, 'attach_joint_robustness', lambda result, *a, **k: result)
    result = tuner.robust_tune('pd_plus', load_goals(), PLANT, rounds=2, joint_draws=2,
                               progress=False)
    # with the scaled plants: rounds 1 (none yet) and 2 (one added); then once without them
    # (nothing else found on the box: one round)
    assert calls == [False, True, False]
    assert result.feasible
    attempt = result.robust['margin_box_attempt']
    assert attempt['violated_goals'] == ['stable'] and len(attempt['robust_rounds']) == 2
    assert not result.robust['margin_box_goals_met']  # judged all the same, and said
