"""The identification excitation: its signal, its safe bounds, and in the controller node."""

from flexbalance.errors import ParameterError
from flexbalance.model import nominal_parameters
from flexbalance.simulation.excitation import (
    check_excitation,
    Excitation,
    excitation_signal,
    ExcitationSettings,
    ExcitedScheme,
)
import numpy as np
import pytest

PLANT = nominal_parameters()
DT = PLANT.sample_period


@pytest.mark.parametrize('signal', ['multisine', 'chirp'])
def test_signal_has_its_rms_and_its_power_in_the_band(signal):
    s = ExcitationSettings(enabled=True, signal=signal, f_min_hz=1.0, f_max_hz=15.0,
                           rms_nm=2.5, duration_s=20.0)
    x = excitation_signal(s, DT)
    assert len(x) == 20000
    assert np.sqrt(np.mean(x**2)) == pytest.approx(2.5, rel=1e-12)
    power = np.abs(np.fft.rfft(x)) ** 2
    f = np.fft.rfftfreq(len(x), DT)
    inside = power[(f >= 0.8) & (f <= 16.0)].sum()
    assert inside / power.sum() > 0.99  # Parseval: almost all of the torque is in the band
    assert x[0] == 0.0 and abs(x[-1]) < 1e-3  # faded in and out: no torque jump


def test_multisine_excites_every_line_of_the_band():
    s = ExcitationSettings(enabled=True, f_min_hz=0.5, f_max_hz=5.0, duration_s=10.0)
    power = np.abs(np.fft.rfft(excitation_signal(s, DT))) ** 2
    f = np.fft.rfftfreq(10000, DT)
    band = power[(f >= 1.0) & (f <= 4.5)]
    assert band.min() > 0.1 * band.max()


@pytest.mark.parametrize('changes, match', [
    ({'rms_nm': 20.0}, 'rms_nm.*safe bound'),
    ({'f_max_hz': 450.0}, 'f_max_hz.*sample rate'),
    ({'f_min_hz': 0.01}, 'f_min_hz.*duration_s'),
])
def test_unsafe_excitation_is_refused_with_the_bound(changes, match):
    s = ExcitationSettings(enabled=True, **changes)
    with pytest.raises(ParameterError, match=match):
        check_excitation(s, PLANT.torque_max, DT)


@pytest.mark.parametrize('changes, match', [
    ({'signal': 'noise'}, 'signal'),
    ({'f_min_hz': 5.0, 'f_max_hz': 2.0}, 'f_min_hz < f_max_hz'),
    ({'rms_nm': float('nan')}, 'rms_nm'),
])
def test_invalid_settings_are_refused(changes, match):
    with pytest.raises(ParameterError, match=match):
        ExcitationSettings(**changes)


def test_excited_scheme_adds_the_excitation_before_the_final_clamp():
    class Constant:
        name, last_command = 'constant', 0.0

        def reset(self, *a):
            pass

        def step(self, y, r):
            return 118.0  # near T_max: the excitation must not push the command past it

    s = ExcitationSettings(enabled=True, start_s=0.0, duration_s=5.0, rms_nm=3.0, f_min_hz=1.0)
    exc = Excitation(s, PLANT.torque_max, DT)
    scheme = ExcitedScheme(Constant(), exc, PLANT.torque_max)
    u = np.array([scheme.step(None, None) for _ in range(exc.n_samples + 10)])
    e = np.array([exc.at(k) for k in range(len(u))])
    np.testing.assert_allclose(u, np.minimum(118.0 + e, PLANT.torque_max))
    assert np.max(u) == PLANT.torque_max and np.all(u[-10:] == 118.0)


# ---- in the controller node -------------------------------------------------------------------
def test_controller_node_publishes_and_adds_the_excitation():
    rclpy = pytest.importorskip('rclpy')  # noqa: F841
    from flexbalance.imu.frames import encode, ImuMounting
    from flexbalance.nodes.controller_node import ControllerNode
    from flexbalance.nodes.messages import fill_imu_message, ns_to_stamp
    from geometry_msgs.msg import WrenchStamped
    from rclpy.parameter import Parameter
    from ros_harness import Harness
    from sensor_msgs.msg import Imu

    h = Harness()
    try:
        params = [Parameter('excitation.enabled', value=True),
                  Parameter('excitation.start_s', value=0.0),
                  Parameter('excitation.duration_s', value=2.0),
                  Parameter('excitation.f_min_hz', value=2.0),
                  Parameter('excitation.f_max_hz', value=20.0),
                  Parameter('excitation.seed', value=5)]
        h.add(ControllerNode(context=h.context, parameter_overrides=params))
        imu_pub = h.node.create_publisher(Imu, 'imu', 10)
        got = {'command': {}, 'excitation': {}}
        for topic in got:
            h.node.create_subscription(
                WrenchStamped, topic,
                lambda m, t=topic: got[t].__setitem__(
                    m.header.stamp.sec * 10**9 + m.header.stamp.nanosec, m.wrench.torque.x),
                100)
        h.spin_until(lambda: imu_pub.get_subscription_count() > 0)
        mounting = ImuMounting(length=PLANT.length, gravity=PLANT.gravity)
        start = 10**9
        for k in range(60):
            msg = Imu()
            msg.header.stamp = ns_to_stamp(start + k * 10**6)
            msg.header.frame_id = 'imu_link'
            fill_imu_message(msg, encode(np.zeros(3), mounting))  # upright at rest: PD+ is 0
            imu_pub.publish(msg)
            h.spin_until(lambda: start + k * 10**6 in got['excitation'], 5.0)
        expected = excitation_signal(
            ExcitationSettings(enabled=True, start_s=0.0, duration_s=2.0, f_min_hz=2.0,
                               f_max_hz=20.0, seed=5),
            DT)
        stamps = sorted(got['excitation'])
        sent = np.array([got['excitation'][s] for s in stamps])
        np.testing.assert_allclose(sent, expected[:len(sent)], atol=1e-12)
        h.spin_until(lambda: all(s in got['command'] for s in stamps), 5.0)
        np.testing.assert_allclose([got['command'][s] for s in stamps], sent, atol=1e-9)
    finally:
        h.close()


def test_controller_node_refuses_an_unsafe_excitation():
    pytest.importorskip('rclpy')
    from flexbalance.nodes.controller_node import ControllerNode
    from rclpy.parameter import Parameter
    from ros_harness import Harness

    h = Harness()
    try:
        with pytest.raises(ParameterError, match='rms_nm.*safe bound'):
            ControllerNode(context=h.context, parameter_overrides=[
                Parameter('excitation.enabled', value=True),
                Parameter('excitation.rms_nm', value=50.0)])
    finally:
        h.close()
