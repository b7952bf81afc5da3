"""Robustness variants (SPEC §4) and the robustness part of evaluate_scheme."""

import dataclasses
import math

from flexbalance.analysis import closed_loop
from flexbalance.analysis.frequency_response import analytic_peaks, resonance_bands
from flexbalance.analysis.performance import evaluate_scheme, EvaluationSettings
from flexbalance.analysis.robustness import (
    analytic_robustness,
    NOMINAL,
    plant_variants,
    summarise,
    unstable_variants,
    VARIANT_FIELDS,
)
from flexbalance.analysis.signals import WalkingSettings
from flexbalance.model import nominal_parameters
from flexbalance.schemes import make_scheme
import numpy as np
import pytest

TUPLE_FIELDS = (
    'resonance_freqs_hz',
    'antiresonance_freqs_hz',
    'resonance_damping',
    'antiresonance_damping',
)


def _changed_fields(a, b):
    return {f.name for f in dataclasses.fields(a) if getattr(a, f.name) != getattr(b, f.name)}


def test_ten_variants_plus_nominal_change_exactly_their_fields():
    p = nominal_parameters()
    variants = plant_variants(p)
    assert len(variants) == 11
    assert list(variants)[0] == NOMINAL and variants[NOMINAL] is p
    groups = {name.rstrip('+-0123456789%') for name in variants if name != NOMINAL}
    assert groups == set(VARIANT_FIELDS)
    for name, v in variants.items():
        if name == NOMINAL:
            continue
        group = name.rstrip('+-0123456789%')
        factor = 0.8 if '-20%' in name else 1.2
        assert name.endswith(('-20%', '+20%'))
        assert _changed_fields(v, p) == set(VARIANT_FIELDS[group]), name
        for field in VARIANT_FIELDS[group]:
            new, old = getattr(v, field), getattr(p, field)
            if field in TUPLE_FIELDS:
                if group == 'first_pair':  # only the first resonance/anti-resonance pair
                    assert new[0] == pytest.approx(factor * old[0], rel=1e-12)
                    assert new[1:] == old[1:]
                else:
                    np.testing.assert_allclose(new, np.asarray(old) * factor, rtol=1e-12)
            else:
                assert new == pytest.approx(factor * old, rel=1e-12)


def test_summary_excludes_unstable_variants():
    peaks = {
        'nominal': [-90.0, -100.0, -110.0],
        'a': [-85.0, -104.0, -111.0],
        'bad': [math.nan] * 3,
        'b': [-95.0, -99.0, -112.0],
    }
    s = summarise(peaks, ['bad'])
    assert s.max_db == [-85.0, -99.0, -110.0]
    assert s.range_db == [(-95.0, -85.0), (-104.0, -99.0), (-112.0, -110.0)]
    assert s.unstable == ['bad']


@pytest.mark.parametrize('k_p', [60.0, 150.0])
def test_soft_pd_plus_falls_over_when_gravity_is_undercompensated(k_p):
    """
    PD+ compensates gravity with the nominal m g l.

    On a plant with l +20 % the static stiffness about upright is K_P + m g l_nom − m g l = K_P −
    0.2 m g l_nom: negative for K_P < 107.5 N·m/rad, so the loop must have a real eigenvalue
    outside the unit circle.
    """
    p = nominal_parameters()
    scheme = make_scheme('pd_plus', p, overrides={'k_p': k_p, 'k_d': 60.0})
    variants = plant_variants(p)
    expect_fall = k_p < 0.2 * p.gravity_torque_gain
    unstable = unstable_variants(scheme, variants)
    assert ('length+20%' in unstable) == expect_fall
    # a lighter pendulum (l −20 %) is overcompensated, hence stiffer: it stays upright
    assert 'length-20%' not in unstable
    if expect_fall:
        ev = closed_loop(scheme, variants['length+20%']).eigenvalues
        outside = ev[np.abs(ev) > 1]
        assert len(outside) == 1 and abs(outside[0].imag) < 1e-12 and outside[0].real > 1
    summary = analytic_robustness(scheme, variants)
    assert summary.unstable == unstable
    for name in unstable:
        assert all(math.isnan(v) for v in summary.peaks_db[name])


def test_analytic_robustness_nominal_entry_and_variant_bands():
    p = nominal_parameters()
    scheme = make_scheme('pd_plus', p, 'aggressive')
    variants = plant_variants(p)
    summary = analytic_robustness(scheme, variants)
    nominal = [pk.magnitude_db for pk in analytic_peaks(closed_loop(scheme), resonance_bands(p))]
    np.testing.assert_allclose(summary.peaks_db[NOMINAL], nominal)
    for i in range(3):
        lo, hi = summary.range_db[i]
        assert lo <= nominal[i] <= hi == summary.max_db[i]
    # a lightly damped resonance peaks higher when its damping falls: the −20 % damping
    # variant must have higher peaks than the +20 % one at every resonance
    assert all(
        a > b for a, b in zip(summary.peaks_db['damping-20%'], summary.peaks_db['damping+20%'])
    )


def test_identified_robustness_matches_analytic_with_ideal_sensor():
    """
    One vectorised disturbance sweep over the 11 plants.

    Each variant's identified peaks (searched around its own resonances) agree with its analytic
    closed loop.
    """
    settings = EvaluationSettings(
        ideal_sensor=True, walking=WalkingSettings(duration_s=2.0, settle_s=0.5)
    )
    r = evaluate_scheme('pd_plus', 'aggressive', settings=settings)
    assert r['identified'] and r['unstable_variants'] == []
    for name, ident in r['robust_peaks_db'].items():
        np.testing.assert_allclose(
            ident, r['robust_peaks_db_analytic'][name], atol=1.5, err_msg=name
        )
    np.testing.assert_allclose(r['resonance_peaks_db'], r['resonance_peaks_db_analytic'], atol=1.5)
    assert r['bandwidth_hz'] == pytest.approx(r['bandwidth_hz_analytic'], rel=0.05)
    np.testing.assert_allclose(
        r['robust_peaks_db_max'], r['robust_peaks_db_max_analytic'], atol=1.5
    )
