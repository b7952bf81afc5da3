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
from flexbalance.schemes.registry import make_scheme  # noqa: E402
from flexbalance.simulation.fault_injection import FaultConfig  # noqa: E402
from flexbalance.simulation.fault_runs import fall_angle, simulate_with_faults  # noqa: E402
from flexbalance.simulation.scenarios import impulse_scenario, step_scenario  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

PLANT = PlantParameters()
TMAX = PLANT.torque_max


# ---- over DDS -------------------------------------------------------------------------------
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


def test_lockstep_plant_deadman_zeroes_the_torque_in_simulated_time_as_offline():
    """
    Lockstep: the plant's deadman acts on simulated time, as the offline loop's.

    The plant waits for each sample's command, so its deadman acts only while faults withhold
    samples — a drop burst longer than ``command_timeout`` of simulated time.  The applied
    torque, sample by sample, and the count of timeouts equal the offline loop's.
    """
    sc = step_scenario(observe=0.5)
    faults = {'burst_probability': 0.004, 'burst_length': 40}
    pp = {f'faults.{k}': v for k, v in faults.items()}
    pp.update({'faults.seed': 5, 'command_timeout': 0.02})
    with InProcessLoop(
        'pd_notch_daf', seed=2, n_samples=sc.n_samples, plant_parameters=pp
    ) as loop:
        loop.schedule(sc)
        loop.run_until(None)
        ros = loop.result()
        timeouts = loop.plant.deadman.timeouts
    off = simulate_with_faults(
        PLANT, make_scheme('pd_notch_daf', PLANT), sc, FaultConfig(**faults), seed=2,
        fault_seed=5, command_timeout=0.02,
    )
    assert timeouts == off.counts['command_timeouts'] > 0
    np.testing.assert_allclose(ros.u, off.result.u, rtol=0, atol=1e-6)
    assert np.count_nonzero(ros.u == 0.0) >= 19 * timeouts  # ≥ 40 − 21 samples per burst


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
