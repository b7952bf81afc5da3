"""Model-based schemes (SPEC §2.6–2.8): roo_pd, kalman_pd, kalman_lqr."""

import math

from flexbalance.analysis.closed_loop import closed_loop
from flexbalance.analysis.requirements import REQUIREMENTS
from flexbalance.analysis.time_domain import impulse_metrics, step_metrics
from flexbalance.model.linear import zoh
from flexbalance.model.parameters import PlantParameters
from flexbalance.schemes import make_scheme, SchemeParameterError
from flexbalance.schemes.design import DesignError
from flexbalance.schemes.kalman import discrete_model
from flexbalance.simulation.scenarios import impulse_scenario, step_scenario
from flexbalance.simulation.simulator import simulate
import numpy as np
import pytest
import scipy.optimize

PLANT = PlantParameters()
SCHEMES = ['roo_pd', 'kalman_pd', 'kalman_lqr']


@pytest.fixture(scope='module', params=SCHEMES)
def scheme(request):
    return make_scheme(request.param, PLANT)


# ---- stability and structure -----------------------------------------------------------------
def test_closed_loop_with_discretised_linear_plant_is_stable(scheme):
    loop = closed_loop(scheme)
    assert loop.is_stable, f'{scheme.name}: spectral radius {loop.spectral_radius}'


@pytest.mark.parametrize('name', ['kalman_lqr', 'kalman_pd'])
def test_separation_principle(name):
    """
    Kalman filter on the exact plant model.

    Closed-loop eigenvalues = those of the state feedback on the true state ∪ those of the
    estimator A_d (I − L C).
    """
    s = make_scheme(name, PLANT)
    A_d, b_u, C = discrete_model(PLANT)
    # the law on the a-posteriori estimate, u = F_x x̂[k|k]: the core has C = F_x (I − L C)
    # and D_y = F_x L, hence F_x = C + D_y C (gravity term linearised the same way)
    F_x = s.core.C + s.core.D[:3] @ C
    gravity = s.core.gravity_compensation
    if gravity:
        F_x = F_x - PLANT.gravity_torque_gain * (s.core.C_g + s.core.D_g[:3] @ C)
    feedback = np.linalg.eigvals(A_d + np.outer(b_u, F_x))
    estimator = np.linalg.eigvals(s.core.A)
    want = np.sort_complex(np.concatenate([feedback, estimator]))
    got = np.sort_complex(closed_loop(s).eigenvalues)
    assert np.allclose(got, want, atol=1e-7)
    assert np.max(np.abs(estimator)) < 1 and np.max(np.abs(feedback)) < 1


def test_kalman_core_is_the_update_form_filter():
    """Core A = A_d (I − L C) with L = P Cᵀ (C P Cᵀ + R)⁻¹ from the a-priori Riccati solution."""
    s = make_scheme('kalman_pd', PLANT, 'tuned')  # a Q_K the fixed-point iteration converges on
    A_d, _, C = discrete_model(PLANT)
    R = np.diag(s.params.measurement_noise)
    Q = np.diag(s.params.process_noise)
    # fixed-point iteration of the Riccati recursion: a second method to the DARE solver
    P = np.eye(9) * 1e-2
    for _ in range(20000):
        P_new = A_d @ (P - P @ C.T @ np.linalg.solve(C @ P @ C.T + R, C @ P)) @ A_d.T + Q
        if np.allclose(P_new, P, rtol=1e-12, atol=1e-30):
            break
        P = 0.5 * (P_new + P_new.T)
    L = P @ C.T @ np.linalg.inv(C @ P @ C.T + R)
    assert np.allclose(s.core.A, A_d @ (np.eye(9) - L @ C), rtol=1e-5, atol=1e-8)
    assert np.allclose(s.core.B[:, :3], A_d @ L, rtol=1e-5, atol=1e-8 * np.abs(A_d @ L).max())


def test_roo_observer_poles_follow_spec_rule():
    s = make_scheme('roo_pd', PLANT, 'tuned')  # observer poles by the SPEC rule (factor 5)
    I0 = PLANT.inertia_joint
    p_r = np.linalg.eigvals([[0, 1], [-s.params.k_p / I0, -s.params.k_d / I0]])
    p_o = 5 * np.min(p_r.real) * np.array([1.05, 0.95])
    # the discrete observer matrix is the ZOH map e^{F T}: eigenvalues e^{p_o T}
    want = np.sort(np.exp(p_o * PLANT.sample_period))
    assert np.allclose(np.sort(np.linalg.eigvals(s.core.A).real), want, rtol=1e-9)


def test_roo_model_scales_act_as_a_detuned_design_model():
    """Scaling ω and D of the design model equals designing for a plant with that resonance."""
    f_scale, d_scale = 0.85, 3.0  # below the anti-resonance, as a plant must be
    detuned = make_scheme(
        'roo_pd',
        PLANT,
        'tuned',  # a design model of SPEC §2.6 (scales 1), detuned here
        overrides={'model_frequency_scale': f_scale, 'model_damping_scale': d_scale},
    )
    damping = list(PLANT.resonance_damping)
    damping[0] *= d_scale
    omega = PLANT.resonance_omegas[0] * f_scale
    freqs = list(PLANT.resonance_freqs_hz)
    freqs[0] = omega * math.sqrt(1.0 - damping[0] ** 2) / (2.0 * math.pi)  # damped frequency
    other = PlantParameters(resonance_freqs_hz=tuple(freqs), resonance_damping=tuple(damping))
    assert math.isclose(other.resonance_omegas[0], omega, rel_tol=1e-12)
    reference = make_scheme('roo_pd', other, 'tuned')
    for name in ('A', 'B', 'C', 'D', 'C_g', 'D_g', 'E'):
        assert np.allclose(getattr(detuned.core, name), getattr(reference.core, name),
                           rtol=1e-10, atol=1e-14), name
    plain = make_scheme('roo_pd', PLANT, 'tuned')
    assert not np.allclose(detuned.core.B, plain.core.B)


def test_roo_observer_reconstructs_rigid_state_on_its_design_model():
    """
    Check the observer on its own 4-state design model (no actuator, one resonance).

    The estimate error decays with the observer poles whatever the torque; at an equilibrium
    (φ₀ held by u = −m g l φ₀) the observer's fixed point is exactly (φ₀, 0).
    """
    s = make_scheme('roo_pd', PLANT, 'tuned')  # the design model of SPEC §2.6 (scales 1)
    I0, mgl = PLANT.inertia_joint, PLANT.gravity_torque_gain
    w, D = PLANT.resonance_omegas[0], PLANT.resonance_damping[0]
    A4 = np.array(
        [[0, 1, 0, 0], [mgl / I0, 0, 0, 0], [0, 0, 0, 1], [w * w, 0, -w * w, -2 * D * w]]
    )
    b4 = np.array([[0], [1 / I0], [0], [0]])
    A4d, b4d = zoh(A4, b4, PLANT.sample_period)
    core = s.core
    # z⁺ = A z + B v + E u ;  (φ̂, φ̂̇): φ̂ = C_g z + D_g v (the gravity row is the φ estimate)
    phi0 = 0.02
    v = np.array([phi0, 0.0, 0.0, 0.0, 0.0])
    z = np.linalg.solve(np.eye(2) - core.A, core.B @ v + core.E * (-mgl * phi0))
    assert np.isclose(core.C_g @ z + core.D_g @ v, phi0, rtol=1e-9)
    # dynamic: open loop, a torque unrelated to the estimate, observer started at zero
    x = np.array([0.01, 0.05, 0.0, 0.0])
    z = np.zeros(2)
    err0 = None
    for k in range(300):
        v = np.array([x[2], x[3], 0.0, 0.0, 0.0])
        err = abs(core.C_g @ z + core.D_g @ v - x[0])
        err0 = err if err0 is None else err0
        u = 30.0 * math.sin(0.02 * k)
        z = core.A @ z + core.B @ v + core.E * u
        x = A4d @ x + b4d[:, 0] * u
    # e^{p_o·0.3 s} ≈ 1e-7: what is left is the O(T) error of holding y over the sample in
    # the ZOH discretisation (measured 4·10⁻⁴ rad while |φ| ≈ 0.03 rad, i.e. ~1 %)
    assert err < 0.05 * err0 and err < 0.03 * abs(x[0]), (err, err0, x[0])


# ---- nonlinear noisy plant -------------------------------------------------------------------
def test_keeps_noisy_nonlinear_plant_upright_from_2_degrees(scheme):
    r = simulate(PLANT, scheme, n_samples=3000, seed=11, initial_tilt=math.radians(2.0))
    phi = np.degrees(r.y_ideal[:, 0])
    assert np.all(np.isfinite(phi)) and np.max(np.abs(phi)) < 4.0
    # settled: the last 0.5 s stay near upright (noise-driven jitter only)
    assert np.max(np.abs(phi[-500:])) < 0.1


def test_feedforward_and_pd_put_imu_angle_at_reference(scheme):
    """
    Nonlinear plant, ideal sensor, 1° reference step: the IMU angle settles at φ_des.

    Tolerance: the only model error left is the gravity remainder m g l (sin φ − φ) ≈ 4.7·10⁻⁴
    N·m at 1°, which the linear filter sees as an unknown torque; its static effect is
    |G_d(0)|·|m g l (sin φ − φ)| (analytic closed loop), doubled for margin.
    """
    sc = step_scenario()
    r = simulate(PLANT, scheme, sc, ideal_sensor=True)
    phi_des = sc.reference[-1, 0]
    loop = closed_loop(scheme)
    remainder = PLANT.gravity_torque_gain * abs(math.sin(phi_des) - phi_des)
    tol = 2 * abs(loop.dc_gain('d', 'phi_m')) * remainder + 1e-7
    final = np.mean(r.y_ideal[-200:, 0])
    assert abs(final - phi_des) < tol, (final - phi_des, tol)


def _bandwidth_by_root(loop):
    """ω_c by root finding on |G_r(jω)| = |G_r(0)|/√2 (second method to design.bandwidth)."""
    target = abs(loop.dc_gain()) / math.sqrt(2)
    f = lambda w: abs(loop.frequency_response([w], 'phi_des', 'phi_m')[0]) - target  # noqa: E731
    grid = np.logspace(-1, 3, 400)
    vals = np.array([f(w) for w in grid])
    i = np.nonzero(vals < 0)[0][0]
    return scipy.optimize.brentq(f, grid[i - 1], grid[i], xtol=1e-8)


def test_default_designs_meet_spec_requirements(scheme):
    sc = step_scenario()
    r = simulate(PLANT, scheme, sc, ideal_sensor=True)
    sm = step_metrics(r.t, r.y_ideal[:, 0], sc.event_time, 0.0, sc.amplitude)
    isc = impulse_scenario()
    ri = simulate(PLANT, scheme, isc, ideal_sensor=True)
    im = impulse_metrics(ri.t, ri.y_ideal[:, 0], ri.u, isc.event_time, PLANT.torque_max)
    w_c = _bandwidth_by_root(closed_loop(scheme))
    limit = {name: req.limit for name, req in REQUIREMENTS.items()}  # SPEC §4, stated once
    assert sm.settling_time_s <= limit['settling_time_s']
    assert sm.overshoot_pct < limit['overshoot_pct']
    assert im.impulse_min_deg > limit['impulse_min_deg']
    assert im.impulse_max_deg < limit['impulse_max_deg']
    assert w_c / (2 * math.pi) > limit['bandwidth_hz']


# ---- Kalman statistics -----------------------------------------------------------------------
def test_kalman_error_covariance_matches_riccati_prediction():
    """
    Compare the filter's sample error covariance with the DARE's P_posterior.

    Simulate the discrete linear model with process noise ~ N(0, Q_K) and measurement noise
    ~ N(0, R_K), run the scheme's filter (its core matrices), and compare the sample covariance
    of the a-posteriori error with the DARE's P_posterior.

    The error recursion e⁻[k+1] = A_core e⁻[k] + w[k] − B_y v[k] does not depend on the state
    or the command (linear filter), so the unstable plant need not be stabilised.  64
    independent chains × 6000 samples after a 2000-sample burn-in; the slowest estimator mode
    (|z| ≈ 0.996, correlation ≈ 250 samples) leaves ≈ 1500 effective samples per variance,
    a relative standard error ≈ 4 %; tolerance 15 %.
    """
    s = make_scheme('kalman_pd', PLANT, 'spec_noise')
    from flexbalance.schemes.kalman import design_kalman_filter

    kd = design_kalman_filter(PLANT, s.params).design
    A_d, _, C = discrete_model(PLANT)
    Q = np.diag(s.params.process_noise)
    R = np.diag(s.params.measurement_noise)
    A_core, B_y = s.core.A, s.core.B[:, :3]
    post_x, post_y = np.eye(9) - kd.L_update @ C, kd.L_update
    rng = np.random.default_rng(2024)
    chains, burn, n = 64, 2000, 6000
    sq = np.sqrt(np.diag(Q))
    sr = np.sqrt(np.diag(R))
    e = np.zeros((chains, 9))
    acc = np.zeros((9, 9))
    for k in range(burn + n):
        v = rng.standard_normal((chains, 3)) * sr
        w = rng.standard_normal((chains, 9)) * sq
        if k >= burn:
            e_post = e @ post_x.T - v @ post_y.T  # x − x̂[k|k]
            acc += e_post.T @ e_post
        e = e @ A_core.T - v @ B_y.T + w
    cov = acc / (chains * n)
    want = np.diag(kd.P_posterior)
    got = np.diag(cov)
    excited = want > 1e-9 * want.max()  # τ and structure-position states are ~1e-11
    assert np.all(np.abs(got[excited] / want[excited] - 1) < 0.15), (got, want)
    assert excited[1] and excited[2]  # φ and φ̇ are among the tested states


# ---- parameters ------------------------------------------------------------------------------
BAD = [
    ('roo_pd', {'k_p': -1.0}, 'k_p'),
    ('roo_pd', {'k_d': float('nan')}, 'k_d'),
    ('roo_pd', {'observer_pole_split': 0.0}, 'observer_pole_split'),
    ('roo_pd', {'k_d': 0.0}, 'k_d'),
    ('kalman_pd', {'k_d': -5.0}, 'k_d'),
    ('kalman_pd', {'measurement_noise': (0.0, 1e-6, 1e-3)}, 'measurement_noise'),
    ('kalman_pd', {'process_noise': (1e-12,) * 8}, 'process_noise'),
    ('kalman_lqr', {'control_weight': 0.0}, 'control_weight'),
    ('kalman_lqr', {'output_weight': (0.0, 0.0, 0.0)}, 'output_weight'),
    ('kalman_lqr', {'output_weight': (-1.0, 0.0, 0.0)}, 'output_weight'),
    ('kalman_lqr', {'process_noise': (1e-12, float('nan')) + (1e-12,) * 7}, 'process_noise'),
]


@pytest.mark.parametrize('name,change,field', BAD)
def test_bad_parameters_rejected_and_old_design_kept(name, change, field):
    s = make_scheme(name, PLANT)
    ref = make_scheme(name, PLANT)
    y = np.array([0.01, 0.02, 0.1])
    s.reset(y, 5.0)
    ref.reset(y, 5.0)
    old_params, old_core = s.params, s.core
    with pytest.raises(SchemeParameterError, match=field):
        s.set_parameters(**change)
    assert s.params is old_params and s.core is old_core
    for k in range(5):  # still runs exactly like an untouched copy
        assert s.step(y * (1 + 0.1 * k)) == ref.step(y * (1 + 0.1 * k))


def test_repeated_observer_pole_is_a_design_error():
    with pytest.raises(DesignError, match='repeated'):
        make_scheme('roo_pd', PLANT, overrides={'observer_pole_split': 0.0})


# ---- bumpless switching ----------------------------------------------------------------------
def test_bumpless_switch_from_pd_plus(scheme):
    """
    Switch from PD+ 0.3 s after the impulse (plant moving).

    No command jump at the switch and the plant is brought back upright.
    """
    isc = impulse_scenario()
    first = make_scheme('pd_plus', PLANT, 'aggressive')
    t_switch = isc.event_time + 0.3
    r = simulate(PLANT, first, isc, seed=5, switches=[(t_switch, scheme)])
    k = int(round(t_switch / PLANT.sample_period))
    du_switch = abs(r.u[k] - r.u[k - 1])
    du_typical = np.max(np.abs(np.diff(r.u[k - 50: k])))
    assert du_switch <= 3 * du_typical + 0.5
    assert np.max(np.abs(np.degrees(r.y_ideal[-500:, 0]))) < 0.1
