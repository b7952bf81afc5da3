"""
The shipped `robust` presets (flexbalance/schemes/presets/, `make presets`) and the defaults.

* the files are what the schemes load, and the tuner's record next to each is its run;
* every default meets the robustness goals of docs/TUNING.md on a fixed joint draw over the
  ±20 % box of seven groups (300 draws here; 2000, the worst-case search and the parametric
  margin in the slow test) — except the defaults listed in ``MISSES_BOX`` / ``MISSES_SCALE``,
  where what binds is named (docs/TUNING.md).
"""

import json

from flexbalance.model.parameters import nominal_parameters
from flexbalance.schemes import scheme_class, scheme_names
from flexbalance.schemes.shipped import PRESETS_DIR, ROBUST, shipped_preset_path
from flexbalance.tuning.goals import load_goals
from flexbalance.tuning.joint import (
    Box,
    joint_monte_carlo,
    MARGIN_GOAL,
    parametric_margin,
    SCALE_GOAL,
    worst_case_search,
)
from flexbalance.tuning.output import ros_value
import numpy as np
import pytest
import yaml

PLANT = nominal_parameters()
SHIPPED = sorted(p.parent.name for p in PRESETS_DIR.glob('*/*.yaml'))
# schemes whose robust preset `make presets` has not generated yet (docs/TUNING.md)
NOT_SHIPPED = set()
# default → the box goal it misses, and why (docs/TUNING.md, "Which preset is the default")
MISSES_BOX = {}
MISSES_WORST = MISSES_BOX  # on the 2000 draws and the worst case
MISSES_SCALE = {
    'pd_plus': 'nominal keeps s = 1.07: on the (k_p, k_d) grid α ≥ 0.3 needs k_d ≥ 240, where '
               's ≤ 1.09',
    'kalman_lqr': 'φ_i,max binds: asked for stability at s = 1.25, the tuner is infeasible; '
                  'without the φ_i,max goal it reaches s = 1.27 at φ_i,max = 1.73°',
    'pd_adaptive_notch': "initial design of 'tuned': s = 1.09; the tuner's (s = 1.35) misses ω_c "
                         'once the modes are tracked',
    'pd_adaptive_notch_daf': "initial design of 'tuned': s = 1.04; the tuner's (s = 1.21) misses "
                             'φ_i,max',
}


def _default_scheme(name):
    cls = scheme_class(name)
    return cls(PLANT, cls.preset_parameters(cls.default_preset))


def test_every_scheme_ships_a_robust_preset_or_is_listed_as_not_yet():
    assert set(SHIPPED) | NOT_SHIPPED == set(scheme_names())
    assert not set(SHIPPED) & NOT_SHIPPED
    for name in scheme_names():
        cls = scheme_class(name)
        assert (ROBUST in cls.presets) == (name in SHIPPED)
        if cls.default_preset == ROBUST:
            assert cls.hand_preset in cls.presets and cls.hand_preset != ROBUST


@pytest.mark.parametrize('name', SHIPPED)
def test_the_shipped_file_is_what_the_scheme_loads(name):
    data = yaml.safe_load(shipped_preset_path(name).read_text())
    section = data['controller']['ros__parameters'][name]
    cls = scheme_class(name)
    loaded = {k: ros_value(v) for k, v in cls.preset_parameters(ROBUST).to_dict().items()}
    assert loaded == section
    record = json.loads((shipped_preset_path(name).parent / 'tune.json').read_text())
    assert record['scheme'] == name
    assert {k: ros_value(v) for k, v in record['params'].items()} == section
    assert record['baseline_preset'] == cls.hand_default()
    assert record['parametric_margin'] == record['joint_robustness']['parametric_margin'][
        'scale']


def test_the_margin_goal_is_the_tuners_disk_margin_goal():
    (goal,) = [g for g in load_goals().hard if g.measure == 'disk_margin']
    assert goal.limit == MARGIN_GOAL and goal.over == 'variants'


def _cases(misses):
    """Every scheme; those in ``misses`` are expected to fail (strict: a pass is news)."""
    return [pytest.param(n, marks=pytest.mark.xfail(reason=misses[n], strict=True))
            if n in misses else n for n in scheme_names()]


@pytest.mark.parametrize('name', _cases(MISSES_BOX))
def test_default_is_stable_with_margin_on_a_fixed_joint_draw(name):
    mc = joint_monte_carlo(Box(_default_scheme(name), PLANT), 300, seed=11, peaks=False)
    assert not np.any(mc.unstable)
    assert np.min(mc.measures['disk_margin']) >= MARGIN_GOAL


@pytest.mark.slow
@pytest.mark.parametrize('name', _cases(MISSES_WORST))
def test_default_meets_the_box_goals_on_2000_draws_and_the_worst_case(name):
    box = Box(_default_scheme(name), PLANT)
    mc = joint_monte_carlo(box, 2000, seed=0)
    assert not np.any(mc.unstable)
    assert np.min(mc.measures['disk_margin']) >= MARGIN_GOAL
    assert not worst_case_search(box, samples=mc).unstable


@pytest.mark.slow
@pytest.mark.parametrize('name', _cases({**MISSES_WORST, **MISSES_SCALE}))
def test_default_reaches_the_parametric_margin_goal(name):
    assert parametric_margin(Box(_default_scheme(name), PLANT)).scale >= SCALE_GOAL


@pytest.mark.parametrize('name', sorted(n for n in MISSES_SCALE
                                        if scheme_class(n).default_preset == ROBUST))
def test_a_robust_default_short_of_the_margin_goal_carries_the_tuners_evidence(name):
    record = json.loads((shipped_preset_path(name).parent / 'tune.json').read_text())
    assert record['parametric_margin'] < SCALE_GOAL
    # the tuner asked for the margin, missed a hard goal there, and kept the ±20 % result
    assert record['margin_box_attempt']['violated_goals']
    assert record['feasible'] and not record['violated_goals']
