"""Offline closed-loop simulator: determinism, batching, agreement with the linear closed loop."""

import math

from flexbalance.analysis import closed_loop, step_metrics
from flexbalance.model import nominal_parameters
from flexbalance.schemes import make_scheme
from flexbalance.simulation import impulse_scenario, simulate, step_scenario
import numpy as np
import pytest

P = nominal_parameters()


def test_deterministic_for_a_seed():
    sc = step_scenario(observe=1.0)
    a = simulate(P, make_scheme('pd_plus', P), sc, seed=11)
    b = simulate(P, make_scheme('pd_plus', P), sc, seed=11)
    c = simulate(P, make_scheme('pd_plus', P), sc, seed=12)
    assert np.array_equal(a.y, b.y) and np.array_equal(a.u, b.u)
    assert not np.array_equal(a.y, c.y)


def test_small_step_matches_the_linear_discrete_closed_loop():
    """Second method: iterate the closed-loop matrices (plant ZOH + linearised scheme)."""
    sc = step_scenario(step_deg=0.05, observe=3.0)
    for preset in ('nominal', 'aggressive'):
        scheme = make_scheme('pd_plus', P, preset)
        res = simulate(P, scheme, sc, ideal_sensor=True)
        cl = closed_loop(make_scheme('pd_plus', P, preset))
        z = np.zeros(cl.A.shape[0])
        y = np.empty(sc.n_samples)
        for k in range(sc.n_samples):
            w = np.array([sc.reference[k, 0], sc.reference[k, 1], sc.disturbance[k]])
            y[k] = cl.C[0] @ z + cl.D[0] @ w
            z = cl.A @ z + cl.B @ w
        # sin φ − φ is ~1e-7 relative at 0.05°
        np.testing.assert_allclose(res.y_ideal[:, 0], y, atol=1e-6 * sc.amplitude)


def test_batched_simulation_equals_single_runs():
    variants = [P, P.replace(length=0.72), P.replace(inertia_cog=12.8)]
    sc = impulse_scenario(observe=1.0)
    batch = simulate(variants, make_scheme('pd_plus', P), sc, ideal_sensor=True)
    assert batch.y.shape == (sc.n_samples, 3, 3)
    for i, v in enumerate(variants):
        single = simulate(v, make_scheme('pd_plus', P), sc, ideal_sensor=True)
        np.testing.assert_allclose(batch.y[:, i], single.y, rtol=1e-10, atol=1e-13)
        np.testing.assert_allclose(batch.u[:, i], single.u, rtol=1e-10, atol=1e-10)


def test_pd_plus_settles_a_step_to_the_reference():
    sc = step_scenario()
    res = simulate(P, make_scheme('pd_plus', P), sc, seed=0)
    tail = res.y_ideal[-1000:, 0]
    # PD+ has no integrator, but gravity compensation removes the static error: the IMU angle
    # settles at the reference to within the quantisation-driven noise
    assert abs(tail.mean() - sc.amplitude) < 0.02 * sc.amplitude
    m = step_metrics(res.t, res.y_ideal[:, 0], sc.event_time, 0.0, sc.amplitude)
    assert math.isfinite(m.settling_time_s)


def test_switching_schemes_mid_run_is_recorded_and_bumpless():
    sc = step_scenario(observe=2.0)
    first = make_scheme('pd_plus', P, 'nominal')
    second = make_scheme('pd_plus', P, 'aggressive')
    res = simulate(P, first, sc, seed=3, switches=[(1.5, second)])
    assert [n for _, n in res.scheme_names] == ['pd_plus', 'pd_plus']
    k = int(round(1.5 / P.sample_period))
    jump = abs(res.u[k] - res.u[k - 1])
    variation = np.abs(np.diff(res.u[k - 200: k])).max()
    assert jump <= variation


def test_progress_is_reported_up_to_completion():
    seen = []
    simulate(P, make_scheme('pd_plus', P), step_scenario(observe=0.5), progress=seen.append)
    assert seen and seen[-1] == pytest.approx(1.0)
    assert all(b > a for a, b in zip(seen, seen[1:]))


def test_bad_signal_shapes_are_rejected():
    with pytest.raises(ValueError, match='reference'):
        simulate(P, make_scheme('pd_plus', P), n_samples=10, reference=np.zeros((9, 2)))
