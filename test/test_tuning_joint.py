"""
Joint robustness over the plant box (flexbalance.tuning.joint), against independent methods.

* the box's plants scale exactly the fields of each group;
* the batched spectral radius equals the project's closed loop (``closed_loop``, plain
  eigenvalues without balancing) plant by plant;
* the disk margin on a box plant equals ``control.disk_margins`` on the loop transfer function
  built with python-control;
* the worst-case search finds an unstable plant for a PD gain set that a dense 1-D sweep of one
  parameter (``closed_loop``) shows to have one inside the box, and the plant it returns is
  unstable by ``closed_loop``;
* the parametric margin of a one-parameter box agrees with a dense scan of that parameter;
* the box's models built from the group factors equal, to the bit, those of the validated
  parameter sets (``linear_model``, ``resonance_bands``), and so do the measures.
"""

import math

import control
from flexbalance.analysis.closed_loop import closed_loop, discrete_plant
from flexbalance.analysis.frequency_response import resonance_bands
from flexbalance.analysis.robustness import plant_variants
from flexbalance.errors import ParameterError
from flexbalance.model.linear import linear_model
from flexbalance.model.parameters import nominal_parameters
from flexbalance.schemes import make_scheme
from flexbalance.tuning.box_models import box_models
from flexbalance.tuning.joint import (
    Box,
    box_measures,
    corners,
    discrete_plants,
    factor_measures,
    GROUPS,
    joint_monte_carlo,
    joint_variants,
    merit,
    parametric_margin,
    scaled_plant,
    worst_case_search,
)
import numpy as np
import pytest

PLANT = nominal_parameters()
# a PD+ gain set whose loop goes unstable when the structural frequencies drop (dense sweep
# below), and one that stays stable over the ±20 % box of that group
FRAGILE = {'k_p': 5000.0, 'k_d': 1500.0}
MILD = {'k_p': 1250.0, 'k_d': 1000.0}


def _stable_along(scheme, group, factors):
    out = []
    for k in factors:
        f = np.ones(len(GROUPS))
        f[GROUPS.index(group)] = k
        out.append(closed_loop(scheme, scaled_plant(PLANT, f)).is_stable)
    return np.array(out)


def test_scaled_plant_scales_each_group_and_keeps_the_rest():
    k = [1.1, 0.9, 1.2, 0.8, 1.05, 0.95, 1.15]
    p = scaled_plant(PLANT, k)
    f0 = PLANT.resonance_freqs_hz
    assert p.resonance_freqs_hz == pytest.approx([f0[0] * 1.1 * 0.9, f0[1] * 1.1, f0[2] * 1.1])
    z0 = PLANT.antiresonance_freqs_hz
    assert p.antiresonance_freqs_hz == pytest.approx([z0[0] * 0.99, z0[1] * 1.1, z0[2] * 1.1])
    assert p.resonance_damping == pytest.approx([d * 1.2 for d in PLANT.resonance_damping])
    assert p.length == pytest.approx(PLANT.length * 0.8)
    assert p.inertia_cog == pytest.approx(PLANT.inertia_cog * 1.05)
    assert p.mass == pytest.approx(PLANT.mass * 0.95)
    assert p.actuator_time_constant == pytest.approx(PLANT.actuator_time_constant * 1.15)
    assert (p.gravity, p.torque_max, p.sample_period) == (
        PLANT.gravity, PLANT.torque_max, PLANT.sample_period)
    variants = joint_variants(PLANT, 3, 0.2, seed=4)
    assert list(variants) == ['nominal', 'joint1', 'joint2', 'joint3']
    assert variants == joint_variants(PLANT, 3, 0.2, seed=4)  # seeded


def test_corners_are_the_vertices_of_the_unit_box():
    c = corners(3)
    assert c.shape == (8, 3)
    assert len({tuple(r) for r in c}) == 8
    assert set(np.unique(c)) == {-1.0, 1.0}


@pytest.mark.parametrize('name', ['pd_notch', 'kalman_pd'])
def test_batched_spectral_radius_equals_the_closed_loop_plant_by_plant(name):
    scheme = make_scheme(name, PLANT)
    box = Box(scheme, PLANT)
    mc = joint_monte_carlo(box, 40, seed=3)
    for x, rho in zip(mc.unit, mc.measures['spectral_radius']):
        expected = closed_loop(scheme, box.plant(x)).spectral_radius
        assert rho == pytest.approx(expected, abs=1e-9)
    m = mc.merit
    stable = mc.measures['spectral_radius'] < 1.0
    assert np.all(m[stable] > 0) and np.all(m[~stable] <= 0)
    assert np.all(np.isnan(mc.measures['disk_margin'][~stable]))  # never a number when unstable


def test_disk_margin_on_a_box_plant_equals_python_control():
    scheme = make_scheme('pd_notch_daf', PLANT)
    box = Box(scheme, PLANT)
    x = np.array([-0.7, 0.4, -0.9, 0.6, -0.2, 0.8, 0.5])
    plant = box.plant(x)
    Ad, bu, _, Cp, _ = discrete_plant(plant)
    A_l, B_l, C_l, D_l = scheme.linear_form()
    dt = plant.sample_period
    plant_ss = control.ss(Ad, bu[:, None], Cp, np.zeros((3, 1)), dt)
    ctrl_ss = control.ss(A_l, B_l[:, :3], C_l[None, :], D_l[None, :3], dt)
    loop = -ctrl_ss * plant_ss  # broken at the plant input, negative-feedback convention
    omega = 2 * np.pi * np.geomspace(0.01, 490.0, 6000)
    dm, _, _ = control.disk_margins(loop, omega, skew=0.0)
    got = box.measures(x[None, :])['disk_margin'][0]
    assert got == pytest.approx(dm, rel=3e-3)


def test_worst_case_search_finds_the_unstable_plant_of_a_fragile_gain_set():
    scheme = make_scheme('pd_plus', PLANT, overrides=FRAGILE)
    assert closed_loop(scheme).is_stable
    # independent expectation: a dense sweep of the frequency factor alone crosses instability
    factors = np.linspace(0.8, 1.2, 41)
    stable = _stable_along(scheme, 'frequencies', factors)
    assert not np.all(stable) and stable[-1]
    box = Box(scheme, PLANT)
    wc = worst_case_search(box, samples=joint_monte_carlo(box, 20, seed=1),
                           stop_when_unstable=True)
    assert wc.unstable and wc.merit <= 0.0
    assert not closed_loop(scheme, box.plant(wc.unit)).is_stable
    assert np.all(np.abs(wc.factors - 1.0) <= 0.2 + 1e-12)


def test_worst_case_search_improves_on_its_samples():
    scheme = make_scheme('pd_notch', PLANT)
    box = Box(scheme, PLANT)
    mc = joint_monte_carlo(box, 30, seed=2)
    wc = worst_case_search(box, samples=mc, starts=1, max_evaluations=60)
    assert wc.merit <= np.min(mc.merit)
    again = box.merit(wc.unit[None, :])[0]
    assert again == pytest.approx(wc.merit, abs=1e-12)  # the reported plant is the one measured


def test_parametric_margin_of_one_parameter_agrees_with_a_dense_scan():
    scheme = make_scheme('pd_plus', PLANT, overrides=MILD)
    box = Box(scheme, PLANT, groups=('frequencies',))
    pm = parametric_margin(box, tolerance=0.01, draws=20, starts=1, max_evaluations=30)
    # dense scan of the factor: the box [1 − 0.2 s, 1 + 0.2 s] holds an unstable plant from
    # the smallest s that reaches an unstable factor
    factors = np.linspace(0.5, 1.5, 201)
    stable = _stable_along(scheme, 'frequencies', factors)
    first_bad = np.min(np.abs(factors[~stable] - 1.0)) / 0.2
    step = (factors[1] - factors[0]) / 0.2
    assert pm.bounded
    assert abs(pm.scale - first_bad) <= 0.01 + step
    assert pm.unstable_at is not None and pm.unstable_at > pm.scale


def test_parametric_margin_is_unbounded_when_the_group_never_destabilises():
    scheme = make_scheme('pd_plus', PLANT)
    box = Box(scheme, PLANT, groups=('mass',))
    assert np.all(_stable_along(scheme, 'mass', [0.5, 0.75, 1.25, 1.5]))
    pm = parametric_margin(box, scale_max=2.5, draws=20, starts=1, max_evaluations=30)
    assert not pm.bounded and pm.scale == 2.5


def test_bad_input_is_a_clear_error():
    scheme = make_scheme('pd_plus', PLANT)
    with pytest.raises(ValueError, match='groups'):
        Box(scheme, PLANT, groups=('mass', 'colour'))
    with pytest.raises(ValueError, match='variation'):
        Box(scheme, PLANT, variation=1.5)
    with pytest.raises(ValueError, match='draws'):
        joint_monte_carlo(Box(scheme, PLANT), 0)
    with pytest.raises(ValueError, match='scale_max'):
        parametric_margin(Box(scheme, PLANT), scale_max=6.0)


def test_merit_is_the_margin_when_stable_and_the_radius_excess_otherwise():
    m = merit({'spectral_radius': np.array([0.9, 1.02]),
               'disk_margin': np.array([0.4, math.nan])})
    assert m == pytest.approx([0.4, -0.02])


def test_batched_discretisation_equals_the_per_plant_one():
    plants = list(plant_variants(PLANT).values())
    batch = discrete_plants(plants)
    for v, plant in enumerate(plants):
        for got, expected in zip(batch, discrete_plant(plant)):
            np.testing.assert_allclose(got[v], expected, rtol=1e-10, atol=1e-14)


def test_box_models_from_factors_equal_the_validated_plants_models_to_the_bit():
    # the box's fast path against the reference one: each scaled, validated parameter set
    # through linear_model and resonance_bands, over draws reaching factors 1 ± 0.5
    factors = 1.0 + 0.5 * np.random.default_rng(7).uniform(-1.0, 1.0, (300, len(GROUPS)))
    A, B, C, D, bands = box_models(PLANT, factors)
    for v, k in enumerate(factors):
        plant = scaled_plant(PLANT, k)
        model = linear_model(plant)
        for got, expected in ((A, model.A), (B, model.B), (C, model.C), (D, model.D),
                              (bands, np.array(resonance_bands(plant)))):
            np.testing.assert_array_equal(got[v], expected)


def test_box_measures_from_factors_equal_those_from_the_plants():
    scheme = make_scheme('pd_notch', PLANT)
    factors = 1.0 + 0.2 * corners(len(GROUPS))[::9]
    plants = [scaled_plant(PLANT, k) for k in factors]
    fast = factor_measures(scheme.linear_form(), PLANT, factors)
    reference = box_measures(scheme.linear_form(), plants)
    for key, values in reference.items():
        np.testing.assert_array_equal(fast[key], values, err_msg=key)


def test_a_box_plant_outside_the_physical_range_raises_the_parameter_error():
    # dampings of 0.8 scaled by 1.4 leave [0, 1): the parameter set's own error, not NaN
    damped = PLANT.replace(resonance_damping=(0.8,) * 3, antiresonance_damping=(0.8,) * 3)
    box = Box(make_scheme('pd_plus', damped), damped)
    unit = np.zeros((2, len(GROUPS)))
    unit[1, GROUPS.index('damping')] = 1.0
    with pytest.raises(ParameterError, match='damping'):
        box.measures(unit, scale=2.0)
    assert np.all(box.measures(unit[:1], scale=2.0)['spectral_radius'] > 0.0)
