"""
The independent robot model of the tests (test/independent_robot.py) against SPEC and the package.

It shares no code with the package's model; here, and only here, its small-signal response is
compared with the package's ``linear_model``, and its bag is read back through the package's
recorded-series reader.
"""

import math

from flexbalance.model.linear import linear_model
from flexbalance.recording.identify import IdentifyOptions, recorded_series
from independent_robot import (  # test/ helper
    ALL_MISMATCHES,
    ExcitationSignal,
    frequency_response,
    Mismatch,
    record,
    ROBOT_F,
    ROBOT_X,
    write_bag,
)
import numpy as np
import pytest
from scipy.optimize import brentq

FREQS_HZ = np.array([0.3, 1.0, 3.0, 6.4, 9.8, 11.0, 13.4, 15.1, 16.2, 25.0])


def _package_response(plant, freqs_hz):
    lm = linear_model(plant)
    out = []
    for f in freqs_hz:
        s = 2j * math.pi * f
        out.append(lm.C @ np.linalg.solve(s * np.eye(9) - lm.A, lm.B[:, 0]) + lm.D[:, 0])
    return np.array(out)


@pytest.mark.parametrize('robot', [ROBOT_X, ROBOT_F], ids=['X', 'F'])
def test_small_signal_response_is_the_package_linear_model(robot):
    ours = frequency_response(robot, FREQS_HZ)
    theirs = _package_response(robot.plant_parameters(), FREQS_HZ)
    np.testing.assert_allclose(ours, theirs, rtol=1e-5)


def test_a_fourth_mode_changes_the_response_above_the_band_only():
    fourth = Mismatch(fourth_mode=(38.0, 0.02, 42.0, 0.02))
    base = frequency_response(ROBOT_X, [1.0, 40.0])
    moved = frequency_response(ROBOT_X, [1.0, 40.0], fourth)
    # static gain 1 of the section: below the band edge it hardly matters, near it a lot
    assert np.allclose(moved[0], base[0], rtol=2e-3)
    assert np.all(np.abs(moved[1] / base[1] - 1) > 0.5)


def test_robot_f_lies_where_the_brief_puts_it():
    nominal = ROBOT_X.__class__()
    assert ROBOT_F.mass / nominal.mass - 1 == pytest.approx(-0.31, abs=0.005)
    assert ROBOT_F.length / nominal.length - 1 == pytest.approx(-0.18, abs=0.005)
    assert ROBOT_F.resonance_freqs_hz[0] == 6.4
    for name in ('mass', 'length', 'inertia_cog', 'actuator_time_constant'):
        assert abs(getattr(ROBOT_X, name) / getattr(nominal, name) - 1) <= 0.2
    for name in ('resonance_freqs_hz', 'antiresonance_freqs_hz'):
        assert np.all(np.abs(np.divide(getattr(ROBOT_X, name), getattr(nominal, name)) - 1) <= 0.2)


def test_the_balance_holds_the_gravity_torque_of_a_tilted_mount():
    """With the IMU tilted by δ, PD+ balances the reported angle; the truth leans by about δ."""
    tilt = math.radians(1.5)
    rec = record(ROBOT_X, Mismatch(mount_tilt_rad=tilt), excitation=ExcitationSignal(kind='none'),
                 lead_s=3.0, tail_s=0.0, ideal_sensor=True)
    mgl = ROBOT_X.mass * ROBOT_X.gravity * ROBOT_X.length
    # equilibrium: mgl sin(φ_r − δ) − K_P φ_r − mgl sin φ_r = 0, φ_r the reported angle
    reported = brentq(
        lambda r: mgl * math.sin(r - tilt) - 1250.0 * r - mgl * math.sin(r), -tilt, tilt)
    assert rec.reported[-1, 0] == pytest.approx(reported, rel=0.02)
    assert rec.phi[-1] == pytest.approx(reported - tilt, rel=0.02)


def test_the_bag_reads_back_as_recorded(tmp_path):
    rec = record(ROBOT_F, ALL_MISMATCHES, excitation=ExcitationSignal(duration_s=2.0),
                 lead_s=0.5, tail_s=0.2)
    bag = write_bag(rec, tmp_path / 'bag')
    prior = ROBOT_F.plant_parameters()
    y, u, excitation, dt, _ = recorded_series(bag, IdentifyOptions(), prior)
    assert dt == pytest.approx(ROBOT_F.sample_period)
    np.testing.assert_allclose(y, rec.reported, atol=1e-9)
    np.testing.assert_allclose(u, rec.command, atol=1e-12)
    np.testing.assert_allclose(excitation, rec.excitation, atol=1e-12)


@pytest.mark.parametrize('kind', ['multisine', 'chirp', 'prbs'])
def test_the_excitation_has_its_rms_and_band(kind):
    signal = ExcitationSignal(kind=kind, duration_s=20.0)
    x = signal.samples(1e-3)
    assert np.sqrt(np.mean(x ** 2)) == pytest.approx(3.0, rel=1e-9)
    spectrum = np.abs(np.fft.rfft(x)) ** 2
    f = np.fft.rfftfreq(len(x), 1e-3)
    in_band = spectrum[(f >= 0.3) & (f <= 30.0)].sum() / spectrum.sum()
    # a PRBS clocked at 2.5 f_max keeps about 2/3 of its power below f_max (sinc² spectrum)
    assert in_band > {'multisine': 0.99, 'chirp': 0.9, 'prbs': 0.6}[kind]


def test_the_compiled_loop_is_its_python_source_to_the_bit(monkeypatch):
    """The robot runs compiled; run as plain Python (every mismatch, friction too) it is equal."""
    import independent_robot

    def recorded():
        rec = record(ROBOT_F, ALL_MISMATCHES, excitation=ExcitationSignal(kind='prbs',
                                                                          duration_s=1.0),
                     lead_s=0.2, tail_s=0.1)
        return rec.reported, rec.ideal, rec.command, rec.phi, rec.specific_force

    compiled = recorded()
    for name in ('_derivative', '_imu_view', '_rk4', '_quantise', '_run'):
        monkeypatch.setattr(independent_robot, name,
                            getattr(independent_robot, name).py_func)
    for ours, python in zip(compiled, recorded()):
        np.testing.assert_array_equal(ours, python)
