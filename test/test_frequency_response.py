"""Identification, frequency-domain and step measures against independent expectations."""

import math

from flexbalance.analysis import closed_loop, step_metrics
from flexbalance.analysis.frequency_response import (
    analytic_bandwidth,
    analytic_peaks,
    closed_loop_response,
    first_crossing_below,
    IdentificationSettings,
    identified_bandwidth,
    identified_peak,
    identified_static_gain,
    low_coherence_bands,
    resonance_bands,
    tfestimate,
)
from flexbalance.analysis.signals import (
    DISTURBANCE_SWEEP,
    disturbance_sweep_scenario,
    log_chirp,
    REFERENCE_SWEEP,
    reference_sweep_scenario,
    SweepSettings,
    walking_scenario,
    WalkingSettings,
)
from flexbalance.model import nominal_parameters
from flexbalance.schemes import make_scheme
from flexbalance.simulation import simulate
import numpy as np
import pytest
from scipy.optimize import brentq
from scipy.signal import bilinear, freqz, lfilter


# ---- step measures on an exact second-order response --------------------------------------------
def _second_order_step(t, zeta, wn):
    wd = wn * math.sqrt(1 - zeta**2)
    return 1 - np.exp(-zeta * wn * t) / math.sqrt(1 - zeta**2) * np.sin(wd * t + math.acos(zeta))


def _exact_settling_time(zeta, wn, band=0.05):
    """
    Independent T_5%.

    The error 1 − y has its extrema at t_k = kπ/ω_d with magnitude exp(−ζ ω_n t_k); the last one
    outside the band brackets the final crossing of |e| = band, found by root finding on the exact
    response.
    """
    wd = wn * math.sqrt(1 - zeta**2)
    k = 1
    while math.exp(-zeta * wn * k * math.pi / wd) > band:
        k += 1
    # extremum k−1 is outside the band, extremum k inside: the crossing is between them
    t_out, t_in = (k - 1) * math.pi / wd, k * math.pi / wd
    sign = 1.0 if (k - 1) % 2 == 1 else -1.0  # odd k−1: overshoot (y > 1)
    if k - 1 == 0:
        sign = -1.0

    def g(t):
        return (_second_order_step(np.array([t]), zeta, wn)[0] - 1.0) - sign * band
    return brentq(g, t_out, t_in, xtol=1e-12)


@pytest.mark.parametrize('zeta', [0.2, 0.45, 0.7])
def test_step_measures_match_second_order_closed_form(zeta):
    wn = 2 * math.pi * 1.3
    dt = 1e-4
    t0 = 0.5
    t = np.arange(0, 8.0, dt)
    y = np.where(t >= t0, _second_order_step(np.maximum(t - t0, 0), zeta, wn), 0.0)
    m = step_metrics(t, y, t0, 0.0, 1.0)
    expected_overshoot = 100 * math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2))
    assert m.overshoot_pct == pytest.approx(expected_overshoot, abs=1e-4)
    expected_ts = _exact_settling_time(zeta, wn)
    # the library returns the first sample inside the band for good
    assert expected_ts - 1e-9 <= m.settling_time_s <= expected_ts + 2 * dt


# ---- bandwidth interpolation --------------------------------------------------------------------
def test_first_crossing_interpolates_first_order_lowpass():
    fc = 2.0
    f = np.geomspace(0.1, 30, 60)  # coarse on purpose
    mag = 1 / np.sqrt(1 + (f / fc) ** 2)
    level = 10 ** (-3 / 20)
    exact = fc * math.sqrt(1 / level**2 - 1)
    assert first_crossing_below(f, mag, level) == pytest.approx(exact, rel=2e-3)
    assert math.isnan(first_crossing_below(f, np.ones_like(f), level))


# ---- identification of a known linear system ----------------------------------------------------
def _resonant_filter(dt, f0=8.0, zeta=0.05):
    """Return a 2nd-order resonant low-pass discretised by Tustin with pre-warping at f0."""
    w0 = 2 * math.pi * f0
    wp = 2 / dt * math.tan(w0 * dt / 2)
    b, a = bilinear([wp**2], [1, 2 * zeta * wp, wp**2], fs=1 / dt)
    return b, a


@pytest.mark.parametrize('excitation', ['chirp', 'white'])
def test_tfestimate_recovers_known_filter(excitation):
    dt = 0.001
    b, a = _resonant_filter(dt)
    if excitation == 'chirp':
        _, x, _ = log_chirp(dt, SweepSettings(duration_s=40.0, amplitude=1.0, gain_max=1.0))
        band = (0.1, 30.0)
        settings = IdentificationSettings()
    else:
        # white noise does not end at rest: no zero padding (see tfestimate)
        x = np.random.default_rng(3).standard_normal(60000)
        band = (0.3, 30.0)
        settings = IdentificationSettings(pad=False)
    y = lfilter(b, a, x)
    est = tfestimate(x, y, dt, settings, band)
    sel = (est.frequency_hz >= band[0]) & (est.frequency_hz <= band[1])
    assert np.all(est.valid[sel])
    _, h = freqz(b, a, worN=2 * math.pi * est.frequency_hz[sel] * dt)
    err_db = 20 * np.log10(np.abs(est.response[sel]) / np.abs(h))
    assert np.max(np.abs(err_db)) < 0.5
    phase_err = np.angle(est.response[sel] / h, deg=True)
    assert np.max(np.abs(phase_err)) < 5.0


def test_batched_estimate_equals_single_estimates_and_peak_interpolation():
    dt = 0.001
    _, x, _ = log_chirp(dt, SweepSettings(duration_s=30.0, amplitude=1.0))
    filters = [_resonant_filter(dt, 8.0, 0.03), _resonant_filter(dt, 12.0, 0.05)]
    ys = np.column_stack([lfilter(b, a, x) for b, a in filters])
    batch = tfestimate(x, ys, dt, band_hz=(0.1, 30))
    for i, (b, a) in enumerate(filters):
        single = tfestimate(x, ys[:, i], dt, band_hz=(0.1, 30))
        np.testing.assert_allclose(
            batch.variant(i).response,
            single.response,
            rtol=1e-6,
            atol=1e-9 * np.max(np.abs(single.response)),
        )
    # peak of the 8 Hz, ζ = 0.03 filter: exact maximum of |H| from a dense freqz
    fd = np.linspace(6, 10, 20001)
    _, h = freqz(*filters[0], worN=2 * math.pi * fd * dt)
    peak = identified_peak(batch.variant(0), (6.0, 10.0))
    assert peak.magnitude_db == pytest.approx(20 * math.log10(np.max(np.abs(h))), abs=0.5)
    assert peak.frequency_hz == pytest.approx(fd[np.argmax(np.abs(h))], abs=0.05)


def test_noise_lowers_coherence_and_marks_bins():
    dt = 0.001
    b, a = _resonant_filter(dt)
    _, x, _ = log_chirp(dt, SweepSettings(duration_s=20.0, amplitude=1.0))
    y = lfilter(b, a, x) + 0.5 * np.random.default_rng(0).standard_normal(len(x))
    est = tfestimate(x, y, dt, band_hz=(0.1, 30))
    f = est.frequency_hz
    # the low-pass falls with 40 dB/decade above 8 Hz: the top of the band drowns in noise
    assert not np.any(est.valid[(f > 25) & (f < 30)])
    assert np.all(est.valid[(f > 0.5) & (f < 5)])
    bands = low_coherence_bands(est, (0.1, 30))
    assert bands and bands[-1][1] >= 29.0
    assert not np.any(est.valid[f > 30])  # outside the excited band


def test_static_gain_extrapolation_removes_peaking_bias():
    f = np.linspace(0, 2, 41)
    h = 1.0 / (1 - (f / 1.0) ** 2 + 2j * 0.4 * f / 1.0)  # peaking second-order, |H(0)| = 1
    from flexbalance.analysis.frequency_response import FrequencyResponseEstimate

    est = FrequencyResponseEstimate(f, h, np.ones_like(f), f >= 0.1)
    assert identified_static_gain(est, 0.3) == pytest.approx(1.0, abs=2e-3)
    assert np.median(np.abs(h[(f >= 0.1) & (f <= 0.3)])) > 1.02  # what a median would give


# ---- the scheme's closed loop -------------------------------------------------------------------
def test_vectorised_response_equals_closed_loop_method():
    p = nominal_parameters()
    cl = closed_loop(make_scheme('pd_plus', p, 'aggressive'))
    f = np.array([0.0, 0.3, 1.4, 9.7, 13.7, 25.0])
    for inp in ('d', 'phi_des'):
        for out in ('phi_m', 'u'):
            np.testing.assert_allclose(
                closed_loop_response(cl, f, inp, out),
                cl.frequency_response(2 * np.pi * f, inp, out),
                rtol=1e-9,
            )


def test_analytic_peaks_inside_bands_and_local_maxima():
    p = nominal_parameters()
    cl = closed_loop(make_scheme('pd_plus', p, 'nominal'))
    bands = resonance_bands(p)
    fp = p.resonance_omegas / (2 * math.pi)
    for (lo, hi), peak, f_res in zip(bands, analytic_peaks(cl, bands), fp):
        assert lo < f_res < hi
        assert lo < peak.frequency_hz < hi
        near = closed_loop_response(cl, [peak.frequency_hz - 1e-3, peak.frequency_hz + 1e-3], 'd')
        assert 20 * np.log10(np.max(np.abs(near))) <= peak.magnitude_db + 1e-9


def test_pd_plus_identified_matches_analytic_with_ideal_sensor():
    """SPEC §4 cross-check: G_d peaks within 1.5 dB, bandwidth within 5 %."""
    p = nominal_parameters()
    scheme = make_scheme('pd_plus', p, 'aggressive')
    cl = closed_loop(scheme)
    rs = reference_sweep_scenario(p.sample_period, REFERENCE_SWEEP)
    res = simulate(p, make_scheme('pd_plus', p, 'aggressive'), rs, ideal_sensor=True)
    est_r = tfestimate(rs.reference[:, 0], res.y[:, 0], p.sample_period, band_hz=(0.1, 30))
    assert identified_bandwidth(est_r) == pytest.approx(analytic_bandwidth(cl), rel=0.05)

    ds = disturbance_sweep_scenario(p.sample_period, DISTURBANCE_SWEEP)
    res = simulate(p, make_scheme('pd_plus', p, 'aggressive'), ds, ideal_sensor=True)
    est_d = tfestimate(ds.disturbance, res.y[:, 0], p.sample_period, band_hz=(0.1, 30))
    bands = resonance_bands(p)
    for ident, ana in zip([identified_peak(est_d, b) for b in bands], analytic_peaks(cl, bands)):
        assert abs(ident.magnitude_db - ana.magnitude_db) < 1.5
        assert abs(ident.frequency_hz - ana.frequency_hz) < 0.1


# ---- signals ------------------------------------------------------------------------------------
def test_log_chirp_instantaneous_frequency_and_amplitude():
    dt = 1e-4
    s = SweepSettings(
        f_start_hz=0.5,
        f_stop_hz=20.0,
        duration_s=10.0,
        amplitude=2.0,
        corner_hz=2.0,
        exponent=2.0,
        gain_max=10.0,
        lead_s=0.0,
        tail_s=0.0,
        fade_s=0.0,
    )
    t, x, f = log_chirp(dt, s)
    # upward zero crossings are one period apart; local frequency = 1 / Δt
    zc = t[:-1][(x[:-1] < 0) & (x[1:] >= 0)]
    mid = 0.5 * (zc[1:] + zc[:-1])
    f_meas = 1 / np.diff(zc)
    f_expected = 0.5 * (20 / 0.5) ** (mid / 10.0)
    np.testing.assert_allclose(f_meas, f_expected, rtol=0.02)
    # amplitude profile: at each crest the signal equals A(f) = 2·min(max(1, (f/2)²), 10)
    crest = np.nonzero((x[1:-1] > x[:-2]) & (x[1:-1] >= x[2:]) & (x[1:-1] > 0))[0] + 1
    expected = 2.0 * np.minimum(np.maximum(1.0, (f[crest] / 2.0) ** 2), 10.0)
    np.testing.assert_allclose(x[crest], expected, rtol=0.01)
    assert x[crest].max() == pytest.approx(20.0, rel=1e-3)


def test_walking_scenario_structure_and_seed():
    s = WalkingSettings(noise_rms_nm=0.0, duration_s=4.0, settle_s=1.0)
    sc = walking_scenario(0.001, s)
    t = sc.time
    # heel strikes alternate in sign every 1/f_step seconds
    for j in range(4):
        t_strike = s.start_s + j / s.step_frequency_hz + 0.01
        k = int(round(t_strike / 0.001))
        sway = s.sway_torque_nm * math.sin(math.pi * s.step_frequency_hz * (t[k] - s.start_s))
        assert sc.disturbance[k] - sway == pytest.approx((-1) ** j * s.strike_torque_nm)
    assert np.all(sc.disturbance[t < s.start_s] == 0)
    noisy = WalkingSettings(sway_torque_nm=0, strike_torque_nm=0, noise_rms_nm=5.0)
    a = walking_scenario(0.001, noisy, seed=1).disturbance
    b = walking_scenario(0.001, noisy, seed=1).disturbance
    c = walking_scenario(0.001, noisy, seed=2).disturbance
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    assert np.sqrt(np.mean(a[a != 0] ** 2)) == pytest.approx(5.0, rel=1e-6)
