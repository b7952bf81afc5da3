"""
Safety layer and plant fault models without ROS: fault statistics, the state bound, gap fill.

The same objects the nodes run (``SafeController``, ``FaultModel``); the DDS side is in
test_reliability_faults.py.
"""

import math

from flexbalance.model.parameters import PlantParameters
from flexbalance.safety.checks import PhysicalBounds, state_bound
from flexbalance.safety.supervisor import SafeController
from flexbalance.schemes.registry import make_scheme
from flexbalance.simulation.fault_injection import FaultConfig, FaultModel
from flexbalance.simulation.fault_runs import fall_angle, simulate_with_faults
from flexbalance.simulation.scenarios import impulse_scenario
from flexbalance.simulation.simulator import simulate
import numpy as np
import pytest

PLANT = PlantParameters()
TMAX = PLANT.torque_max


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
