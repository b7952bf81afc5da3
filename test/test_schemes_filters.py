"""
Tests of the filter-based schemes (SPEC §2.2–2.5) and their discretisation helpers.

Expectations are independent of the code under test: continuous transfer functions evaluated
directly, the analytic peak of a 2nd-order low-pass, direct formulas for DAF, the discrete
Lyapunov equation for the noise-driven jitter, single runs versus a batched run.
"""

from __future__ import annotations

import math

from flexbalance.analysis.closed_loop import closed_loop
from flexbalance.analysis.requirements import REQUIREMENTS
from flexbalance.analysis.time_domain import impulse_metrics, step_metrics
from flexbalance.model.linear import linear_model, zoh
from flexbalance.model.parameters import nominal_parameters
from flexbalance.schemes import filters, make_scheme, scheme_names, SchemeParameterError
from flexbalance.schemes.pd_daf import PdDaf
from flexbalance.schemes.pd_notch import PdNotch, PdNotchDaf
from flexbalance.schemes.pd_resonant import PdResonant
from flexbalance.simulation.scenarios import impulse_scenario, step_scenario
from flexbalance.simulation.simulator import simulate
import numpy as np
import pytest
import scipy.linalg
from scipy.optimize import minimize_scalar

PLANT = nominal_parameters()
DT = PLANT.sample_period
SCHEMES = [PdDaf, PdResonant, PdNotch, PdNotchDaf]
OMEGA_N = (61.58, 86.71, 98.65)
DAMPING_N = (0.15, 0.8, 0.8)
ALL_PRESETS = [(cls, preset) for cls in SCHEMES for preset in cls.presets]
# SPEC §4 requirements (the limits are stated once, in flexbalance.analysis.requirements)
REQ_T5, REQ_OVERSHOOT, REQ_PHI_MIN, REQ_PHI_MAX, REQ_BANDWIDTH_HZ = (
    REQUIREMENTS[name].limit
    for name in (
        'settling_time_s',
        'overshoot_pct',
        'impulse_min_deg',
        'impulse_max_deg',
        'bandwidth_hz',
    )
)


def continuous_notch_cascade(omega, depth=0.0):
    s = 1j * np.asarray(omega, dtype=float)
    g = np.ones_like(s)
    for w, d in zip(OMEGA_N, DAMPING_N):
        g *= (s**2 + 2 * depth * d * w * s + w**2) / (s**2 + 2 * d * w * s + w**2)
    return g


def discrete_cascade(depth=0.0, omegas=OMEGA_N, dampings=DAMPING_N):
    return filters.cascade(
        [filters.notch_section(w, d, depth, DT) for w, d in zip(omegas, dampings)]
    )


def tf_from_abcd(sec, omega):
    """H(z) = C (zI − A)⁻¹ B + D computed here (not with filters.frequency_response)."""
    out = []
    for w in np.atleast_1d(omega):
        z = np.exp(1j * w * DT)
        out.append(sec.C @ np.linalg.inv(z * np.eye(sec.n_states) - sec.A) @ sec.B + sec.D)
    return np.array(out)


# ---- discretisation -------------------------------------------------------------------------
def test_notch_cascade_dc_gain_and_depth():
    sec = discrete_cascade()
    assert sec.n_states == 6
    assert abs(abs(tf_from_abcd(sec, [0.0])[0]) - 1.0) < 1e-9
    at_notches = np.abs(tf_from_abcd(sec, OMEGA_N))
    assert np.all(20 * np.log10(at_notches) <= -40.0)
    # finite depth: with pre-warping each section is exactly g_min at its own ω_N, so the
    # cascade there is g_min times the other two continuous notches, each evaluated at its
    # own warped frequency s = j c_k tan(ωT/2)
    g_min = 0.05
    sec = discrete_cascade(g_min)
    for i, w in enumerate(OMEGA_N):
        others = 1.0
        for k, (wn, d) in enumerate(zip(OMEGA_N, DAMPING_N)):
            if k != i:
                sk = 1j * wn / math.tan(wn * DT / 2) * math.tan(w * DT / 2)
                others *= abs(
                    (sk**2 + 2 * g_min * d * wn * sk + wn**2) / (sk**2 + 2 * d * wn * sk + wn**2)
                )
        assert abs(tf_from_abcd(sec, [w])[0]) == pytest.approx(g_min * others, rel=1e-7)


def test_notch_cascade_matches_continuous():
    sec = discrete_cascade()
    omega = np.array([1.0, 5.0, 10.0, 20.0, 30.0])
    # Tustin identity: the discrete response at Ω equals the continuous one at the warped
    # frequency c·tan(ΩT/2) — for a cascade each section has its own c
    warped = np.ones(len(omega), dtype=complex)
    for w, d in zip(OMEGA_N, DAMPING_N):
        c = w / math.tan(w * DT / 2)
        s = 1j * c * np.tan(omega * DT / 2)
        warped *= (s**2 + w**2) / (s**2 + 2 * d * w * s + w**2)
    np.testing.assert_allclose(tf_from_abcd(sec, omega), warped, rtol=1e-9)
    # against G_N(jΩ) itself: the warp shifts frequency by ≈ (Ω² − ω_N²) T²/12 ≤ 8.2e-4
    # (relative) for Ω ≤ 30 rad/s; below 30 rad/s |d ln G / d ln Ω| < 1.2 for these notches,
    # so the relative error is below 1.2 · 8.2e-4 ≈ 1e-3
    np.testing.assert_allclose(
        tf_from_abcd(sec, omega), continuous_notch_cascade(omega), rtol=1.2e-3
    )
    # and at the notch frequencies the discrete cascade is as deep as the continuous one (0)
    assert np.all(np.abs(tf_from_abcd(sec, OMEGA_N)) < 1e-9)


def test_frequency_response_helper_agrees():
    sec = discrete_cascade(0.1)
    w = np.linspace(0.0, 300.0, 37)
    np.testing.assert_allclose(
        filters.frequency_response(sec, w), tf_from_abcd(sec, w), rtol=1e-12, atol=1e-14
    )


@pytest.mark.parametrize(
    'omega, damping, gain', [(61.58, 0.1, 7.0), (86.71, 0.2, 3.0), (98.65, 0.8, 2.0)]
)
def test_resonant_section_peak(omega, damping, gain):
    sec = filters.scaled(filters.lowpass_section(omega, damping, DT), -gain)

    def mag(w):
        return abs(tf_from_abcd(sec, [w])[0])

    # at its own frequency, exactly the continuous value −g/(2jD)
    assert mag(omega) == pytest.approx(gain / (2 * damping), rel=1e-9)
    assert abs(tf_from_abcd(sec, [0.0])[0] + gain) < 1e-9 * gain  # static gain −g
    if damping < 1 / math.sqrt(2):
        # continuous peak of ω²/(s²+2Dωs+ω²): at ω√(1−2D²), value 1/(2D√(1−D²)).  Tustin maps
        # the jω axis onto the unit circle, so the discrete peak has the same height, at the
        # frequency Ω_p with c·tan(Ω_p T/2) = ω√(1−2D²)
        c = omega / math.tan(omega * DT / 2)
        expected_at = 2 / DT * math.atan(omega * math.sqrt(1 - 2 * damping**2) / c)
        res = minimize_scalar(
            lambda w: -mag(w),
            bounds=(0.5 * omega, 1.2 * omega),
            method='bounded',
            options={'xatol': 1e-6},
        )
        assert res.x == pytest.approx(expected_at, rel=1e-4)  # optimiser resolution ~1e-5
        assert -res.fun == pytest.approx(
            gain / (2 * damping * math.sqrt(1 - damping**2)), rel=1e-8
        )
        # and the continuous peak location itself (warp ≈ 1e-4 relative here)
        assert res.x == pytest.approx(omega * math.sqrt(1 - 2 * damping**2), rel=1e-3)
    else:
        # D ≥ 1/√2: no resonant peak, monotone decreasing from |G(0)| = g
        w = np.linspace(0.0, 3 * omega, 200)
        m = np.abs(tf_from_abcd(sec, w))
        assert np.all(np.diff(m) < 0)


def test_resonant_bank_is_parallel_sum():
    s = PdResonant(PLANT)
    p = s.params
    w = np.array([3.0, 61.58, 80.0, 98.65, 150.0])
    expected = sum(
        -g * tf_from_abcd(filters.lowpass_section(om, d, DT), w)
        for om, d, g in zip(p.resonant_omega, p.resonant_damping, p.resonant_gain)
    )
    A, B, C, D = s.linear_form()
    # a_m → u of the scheme's own linear core (what step() runs)
    got = [
        C @ np.linalg.solve(np.exp(1j * x * DT) * np.eye(A.shape[0]) - A, B[:, 2]) + D[2]
        for x in w
    ]
    np.testing.assert_allclose(np.array(got), p.acceleration_sign * expected, rtol=1e-9)


def test_notch_scheme_core_is_pd_on_filtered_signals():
    s = PdNotchDaf(PLANT)
    p = s.params
    A, B, C, D = s.linear_form()
    w = np.array([2.0, 40.0, 75.0, 120.0])
    Hd = tf_from_abcd(discrete_cascade(p.notch_depth, p.notch_omega, p.notch_damping), w)
    mgl = PLANT.gravity_torque_gain
    for k, x in enumerate(w):
        z = np.exp(1j * x * DT)
        res = [C @ np.linalg.solve(z * np.eye(A.shape[0]) - A, B[:, j]) + D[j] for j in range(5)]
        assert res[0] == pytest.approx(-(p.k_p + mgl) * Hd[k], rel=1e-8)  # gravity on φ_f
        assert res[1] == pytest.approx(-p.k_d * Hd[k], rel=1e-8)
        assert res[2] == pytest.approx(-p.acceleration_sign * p.k_a, rel=1e-12)  # unfiltered a_m
        assert res[3] == pytest.approx(p.k_p, rel=1e-12)


# ---- DAF --------------------------------------------------------------------------------------
@pytest.mark.parametrize('sign', [1.0, -1.0])
def test_daf_command_formula(sign):
    s = PdDaf(PLANT, PdDaf.Parameters(k_p=2100.0, k_d=350.0, k_a=7.5, acceleration_sign=sign))
    rng = np.random.default_rng(3)
    mgl = PLANT.gravity_torque_gain

    def formula(y, r):
        return (
            s.params.k_d * (r[1] - y[1])
            + s.params.k_p * (r[0] - y[0])
            - sign * s.params.k_a * y[2]
            - mgl * math.sin(y[0])
        )

    y0, r0 = rng.normal(size=3) * [0.01, 0.05, 1.0], np.zeros(2)
    s.reset(y0, formula(y0, r0), r0)  # last command = own output → no bumpless offset
    for _ in range(50):
        y = rng.normal(size=3) * [0.01, 0.05, 2.0]
        r = rng.normal(size=2) * [0.01, 0.02]
        expected = float(np.clip(formula(y, r), -PLANT.torque_max, PLANT.torque_max))
        assert s.step(y, r) == pytest.approx(expected, rel=1e-12, abs=1e-9)


# ---- closed loop ------------------------------------------------------------------------------
@pytest.mark.parametrize('cls, preset', ALL_PRESETS, ids=[f'{c.name}-{p}' for c, p in ALL_PRESETS])
def test_closed_loop_stability(cls, preset):
    cl = closed_loop(cls(PLANT, cls.preset_parameters(preset)))
    if preset in getattr(cls, 'unstable_presets', ()):
        assert not cl.is_stable  # documented as unstable in docs/schemes_filters.md
    else:
        assert cl.is_stable


def test_config_sections_load():
    from flexbalance.schemes import scheme_parameters_from_config

    for cls in SCHEMES:
        assert scheme_parameters_from_config(cls.name) == cls.preset_parameters(cls.default_preset)


def test_registered():
    names = scheme_names()
    for cls in SCHEMES:
        assert cls.name in names
        assert cls.hand_default() == ('tuned' if 'tuned' in cls.presets else 'source')
        assert cls.default_preset in ('robust', cls.hand_default())  # robust: the tuner's
        assert make_scheme(cls.name, PLANT).params == cls.preset_parameters(cls.default_preset)


def noise_driven_std(scheme):
    """
    Return the stationary std (rad) of the ideal φ_m driven by the IMU noise.

    The quantisation of φ_m is added as uniform noise Δ²/12, valid because the noise σ ≈ 0.43Δ
    dithers it; the std follows from the discrete Lyapunov equation of the linear closed loop
    with the noise entering the controller.
    """
    lm = linear_model(PLANT)
    Ad, Bd = zoh(lm.A, lm.B, DT)
    bu = Bd[:, 0]
    Ac, Bc, Cc, Dc = scheme.linear_form()
    n = Ac.shape[0]
    cl = closed_loop(scheme)
    Bn = np.vstack([np.outer(bu, Dc[:3]), Bc[:, :3]])  # (9+n, 3)
    var = np.array(PLANT.imu.noise_variance) + np.array(PLANT.imu.quantisation) ** 2 / 12
    X = scipy.linalg.solve_discrete_lyapunov(cl.A, Bn @ np.diag(var) @ Bn.T, method='bilinear')
    c = cl.C[0]
    assert Bn.shape == (9 + n, 3)
    return math.sqrt(c @ X @ c)


@pytest.mark.parametrize('cls', SCHEMES, ids=[c.name for c in SCHEMES])
def test_noisy_plant_upright_from_tilt(cls):
    s = make_scheme(cls.name, PLANT)
    res = simulate(PLANT, s, n_samples=5000, initial_tilt=math.radians(2.0), seed=11)
    phi = res.y_ideal[:, 0]
    assert np.all(np.abs(res.phi) < math.radians(5.0))  # never falls
    sigma = noise_driven_std(s)
    assert 0 < sigma < math.radians(0.05)
    tail = phi[res.t >= 4.0]
    # last second: the 2° transient has decayed (closed-loop time constants < 0.5 s), the rest
    # is noise-driven jitter — Gaussian, so |φ_m| < 6σ on every sample with overwhelming odds
    assert np.max(np.abs(tail)) < 6 * sigma
    assert abs(np.mean(tail)) < 3 * sigma


def bandwidth_hz(scheme):
    cl = closed_loop(scheme)
    g0 = abs(cl.dc_gain('phi_des', 'phi_m'))
    w = np.logspace(-1, 3, 2000)
    g = np.abs(cl.frequency_response(w, 'phi_des', 'phi_m'))
    i = int(np.nonzero(g < g0 / 10 ** (3 / 20))[0][0])
    lo, hi = w[i - 1], w[i]
    for _ in range(30):
        mid = math.sqrt(lo * hi)
        if abs(cl.frequency_response([mid], 'phi_des', 'phi_m')[0]) < g0 / 10 ** (3 / 20):
            hi = mid
        else:
            lo = mid
    return hi / (2 * math.pi)


@pytest.mark.parametrize(
    'cls',
    [
        # the box's disk margin and φ_i,max exclude each other for pd_daf's three gains; its
        # default is the robust preset (docs/TUNING.md, "Which preset is the default")
        pytest.param(PdDaf, marks=pytest.mark.xfail(reason='robust default: φ_i,max 1.92°',
                                                    strict=True)),
        PdResonant, PdNotch, PdNotchDaf,
    ],
    ids=[c.name for c in SCHEMES],
)
def test_default_preset_meets_requirements(cls):
    s = make_scheme(cls.name, PLANT)
    sc = step_scenario(dt=DT)
    r = simulate(PLANT, s, sc, ideal_sensor=True)
    sm = step_metrics(r.t, r.y_ideal[:, 0], sc.event_time, 0.0, sc.amplitude)
    ic = impulse_scenario(dt=DT)
    r = simulate(PLANT, make_scheme(cls.name, PLANT), ic, ideal_sensor=True)
    im = impulse_metrics(r.t, r.y_ideal[:, 0], r.u, ic.event_time, PLANT.torque_max)
    assert sm.settling_time_s <= REQ_T5
    assert sm.overshoot_pct < REQ_OVERSHOOT
    assert im.impulse_min_deg > REQ_PHI_MIN
    assert im.impulse_max_deg < REQ_PHI_MAX
    assert bandwidth_hz(s) > REQ_BANDWIDTH_HZ


# ---- parameters -------------------------------------------------------------------------------
BAD = [
    (PdDaf, {'k_a': -1.0}, 'k_a'),
    (PdDaf, {'k_p': -5.0}, 'k_p'),
    (PdDaf, {'acceleration_sign': 0.5}, 'acceleration_sign'),
    (PdResonant, {'resonant_gain': (1.0, -2.0, 0.0)}, 'resonant_gain[1]'),
    (PdResonant, {'resonant_damping': (0.1, 0.0, 0.8)}, 'resonant_damping[1]'),
    (PdResonant, {'resonant_omega': (61.58, 86.71, math.pi / DT)}, 'resonant_omega[2]'),
    (PdResonant, {'resonant_omega': (61.58, float('nan'), 98.65)}, 'resonant_omega[1]'),
    (PdNotch, {'notch_depth': 1.0}, 'notch_depth'),
    (PdNotch, {'notch_depth': -0.1}, 'notch_depth'),
    (PdNotch, {'notch_damping': (-0.15, 0.8, 0.8)}, 'notch_damping[0]'),
    (PdNotch, {'notch_omega': (4000.0, 86.71, 98.65)}, 'notch_omega[0]'),
    (PdNotchDaf, {'k_d': -1.0}, 'k_d'),
    (PdNotchDaf, {'notch_omega': (61.58, 86.71, 3200.0)}, 'notch_omega[2]'),
]


@pytest.mark.parametrize('cls, change, name', BAD, ids=[f'{c.name}-{n}' for c, _, n in BAD])
def test_invalid_parameters_rejected_and_old_design_kept(cls, change, name):
    running = cls(PLANT)
    reference = cls(PLANT)
    rng = np.random.default_rng(5)
    ys = rng.normal(size=(40, 3)) * [0.005, 0.02, 0.5]
    for s in (running, reference):
        s.reset(ys[0], 1.0)
    for y in ys[:20]:
        assert running.step(y) == reference.step(y)
    with pytest.raises(SchemeParameterError, match=re_escape(name)):
        running.set_parameters(**change)
    with pytest.raises(SchemeParameterError, match=re_escape(name)):
        cls(PLANT, cls.Parameters().replace(**change))
    assert running.params == reference.params
    for y in ys[20:]:
        assert running.step(y) == reference.step(y)


def re_escape(text):
    import re

    return re.escape(text)


def test_batched_equals_single_runs():
    variants = [PLANT, PLANT.replace(length=0.95), PLANT.replace(inertia_cog=9.0)]
    sc = impulse_scenario(dt=DT, observe=1.0)
    batch = simulate(variants, make_scheme('pd_notch_daf', PLANT), sc, ideal_sensor=True)
    for v, p in enumerate(variants):
        single = simulate(p, make_scheme('pd_notch_daf', PLANT), sc, ideal_sensor=True)
        np.testing.assert_allclose(batch.u[:, v], single.u, rtol=1e-10, atol=1e-9)
        np.testing.assert_allclose(batch.y_ideal[:, v], single.y_ideal, rtol=1e-10, atol=1e-12)
