"""
Driver conformance: the real controller node over DDS on the streams real IMU drivers publish.

Each stream is built here from the plant's measured signals with independent kinematics
(test_imu_drivers.driver_message) in one driver convention — full orientation; no orientation
(REP 145 flag, zero quaternion); gravity removed; NED; a rotated mounting; bursty USB stamps;
200/400/500 Hz; every message sent twice; a coarse stamp clock — and published, in lockstep
with a simulated noisy plant at the stream's rate, to a ControllerNode configured as
docs/NODES.md says for that driver.  For each: the decoded (φ_m, φ̇_m, a_m) match the truth
within the noise (the tilt estimate within its documented error) and the loop holds the plant
upright from 2°.  Then the streams the controller must refuse, with zero torque and the reason.
"""

import math

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')
pytestmark = pytest.mark.slow  # twelve driver streams closing the loop over DDS

from flexbalance.model.parameters import PlantParameters  # noqa: E402, I100
from flexbalance.model.plant import FlexiblePendulum  # noqa: E402
from flexbalance.nodes.controller_node import ControllerNode  # noqa: E402
from flexbalance.nodes.messages import ns_to_stamp  # noqa: E402
from flexbalance.topics import stamp_ns  # noqa: E402
from geometry_msgs.msg import WrenchStamped  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from ros_harness import Harness  # noqa: E402  (test/ helper)
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import Imu  # noqa: E402
from test_imu_drivers import driver_message, rot  # noqa: E402  (independent kinematics)

NOMINAL = PlantParameters()
SIGMA = np.sqrt(NOMINAL.imu.noise_variance)
QUANT = np.array(NOMINAL.imu.quantisation)
T0_NS = 10**9  # stamps start at 1 s of simulated time
ROTATED = (0.1, -0.2, 2.5)

STREAMS = {
    'full_orientation': {},
    'no_orientation': {'orientation': False},
    'gravity_removed': {'gravity': False, 'params': {'imu.remove_gravity': False}},
    'ned': {'ned': True, 'frame': 'imu_link_ned'},
    'rotated_mounting': {'mount': ROTATED, 'params': {'imu.mounting_rpy': list(ROTATED)}},
    'bursty_usb_200hz': {'rate': 200.0, 'stamps': 'bursty'},
    'rate_200hz': {'rate': 200.0},
    'rate_400hz': {'rate': 400.0},
    'rate_500hz': {'rate': 500.0},
    'duplicated': {'copies': 2},
    'coarse_stamps': {'stamps': 'coarse'},
    'no_orientation_400hz_ned': {'rate': 400.0, 'orientation': False, 'ned': True,
                                 'frame': 'imu_link_ned'},
}


def stamp_of(k, period_ns, kind):
    """
    Return the stamp of sample k.

    Regular, USB bursts (9 samples stamped on arrival 10 µs apart), or a stamp clock of twice
    the sample period (pairs share a stamp).
    """
    if kind == 'bursty':
        return T0_NS + (k // 9 + 1) * 9 * period_ns + (k % 9) * 10_000
    if kind == 'coarse':
        return T0_NS + (k // 2) * 2 * period_ns
    return T0_NS + k * period_ns


def imu_message(y, stamp_ns, stream):
    q, w, f = driver_message(
        *y,
        mount=_mount(stream.get('mount')),
        ned=stream.get('ned', False),
        gravity=stream.get('gravity', True),
    )
    m = Imu()
    m.header.stamp = ns_to_stamp(stamp_ns)
    m.header.frame_id = stream.get('frame', 'imu_link')
    if stream.get('orientation', True):
        m.orientation.w, m.orientation.x, m.orientation.y, m.orientation.z = (float(v) for v in q)
        m.orientation_covariance[0] = float(NOMINAL.imu.noise_variance[0])
    else:  # REP 145: "no orientation", and an all-zero quaternion as imu/data_raw has
        m.orientation.w = 0.0
        m.orientation_covariance[0] = -1.0
    m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z = (float(v) for v in w)
    m.linear_acceleration.x, m.linear_acceleration.y, m.linear_acceleration.z = (
        float(v) for v in f
    )
    m.angular_velocity_covariance[0] = float(NOMINAL.imu.noise_variance[1])
    return m


def _mount(rpy):
    if rpy is None:
        return np.eye(3)
    return rot('z', rpy[2]) @ rot('y', rpy[1]) @ rot('x', rpy[0])


class DriverRig(Harness):
    """A controller on simulated time (/clock) and a driver node publishing Imu messages."""

    def __init__(self, rate, params):
        super().__init__('imu_driver')
        overrides = {
            'use_sim_time': True,
            'scheme': 'pd_notch_daf',
            'sample_rate': float(rate),
            'timeout': 5.0,
            **params,
        }
        self.ctrl = self.add(
            ControllerNode(
                context=self.context,
                parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()],
            )
        )
        self.clock_pub = self.node.create_publisher(Clock, '/clock', 10)
        self.imu_pub = self.node.create_publisher(Imu, 'imu', 100)
        self.answers = {}
        self.node.create_subscription(
            WrenchStamped,
            'command',
            lambda m: self.answers.setdefault(stamp_ns(m.header.stamp), []).append(
                m.wrench.torque.x
            ),
            1000,
        )
        self.spin_until(
            lambda: (
                self.imu_pub.get_subscription_count() > 0
                and self.clock_pub.get_subscription_count() > 0
            )
        )

    def exchange(self, msg, copies=1):
        """Set the clock to the stamp, publish ``msg`` ``copies`` times, wait for the answers."""
        stamp = stamp_ns(msg.header.stamp)
        self.clock_pub.publish(Clock(clock=msg.header.stamp))
        self.spin_until(lambda: self.ctrl.get_clock().now().nanoseconds >= stamp)
        have = len(self.answers.get(stamp, []))
        for _ in range(copies):
            self.imu_pub.publish(msg)
        self.spin_until(lambda: len(self.answers.get(stamp, [])) >= have + copies)
        return self.answers[stamp][-1]


def run_stream(stream, duration=1.5, seed=4, hold=1.0):
    """
    Run the loop and return its record.

    ``hold`` s with the plant held at 2° (the robot supported while the
    controller starts, as docs/NODES.md asks: its commands are not applied, the tilt estimate
    settles), then released for ``duration`` s: long enough for the last 0.5 s to be settled
    (the scheme's recovery from 2° is over within the first second at every stream rate),
    short because every sample is a round trip over DDS.
    """
    rate = stream.get('rate', 1000.0)
    plant_p = NOMINAL.replace(sample_period=1.0 / rate)
    plant = FlexiblePendulum(plant_p, seed=seed)
    plant.reset(tilt=math.radians(2.0))
    period_ns = int(round(1e9 / rate))
    rig = DriverRig(rate, stream.get('params', {}))
    truth, decoded, phi = [], [], []
    n_hold = int(hold * rate)
    try:
        for k in range(n_hold + int(duration * rate)):
            y_ideal, y = plant.measure(0.0)
            if k < n_hold:  # held still: no acceleration (the support carries the weight)
                y = y - np.array([0.0, 0.0, y_ideal[2]])
            msg = imu_message(y, stamp_of(k, period_ns, stream.get('stamps')), stream)
            u = rig.exchange(msg, stream.get('copies', 1))
            if k < n_hold:
                continue  # held: the plant does not move
            truth.append(y_ideal)
            decoded.append(np.array(rig.ctrl.safe.last_measurement))
            phi.append(plant.x[1])
            plant.step(u, 0.0)
        counts = dict(rig.ctrl.counts)
        refusal = rig.ctrl.safe.refusal
        design_dt = rig.ctrl.scheme.dt
    finally:
        rig.close()
    t = np.arange(len(phi)) / rate
    return t, np.array(truth), np.array(decoded), np.array(phi), counts, refusal, design_dt


@pytest.mark.parametrize('name', list(STREAMS))
def test_driver_stream_is_decoded_and_balanced(name):
    stream = STREAMS[name]
    t, truth, decoded, phi, counts, refusal, design_dt = run_stream(stream)
    rate = stream.get('rate', 1000.0)
    assert design_dt == pytest.approx(1.0 / rate)  # every scheme designed at the IMU's rate
    assert refusal is None and counts['rejected_samples'] == 0
    n_all = len(t) + int(1.0 * rate)  # with the samples while held
    assert counts['samples'] == n_all  # each sample stepped once (bursts and repeats too)
    if stream.get('copies', 1) > 1:
        assert counts['duplicates'] == n_all  # the resends answered, not stepped
    assert counts['gap_samples_filled'] == 0  # no burst mistaken for missed samples
    err = decoded - truth
    if stream.get('orientation', True):
        # the message's angle: its noise (6σ) and quantisation (half a step) only
        assert np.max(np.abs(err[:, 0])) < 6 * SIGMA[0] + QUANT[0] / 2
    else:
        # the tilt estimate (docs/NODES.md): within 0.05°, through the recovery from 2° too
        assert np.max(np.abs(err[:, 0])) < math.radians(0.05)
    assert np.max(np.abs(err[:, 1])) < 6 * SIGMA[1]
    a_tol = 6 * SIGMA[2] + NOMINAL.gravity * np.max(np.abs(err[:, 0]))
    assert np.max(np.abs(err[:, 2])) < a_tol + 1e-9
    # the loop holds the noisy plant upright from 2°
    assert np.max(np.abs(phi)) < math.radians(3.0)
    assert np.max(np.abs(phi[t >= t[-1] - 0.5])) < math.radians(0.25)


def refused_run(stream, n, rate=1000.0):
    rig = DriverRig(rate, stream.get('params', {}))
    plant = FlexiblePendulum(NOMINAL.replace(sample_period=1.0 / stream.get('rate', rate)), 1)
    period_ns = int(round(1e9 / stream.get('rate', rate)))
    try:
        answers = []
        for k in range(n):
            _, y = plant.measure(0.0)
            msg = imu_message(y, stamp_of(k, period_ns, None), stream)
            if stream.get('no_rate'):
                msg.angular_velocity_covariance[0] = -1.0
            answers.append(rig.exchange(msg))
        return answers, rig.ctrl.diagnostics(), dict(rig.ctrl.counts)
    finally:
        rig.close()


def test_no_orientation_with_orientation_source_message_is_refused_loudly():
    stream = {'orientation': False, 'params': {'orientation_source': 'message'}}
    answers, diag, counts = refused_run(stream, 50)
    assert answers == [0.0] * 50 and counts['refused_no_orientation'] == 50
    assert diag.level == diag.ERROR and 'no orientation' in diag.message


def test_no_angular_velocity_is_refused_with_the_reason():
    answers, diag, counts = refused_run({'no_rate': True}, 20)
    assert answers == [0.0] * 20 and counts['refused_no_rate'] == 20
    assert diag.level == diag.ERROR and 'angular velocity' in diag.message


def test_stamps_at_another_rate_than_sample_rate_are_refused():
    # a 500 Hz IMU on a controller configured for 1 kHz: refused once measured (0.5 s)
    answers, diag, counts = refused_run({'rate': 500.0}, 400)
    assert answers[-100:] == [0.0] * 100 and counts['refused_rate'] >= 100
    assert diag.level == diag.ERROR and 'sample_rate' in diag.message and '500' in diag.message


def test_a_second_stream_with_its_own_stamps_is_refused_and_named():
    # a forgotten second plant behind one bridge or relay: its stamps run 5 s behind,
    # interleaved, and its samples come from the same writer, so the per-sample writer check
    # (test_imu_publishers.py) cannot tell: the stamps alone must
    rig = DriverRig(1000.0, {'max_imu_publishers': 0})
    second = rig.imu_pub  # the bridge's one writer
    plant = FlexiblePendulum(NOMINAL, seed=2)
    try:
        answers = []
        for k in range(200):
            _, y = plant.measure(0.0)
            answers.append(rig.exchange(imu_message(y, T0_NS + 5 * 10**9 + k * 10**6, {})))
            old = rig.ctrl.counts['rejected_old']
            second.publish(imu_message(y, T0_NS + k * 10**6, {}))
            rig.spin_until(lambda: rig.ctrl.counts['rejected_old'] > old)
        diag = rig.ctrl.diagnostics()
    finally:
        rig.close()
    assert answers[-50:] == [0.0] * 50
    assert diag.level == diag.ERROR and 'interleaved' in diag.message
