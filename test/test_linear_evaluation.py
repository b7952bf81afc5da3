"""
The tuner's fast linear evaluation against second methods.

* frequency responses of the modal form against the Schur back-substitution of
  :func:`closed_loop_response`, peaks against :func:`analytic_peaks`, bandwidth against
  :func:`analytic_bandwidth` — every scheme, every plant variant;
* the disk margin against ``control.disk_margins`` on the loop transfer function built in
  python-control from the plant and the controller;
* the step and impulse responses against the nonlinear simulator with an ideal sensor: at a
  small amplitude (linear regime) sample by sample, and with the full impulse, where the
  command saturates, through the clipped replay.
"""

import math

import control
from flexbalance.analysis.closed_loop import closed_loop, discrete_plant
from flexbalance.analysis.frequency_response import (
    analytic_bandwidth,
    analytic_peaks,
    closed_loop_response,
    resonance_bands,
)
from flexbalance.analysis.robustness import plant_variants
from flexbalance.analysis.time_domain import impulse_metrics, step_metrics
from flexbalance.model import nominal_parameters
from flexbalance.schemes import make_scheme, scheme_names
from flexbalance.simulation import impulse_scenario, simulate
from flexbalance.tuning.evaluator import LinearEvaluator
from flexbalance.tuning.linear_evaluation import (
    FastSettings,
    Modal,
    PlantSet,
    shifted_sum,
    step_responses,
)
import numpy as np
import pytest

PLANT = nominal_parameters()
VARIANTS = plant_variants(PLANT)
PLANTS = PlantSet.from_mapping(VARIANTS)


def _modal(scheme):
    ev = LinearEvaluator(type(scheme), PLANTS)
    from flexbalance.analysis.closed_loop import assemble

    A, B, C, D = assemble(PLANTS.matrices, scheme.linear_form())
    b_w = np.zeros(A.shape[:2])
    b_w[:, :9] = PLANTS.matrices[1]
    return Modal(A, B, C, D, PLANT.sample_period, b_w, ev._check_hz), (A, B, C, D)


@pytest.mark.parametrize('name', scheme_names())
def test_modal_responses_equal_schur_solution_on_every_variant(name):
    scheme = make_scheme(name, PLANT)
    modal, _ = _modal(scheme)
    for v, (vname, plant) in enumerate(VARIANTS.items()):
        cl = closed_loop(scheme, plant)
        bands = resonance_bands(plant)
        f = np.concatenate([np.geomspace(0.05, 450.0, 200), np.linspace(*bands[0], 50)])
        for resp, inp in (('G_d', 'd'), ('G_r', 'phi_des')):
            expected = closed_loop_response(cl, f, inp)
            got = modal.response(resp, f)[v]
            assert np.max(np.abs(got - expected) / np.abs(expected)) < 1e-6, (vname, resp)


@pytest.mark.parametrize('name', scheme_names())
def test_peaks_and_bandwidth_equal_the_analysis_functions(name):
    scheme = make_scheme(name, PLANT)
    m = LinearEvaluator(type(scheme), PLANTS).measures(scheme.params)
    for v, (vname, plant) in enumerate(VARIANTS.items()):
        cl = closed_loop(scheme, plant)
        if not cl.is_stable:
            assert math.isnan(m['resonance_peak_1_db'][v])
            continue
        expected = [p.magnitude_db for p in analytic_peaks(cl, resonance_bands(plant))]
        got = [m[f'resonance_peak_{i + 1}_db'][v] for i in range(3)]
        assert got == pytest.approx(expected, abs=0.01), vname
    assert m['bandwidth_hz'][0] == pytest.approx(analytic_bandwidth(closed_loop(scheme)),
                                                 rel=1e-4)


@pytest.mark.parametrize('name', ['pd_plus', 'pd_notch_daf', 'kalman_lqr'])
def test_disk_margin_equals_python_control(name):
    scheme = make_scheme(name, PLANT)
    dt = PLANT.sample_period
    Ad, bu, _, Cp, _ = discrete_plant(PLANT)
    A_l, B_l, C_l, D_l = scheme.linear_form()
    plant_ss = control.ss(Ad, bu[:, None], Cp, np.zeros((3, 1)), dt)
    ctrl_ss = control.ss(A_l, B_l[:, :3], C_l[None, :], D_l[None, :3], dt)
    loop = -ctrl_ss * plant_ss  # u_in → y → u_out, negative-feedback convention: S = 1/(1+L)
    omega = 2 * np.pi * np.geomspace(0.01, 490.0, 6000)
    dm, dgm, dpm = control.disk_margins(loop, omega, skew=0.0)
    m = LinearEvaluator(type(scheme), PLANTS).measures(scheme.params)
    assert m['disk_margin'][0] == pytest.approx(dm, rel=2e-3)
    assert m['disk_margin'][0] <= dm * (1 + 1e-4)  # refined: not above the dense-grid minimum
    assert m['disk_gain_margin_db'][0] == pytest.approx(dgm, rel=5e-3)
    assert m['disk_phase_margin_deg'][0] == pytest.approx(dpm, rel=5e-3)


def _unit_steps(scheme, n):
    _, (A, B, C, D) = _modal(scheme)
    return step_responses(A[:1], B[:1], C[:1], D[:1], n)[0]  # (n, [φ_m, u], [r, d])


@pytest.mark.parametrize('name', ['pd_notch', 'roo_pd', 'kalman_pd', 'pd_adaptive_notch'])
def test_small_step_and_impulse_equal_the_nonlinear_simulator(name):
    """Linear regime (0.01° step, 2.8 N·m pulse): the block-power responses are the loop's."""
    n, k0, width = 3000, 200, 50
    # the adaptive notch's fixed part (what the tuner tunes): no identification probe torque
    overrides = {'probe_rms': 0.0} if name == 'pd_adaptive_notch' else {}
    scheme = make_scheme(name, PLANT, overrides=overrides)
    unit = _unit_steps(scheme, n)
    amp = math.radians(0.01)
    ref = np.zeros((k0 + n, 2))
    ref[k0:, 0] = amp
    res = simulate(PLANT, make_scheme(name, PLANT, overrides=overrides), n_samples=k0 + n,
                   reference=ref, ideal_sensor=True)
    phi_sim = res.y_ideal[k0:, 0] - res.y_ideal[k0 - 1, 0]
    np.testing.assert_allclose(phi_sim, amp * unit[:, 0, 0], atol=1e-4 * amp)
    t = np.arange(n) * PLANT.sample_period
    sm_lin = step_metrics(t, amp * unit[:, 0, 0], 0.0, 0.0, amp)
    sm_sim = step_metrics(t, phi_sim, 0.0, 0.0, amp)
    assert sm_lin.settling_time_s == pytest.approx(sm_sim.settling_time_s, abs=0.0015)
    assert sm_lin.overshoot_pct == pytest.approx(sm_sim.overshoot_pct, abs=0.01)
    dist = np.zeros(k0 + n)
    dist[k0: k0 + width] = 2.8
    res = simulate(PLANT, make_scheme(name, PLANT, overrides=overrides), n_samples=k0 + n,
                   disturbance=dist,
                   ideal_sensor=True)
    pulse = shifted_sum(unit[:, :, 1].T, [(0, 2.8), (width, -2.8)])
    scale = np.max(np.abs(pulse[0]))
    np.testing.assert_allclose(res.y_ideal[k0:, 0], pulse[0], atol=1e-4 * scale)
    np.testing.assert_allclose(res.u[k0:], pulse[1], atol=1e-4 * np.max(np.abs(pulse[1])))


@pytest.mark.parametrize(
    'name, preset', [('pd_plus', 'aggressive'), ('pd_notch_daf', None), ('kalman_lqr', None)]
)
def test_clipped_impulse_replay_matches_the_saturating_simulator(name, preset):
    """The SPEC impulse saturates the command; the fast evaluation replays the clip."""
    scheme = make_scheme(name, PLANT, preset)
    m = LinearEvaluator(type(scheme), PLANTS, FastSettings()).measures(scheme.params)
    imp = impulse_scenario(dt=PLANT.sample_period)
    res = simulate(PLANT, make_scheme(name, PLANT, preset), imp, ideal_sensor=True)
    phi = res.y_ideal[:, 0]
    im = impulse_metrics(res.t, phi, res.u, imp.event_time, PLANT.torque_max, phi[0])
    assert im.saturation_time_s > 0.0  # the case the replay is for
    assert m['impulse_max_deg'][0] == pytest.approx(im.impulse_max_deg, abs=0.01)
    assert m['impulse_min_deg'][0] == pytest.approx(im.impulse_min_deg, abs=0.01)
    assert m['saturation_time_s'][0] == pytest.approx(im.saturation_time_s, abs=0.003)
    assert m['effort_rms_nm'][0] == pytest.approx(im.effort_rms_nm, rel=0.01)


def test_unstable_variant_gives_nan_measures_not_numbers():
    # no rate feedback: the actuator lag makes the pendulum mode grow on every plant
    scheme = make_scheme('pd_plus', PLANT, overrides={'k_d': 0.0})
    m = LinearEvaluator(type(scheme), PLANTS).measures(scheme.params)
    assert np.all(m['spectral_radius'] > 1.0)
    for key in ('resonance_peak_1_db', 'settling_time_s', 'impulse_max_deg', 'disk_margin'):
        assert np.all(np.isnan(m[key])), key
