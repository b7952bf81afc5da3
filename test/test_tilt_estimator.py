"""The tilt estimator (flexbalance.imu.tilt) against closed forms and kinematics."""

import math

from flexbalance.imu.tilt import TiltError, TiltEstimator, TiltSettings
import numpy as np
import pytest

G, L = 9.81, 0.9


def imu_signals(phi, dphi, ddphi):
    """Return the gyro rate and specific force (tangential, up) of an IMU at L turned by phi."""
    # rigid-body kinematics of a point at L on a link at angle φ, in the link's own axes
    f_t = L * ddphi - G * math.sin(phi)  # tangential: l φ̈ minus gravity's component
    f_u = G * math.cos(phi) - L * dphi**2  # along the torso: gravity minus centripetal
    return dphi, f_t, f_u


def run(est, phi_of_t, n, dt, bias=0.0, acc_bias=0.0):
    """Feed kinematic signals of φ(t) (callable giving φ, φ̇, φ̈); return (φ̂ − φ) per sample."""
    err = []
    for k in range(n):
        phi, dphi, ddphi = phi_of_t(k * dt)
        w, f_t, f_u = imu_signals(phi, dphi, ddphi)
        if k == 0:
            est.reset(w + bias, f_t + acc_bias, f_u, bias=0.0)
        else:
            est.update(w + bias, f_t + acc_bias, f_u)
        err.append(est.angle - phi)
    return np.array(err)


@pytest.mark.parametrize('dt', [1e-3, 2.5e-3, 5e-3])
def test_complementary_within_the_trapezoid_error(dt):
    # ideal signals: H_g (1 + (l/g) Ω²) + H_ω jΩ = 1 up to the trapezoid's frequency warping:
    # it differentiates as s_T = jΩ (1 + ε), ε = (ΩT)²/12 to first order, so the identity
    # (exact at s_T) misses by ε (2 (l/g) Ω² |H_g| + Ω |H_ω|) at most
    est = TiltEstimator(TiltSettings(1.0, 10.0), dt, L, G)
    omega = np.array([0.1, 1.0, 5.0, 20.0, 60.0, 100.0])
    Hg, Hw = est.frequency_response(omega)
    err = np.abs(Hg * (1 + L / G * omega**2) + Hw * 1j * omega - 1)
    eps = (omega * dt) ** 2 / 12
    bound = eps * (2 * L / G * omega**2 * np.abs(Hg) + omega * np.abs(Hw))
    assert np.all(err <= 1.1 * bound + 1e-12), (err, bound)


@pytest.mark.parametrize('with_bias', [True, False])
def test_closed_form_gains_are_the_trapezoid_rule_solved_by_matrices(with_bias):
    # the gains as the docstring writes them, by numpy's inverse of (I − hA)
    dt, k, tb, warp = 1e-3, 3.7, 10.0, 80.0
    est = TiltEstimator(TiltSettings(1.0, tb), dt, L, G, prewarp=warp)
    ki = k / tb if with_bias else 0.0
    h, rho = dt / 2, (warp * dt / 2) / math.tan(warp * dt / 2)
    A, b_theta = np.array([[-k, -1.0], [ki, 0.0]]), np.array([k, -ki])
    inv = np.linalg.inv(np.eye(2) - h * A)
    expected = (
        (inv @ (np.eye(2) + h * A)).ravel(),
        inv @ (h * b_theta),
        inv @ (rho * L / G * b_theta),
        inv @ np.array([h, 0.0]),
    )
    for got, want in zip(est._design(k, with_bias), expected):
        np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-16)


def test_tracks_a_swinging_imu_with_no_lag():
    # 2° at 0.7 Hz plus a 0.05° structural vibration at 12 Hz: the lever term is 10× the angle
    A, W, a, w = math.radians(2), 2 * math.pi * 0.7, math.radians(0.05), 2 * math.pi * 12

    def phi(t):
        return (
            A * math.sin(W * t) + a * math.sin(w * t),
            A * W * math.cos(W * t) + a * w * math.cos(w * t),
            -A * W**2 * math.sin(W * t) - a * w**2 * math.sin(w * t),
        )

    est = TiltEstimator(TiltSettings(1.0, 10.0), 1e-3, L, G)
    err = run(est, phi, 6000, 1e-3)
    assert np.max(np.abs(err)) < 0.1 * a  # during the start-up (gain falling from 1/τ_0)
    assert np.max(np.abs(err[1500:])) < 0.01 * a  # 1 % of the vibration, far below the swing


def test_gyro_bias_is_removed_and_without_bias_estimation_costs_tau_times_bias():
    b = 0.01  # rad/s, a MEMS gyro's bias
    still = lambda t: (0.02, 0.0, 0.0)  # noqa: E731
    est = TiltEstimator(TiltSettings(1.0, 5.0), 1e-3, L, G)
    err = run(est, still, 60000, 1e-3, bias=b)
    assert abs(err[-1]) < 1e-5 and est.bias == pytest.approx(b, rel=1e-3)
    plain = TiltEstimator(TiltSettings(1.0, 0.0), 1e-3, L, G)
    err = run(plain, still, 20000, 1e-3, bias=b)
    assert err[-1] == pytest.approx(1.0 * b, rel=2e-3)  # the closed form τ·b


def test_accelerometer_bias_shows_as_minus_bias_over_g():
    ba = 0.05
    est = TiltEstimator(TiltSettings(1.0, 5.0), 1e-3, L, G)
    err = run(est, lambda t: (0.0, 0.0, 0.0), 60000, 1e-3, acc_bias=ba)
    assert err[-1] == pytest.approx(-math.atan(ba / G), rel=1e-3)


def test_noise_of_the_estimate_is_the_filtered_sensor_noise():
    # white accelerometer noise σ_a: the angle sees σ_a/g through the low-pass H_g, whose
    # noise bandwidth for the first-order part is T/(2τ) of the sample rate
    rng = np.random.default_rng(1)
    dt, sa, tau = 1e-3, 0.041, 0.1  # (a short τ: many independent stretches in the record)
    est = TiltEstimator(TiltSettings(tau, 0.0), dt, L, G)
    est.reset(0.0, 0.0, G)
    out = [est.update(0.0, sa * rng.standard_normal(), G) for _ in range(60000)]
    expected = sa / G * math.sqrt(dt / (2 * tau))
    assert np.std(out[1000:]) == pytest.approx(expected, rel=0.1)


def test_start_up_averages_instead_of_trusting_the_first_sample():
    rng = np.random.default_rng(2)
    est = TiltEstimator(TiltSettings(1.0, 10.0), 1e-3, L, G)
    errs = []
    for trial in range(20):
        est.reset(0.0, 0.04 * rng.standard_normal(), G, bias=0.0)
        for _ in range(300):  # 0.3 s of a still IMU
            est.update(0.0, 0.041 * rng.standard_normal(), G)
        errs.append(est.angle)
    # the first sample keeps a weight τ_0/(τ_0 + t) = 1/7 after 0.3 s (≈ 6e-4 rad of its
    # 4.2e-3), the rest is a running mean: far below trusting one sample
    assert np.std(errs) < 0.25 * 0.041 / G


def test_hold_over_a_gap_keeps_a_still_angle():
    est = TiltEstimator(TiltSettings(1.0, 10.0), 1e-3, L, G)
    run(est, lambda t: (0.05, 0.0, 0.0), 3000, 1e-3)
    before = est.angle
    for _ in range(20):
        est.hold()
    assert est.angle == pytest.approx(before, abs=1e-9)


def test_settings_are_validated():
    with pytest.raises(TiltError, match='time_constant'):
        TiltSettings(0.0)
    with pytest.raises(TiltError, match='bias_time_constant'):
        TiltSettings(1.0, 0.5)
    with pytest.raises(TiltError, match='prewarp'):
        TiltEstimator(TiltSettings(), 1e-3, L, G, prewarp=5000.0)
