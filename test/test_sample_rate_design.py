"""Schemes designed at the IMU's sample rate, and the rate report's measures."""

import cmath
import math

from flexbalance.analysis.performance import evaluate_scheme, EvaluationSettings
from flexbalance.model.parameters import PlantParameters
from flexbalance.schemes.registry import make_scheme, scheme_names
import numpy as np
import pytest
from tools.imu_rates import plant_at, rate_row, render_markdown


@pytest.mark.parametrize('name', scheme_names())
def test_one_kilohertz_designs_are_bit_identical(name):
    a = make_scheme(name, PlantParameters())
    b = make_scheme(name, plant_at(1000.0))
    for field in ('A', 'B', 'C', 'D', 'C_g', 'D_g', 'E'):
        assert np.array_equal(getattr(a.core, field), getattr(b.core, field)), field


@pytest.mark.parametrize('name', scheme_names())
@pytest.mark.parametrize('rate', [500.0, 400.0, 200.0, 100.0])
def test_every_scheme_designs_at_the_rate(name, rate):
    s = make_scheme(name, plant_at(rate))
    assert s.dt == 1.0 / rate
    A, B, C, D = s.linear_form()
    assert np.all(np.isfinite(A)) and (len(A) == 0 or np.max(np.abs(np.linalg.eigvals(A))) < 1.0)


def _response(scheme, omega, column):
    """Linearised controller response from input ``column`` to u at ``omega`` (rad/s)."""
    A, B, C, D = scheme.linear_form()
    z = cmath.exp(1j * omega * scheme.dt)
    return C @ np.linalg.solve(z * np.eye(len(A)) - A, B[:, column]) + D[column]


@pytest.mark.parametrize('rate', [1000.0, 400.0, 200.0])
def test_notches_are_prewarped_at_the_rate(rate):
    # Tustin pre-warped at ω_N puts the discrete zero exactly at ω_N: no φ_m or φ̇_m reaches u
    # there, at any rate (without pre-warping it would sit at (2/T) atan(ω_N T/2)); a preset
    # with full-depth notches (the robust default's are 6 % deep)
    s = make_scheme('pd_notch', plant_at(rate), preset='tuned')
    for w in s.params.notch_omega:
        for column in (0, 1):
            assert abs(_response(s, w, column)) < 1e-6 * abs(_response(s, 0.5 * w, column))
        off = 2 / s.dt * math.atan(w * s.dt / 2)  # where a plain Tustin zero would sit
        assert abs(_response(s, off, 0)) > 1e-3 * abs(_response(s, 0.5 * w, 0))


def test_rate_report_measures_match_the_evaluation():
    # the report's own step/impulse runs use evaluate_scheme's seeds: the same numbers
    row = rate_row('pd_notch_daf', 400.0)
    ev = evaluate_scheme(
        'pd_notch_daf', None, plant_at(400.0), EvaluationSettings(fast=True), seed=0
    )
    for key in ('settling_time_s', 'overshoot_pct', 'impulse_max_deg', 'impulse_min_deg'):
        assert row['true'][key] == ev[key] == row['measures'][key]
    assert math.isfinite(row['estimated']['settling_time_s'])
    text = render_markdown({
        'rates_hz': [400.0], 'rows': [row], 'seed': 0, 'wall_time_s': 1.0,
        'tilt_settings': {'time_constant': 1.0, 'bias_time_constant': 10.0},
    })
    assert '| pd_notch_daf | 400 |' in text
