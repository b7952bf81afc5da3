"""
Tests of the self-tuning notch schemes (flexbalance.schemes.pd_adaptive_notch).

Independent expectations: the canonical-form Tustin notch of ``filters`` (a second
realisation), the exact response ``e^{jθ}`` the rotated band-pass is built to have, the DC
steady state of a filter (its output equals DC gain × input, whatever the coefficients), the
fixed ``pd_notch`` scheme as a second implementation of the notch-only loop, and the plant
variants' own resonance frequencies.
"""

from __future__ import annotations

import cmath
import math

from flexbalance.analysis.closed_loop import closed_loop
from flexbalance.analysis.identification import analytic_peaks, resonance_bands
from flexbalance.analysis.robustness import plant_variants
from flexbalance.model.parameters import nominal_parameters
from flexbalance.model.plant import FlexiblePendulum
from flexbalance.schemes import filters, make_scheme, scheme_names, SchemeParameterError
from flexbalance.schemes.pd_adaptive_notch import (
    adaptive_parts,
    svf_notch,
    svf_rotated_bandpass,
    work_matrix,
)
import numpy as np
import pytest

PLANT = nominal_parameters()
DT = PLANT.sample_period
VARIANTS = plant_variants(PLANT)
TRACK_S = 35.0  # stated closed-loop convergence time of the first mode from the start,
TRACK_STEP_S = 25.0  # ... and after a step change of the plant (docs/ADAPTIVE_NOTCH.md)
EXCITATION_RMS = 3.0  # N·m, white disturbance torque (walking-like broadband part)


def test_svf_notch_equals_canonical_tustin_notch():
    w = np.linspace(1.0, 3000.0, 400)
    for omega, damping, depth in [(61.58, 0.1, 0.0), (86.71, 0.15, 0.0), (98.65, 0.8, 0.3)]:
        a = svf_notch(omega, damping, depth, DT)
        b = filters.notch_section(omega, damping, depth, DT)
        np.testing.assert_allclose(a.frequency_response(w), b.frequency_response(w), atol=1e-11)
        assert abs(a.frequency_response([omega])[0]) == pytest.approx(depth, abs=1e-10)


@pytest.mark.parametrize('theta', [-2.5, -1.0, 0.0, 0.7, 2.9])
def test_rotated_bandpass_has_unit_response_at_its_frequency(theta):
    sec = svf_rotated_bandpass(61.58, 0.15, theta, DT)
    h = sec.frequency_response([61.58])[0]
    assert abs(h - cmath.exp(1j * theta)) < 1e-10


def test_notch_only_loop_equals_fixed_pd_notch():
    fixed = make_scheme('pd_notch', PLANT)  # tuned: 3000/600, D_N (0.1, 0.15, 0.15)
    adaptive = make_scheme('pd_adaptive_notch', PLANT, 'notch_only')
    f = np.linspace(0.1, 30, 300) * 2 * math.pi
    for inp in ('d', 'phi_des'):
        np.testing.assert_allclose(
            closed_loop(adaptive).frequency_response(f, inp),
            closed_loop(fixed).frequency_response(f, inp),
            rtol=1e-8,
        )


def finish(job):
    for _ in job:
        pass


def test_retune_moves_no_state_and_no_torque():
    """
    At a DC steady state the SVF states do not depend on the filter coefficients.

    So a retune (10 % lower notches) leaves the command unchanged.
    """
    s = make_scheme('pd_adaptive_notch', PLANT)
    y = np.array([math.radians(1.0), 0.0, 0.0])
    s.reset(y, 0.0)
    for _ in range(3000):
        u0 = s.step(y)
    finish(s._retune_job(s.notch_omegas * 0.9))
    assert np.allclose(s.notch_omegas, np.asarray(s.params.notch_omega) * 0.9)
    u1 = s.step(y)
    assert abs(u1 - u0) < 1e-9 * max(1.0, abs(u0))


@pytest.mark.parametrize('name', ['pd_adaptive_notch', 'pd_adaptive_notch_daf'])
def test_in_place_retune_equals_a_full_redesign(name):
    """
    The closed-form in-place update of the filter blocks gives the same work matrix as
    assembling the design from scratch (DiscreteSection cascades, numerical responses), for
    successive retunes through both buffers; the analysis core follows.
    """
    s = make_scheme(name, PLANT)
    nominal = np.asarray(s.params.notch_omega)
    for scale in ([0.8, 0.85, 0.9], [1.2, 1.1, 1.05], [0.95, 1.0, 1.3]):
        omegas = tuple(nominal * scale)
        finish(s._retune_job(omegas))
        core, c_d, d_d = adaptive_parts(s.params, omegas, PLANT, DT)
        np.testing.assert_allclose(s._M, work_matrix(core, c_d, d_d), rtol=0, atol=1e-12)
        np.testing.assert_allclose(s.core.A, core.A, atol=1e-12)
        np.testing.assert_allclose(
            s.linear_form()[2],
            core.linearised(PLANT.gravity_torque_gain)[2] + s.damping_gain_in_use * c_d,
            atol=1e-9,
        )


def run_loop(plants_by_time, duration, seed=0, scheme=None):
    """Single-plant closed loop with a plant change at given times (state carried over)."""
    s = scheme or make_scheme('pd_adaptive_notch', PLANT)
    rng = np.random.default_rng(seed)
    changes = sorted(plants_by_time)
    plant = FlexiblePendulum(plants_by_time[changes[0]], seed=seed)
    plant.reset()
    _, y = plant.measure(0.0)
    s.reset(y, 0.0)
    n = int(round(duration / DT))
    est = np.empty((n, 3))
    switch = {int(round(t / DT)): p for t, p in plants_by_time.items() if t > 0}
    for k in range(n):
        if k in switch:
            x = plant.x.copy()
            plant = FlexiblePendulum(switch[k], seed=seed + k)
            plant.reset(state=x)
        d = EXCITATION_RMS * rng.standard_normal()
        _, y = plant.measure(d)
        u = s.step(y)
        plant.step(u, d)
        est[k] = s.tracker.frequencies_hz
    return s, est


def first_peak_db(scheme, plant):
    cl = closed_loop(scheme, plant)
    assert cl.is_stable
    return analytic_peaks(cl, resonance_bands(plant))[0].magnitude_db


@pytest.mark.parametrize('variant_name', ['frequencies-20%', 'frequencies+20%'])
@pytest.mark.parametrize('seed', [0, 1, 2])
def test_closed_loop_tracks_shifted_plant_and_lowers_the_peak(variant_name, seed):
    """
    The first-mode estimate is within 2 % of the variant's plant resonance (the open-loop
    structural resonance, docs/ADAPTIVE_NOTCH.md) from TRACK_S on; the converged design's first
    peak is lower than the fixed notch's on this variant and at least 6 dB under the fixed
    notch's worst first peak over the ±20 % frequency variants (the robustness requirement).
    """
    variant = VARIANTS[variant_name]
    s, est = run_loop({0.0: variant}, TRACK_S + 3.0, seed=seed)
    true = variant.resonance_freqs_hz[0]
    t = np.arange(len(est)) * DT
    assert np.all(np.abs(est[t >= TRACK_S, 0] / true - 1) < 0.02), est[-1]
    assert s.diagnostics()['damping_locked']
    fixed = make_scheme('pd_notch', PLANT)
    adaptive_db = first_peak_db(s, variant)
    assert adaptive_db < first_peak_db(fixed, variant)
    worst_fixed = max(
        first_peak_db(fixed, VARIANTS[v])
        for v in ('frequencies-20%', 'frequencies+20%', 'first_pair-20%', 'first_pair+20%')
    )
    assert adaptive_db <= worst_fixed - 6.0


def test_closed_loop_first_pair_lower():
    variant = VARIANTS['first_pair-20%']
    s, est = run_loop({0.0: variant}, TRACK_S + 3.0, seed=1)
    t = np.arange(len(est)) * DT
    assert np.all(np.abs(est[t >= TRACK_S, 0] / variant.resonance_freqs_hz[0] - 1) < 0.02), est[-1]


@pytest.mark.parametrize('variant_name', ['frequencies+20%', 'frequencies-20%'])
def test_mid_run_step_of_the_plant_frequencies_is_tracked(variant_name):
    t_change = 10.0
    new_plant = VARIANTS[variant_name]
    s, est = run_loop({0.0: PLANT, t_change: new_plant}, t_change + TRACK_STEP_S + 3, seed=2)
    t = np.arange(len(est)) * DT
    nominal, new = PLANT.resonance_freqs_hz[0], new_plant.resonance_freqs_hz[0]
    assert np.all(np.abs(est[t < t_change, 0] / nominal - 1) < 0.02)
    assert np.all(np.abs(est[t >= t_change + TRACK_STEP_S, 0] / new - 1) < 0.02), est[-1]
    # the retune rate limit holds in closed loop
    rel = np.abs(np.diff(est[:, 0])) / est[:-1, 0]
    assert np.max(rel) <= s.params.max_retune_rate * DT * s.tracker.settings.decimation * (
        1 + 1e-9
    )


def test_noise_only_holds_the_nominal_design():
    """IMU noise alone excites the modes too weakly: no confident peak, estimates held."""
    s = make_scheme('pd_adaptive_notch', PLANT)
    plant = FlexiblePendulum(VARIANTS['frequencies-20%'], seed=4)
    plant.reset()
    _, y = plant.measure(0.0)
    s.reset(y, 0.0)
    for _ in range(15000):
        _, y = plant.measure(0.0)
        plant.step(s.step(y), 0.0)
    np.testing.assert_allclose(s.notch_omegas, s.params.notch_omega, rtol=1e-12)


def test_adaptation_switch_slews_back_to_nominal():
    variant = VARIANTS['first_pair-20%']
    s, _ = run_loop({0.0: variant}, 20.0, seed=3)
    assert abs(s.notch_omegas[0] / s.params.notch_omega[0] - 1) > 0.1
    s.set_adaptation(False)
    assert s.diagnostics()['adapting'] is False
    plant = FlexiblePendulum(variant, seed=9)
    plant.reset()
    for _ in range(3000):  # 3 s: the 20 % way back takes < 1 s at 0.3/s
        _, y = plant.measure(0.0)
        plant.step(s.step(y), 0.0)
    np.testing.assert_allclose(s.notch_omegas, s.params.notch_omega, rtol=0.003)


def test_diagnostics_and_registration():
    assert 'pd_adaptive_notch' in scheme_names() and 'pd_adaptive_notch_daf' in scheme_names()
    s = make_scheme('pd_adaptive_notch_daf', PLANT)
    s.reset(np.zeros(3), 0.0)
    s.step(np.zeros(3))
    d = s.diagnostics()
    assert set(d) >= {'adapting', 'estimates_hz', 'confidence', 'notch_hz', 'damping_locked'}
    assert len(d['estimates_hz']) == 3 and all(0.0 <= c <= 1.0 for c in d['confidence'])
    assert closed_loop(s).is_stable


def test_batch_runs_one_tracker_per_variant():
    s = make_scheme('pd_adaptive_notch', PLANT)
    y = np.zeros((2, 3))
    s.reset(y, 0.0)
    u = s.step(y)
    assert u.shape == (2,) and len(s.diagnostics()) == 2
    assert s.clones[0].tracker is not s.clones[1].tracker


def test_invalid_parameters_rejected():
    s = make_scheme('pd_adaptive_notch', PLANT)
    with pytest.raises(SchemeParameterError, match='confidence_high_db'):
        s.set_parameters(confidence_low_db=12.0, confidence_high_db=6.0)
    with pytest.raises(SchemeParameterError, match='estimator_fft_size'):
        s.set_parameters(estimator_fft_size=100)
    assert s.params.confidence_high_db == 12.0
