"""Bumpless switching between every pair of schemes mid-run (issue: schemes)."""

import itertools

from flexbalance.model import nominal_parameters
from flexbalance.schemes import make_scheme, scheme_names
from flexbalance.simulation import simulate, step_scenario
import numpy as np
import pytest

P = nominal_parameters()
SWITCH_TIME = 1.3  # s: 0.3 s after the 1° step, while the response is still moving
WINDOW = 300  # samples either side used for each scheme's own step-to-step variation


@pytest.mark.parametrize('first, second', list(itertools.permutations(scheme_names(), 2)))
def test_switch_causes_no_jump_beyond_own_variation(first, second):
    sc = step_scenario(observe=1.0)
    a = make_scheme(first, P)
    b = make_scheme(second, P)
    res = simulate(P, a, sc, seed=4, switches=[(SWITCH_TIME, b)])
    k = int(round(SWITCH_TIME / P.sample_period))
    u = res.u
    jump = abs(u[k] - u[k - 1])
    before = np.abs(np.diff(u[k - WINDOW: k])).max()
    after = np.abs(np.diff(u[k + 1: k + 1 + WINDOW])).max()
    assert jump <= max(before, after), (jump, before, after)
    assert np.all(np.isfinite(u)) and np.abs(u).max() <= P.torque_max
