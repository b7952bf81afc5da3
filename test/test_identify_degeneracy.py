"""
The degeneracy checks and the intervals of the identification, on constructed cases.

Expectations are closed forms: a Jacobian with two equal columns has rank one short; a pole and
a zero at one frequency cancel; the block sandwich of white residuals is the classical
``σ² (JᵀJ)⁻¹``; white residuals are white in the slow band, and a sine there of known power is
not.
"""

import math

from flexbalance.analysis.plant_degeneracy import check_degeneracy, describe
from flexbalance.analysis.plant_intervals import (
    COLOURED_RATIO_MAX,
    coloured_slow_band,
    not_identified_entries,
    parameter_table,
    sandwich_ci95,
    Z95,
)
from flexbalance.model import nominal_parameters
import numpy as np
import pytest

NOMINAL = nominal_parameters()
BAND = (0.3, 30.0)
NAMES = ['mass', 'length', 'inertia_cog']


def test_a_full_rank_fit_of_the_nominal_plant_is_clean():
    found = check_degeneracy(NOMINAL, np.random.default_rng(0).standard_normal((300, 3)),
                             NAMES, BAND)
    assert not found['degenerate'] and found['not_identified'] == []
    assert found['rank'] == 3 and describe(found) == []
    assert set(found['checked']) >= {'rank', 'condition', 'cancellations', 'band_edges'}


def test_two_equal_columns_are_rank_deficient_and_name_both_entries():
    J = np.random.default_rng(0).standard_normal((300, 3))
    J[:, 2] = 2.0 * J[:, 0]
    found = check_degeneracy(NOMINAL, J, NAMES, BAND)
    assert found['rank_deficient'] and found['rank'] == 2
    assert {'mass', 'inertia_cog'} <= set(found['not_identified'])
    assert 'length' not in found['not_identified']
    assert any('rank deficient' in w for w in describe(found))


def test_a_resonance_on_an_anti_resonance_cancels():
    plant = NOMINAL.replace(resonance_freqs_hz=(9.8, 13.8, 16.45))  # third pair 16.45 / 16.5 Hz
    found = check_degeneracy(plant, np.eye(3), NAMES, BAND)
    assert found['degenerate']
    assert [(c['resonance'], c['antiresonance']) for c in found['cancellations']] == [(2, 2)]
    for name in ('resonance_freqs_hz[2]', 'antiresonance_damping[2]'):
        assert name in found['not_identified']
    assert 'resonance_freqs_hz[0]' not in found['not_identified']


def test_nominal_lola_spacing_is_no_cancellation():
    """Find no cancellation in LOLA: pairs 0.8 Hz apart or more, half-widths D·f below 0.3 Hz."""
    assert check_degeneracy(NOMINAL, np.eye(3), NAMES, BAND)['cancellations'] == []


def test_a_mode_at_the_band_edge_and_a_damping_at_a_bound_are_named():
    plant = NOMINAL.replace(antiresonance_freqs_hz=(11.0, 14.6, 19.9),
                            resonance_damping=(0.015, 0.0001, 0.015))
    found = check_degeneracy(plant, np.eye(3), NAMES, (0.3, 20.0))
    assert [(e['field'], e['mode']) for e in found['band_edges']] == [
        ('antiresonance_freqs_hz', 2)]
    assert [(b['field'], b['mode']) for b in found['at_bounds']] == [('resonance_damping', 1)]
    assert {'antiresonance_freqs_hz[2]', 'resonance_damping[1]'} <= set(found['not_identified'])


def test_the_sandwich_of_white_residuals_is_the_classical_interval():
    rng = np.random.default_rng(3)
    n, p, sigma = 60000, 4, 0.7
    J = rng.standard_normal((n, p)) * [1.0, 2.0, 0.5, 3.0]
    r = sigma * rng.standard_normal(n)
    classical = Z95 * sigma * np.sqrt(np.diag(np.linalg.inv(J.T @ J)))
    sandwich = sandwich_ci95(J, r, rows_per_block=300)
    np.testing.assert_allclose(sandwich, classical, rtol=0.25)  # 200 blocks: ~5 % per entry


def test_the_sandwich_widens_for_correlated_residuals():
    """Residuals that repeat each value 10 times carry a tenth of the information."""
    rng = np.random.default_rng(4)
    n, p = 60000, 2
    J = np.repeat(rng.standard_normal((n // 10, p)), 10, axis=0)
    r = np.repeat(rng.standard_normal(n // 10), 10)
    classical = Z95 * np.sqrt(np.diag(np.linalg.inv(J.T @ J)))
    ratio = sandwich_ci95(J, r, rows_per_block=600) / classical
    np.testing.assert_allclose(ratio, math.sqrt(10), rtol=0.25)


def test_a_field_not_identified_has_no_ci_and_a_prior_interval():
    rel = {'mass': 0.02, 'length': 0.01, 'resonance_damping[0]': 0.1,
           'resonance_damping[1]': 0.2}
    table = parameter_table(NOMINAL, rel, ['resonance_damping[1]', 'inertia_cog'], NOMINAL)
    assert table['mass'] == {'value': NOMINAL.mass, 'ci95': pytest.approx(0.02 * NOMINAL.mass),
                             'identified': True}
    damping = table['resonance_damping']
    assert damping['identified'] == [True, False, False]  # [2] has no interval at all
    assert damping['ci95'][0] == pytest.approx(0.1 * NOMINAL.resonance_damping[0])
    assert damping['ci95'][1:] == [None, None]
    low, high = damping['prior_interval'][1]
    assert low < NOMINAL.resonance_damping[1] < high
    assert table['inertia_cog']['identified'] is False and table['inertia_cog']['ci95'] is None
    assert set(not_identified_entries(table)) == {
        'resonance_damping[1]', 'resonance_damping[2]', 'inertia_cog',
        'resonance_freqs_hz[0]', 'resonance_freqs_hz[1]', 'resonance_freqs_hz[2]',
        'antiresonance_freqs_hz[0]', 'antiresonance_freqs_hz[1]', 'antiresonance_freqs_hz[2]',
        'antiresonance_damping[0]', 'antiresonance_damping[1]', 'antiresonance_damping[2]',
        'actuator_time_constant'}


def test_white_residuals_pass_the_slow_band_check_and_a_slow_sine_of_known_power_fails():
    """
    White noise of unit variance has the same density everywhere: no signal is flagged.

    A sine of amplitude A at 0.5 Hz adds A²/2 of power inside the 0.1–1 Hz band; over that
    band's width the white density is 0.9 Hz × 2 σ² / f_s, so the mean density there rises
    by the ratio ``1 + (A²/2) / (0.9 · 2 / f_s)`` — chosen at twice the limit on φ_m alone.
    """
    dt, n = 1e-3, 60_000
    white = np.random.default_rng(3).standard_normal((n, 3))
    assert coloured_slow_band(white.ravel(), dt, (0.2, 0.45)) == {}
    excess = 2 * COLOURED_RATIO_MAX - 1.0
    amplitude = math.sqrt(2 * excess * 0.9 * 2 * dt)
    slow = white.copy()
    slow[:, 0] += amplitude * np.sin(2 * np.pi * 0.5 * np.arange(n) * dt)
    found = coloured_slow_band(slow.ravel(), dt, (0.2, 0.45))
    assert set(found) == {'phi_m'}
    assert found['phi_m'] == pytest.approx(2 * COLOURED_RATIO_MAX, rel=0.25)
