"""
Internal faults and plant-injected faults.

Detection, reset, fallback, final clamp; the plant node's fault injection reproduces the offline
fault model sample by sample.
"""

import math

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')

from flexbalance.model.parameters import PlantParameters  # noqa: E402, I100
from flexbalance.nodes.inprocess import InProcessLoop  # noqa: E402
from flexbalance.safety import PhysicalBounds, SafeController, state_bound  # noqa: E402
from flexbalance.schemes.registry import make_scheme  # noqa: E402
from flexbalance.simulation.fault_injection import FaultConfig, FaultModel  # noqa: E402
from flexbalance.simulation.faults import fall_angle, simulate_with_faults  # noqa: E402
from flexbalance.simulation.scenarios import impulse_scenario, step_scenario  # noqa: E402
from flexbalance.simulation.simulator import simulate  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

PLANT = PlantParameters()
TMAX = PLANT.torque_max


# ---- pure parts ------------------------------------------------------------------------------
def test_fault_model_statistics_and_windows():
    dt = PLANT.sample_period
    n = 20000
    m = FaultModel(FaultConfig(drop_probability=0.3), dt, seed=1)
    drops = sum(m.apply(k, np.zeros(3)) is None for k in range(n))
    assert abs(drops - 0.3 * n) < 4 * math.sqrt(n * 0.3 * 0.7)  # binomial, 4 σ
    m = FaultModel(FaultConfig(burst_probability=0.001, burst_length=25), dt, seed=2)
    pattern = np.array([m.apply(k, np.zeros(3)) is None for k in range(n)])
    edges = np.diff(np.concatenate([[0], pattern.astype(int), [0]]))
    lengths = np.nonzero(edges == -1)[0] - np.nonzero(edges == 1)[0]
    assert len(lengths) > 5 and np.all(lengths % 25 == 0)  # bursts of exactly 25 (or merged)
    cfg = FaultConfig(
        latency=0.004,
        bias_time=0.01,
        bias=(0.1, 0.0, 0.0),
        stuck_time=0.02,
        stuck_duration=0.005,
        noise_time=0.05,
        noise_duration=1.0,
        noise_std=(0.0, 2.0, 0.0),
    )
    m = FaultModel(cfg, dt, seed=3)
    out = {}
    for k in range(1100):
        for j, y in m.delayed(k, m.apply(k, np.array([k * 1.0, 0.0, 0.0]))):
            assert k - j == 4  # latency: exactly 4 samples
            out[j] = y
    assert out[5][0] == 5.0 and out[10][0] == 10.1  # bias from 10 ms on
    assert [out[j][0] for j in range(20, 25)] == [20.1] * 5 and out[25][0] == 25.1  # stuck 5 ms
    rates = np.array([out[j][1] for j in range(50, 1050)])
    assert abs(rates.std() - 2.0) < 0.15 and np.all([out[j][1] == 0.0 for j in range(0, 50)])


def test_state_bound_is_reached_by_a_worst_case_input_and_never_exceeded_by_random_ones():
    scheme = make_scheme('pd_notch', PLANT)
    b = PhysicalBounds()
    X = state_bound(scheme, b, TMAX, margin=1.0)
    core = scheme.core
    G = np.hstack([core.B, core.E[:, None]])
    w = np.concatenate([b.input_bounds, [TMAX]])
    K = 6000
    # second method: the bang-bang input that maximises x_0[K] (sign of each impulse response)
    terms = [G]
    for _ in range(K - 1):
        terms.append(core.A @ terms[-1])
    x = np.zeros(core.n_states)
    for k in range(K):
        x = core.A @ x + G @ (np.sign(terms[K - 1 - k][0]) * w)
    assert 0.99 * X[0] <= x[0] <= X[0] * (1 + 1e-9)
    rng = np.random.default_rng(0)
    x = np.zeros(core.n_states)
    peak = np.zeros(core.n_states)
    for _ in range(5000):
        x = core.A @ x + G @ (rng.uniform(-1, 1, len(w)) * w)
        peak = np.maximum(peak, np.abs(x))
    assert np.all(peak <= X)


def test_gap_fill_equals_stepping_with_the_held_measurement():
    dt_ns = 1_000_000
    a = SafeController(make_scheme('pd_notch_daf', PLANT), lambda: None, TMAX, PLANT.sample_period)
    b = make_scheme('pd_notch_daf', PLANT)
    ys = [np.array([0.01, 0.02 * i, 0.1]) for i in range(6)]
    stamps = [0, 1, 2, 6, 7, 9]  # samples 3-5 and 8 missed
    b.reset(ys[0], 0.0, (0.0, 0.0))
    for i, (s, y) in enumerate(zip(stamps, ys)):
        _, u = a.process(s * dt_ns, s * dt_ns, y, (0.0, 0.0))
        if i:
            for _ in range(s - stamps[i - 1] - 1):
                b.step(ys[i - 1])
        assert u == b.step(y)
    assert a.counts['gap_samples_filled'] == 4


def test_offline_faults_off_is_the_plain_simulator():
    sc = impulse_scenario(observe=0.5)
    run = simulate_with_faults(PLANT, make_scheme('kalman_lqr', PLANT), sc, FaultConfig(), seed=2)
    off = simulate(PLANT, make_scheme('kalman_lqr', PLANT), sc, seed=2)
    assert np.array_equal(run.result.u, off.u) and run.upright
    assert math.degrees(fall_angle(PLANT)) == pytest.approx(12.9, abs=0.05)


# ---- over DDS ---------------------------------------------------------------------------------
def test_plant_node_fault_injection_reproduces_the_offline_fault_model():
    sc = impulse_scenario(observe=1.0)
    faults = {
        'drop_probability': 0.2,
        'burst_probability': 0.002,
        'burst_length': 20,
        'latency': 0.003,
        'bias_time': 1.2,
        'bias': [0.005, 0.0, 0.0],
        'noise_time': 1.4,
        'noise_duration': 0.2,
        'noise_std': [0.002, 0.02, 0.5],
        'stuck_time': 1.7,
        'stuck_duration': 0.05,
    }
    pp = {f'faults.{k}': v for k, v in faults.items()}
    pp['faults.seed'] = 4
    with InProcessLoop(
        'pd_notch_daf', seed=3, n_samples=sc.n_samples, plant_parameters=pp
    ) as loop:
        loop.schedule(sc)
        loop.run_until(None)
        ros = loop.result()
        fault_counts = dict(loop.plant.faults.counts)
        counts = dict(loop.controller.counts)
    cfg = FaultConfig(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in faults.items()})
    off = simulate_with_faults(
        PLANT, make_scheme('pd_notch_daf', PLANT), sc, cfg, seed=3, fault_seed=4
    )
    assert fault_counts == off.fault_counts and fault_counts['dropped'] > 300
    assert counts['gap_samples_filled'] == off.counts['gap_samples_filled'] > 0
    np.testing.assert_allclose(ros.u, off.result.u, rtol=0, atol=1e-6)
    assert off.upright and np.max(np.abs(ros.x[:, 1])) < fall_angle(PLANT)


def _run_with(tamper, scheme='pd_notch_daf', at=1100, n_after=400, check=None):
    sc = step_scenario(observe=0.5)
    with InProcessLoop(scheme, seed=1, n_samples=sc.n_samples) as loop:
        loop.schedule(sc)
        loop.run_until(at)
        tamper(loop.controller)
        loop.run_until(at + n_after)
        if check:
            check(loop)
        loop.run_until(None)
        res = loop.result()
        return res, dict(loop.controller.counts), loop.controller.scheme.name


@pytest.mark.parametrize('value', [math.nan, 1e12])
def test_non_finite_or_diverged_scheme_state_is_detected_and_reset(value):
    def corrupt(ctrl):
        ctrl.scheme._z[3] = value

    res, counts, name = _run_with(corrupt)
    assert counts['state_faults'] == 1 and counts['fallbacks'] == 0 and name == 'pd_notch_daf'
    assert np.all(np.isfinite(res.u)) and np.all(np.abs(res.u) <= TMAX)
    du = np.abs(np.diff(res.u))
    assert (
        du[1099:1105].max() < 5 * du[1050:1099].max() + 1.0
    )  # reset bumplessly from the last command
    assert abs(res.x[-1, 1] - np.radians(1.0)) < 0.3 * np.radians(1.0)  # still tracking


def test_scheme_that_raises_falls_back_to_pd_plus_and_is_restored_on_request():
    def break_step(ctrl):
        def boom(*a, **k):
            raise RuntimeError('injected bug')

        ctrl.scheme.step = boom

    def restore(loop):
        assert loop.controller.safe.fallback_active
        diag = loop.controller.diagnostics()
        assert diag.level == diag.ERROR and 'fallback pd_plus' in diag.message
        (r,) = loop.set_parameters([Parameter('scheme', value='pd_notch_daf')])
        assert r.successful

    res, counts, name = _run_with(break_step, n_after=200, check=restore)
    assert counts['scheme_exceptions'] == 1 and counts['fallbacks'] == 1 and counts['swaps'] == 1
    assert name == 'pd_notch_daf'
    assert np.all(np.isfinite(res.u)) and np.all(np.abs(res.u) <= TMAX)
    du = np.abs(np.diff(res.u))
    assert du[1099:1105].max() < 5 * du[1050:1099].max() + 1.0


def test_wild_torque_is_clamped_and_counted():
    def wild(ctrl):
        ctrl.scheme.step = lambda *a, **k: 1e6

    res, counts, _ = _run_with(wild, scheme='pd_plus', n_after=5)
    assert counts['clamped'] >= 5
    assert np.all(np.abs(res.u) <= TMAX) and res.u[1102] == TMAX
