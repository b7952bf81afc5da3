"""
The simulator's rehearsal mismatches: an unmodelled mode, an IMU delay, a mount tilt.

Each against an independent expectation: the delayed record is the undelayed one shifted; the
tilted sensor's angle offset and specific force against ``g sin θ`` (read back from the bag
with ``rosbags`` alone) and the robot's steady state on it against PD+'s static balance; the
mode's response against the second-order element of SPEC §1.3 evaluated at ``jω``.
"""

import json
import math

from flexbalance.cli import main
from flexbalance.errors import ParameterError
from flexbalance.model import nominal_parameters
from flexbalance.schemes import make_scheme
from flexbalance.simulation import ImuMismatch, simulate, simulate_mismatched
from flexbalance.simulation.imu_mismatch import MismatchedImu
import numpy as np
import pytest
from scipy.optimize import brentq

NOMINAL = nominal_parameters()
DT = NOMINAL.sample_period


def _run(mismatch, n=1500, **options):
    scheme = make_scheme('pd_plus', NOMINAL)
    return simulate_mismatched(NOMINAL, scheme, mismatch, n_samples=n, **options)


def test_without_a_mismatch_the_run_is_the_plain_simulators():
    plain = simulate(NOMINAL, make_scheme('pd_plus', NOMINAL), n_samples=800, initial_tilt=0.01)
    same = _run(ImuMismatch(), n=800, initial_tilt=0.01)
    np.testing.assert_array_equal(same.y, plain.y)
    np.testing.assert_array_equal(same.x, plain.x)
    np.testing.assert_array_equal(same.u, plain.u)


@pytest.mark.parametrize('samples', [1, 3])
def test_the_delayed_record_is_the_undelayed_one_shifted(samples):
    res = _run(ImuMismatch(delay_samples=samples), initial_tilt=0.01, ideal_sensor=True)
    # y_ideal is the model's own IMU view: what the sensor reports N samples later
    np.testing.assert_array_equal(res.y[samples:], res.y_ideal[:-samples])
    np.testing.assert_array_equal(res.y[:samples], np.repeat(res.y_ideal[:1], samples, 0))


def test_the_delay_with_noise_shifts_the_noisy_measurement():
    # the sensor's errors come before the transport delay: the same draws, shifted
    imu = MismatchedImu(ImuMismatch(delay_samples=2), NOMINAL, seed=3)
    free = MismatchedImu(ImuMismatch(tilt_deg=1e-12), NOMINAL, seed=3)
    series = np.column_stack([np.sin(np.arange(50) * 0.1)] * 3) * [0.01, 0.1, 1.0]
    imu.reset(series[0]), free.reset(series[0])
    delayed = np.array([imu.measure(y) for y in series])
    direct = np.array([free.measure(y) for y in series])
    np.testing.assert_allclose(delayed[2:], direct[:-2], rtol=0, atol=1e-9)


def test_the_tilted_sensor_reads_the_offset_and_gravity_on_its_turned_axis(tmp_path):
    from rosbags.highlevel import AnyReader

    theta = math.radians(1.5)
    bag = tmp_path / 'bag'
    assert main(['simulate', '--scenario', 'step', '--ideal-sensor', '--quiet',
                 '--imu-tilt-deg', '1.5', '--bag', str(bag)]) == 0
    with AnyReader([bag]) as reader:
        connection = [c for c in reader.connections if c.topic == '/imu']
        _, _, raw = next(reader.messages(connections=connection))
        msg = reader.deserialize(raw, connection[0].msgtype)
    q = msg.orientation
    assert 2 * math.atan2(q.x, q.w) == pytest.approx(theta, rel=1e-12)
    # at rest upright the accelerometer on the turned tangential axis (−y) sees −g sin θ
    f = msg.linear_acceleration
    assert -f.y == pytest.approx(-NOMINAL.gravity * math.sin(theta), rel=1e-9)
    assert f.z == pytest.approx(NOMINAL.gravity * math.cos(theta), rel=1e-9)


def test_the_tilt_mixes_the_tangential_and_centripetal_accelerations():
    theta = math.radians(-2.0)
    imu = MismatchedImu(ImuMismatch(tilt_deg=-2.0), NOMINAL, ideal_sensor=True)
    y = np.array([0.003, 0.4, 1.7])
    imu.reset(y)
    phi, rate, acc = imu.measure(y)
    assert phi == pytest.approx(y[0] + theta, rel=1e-12)
    assert rate == y[1]
    # the acceleration (a t + a_c u, a_c = −l φ̇²) on the axis t cos θ − u sin θ
    a_c = -NOMINAL.length * y[1] ** 2
    assert acc == pytest.approx(y[2] * math.cos(theta) - a_c * math.sin(theta), rel=1e-12)


def test_pd_plus_balances_the_tilted_sensor_at_its_static_equilibrium():
    theta = math.radians(1.5)
    res = _run(ImuMismatch(tilt_deg=1.5), n=6000, ideal_sensor=True)
    k_p = make_scheme('pd_plus', NOMINAL).params.k_p
    mgl = NOMINAL.mass * NOMINAL.gravity * NOMINAL.length

    def torque_balance(phi):  # gravity + u = 0 with u = −K_P φ_m − m g l sin φ_m, φ_m = φ + θ
        return mgl * math.sin(phi) - k_p * (phi + theta) - mgl * math.sin(phi + theta)

    expected = brentq(torque_balance, -0.2, 0.2)
    assert res.phi[-1] == pytest.approx(expected, rel=1e-4)
    assert res.y[-1, 0] == pytest.approx(expected + theta, rel=1e-4)


def _element(mismatch, omega):
    """Return the SPEC §1.3 element of the mode at ``jω``, from its damped frequency and gain."""
    d = mismatch.mode_damping
    wp = 2 * math.pi * mismatch.mode_hz / math.sqrt(1 - d * d)
    wz = wp / math.sqrt(1 - mismatch.mode_gain)
    s = 1j * omega
    return (s * s / wz ** 2 + 2 * d * s / wz + 1) / (s * s / wp ** 2 + 2 * d * s / wp + 1)


def _measured_response(imu, omega, seconds=4.0):
    """Steady sinusoid through ``imu``: the complex gain on each signal (least squares)."""
    t = np.arange(int(round(seconds / DT))) * DT
    amplitude = np.array([0.01, 0.02, 0.5])
    series = np.sin(omega * t)[:, None] * amplitude
    imu.reset(series[0])
    out = np.array([imu.measure(y) for y in series])
    tail = t > seconds - 1.0  # the mode's transient, e^(−D ω t), long gone
    basis = np.column_stack([np.sin(omega * t[tail]), np.cos(omega * t[tail])])
    coef, *_ = np.linalg.lstsq(basis, out[tail] / amplitude, rcond=None)
    return coef[0] + 1j * coef[1]


@pytest.mark.parametrize('gain', [0.2, 0.5])
def test_the_mode_responds_as_its_second_order_element(gain):
    mismatch = ImuMismatch(mode_hz=38.0, mode_damping=0.03, mode_gain=gain)
    wp = 2 * math.pi * 38.0 / math.sqrt(1 - 0.03 ** 2)
    imu = MismatchedImu(mismatch, NOMINAL, ideal_sensor=True)
    at_resonance = _measured_response(imu, wp)
    np.testing.assert_allclose(at_resonance, _element(mismatch, wp), rtol=1e-5)
    for f_hz in (3.0, 15.0):  # in the band: close to the element (sampling warps it slightly)
        omega = 2 * math.pi * f_hz
        np.testing.assert_allclose(_measured_response(imu, omega), _element(mismatch, omega),
                                   rtol=2e-3)


def test_the_mode_passes_a_constant_unchanged():
    imu = MismatchedImu(ImuMismatch(mode_hz=40.0), NOMINAL, ideal_sensor=True)
    y = np.array([0.02, 0.0, 0.0])
    imu.reset(y)
    np.testing.assert_allclose([imu.measure(y) for _ in range(100)], [y] * 100, atol=1e-15)


@pytest.mark.parametrize('field, value', [
    ('delay_samples', -1), ('delay_samples', 1.5), ('tilt_deg', 45.0),
    ('mode_hz', float('nan')), ('mode_damping', 0.0), ('mode_gain', 1.0),
])
def test_a_mismatch_out_of_its_bounds_is_refused_by_name(field, value):
    with pytest.raises(ParameterError, match=field):
        ImuMismatch(**{field: value})


def test_a_mode_too_fast_for_the_sample_rate_is_refused(capsys):
    assert main(['simulate', '--quiet', '--imu-mode-hz', '390']) == 2
    assert 'mode_hz' in capsys.readouterr().err


def test_identify_reports_the_delay_of_a_rehearsal_bag(tmp_path):
    # one short recording: the shortest excitation identify accepts, the band up to 30 Hz
    # where a sample's phase ω T_s is largest
    bag, out = tmp_path / 'bag', tmp_path / 'out'
    assert main(['simulate', '--scenario', 'identify', '--quiet', '--bag', str(bag),
                 '--excitation-duration-s', '22', '--excitation-f-max-hz', '30',
                 '--imu-delay-samples', '1']) == 0
    assert main(['identify', str(bag), '--out', str(out), '--no-figures']) == 0
    summary = json.loads((out / 'identify.json').read_text())
    assert summary['fit']['imu_delay_samples'] == 1
    assert any('1 sample(s) late' in w for w in summary['warnings'])
