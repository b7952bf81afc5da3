"""
A run that is no result is an error with its reason, never a number (analysis/run_checks.py).

Synthetic records whose verdict follows in closed form: a second-order step response, the
unstable rigid body's exponential fall, a decaying oscillation after a pulse, a saturated
command over a known fraction of the window, a record with a known share of samples missing.
"""

import math

from flexbalance.analysis.recorded import evaluate
from flexbalance.analysis.run_checks import (
    check_run,
    impulse_free_excursion,
    IMPULSE_NOISE_RATIO,
    IMPULSE_REACH_FRACTION,
    MIN_SAMPLE_FRACTION,
    SATURATED_FRACTION,
    STEP_REACH_FRACTION,
)
from flexbalance.model import nominal_parameters
from flexbalance.simulation.fault_runs import fall_angle
import numpy as np
import pytest

PLANT = nominal_parameters()
DT = PLANT.sample_period
EVENT, END = 1.0, 6.0
STEP = math.radians(1.0)
T = np.arange(int(round(END / DT))) * DT


def second_order_step(zeta=0.4, wn=8.0, amplitude=STEP):
    """Return a second-order step response from EVENT on, and its closed-form peak."""
    s = np.clip(T - EVENT, 0.0, None)
    wd = wn * math.sqrt(1 - zeta**2)
    decay = np.exp(-zeta * wn * s)
    y = 1 - decay * (np.cos(wd * s) + zeta / math.sqrt(1 - zeta**2) * np.sin(wd * s))
    peak = 1 + math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2))
    return amplitude * y, amplitude * peak


def pulse_response(peak):
    """Return a decaying oscillation of peak ``peak`` rad after EVENT (0 before)."""
    s = np.clip(T - EVENT, 0.0, None)
    y = np.exp(-s / 0.4) * np.sin(2 * math.pi * 1.5 * s)
    return peak * y / np.max(np.abs(y))


def test_a_clean_step_response_is_a_result_and_its_peak_is_the_closed_form():
    phi, peak = second_order_step()
    check = check_run(T, phi, np.zeros_like(T), 'step', EVENT, END, STEP, PLANT)
    assert check.ok and check.reason is None
    assert check.samples == check.expected_samples == len(T)
    assert check.response_deg == pytest.approx(math.degrees(peak), rel=1e-4)
    assert check.max_abs_phi_deg == pytest.approx(math.degrees(peak), rel=1e-4)
    assert check.saturated_fraction == 0.0


@pytest.mark.parametrize('reached', [0.8 * STEP_REACH_FRACTION, 1.2 * STEP_REACH_FRACTION])
def test_a_step_the_loop_never_followed_is_an_error(reached):
    # first order, no overshoot: the largest movement is reached·STEP·(1 − e^(−5 s / τ))
    tau = 0.3
    phi = reached * STEP * (1 - np.exp(-np.clip(T - EVENT, 0.0, None) / tau))
    check = check_run(T, phi, np.zeros_like(T), 'step', EVENT, END, STEP, PLANT)
    moved = reached * STEP * (1 - math.exp(-(T[-1] - EVENT) / tau))
    assert check.response_deg == pytest.approx(math.degrees(moved), rel=1e-9)
    never = reached < STEP_REACH_FRACTION
    assert check.ok is not never
    if never:
        assert 'step never reached the loop' in check.reason


def test_a_step_of_the_wrong_sign_did_not_reach_the_loop():
    phi, _ = second_order_step(amplitude=-STEP)
    check = check_run(T, phi, np.zeros_like(T), 'step', EVENT, END, STEP, PLANT)
    assert not check.ok and 'never reached' in check.reason


def test_the_unstable_fall_is_an_error_not_an_overshoot():
    # the uncontrolled rigid body leaves upright as exp(λ t), λ = sqrt(m g l / I_0)
    lam = PLANT.unstable_pole
    phi = 1e-4 * np.exp(lam * T)
    limit = fall_angle(PLANT)
    crossing = math.log(limit / 1e-4) / lam
    assert crossing < END  # it falls within the window
    phi = np.minimum(phi, math.radians(130.0))  # (it stops on the ground)
    check = check_run(T, phi, np.full_like(T, PLANT.torque_max), 'step', EVENT, END, STEP, PLANT)
    assert not check.ok
    assert check.reasons[0].startswith('fell: |phi| reached 130.0 deg, past the 12.9 deg')
    # and the report carries no measures, only the reason
    y = np.c_[phi, 0 * T, 0 * T]
    every = np.ones(len(T), dtype=bool)  # both streams hold every sample
    series = {'t': T, 'y': y, 'y_ideal': y, 'measured': every, 'ideal': every,
              'u': np.full_like(T, PLANT.torque_max)}
    report = evaluate(series, 'step', EVENT, END, STEP, PLANT)
    assert report['status'] == 'error' and report['reason'].startswith('fell')
    assert report['settling_time_s'] is None and report['overshoot_pct'] is None


def test_a_non_finite_angle_is_a_fall():
    phi, _ = second_order_step()
    phi[3000:] = np.nan
    check = check_run(T, phi, np.zeros_like(T), 'step', EVENT, END, STEP, PLANT)
    assert not check.ok and check.reasons[0].startswith('fell')
    assert check.as_dict()['max_abs_phi_deg'] is None


@pytest.mark.parametrize('share', [0.5, 2.0])
def test_too_few_samples_is_an_error(share):
    missing = share * (1 - MIN_SAMPLE_FRACTION)
    phi, _ = second_order_step()
    keep = np.ones(len(T), bool)
    n_missing = int(round(missing * len(T)))
    keep[1500: 1500 + n_missing] = False
    check = check_run(T[keep], phi[keep], np.zeros(keep.sum()), 'step', EVENT, END, STEP, PLANT)
    assert check.samples == len(T) - n_missing and check.expected_samples == len(T)
    assert check.ok is (missing < 1 - MIN_SAMPLE_FRACTION)
    if not check.ok:
        assert check.reason.startswith(f'too few samples: {len(T) - n_missing} of the {len(T)}')


def test_no_samples_after_the_event_is_an_error():
    phi, _ = second_order_step()
    before = T < EVENT
    check = check_run(T[before], phi[before], 0 * T[before], 'step', EVENT, END, STEP, PLANT)
    assert not check.ok and '(0 after the event)' in check.reason


@pytest.mark.parametrize('fraction', [0.8 * SATURATED_FRACTION, 1.2 * SATURATED_FRACTION])
def test_saturation_for_most_of_the_window_is_an_error(fraction):
    phi, _ = second_order_step()
    u = np.zeros_like(T)
    after = np.nonzero(T >= EVENT)[0]
    u[after[: int(round(fraction * len(after)))]] = -PLANT.torque_max
    check = check_run(T, phi, u, 'step', EVENT, END, STEP, PLANT)
    assert check.saturated_fraction == pytest.approx(fraction, abs=1e-3)
    assert check.ok is (fraction < SATURATED_FRACTION)
    if not check.ok:
        assert check.reason.startswith('saturated: |u| at T_max = 120 N·m on 60 %')


def test_the_free_excursion_of_the_spec_impulse():
    # 280 N·m for 50 ms on I_0 = I_CoG + m l² ≈ 60 kg·m²: ½ (T/I_0) w² = 0.334°
    i0 = PLANT.inertia_cog + PLANT.mass * PLANT.length**2
    assert impulse_free_excursion(PLANT, 280.0, 0.05) == pytest.approx(0.5 * 280 / i0 * 0.05**2)
    excursion = impulse_free_excursion(PLANT, -280.0, 0.05)
    assert math.degrees(excursion) == pytest.approx(0.334, abs=1e-3)


@pytest.mark.parametrize('scale', [0.5, 2.0])
def test_an_impulse_that_left_no_trace_did_not_reach_the_loop(scale):
    needed = IMPULSE_REACH_FRACTION * impulse_free_excursion(PLANT, 280.0, 0.05)
    phi = pulse_response(scale * needed)
    check = check_run(T, phi, np.zeros_like(T), 'impulse', EVENT, END, 280.0, PLANT)
    assert check.response_deg == pytest.approx(math.degrees(scale * needed), rel=1e-9)
    assert check.ok is (scale > 1)
    if not check.ok:
        assert 'impulse never reached the loop' in check.reason


@pytest.mark.parametrize('ratio', [0.5 * IMPULSE_NOISE_RATIO, 2 * IMPULSE_NOISE_RATIO])
def test_an_impulse_lost_in_the_wander_before_it_did_not_reach_the_loop(ratio):
    wander = math.radians(0.1)  # peak before the event, above a quarter of the free excursion
    phi = pulse_response(ratio * wander)
    before = np.sin(2 * math.pi * 0.7 * T[T < EVENT])
    phi[T < EVENT] = wander * before / np.max(np.abs(before))
    check = check_run(T, phi, np.zeros_like(T), 'impulse', EVENT, END, 280.0, PLANT)
    assert check.ok is (ratio > IMPULSE_NOISE_RATIO)


def test_a_scenario_not_delivered_is_an_error_even_if_phi_moved():
    phi, _ = second_order_step()
    check = check_run(T, phi, 0 * T, 'step', EVENT, END, STEP, PLANT, delivered=False)
    assert check.reasons == (
        'the step never reached the loop: the reference step was not delivered',
    )


def test_evaluate_reports_the_measures_of_a_valid_run():
    phi, peak = second_order_step()
    zeros = np.zeros_like(T)
    y = np.c_[phi, zeros, zeros]
    every = np.ones(len(T), dtype=bool)
    series = {'t': T, 'y': y, 'y_ideal': y, 'measured': every, 'ideal': every, 'u': zeros}
    report = evaluate(series, 'step', EVENT, END, STEP, PLANT, problems=())
    assert report['status'] == 'ok' and report['reason'] is None
    assert report['overshoot_pct'] == pytest.approx(100 * (peak / STEP - 1), rel=1e-3)
    # a problem the caller found (e.g. two IMU publishers) makes it an error, measures null
    bad = evaluate(series, 'step', EVENT, END, STEP, PLANT, problems=['2 publishers on /imu'])
    assert bad['status'] == 'error' and bad['reason'] == '2 publishers on /imu'
    assert bad['overshoot_pct'] is None


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match='scenario'):
        check_run(T, T, T, 'ramp', EVENT, END, STEP, PLANT)
    with pytest.raises(ValueError, match='equal 1-D shapes'):
        check_run(T, T[:-1], T, 'step', EVENT, END, STEP, PLANT)
