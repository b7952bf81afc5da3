"""
The tuner's search and goals on problems whose answer is known in closed form.

Plant: a rigid body ``J φ̈ = u`` (ZOH at 1 ms) with PD on the measurement,
``u = k_p (r − φ) − k_d φ̇``.  The reference response is the standard second-order one,
``ω_n = sqrt(k_p / J)``, ``ζ = k_d / (2 sqrt(k_p J))``, overshoot ``exp(−πζ/sqrt(1 − ζ²))``.

* Maximise the bandwidth subject to overshoot ≤ 5 % with ``k_p ≤ K``: the bandwidth grows
  with ``ω_n`` and falls with ``ζ``, so the optimum is ``k_p = K`` and the smallest damping the
  constraint allows, ``ζ* = −ln 0.05 / sqrt(π² + ln² 0.05)``, i.e. ``k_d = 2 ζ* sqrt(K J)``.
* Settling within 0.1 s is infeasible with ``k_p ≤ K``: from rest, ``φ̈ ≤ ω_n² (1 − φ)`` while
  φ rises, so φ cannot reach 95 % before the undamped response does, at
  ``acos(0.05) / ω_n = 0.152 s``.  The search must say so and name that goal only.
"""

import math

from flexbalance.analysis.time_domain import step_metrics
from flexbalance.model.linear import zoh
from flexbalance.tuning.goals import goals_from_dict, INFEASIBLE_OFFSET
from flexbalance.tuning.linear_evaluation import bandwidth, Modal, step_responses
from flexbalance.tuning.parameters import Coordinate
from flexbalance.tuning.search import search, SearchSettings
import numpy as np
import pytest

J = 1.0  # kg·m²
K_MAX = 100.0  # N·m/rad: ω_n ≤ 10 rad/s
DT = 0.001
N_SAMPLES = 4000
COORDS = [Coordinate('k_p', None, 1.0, K_MAX, 'log'), Coordinate('k_d', None, 0.5, 100.0, 'log')]


def second_order_measures(k_p, k_d):
    """Overshoot, settling time and bandwidth of the sampled PD loop (arrays of one plant)."""
    Ad, Bd = zoh(np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0 / J]]), DT)
    bu = Bd[:, 0]
    K = np.array([k_p, k_d])
    A = (Ad - np.outer(bu, K))[None]
    B = np.zeros((1, 2, 3))
    B[0, :, 0] = bu * k_p  # reference
    B[0, :, 2] = bu  # disturbance torque
    C = np.zeros((1, 4, 2))
    C[0, 0] = [1.0, 0.0]  # φ
    C[0, 3] = -K  # u
    D = np.zeros((1, 4, 3))
    D[0, 3, 0] = k_p
    modal = Modal(A, B, C, D, DT, bu[None, :], np.array([1.0]))
    step = step_responses(A, B, C, D, N_SAMPLES)[0, :, 0, 0]
    sm = step_metrics(np.arange(N_SAMPLES) * DT, step, 0.0, 0.0, 1.0)
    return {
        'overshoot_pct': np.array([sm.overshoot_pct]),
        'settling_time_s': np.array([sm.settling_time_s]),
        'bandwidth_hz': bandwidth(modal),
        'spectral_radius': modal.spectral_radius,
    }


def objective_for(goals):
    def objective(u):
        k_p, k_d = (c.to_value(x) for c, x in zip(COORDS, u))
        s = goals.score(second_order_measures(k_p, k_d))
        return s.value, s.feasible

    return objective


def gains(u):
    return tuple(c.to_value(x) for c, x in zip(COORDS, u))


SETTINGS = SearchSettings(global_evaluations=400, local_evaluations=300, population=10)


def test_constrained_optimum_is_found_where_the_closed_form_puts_it():
    goals = goals_from_dict({'goals': [
        {'measure': 'overshoot_pct', 'sense': '<=', 'limit': 5.0},
        {'measure': 'bandwidth_hz', 'maximize': True},
    ]})
    result = search(objective_for(goals), 2, [np.array([0.5, 0.5])], SETTINGS)
    k_p, k_d = gains(result.u)
    zeta = -math.log(0.05) / math.sqrt(math.pi**2 + math.log(0.05) ** 2)
    assert result.score < INFEASIBLE_OFFSET
    assert k_p == pytest.approx(K_MAX, rel=1e-3)
    assert k_d == pytest.approx(2 * zeta * math.sqrt(K_MAX * J), rel=0.01)
    # and the constraint is active there: the overshoot sits on its limit
    assert second_order_measures(k_p, k_d)['overshoot_pct'][0] == pytest.approx(5.0, abs=0.05)


def test_infeasible_goal_set_is_reported_with_the_violated_goal():
    goals = goals_from_dict({'goals': [
        {'name': 'fast_settling', 'measure': 'settling_time_s', 'sense': '<=', 'limit': 0.1},
        {'name': 'overshoot', 'measure': 'overshoot_pct', 'sense': '<=', 'limit': 5.0},
        {'measure': 'bandwidth_hz', 'maximize': True},
    ]})
    result = search(objective_for(goals), 2, [np.array([0.5, 0.5])], SETTINGS)
    assert result.score >= INFEASIBLE_OFFSET  # no candidate met every hard goal
    score = goals.score(second_order_measures(*gains(result.u)))
    assert not score.feasible
    assert [n for n, v in score.violations.items() if v > 0] == ['fast_settling']
    # the best it can do is the bound: no settling before the undamped 95 % rise time
    omega_max = math.sqrt(K_MAX / J)
    assert score.values['fast_settling'] >= math.acos(0.05) / omega_max


def test_search_is_reproducible_for_a_seed():
    goals = goals_from_dict({'goals': [
        {'measure': 'overshoot_pct', 'sense': '<=', 'limit': 5.0},
        {'measure': 'bandwidth_hz', 'maximize': True},
    ]})
    small = SearchSettings(global_evaluations=60, local_evaluations=30, seed=7)
    a = search(objective_for(goals), 2, [], small)
    b = search(objective_for(goals), 2, [], small)
    assert a.evaluations == b.evaluations
    np.testing.assert_array_equal(a.u, b.u)
    assert a.history.scores == b.history.scores


def test_start_point_is_evaluated_and_never_beaten_by_a_worse_result():
    goals = goals_from_dict({'goals': [
        {'measure': 'overshoot_pct', 'sense': '<=', 'limit': 5.0},
        {'measure': 'bandwidth_hz', 'maximize': True},
    ]})
    start = np.array([COORDS[0].to_unit(50.0), COORDS[1].to_unit(12.0)])
    first = objective_for(goals)(start)[0]
    result = search(objective_for(goals), 2, [start],
                    SearchSettings(global_evaluations=20, local_evaluations=10))
    assert result.history.scores[0] == first
    assert result.score <= first
