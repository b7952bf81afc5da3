"""
Tests of the self-tuning notch schemes (flexbalance.schemes.pd_adaptive_notch, SPEC §2.9).

Independent expectations: the canonical-form Tustin notch of ``filters`` (a second
realisation), the exact response ``e^{jθ}`` the rotated band-pass is built to have, the residue
of the linear model's poles from its eigen-decomposition, the closed-loop eigenvalues (the
damping path must damp the pole it is phased for), the DC steady state of a filter (its output
equals DC gain × input, whatever the coefficients), the fixed ``pd_notch`` scheme as a second
implementation of the notch-only loop, and the plant variants' own resonance frequencies and the
fixed schemes' peaks on them (the issue's done-when criteria).
"""

from __future__ import annotations

import cmath
import math

from flexbalance.analysis.adaptive_robustness import (
    adapted_robust_peaks,
    CONVERGENCE_TIME_S,
    FREQUENCY_VARIANTS,
)
from flexbalance.analysis.closed_loop import closed_loop
from flexbalance.analysis.robustness import analytic_robustness, plant_variants
from flexbalance.model.linear import linear_model
from flexbalance.model.parameters import nominal_parameters
from flexbalance.model.plant import FlexiblePendulum
from flexbalance.schemes import filters, make_scheme, scheme_names, SchemeParameterError
from flexbalance.schemes.modal_filters import mode_residue, svf_notch, svf_rotated_bandpass
from flexbalance.schemes.pd_adaptive_notch import adaptive_parts, work_matrix
import numpy as np
import pytest

PLANT = nominal_parameters()
DT = PLANT.sample_period
VARIANTS = plant_variants(PLANT)
EXCITATION_RMS = 3.0  # N·m, white disturbance torque (the walking-like broadband part)
TRACK_STEP_S = 25.0  # stated: every mode within 2 % (or unconfirmed, wide) this long after a step


def finish(job):
    for _ in job:
        pass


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


@pytest.mark.parametrize('scale', [1.0, 0.8])
def test_mode_residue_equals_the_linear_model_residue(scale):
    """Closed form against the eigen-decomposition of the model (times the half-sample delay)."""
    plant = PLANT.replace(
        resonance_freqs_hz=tuple(f * scale for f in PLANT.resonance_freqs_hz),
        antiresonance_freqs_hz=tuple(f * scale for f in PLANT.antiresonance_freqs_hz),
    )
    lm = linear_model(plant)
    lam, right = np.linalg.eig(lm.A)
    left = np.linalg.inv(right)
    for i, f in enumerate(plant.resonance_freqs_hz):
        k = int(np.argmin(np.abs(lam - complex(0, 2 * math.pi * f))))
        residue = (lm.C[2] @ right[:, k]) * (left[k] @ lm.B[:, 0]) * cmath.exp(-lam[k] * DT / 2)
        got = mode_residue(PLANT, (scale,) * 3, i)
        assert abs(got / residue - 1) < 1e-6


def _mode_pole(cl, f_hz):
    s = np.log(cl.eigenvalues.astype(complex)) / DT
    return s[int(np.argmin(np.abs(s - complex(0, 2 * math.pi * f_hz))))]


@pytest.mark.parametrize('mode', [0, 1, 2])
def test_damping_path_damps_the_mode_it_is_phased_for(mode):
    """
    Adding mode i's damping path moves its closed-loop pole along ``g R_i e^{jθ_i}``.

    That is, by first order ``g |R_i|`` in the direction ``π + θ_offset`` (left, damping):
    direction within 30°, at least 30 % of the first-order size (the notched PD loop around
    the mode changes the sensitivity a little), frequency within 1 %.  On the nominal design
    (adaptation off: every mode narrow and damped, as when tracking at the true frequencies).
    """
    nominal = {'adaptation_enabled': False}
    s0 = make_scheme('pd_adaptive_notch', PLANT,
                     overrides={**nominal, 'damping_gain': (0.0, 0.0, 0.0)})
    gains = [0.0, 0.0, 0.0]
    gains[mode] = 20.0
    s1 = make_scheme('pd_adaptive_notch', PLANT,
                     overrides={**nominal, 'damping_gain': tuple(gains)})
    f = PLANT.resonance_freqs_hz[mode]
    p0, p1 = _mode_pole(closed_loop(s0), f), _mode_pole(closed_loop(s1), f)
    offset = math.radians(s1.params.damping_phase_offset_deg[mode])
    predicted = gains[mode] * abs(mode_residue(PLANT, (1.0,) * 3, mode)) * cmath.exp(
        1j * (math.pi + offset)
    )
    shift = p1 - p0
    assert abs(cmath.phase(shift / predicted)) < math.radians(30)
    assert abs(shift) > 0.3 * abs(predicted) and shift.real < 0
    assert abs(p1.imag / p0.imag - 1) < 0.01


def test_notch_only_loop_equals_fixed_pd_notch():
    """The nominal design without damping is pd_notch; so is the prior design at its widths."""
    fixed = make_scheme('pd_notch', PLANT, 'tuned')  # 3000/600, D_N (0.1, 0.15, 0.15)
    adaptive = make_scheme('pd_adaptive_notch', PLANT, 'notch_only',
                           overrides={'adaptation_enabled': False})
    prior = make_scheme('pd_adaptive_notch', PLANT, 'notch_only',
                        overrides={'prior_notch_damping': (0.1, 0.15, 0.15)})
    f = np.linspace(0.1, 30, 300) * 2 * math.pi
    for inp in ('d', 'phi_des'):
        np.testing.assert_allclose(
            closed_loop(adaptive).frequency_response(f, inp),
            closed_loop(fixed).frequency_response(f, inp),
            rtol=1e-8,
        )
        np.testing.assert_allclose(
            closed_loop(prior).frequency_response(f, inp),
            closed_loop(fixed).frequency_response(f, inp),
            rtol=1e-8,
        )


def test_retune_moves_no_state_and_no_torque():
    """
    At a DC steady state the SVF states do not depend on the filter coefficients.

    So a retune (10 % lower notches, then wide notches and no damping) leaves the command as it
    was (no probe here: it would move the command on its own).
    """
    s = make_scheme('pd_adaptive_notch', PLANT, overrides={'probe_rms': 0.0})
    y = np.array([math.radians(1.0), 0.0, 0.0])
    s.reset(y, 0.0)
    for _ in range(3000):
        u0 = s.step(y)
    for wide, damped in [((False,) * 3, (True,) * 3), ((True,) * 3, (False,) * 3)]:
        finish(s._retune_job(s.notch_omegas * 0.9, wide, damped))
        u1 = s.step(y)
        assert abs(u1 - u0) < 1e-9 * max(1.0, abs(u0))
    np.testing.assert_allclose(s.notch_omegas, np.asarray(s.params.notch_omega) * 0.81)


@pytest.mark.parametrize('name', ['pd_adaptive_notch', 'pd_adaptive_notch_daf'])
def test_staged_retune_equals_a_one_call_design(name):
    """
    The staged retune, swapped in whole, is the design made in one call.

    Work matrix and linear form, through successive retunes and mode states.
    """
    s = make_scheme(name, PLANT)
    nominal = np.asarray(s.params.notch_omega)
    cases = [
        ([0.8, 0.85, 0.9], (False, False, True), (True, True, False)),
        ([1.2, 1.1, 1.05], (True, True, True), (False, False, False)),
        ([0.95, 1.0, 1.3], (False,) * 3, (True,) * 3),
    ]
    for scale, wide, damped in cases:
        omegas = tuple(nominal * scale)
        finish(s._retune_job(omegas, wide, damped))
        core, c_d, d_d = adaptive_parts(s.params, omegas, PLANT, DT, wide, damped)
        np.testing.assert_allclose(s._M, work_matrix(core, c_d, d_d), rtol=0, atol=1e-12)
        np.testing.assert_allclose(
            s.linear_form()[2],
            core.linearised(PLANT.gravity_torque_gain)[2] + s.damping_gain_in_use * c_d,
            atol=1e-9,
        )


def run_loop(plants_by_time, duration, seed=0, scheme=None, excitation=EXCITATION_RMS):
    """Single-plant noisy closed loop, plant changes at given times (state carried over)."""
    s = scheme or make_scheme('pd_adaptive_notch', PLANT)
    rng = np.random.default_rng(seed)
    plant = FlexiblePendulum(plants_by_time[0.0], seed=seed)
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
        d = excitation * rng.standard_normal()
        _, y = plant.measure(d)
        plant.step(s.step(y), d)
        est[k] = s.tracker.frequencies_hz
    return s, est


def tracked_or_wide(diag, true_hz):
    """Every mode: confident within 2 % of its resonance, or unconfirmed with its wide notch."""
    err = np.abs(np.asarray(diag['estimates_hz']) / np.asarray(true_hz) - 1)
    return all(
        (ok and e < 0.02 and not w) or (not ok and w)
        for ok, e, w in zip(diag['confident'], err, diag['wide'])
    )


@pytest.mark.slow
@pytest.mark.parametrize('seed', [0, 1, 2])
def test_done_when_all_modes_tracked_and_peaks_below_the_fixed_schemes(seed):
    """
    Track every mode and beat the fixed schemes on the ±20 % frequency and first-pair variants.

    One batch run of CONVERGENCE_TIME_S: every mode confident within 2 % or unconfirmed with a
    wide notch;
    the worst first peak ≥ 6 dB below the best fixed scheme's (pd_notch_daf/tuned), the worst
    second and third no worse than the fixed notch's (pd_notch/tuned).
    """
    variants = {v: VARIANTS[v] for v in FREQUENCY_VARIANTS}
    res = adapted_robust_peaks(make_scheme('pd_adaptive_notch', PLANT), variants, seed=seed)
    for v, st in res['states'].items():
        assert tracked_or_wide(st, VARIANTS[v].resonance_freqs_hz), (v, st)
    adapted = res['summary'].max_db
    fixed = analytic_robustness(make_scheme('pd_notch', PLANT, 'tuned'), variants).max_db
    best_fixed = analytic_robustness(make_scheme('pd_notch_daf', PLANT, 'tuned'),
                                     variants).max_db
    assert not res['summary'].unstable
    assert adapted[0] <= best_fixed[0] - 6.0
    assert adapted[1] <= fixed[1] and adapted[2] <= fixed[2]
    assert res['settings']['duration_s'] == CONVERGENCE_TIME_S


@pytest.mark.slow
def test_mid_run_step_of_the_plant_frequencies_is_tracked():
    t_change = 20.0
    new = VARIANTS['frequencies-20%']
    s, est = run_loop({0.0: PLANT, t_change: new}, t_change + TRACK_STEP_S, seed=2)
    t = np.arange(len(est)) * DT
    before = est[(t > 18.0) & (t < t_change)]
    assert np.all(np.abs(before / PLANT.resonance_freqs_hz - 1) < 0.02)
    assert s.tracker.changes >= 1
    assert tracked_or_wide(s.diagnostics(), new.resonance_freqs_hz), s.diagnostics()
    rel = np.abs(np.diff(est, axis=0)) / est[:-1]  # the slew-rate limit holds in closed loop
    assert np.max(rel) <= s.params.max_retune_rate * DT * s.tracker.settings.decimation * (
        1 + 1e-9
    )
    # and with adaptation off the notches slew back to the nominal design
    s.set_adaptation(False)
    assert s.diagnostics()['adapting'] is False
    s, _ = run_loop({0.0: new}, 3.0, seed=9, scheme=s)
    np.testing.assert_allclose(s.notch_omegas, s.params.notch_omega, rtol=0.003)
    assert not any(s.diagnostics()['wide'])


def test_without_probe_the_modes_end_unconfirmed_with_wide_notches():
    """
    No probe, no estimate: after confirm_time every notch is wide.

    At its nominal place, and the first mode's damping has ramped to zero.
    """
    s = make_scheme('pd_adaptive_notch', PLANT, overrides={'probe_rms': 0.0, 'confirm_time': 1.0})
    s, _ = run_loop({0.0: VARIANTS['frequencies-20%']}, 18.0, seed=4, scheme=s)
    d = s.diagnostics()
    assert d['wide'] == [True, True, True] and not any(d['confident'])
    assert d['damping_gain'] == 0.0
    np.testing.assert_allclose(s.notch_omegas, s.params.notch_omega, rtol=1e-12)


def test_diagnostics_and_registration():
    assert 'pd_adaptive_notch' in scheme_names() and 'pd_adaptive_notch_daf' in scheme_names()
    s = make_scheme('pd_adaptive_notch_daf', PLANT)
    s.reset(np.zeros(3), 0.0)
    s.step(np.zeros(3))
    d = s.diagnostics()
    assert set(d) >= {'adapting', 'estimates_hz', 'confidence', 'notch_hz', 'confident', 'wide'}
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
    with pytest.raises(SchemeParameterError, match='notch_omega'):
        s.set_parameters(notch_omega=(98.65, 86.71, 61.58))
    with pytest.raises(SchemeParameterError, match='probe_rms'):
        s.set_parameters(probe_rms=-1.0)
    with pytest.raises(SchemeParameterError, match='damping_gain'):
        s.set_parameters(damping_gain=(1.0, 2.0))
    assert s.params.probe_rms == 4.0
