"""The one SPEC §4 evaluator: a fall is never reported as a number."""

import math

from flexbalance.analysis.measures import step_impulse_measures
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


def test_ideal_sensor_measures_do_not_depend_on_the_noise_seed():
    scheme = make_scheme('pd_plus', PLANT, 'aggressive')
    a = step_impulse_measures(scheme, seed=0).measures
    b = step_impulse_measures(scheme, seed=7).measures
    assert a == b
