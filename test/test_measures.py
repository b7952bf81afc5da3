"""The one SPEC §4 evaluator: falls and unstable loops are never reported as numbers."""

import math

from flexbalance.analysis.measures import spec_measures, step_impulse_measures
from flexbalance.analysis.tuning import grid_search
from flexbalance.model.parameters import PlantParameters
from flexbalance.schemes import make_scheme

PLANT = PlantParameters()


def _too_heavy(scheme):
    """
    Return a plant on which ``scheme`` (PD+, designed for PLANT) cannot stand.

    PD+ compensates the nominal m g l only: about upright the static stiffness is
    K_P + m g l_nominal − m g l_true, negative for four times the mass.
    """
    heavy = PLANT.replace(mass=4 * PLANT.mass)
    stiffness = scheme.params.k_p + PLANT.gravity_torque_gain - heavy.gravity_torque_gain
    assert stiffness < 0
    return heavy


def test_a_fall_gives_infinite_angle_measures_not_numbers():
    scheme = make_scheme('pd_plus', PLANT, 'nominal')
    m = step_impulse_measures(scheme, _too_heavy(scheme)).measures
    assert m['settling_time_s'] == math.inf and m['overshoot_pct'] == math.inf
    assert m['impulse_max_deg'] == math.inf and m['impulse_min_deg'] == -math.inf


def test_unstable_loop_is_not_simulated_and_meets_nothing():
    scheme = make_scheme('pd_plus', PLANT, 'nominal')
    m = spec_measures(scheme, _too_heavy(scheme))
    assert not m['stable'] and m['spectral_radius'] > 1.0
    assert not m['meets'] and m['margin'] == math.inf
    assert math.isnan(m['bandwidth_hz']) and all(math.isnan(p) for p in m['peaks_db'])


def test_grid_search_skips_failed_designs_and_ranks_by_margin():
    def factory(observer_pole_split):
        return make_scheme('roo_pd', PLANT, overrides={'observer_pole_split': observer_pole_split})

    # split 0 asks for a repeated observer pole: the design fails and the point is skipped
    ranked = grid_search(factory, {'observer_pole_split': [0.0, 0.05, 0.1]})
    assert sorted(p['observer_pole_split'] for p, _ in ranked) == [0.05, 0.1]
    margins = [m['margin'] for _, m in ranked]
    assert margins == sorted(margins) and all(math.isfinite(x) for x in margins)
    for _, m in ranked:
        assert m['meets'] == (m['margin'] < 1.0 and m['stable'])


def test_ideal_sensor_measures_do_not_depend_on_the_noise_seed():
    scheme = make_scheme('pd_plus', PLANT, 'aggressive')
    a = step_impulse_measures(scheme, seed=0).measures
    b = step_impulse_measures(scheme, seed=7).measures
    assert a == b
    m = spec_measures(scheme)
    assert all(m[k] == v for k, v in a.items())
