"""The SPEC §4 requirements table: senses at the boundaries, the normalised margin."""

import math

from flexbalance.analysis.requirements import (
    check_requirements,
    requirement_margin,
    REQUIREMENTS,
    requirements_met,
)
import pytest


def test_requirement_check_boundaries():
    ok = {
        'settling_time_s': 1.0,
        'overshoot_pct': 19.99,
        'impulse_min_deg': -0.29,
        'impulse_max_deg': 1.49,
        'bandwidth_hz': 1.35,
    }
    assert all(v['met'] for v in check_requirements(ok).values())  # T_5% ≤ 1 s is allowed
    assert requirements_met(ok)
    bad = dict(ok, overshoot_pct=20.0, settling_time_s=math.inf, bandwidth_hz=None)
    res = check_requirements(bad)
    assert not res['overshoot_pct']['met']  # Δh < 20 % is strict
    assert not res['settling_time_s']['met']  # never settles
    assert not res['bandwidth_hz']['met']  # not measured
    assert res['impulse_max_deg']['met']
    assert not requirements_met(bad)


@pytest.mark.parametrize('name', list(REQUIREMENTS))
def test_margin_ratio_is_below_one_exactly_inside_the_limit(name):
    req = REQUIREMENTS[name]
    # a value 10 % of the limit's magnitude inside it, and one as far beyond it
    inward = -0.1 * abs(req.limit) if req.upper_bound else 0.1 * abs(req.limit)
    inside, beyond = req.limit + inward, req.limit - inward
    assert req.met(inside) and req.ratio(inside) < 1.0
    assert not req.met(beyond) and req.ratio(beyond) > 1.0
    assert req.ratio(req.limit) == pytest.approx(1.0)
    assert req.ratio(math.nan) == math.inf and req.ratio(None) == math.inf


def test_margin_is_the_worst_normalised_measure():
    limit = {name: req.limit for name, req in REQUIREMENTS.items()}
    measures = {
        'settling_time_s': 0.5 * limit['settling_time_s'],
        'overshoot_pct': 0.5 * limit['overshoot_pct'],
        'impulse_min_deg': 0.5 * limit['impulse_min_deg'],  # half the allowed swing-back
        'impulse_max_deg': 0.8 * limit['impulse_max_deg'],  # the worst: 0.8
        'bandwidth_hz': 2.0 * limit['bandwidth_hz'],  # twice the required bandwidth: 0.5
    }
    assert requirement_margin(measures) == pytest.approx(0.8)
    # a swing-back of the wrong sign is far inside the φ_i,min limit
    assert REQUIREMENTS['impulse_min_deg'].ratio(-limit['impulse_min_deg']) < 0
    # no crossing (bandwidth NaN) or a fall (inf) is never a finite cost
    assert requirement_margin(dict(measures, bandwidth_hz=math.nan)) == math.inf
    assert requirement_margin(dict(measures, impulse_max_deg=math.inf)) == math.inf
