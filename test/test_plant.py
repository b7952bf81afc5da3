"""Nonlinear sampled plant and IMU (SPEC §1.2, §1.5): integration accuracy, physics, noise."""

import math

from flexbalance.model import (
    ContinuousPlant,
    FlexiblePendulum,
    ImuParameters,
    linear_model,
    nominal_parameters,
    zoh,
)
import numpy as np
import pytest
from scipy.integrate import solve_ivp

P = nominal_parameters()
IDEAL = P.replace(imu=ImuParameters(ideal=True))


def _reference_solution(params, x0, inputs, dist, dt):
    """Adaptive RK (DOP853, tight tolerance) over each sample with inputs held."""
    cp = ContinuousPlant(params)
    x = np.array(x0, dtype=float)
    out = [x.copy()]
    for u, d in zip(inputs, dist):
        sol = solve_ivp(
            lambda t, s: cp.derivatives(s, u, d),
            (0.0, dt),
            x,
            method='DOP853',
            rtol=1e-11,
            atol=1e-13,
        )
        x = sol.y[:, -1]
        out.append(x.copy())
    return np.array(out)


def test_sampled_plant_matches_adaptive_ode_solver_at_large_angles():
    rng = np.random.default_rng(3)
    n = 200
    u = np.repeat(rng.uniform(-150, 150, n // 10), 10)  # saturates at times
    d = np.repeat(rng.uniform(-50, 50, n // 10), 10)
    plant = FlexiblePendulum(IDEAL)
    plant.reset(tilt=math.radians(15.0), rate=0.3)
    x0 = plant.x.copy()
    xs = [x0]
    for uk, dk in zip(u, d):
        xs.append(plant.step(uk, dk).copy())
    xs = np.array(xs)
    ref = _reference_solution(IDEAL, x0, u, d, P.sample_period)
    # the linear part is exact; only the midpoint quadrature of m g l (sin φ − φ) errs:
    # at 15–21° over 0.2 s that stays below 1e-7 of each state's range (measured ≈ 2e-8)
    relative_error = np.abs(xs - ref).max(axis=0) / np.abs(ref).max(axis=0)
    assert np.all(relative_error < 1e-7), relative_error


def test_outputs_match_continuous_output_equations():
    plant = FlexiblePendulum(IDEAL)
    plant.reset(tilt=0.2, rate=-0.4, torque=30.0)
    for k in range(50):
        plant.step(100 * math.sin(0.3 * k), 5.0)
    cp = ContinuousPlant(IDEAL)
    np.testing.assert_allclose(
        plant.ideal_outputs(7.0), cp.outputs(plant.x, 0.0, 7.0), rtol=1e-9, atol=1e-12
    )


def test_small_angle_nonlinear_and_linear_simulations_agree():
    lm = linear_model(P)
    Ad, Bd = zoh(lm.A, lm.B, P.sample_period)
    plant = FlexiblePendulum(IDEAL)
    tilt = math.radians(0.1)
    plant.reset(tilt=tilt)
    x_lin = plant.x.copy()
    rng = np.random.default_rng(0)
    max_dev, max_phi = 0.0, 0.0
    for k in range(500):
        u = -2000 * plant.x[1] - 300 * plant.x[2] + rng.normal(0, 1)  # keep it near upright
        y_nl = plant.ideal_outputs(0.0)
        y_lin = lm.C @ x_lin
        max_dev = max(max_dev, abs(y_nl[0] - y_lin[0]))
        max_phi = max(max_phi, abs(y_lin[0]))
        x_lin = Ad @ x_lin + Bd[:, 0] * u
        plant.step(u, 0.0)
    # sin φ − φ ≈ −φ³/6: relative deviation of order φ²/6 ≈ 5e-7 at 0.1°
    assert max_dev < 1e-5 * max_phi


def test_uncontrolled_pendulum_falls_at_the_unstable_pole_rate():
    lam = math.sqrt(P.gravity_torque_gain / P.inertia_joint)
    plant = FlexiblePendulum(IDEAL)
    phi0 = 1e-5
    plant.reset(tilt=phi0)
    t = np.arange(1, 1501) * P.sample_period
    phi = np.array([plant.step(0.0, 0.0)[1] for _ in t])
    # linear regime (φ ≤ 1e-3 rad): φ(t) = φ0 cosh(λ t)
    np.testing.assert_allclose(phi, phi0 * np.cosh(lam * t), rtol=1e-5)
    rate = np.polyfit(t[-500:], np.log(phi[-500:]), 1)[0]
    assert rate == pytest.approx(lam, rel=2e-3)


def test_saturated_actuator_never_delivers_more_than_t_max():
    plant = FlexiblePendulum(IDEAL)
    rng = np.random.default_rng(1)
    taus = []
    for _ in range(20):
        request = rng.choice([-1e4, 1e4, 500.0, -300.0])  # held 0.2 s ≈ 6 T_act
        for _ in range(200):
            plant.step(request, rng.normal(0, 100))
            taus.append(plant.x[0])
    assert np.max(np.abs(taus)) <= P.torque_max * (1 + 1e-12)
    assert np.max(np.abs(taus)) > 0.99 * P.torque_max  # and it does reach it


def test_actuator_lag_is_first_order_with_time_constant():
    plant = FlexiblePendulum(IDEAL)
    n = 35  # one time constant
    for _ in range(n):
        plant.step(50.0, 0.0)
    assert plant.x[0] == pytest.approx(50.0 * (1 - math.exp(-1.0)), rel=1e-9)


def test_noise_statistics_match_configured_variances():
    var = np.array(P.imu.noise_variance)
    params = P.replace(imu=ImuParameters(noise_variance=tuple(var), quantisation=(0, 0, 0)))
    plant = FlexiblePendulum(params, seed=42)
    n = 20000
    samples = np.array([plant.measure(0.0)[1] - plant.ideal_outputs(0.0) for _ in range(n)])
    sample_var = samples.var(axis=0, ddof=1)
    # variance estimate of n Gaussian samples has relative std sqrt(2/(n−1)) ≈ 1 %; allow 5σ
    np.testing.assert_allclose(sample_var, var, rtol=5 * math.sqrt(2 / (n - 1)))
    assert np.abs(samples.mean(axis=0)).max() < 5 * np.sqrt(var / n).max()
    # white: lag-1 autocorrelation near zero
    for j in range(3):
        r1 = np.corrcoef(samples[:-1, j], samples[1:, j])[0, 1]
        assert abs(r1) < 5 / math.sqrt(n)


def test_quantisation_interval_is_the_configured_one():
    plant = FlexiblePendulum(P, seed=7)
    plant.reset(tilt=0.0123)
    q = np.array(P.imu.quantisation)
    ys = np.array([plant.measure(0.0)[1] for _ in range(500)])
    for j in (0, 2):
        steps = ys[:, j] / q[j]
        np.testing.assert_allclose(steps, np.round(steps), atol=1e-6)
        # more than one level is visited (noise spans several intervals)
        assert len(np.unique(np.round(steps))) > 2
    # quantisation error alone is at most Δ/2
    params = P.replace(imu=ImuParameters(noise_variance=(0, 0, 0)))
    plant = FlexiblePendulum(params)
    plant.reset(tilt=0.0123)
    y_ideal, y = plant.measure(0.0)
    assert np.all(np.abs(y - y_ideal) <= q / 2 + 1e-15)


def test_noise_is_reproducible_for_a_seed_and_differs_between_seeds():
    a = FlexiblePendulum(P, seed=5)
    b = FlexiblePendulum(P, seed=5)
    c = FlexiblePendulum(P, seed=6)
    ya = np.array([a.measure()[1] for _ in range(100)])
    yb = np.array([b.measure()[1] for _ in range(100)])
    yc = np.array([c.measure()[1] for _ in range(100)])
    assert np.array_equal(ya, yb)
    assert not np.array_equal(ya, yc)


def test_batched_variants_equal_individual_runs():
    variants = [IDEAL, IDEAL.replace(length=0.8), IDEAL.replace(inertia_cog=12.0)]
    batch = FlexiblePendulum(variants)
    batch.reset(tilt=0.05)
    singles = [FlexiblePendulum(v) for v in variants]
    for s in singles:
        s.reset(tilt=0.05)
    rng = np.random.default_rng(2)
    for _ in range(300):
        u = rng.uniform(-100, 100, 3)
        yb = batch.ideal_outputs(1.0)
        for i, s in enumerate(singles):
            np.testing.assert_allclose(yb[i], s.ideal_outputs(1.0), rtol=1e-12, atol=1e-15)
            s.step(u[i], 1.0)
        batch.step(u, 1.0)
    np.testing.assert_allclose(batch.x, np.array([s.x for s in singles]), rtol=1e-12, atol=1e-15)


def test_reset_starts_with_structure_at_rest():
    plant = FlexiblePendulum(IDEAL)
    plant.reset(tilt=0.03)
    dx = ContinuousPlant(IDEAL).derivatives(plant.x, 0.0)
    assert np.abs(dx[3:]).max() < 1e-9
    y = plant.ideal_outputs()
    assert y[0] == pytest.approx(0.03, rel=1e-12)  # static gain 1: IMU sees the tilt
