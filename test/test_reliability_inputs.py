"""
Bad input to the controller node over real DDS.

Each case rejected and counted (or used and counted), the torque stays finite and within ±T_max,
diagnostics say so, and good data that follows is used again (docs/RELIABILITY.md).
"""

import math
import time

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402, I100
from flexbalance.imu.frames import encode, ImuMounting  # noqa: E402
from flexbalance.model.parameters import PlantParameters  # noqa: E402
from flexbalance.nodes.controller_node import ControllerNode  # noqa: E402
from flexbalance.nodes.messages import fill_imu_message, ns_to_stamp  # noqa: E402
from geometry_msgs.msg import WrenchStamped  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from ros_harness import Harness  # noqa: E402  (test/ helper)
from sensor_msgs.msg import Imu, JointState  # noqa: E402

PLANT = PlantParameters()
MOUNT = ImuMounting(length=PLANT.length, gravity=PLANT.gravity)
DT_NS = 1_000_000
Y_GOOD = np.array([0.01, 0.0, 0.0])


class Rig(Harness):
    """One controller node (expects frame 'imu_link') and a driver node in a private context."""

    def __init__(self):
        super().__init__('input_driver')
        self.ctrl = self.add(
            ControllerNode(
                context=self.context,
                parameter_overrides=[
                    Parameter('scheme', value='pd_notch_daf'),
                    Parameter('imu_frame_id', value='imu_link'),
                    Parameter('timeout', value=5.0),
                    Parameter('diagnostics_period', value=0.05),
                    # stamps follow the wall clock at whatever rate the test sends: no start check
                    Parameter('stamps.rate_tolerance', value=0.0),
                ],
            )
        )
        self.imu_pub = self.node.create_publisher(Imu, 'imu', 100)
        self.ref_pub = self.node.create_publisher(JointState, 'reference', 100)
        self.commands, self.diags = [], []
        self.node.create_subscription(
            WrenchStamped,
            'command',
            lambda m: self.commands.append(
                (m.header.stamp.sec * 10**9 + m.header.stamp.nanosec, m.wrench.torque.x)
            ),
            1000,
        )
        self.node.create_subscription(
            DiagnosticArray, '/diagnostics', lambda m: self.diags.append(m.status[0]), 100
        )
        self.spin_until(
            lambda: (
                self.imu_pub.get_subscription_count() > 0
                and self.ref_pub.get_subscription_count() > 0
            )
        )
        self.stamp = time.time_ns()

    def msg(self, y=Y_GOOD, stamp=None, frame='imu_link'):
        m = Imu()
        m.header.stamp = ns_to_stamp(self.stamp if stamp is None else stamp)
        m.header.frame_id = frame
        fill_imu_message(m, encode(y, MOUNT))
        return m

    def next_stamp(self, now=True):
        """Stamp of a timely sample: the wall clock (the node's clock) or +1 ms."""
        self.stamp = max(self.stamp + DT_NS, time.time_ns()) if now else self.stamp + DT_NS
        return self.stamp

    def good(self, n=1, now=True):
        """Send n good samples; each must be answered (stamped with its stamp)."""
        for _ in range(n):
            s = self.next_stamp(now)
            self.imu_pub.publish(self.msg(stamp=s))
            self.spin_until(lambda: self.commands and self.commands[-1][0] == s)

    def bad(self, m, counter, expect=1):
        """Send a bad message; ``counter`` must grow by ``expect`` and no command answer it."""
        before = self.ctrl.counts[counter]
        n_cmd = len(self.commands)
        self.imu_pub.publish(m)
        self.spin_until(lambda: self.ctrl.counts[counter] >= before + expect)
        self.good(1)  # recovery: the next good sample is used...
        answered = {s for s, _ in self.commands[n_cmd:]}
        assert stamp_of(m) not in answered  # ...and the bad one was not
        return self.ctrl.counts[counter] - before


def stamp_of(m):
    return m.header.stamp.sec * 10**9 + m.header.stamp.nanosec


@pytest.fixture(scope='module')
def rig():
    r = Rig()
    r.good(30)
    yield r
    # whatever happened in this module: every command was finite and within ±T_max
    u = np.array([c[1] for c in r.commands])
    assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= PLANT.torque_max)
    r.close()


def last_diag(rig, since):
    rig.spin_until(lambda: len(rig.diags) > since + 1)
    return rig.diags[-1]


FIELDS = [
    'orientation.w',
    'orientation.x',
    'orientation.y',
    'orientation.z',
    'angular_velocity.x',
    'angular_velocity.y',
    'angular_velocity.z',
    'linear_acceleration.x',
    'linear_acceleration.y',
    'linear_acceleration.z',
]


def test_nan_or_inf_in_any_field_is_rejected_and_counted(rig):
    tried = 0
    for field in FIELDS:
        for bad_value in (math.nan, math.inf, -math.inf):
            m = rig.msg(stamp=rig.next_stamp())
            group, axis = field.split('.')
            setattr(getattr(m, group), axis, bad_value)
            assert rig.bad(m, 'rejected_nonfinite') == 1, field
            tried += 1
    assert tried == 30
    n = len(rig.diags)
    d = last_diag(rig, n)
    values = {kv.key: kv.value for kv in d.values}
    assert int(values['rejected_nonfinite']) >= 30
    rig.good(5)


@pytest.mark.parametrize(
    'q,why',
    [
        ((0.0, 0.0, 0.0, 0.0), 'zero'),
        ((1.5, 0.0, 0.0, 0.0), 'norm 1.5'),
        ((0.97, 0.05, 0.0, 0.0), 'norm 0.97'),
    ],
)
def test_zero_or_non_unit_quaternion_is_rejected(rig, q, why):
    m = rig.msg(stamp=rig.next_stamp())
    m.orientation.w, m.orientation.x, m.orientation.y, m.orientation.z = q
    assert rig.bad(m, 'rejected_quaternion') == 1, why


def test_a_unit_quaternion_within_float32_rounding_is_accepted(rig):
    # float32 drivers: norm off by ~1e-7 — must not be rejected
    m = rig.msg(stamp=rig.next_stamp())
    m.orientation.w = float(np.float32(m.orientation.w)) * (1 + 3e-7)
    before = rig.ctrl.counts['samples']
    rig.imu_pub.publish(m)
    rig.spin_until(lambda: rig.ctrl.counts['samples'] == before + 1)


@pytest.mark.parametrize(
    'y,name',
    [
        ([2.0, 0.0, 0.0], 'phi_m'),
        ([0.01, 25.0, 0.0], 'dphi_m'),
        ([0.01, 0.0, 80.0], 'a_m'),
        ([-1.7, 0.0, 0.0], 'phi_m'),
    ],
)
def test_values_outside_physical_bounds_are_rejected(rig, y, name):
    m = rig.msg(y=np.array(y), stamp=rig.next_stamp())
    assert rig.bad(m, 'rejected_bounds') == 1, name


def test_wrong_frame_id_is_rejected(rig):
    assert rig.bad(rig.msg(stamp=rig.next_stamp(), frame='camera_link'), 'rejected_frame') == 1
    assert rig.bad(rig.msg(stamp=rig.next_stamp(), frame=''), 'rejected_frame') == 1


def test_old_duplicate_and_future_stamps(rig):
    rig.good(3)
    last_stamp, last_u = rig.commands[-1]
    # older than the last accepted: rejected
    assert rig.bad(rig.msg(stamp=last_stamp - 5 * DT_NS), 'rejected_old') == 1
    # from the future (10 s ahead of the stream's clock): rejected, the stream goes on
    assert rig.bad(rig.msg(stamp=time.time_ns() + 10**10), 'rejected_future') == 1
    # duplicate: answered with the last command, the scheme is not stepped
    last_stamp, last_u = rig.commands[-1]
    samples = rig.ctrl.counts['samples']
    dup = rig.ctrl.counts['duplicates']
    rig.imu_pub.publish(rig.msg(stamp=last_stamp))
    rig.spin_until(lambda: rig.ctrl.counts['duplicates'] == dup + 1)
    rig.spin_until(
        lambda: (
            rig.commands[-1][0] == last_stamp
            and len(rig.commands) >= 2
            and rig.commands[-2][0] == last_stamp
        )
    )
    assert rig.commands[-1][1] == last_u and rig.ctrl.counts['samples'] == samples


def test_stamp_stream_rebased_is_followed_after_resync(rig):
    # e.g. the IMU driver restarted with stamps from zero: after stamps.resync_after (200)
    # consecutive old stamps the controller follows the new stream
    policy = rig.ctrl.safe.stamps.policy
    before = rig.ctrl.counts['stamp_resyncs']
    old = rig.ctrl.counts['rejected_old']
    k0 = 10 * DT_NS
    for i in range(policy.resync_after):
        rig.imu_pub.publish(rig.msg(stamp=k0 + i * DT_NS))
        rig.spin_until(
            lambda: (
                rig.ctrl.counts['rejected_old'] + rig.ctrl.counts['stamp_resyncs']
                >= old + before + i + 1
            )
        )
    assert rig.ctrl.counts['stamp_resyncs'] == before + 1
    assert rig.ctrl.counts['rejected_old'] == old + policy.resync_after - 1
    rig.spin_until(
        lambda: rig.commands[-1][0] == k0 + (policy.resync_after - 1) * DT_NS
    )  # answered
    # back to wall-clock stamps: a jump far ahead → "future" until the next re-base
    rig.stamp = time.time_ns()
    fut = rig.ctrl.counts['rejected_future']
    for i in range(policy.resync_after):
        rig.imu_pub.publish(rig.msg(stamp=rig.next_stamp()))
        rig.spin_until(
            lambda: (
                rig.ctrl.counts['rejected_future'] + rig.ctrl.counts['stamp_resyncs']
                >= fut + before + 1 + i + 1
            )
        )
    assert rig.ctrl.counts['stamp_resyncs'] == before + 2
    rig.good(3)


def test_burst_of_late_messages_is_used_in_order_and_counted(rig):
    rig.good(20)
    late_before = rig.ctrl.counts['late_samples']
    n_cmd = len(rig.commands)
    burst = []
    for _ in range(60):  # 60 samples taken 1 ms apart, held back, then sent at once
        burst.append(rig.msg(stamp=rig.next_stamp()))
        time.sleep(0.001)
    for i in range(0, len(burst), 5):  # at once, in groups the IMU queue (depth 10) holds
        for m in burst[i: i + 5]:
            rig.imu_pub.publish(m)
        rig.spin_until(lambda: rig.commands and rig.commands[-1][0] == stamp_of(burst[i + 4]))
    answered = [s for s, _ in rig.commands[n_cmd:]]
    assert answered == [stamp_of(m) for m in burst]  # every one used, in order
    late = rig.ctrl.counts['late_samples'] - late_before
    assert late >= 25  # the first ~40 are > 20 ms (stamps.max_latency) late
    n = len(rig.diags)
    rig.spin_until(lambda: len(rig.diags) > n + 1)
    assert any(
        x.level == DiagnosticStatus.WARN and 'late' in x.message for x in rig.diags[n - 2:]
    )
    rig.good(60, now=False)  # timely 1 kHz data again (stamps 1 ms apart): diagnostics OK
    rig.spin_until(lambda: rig.diags[-1].level == DiagnosticStatus.OK, timeout=3.0)


def test_imu_rate_at_ten_percent_is_flagged_gaps_filled_and_recovers(rig):
    rig.good(30, now=False)  # nominal 1 kHz stamps first
    assert not rig.ctrl.safe.low_rate
    filled = rig.ctrl.counts['gap_samples_filled']
    events = rig.ctrl.counts['low_rate_events']
    n_cmd = len(rig.commands)
    for _ in range(40):  # 100 Hz instead of 1 kHz: stamps 10 ms apart, in real time
        rig.stamp += 10 * DT_NS
        s = rig.stamp
        while time.time_ns() < s:
            rig.executor.spin_once(timeout_sec=0.001)
        rig.imu_pub.publish(rig.msg(stamp=s))
        rig.spin_until(lambda: rig.commands and rig.commands[-1][0] == s)
    assert rig.ctrl.safe.low_rate and rig.ctrl.counts['low_rate_events'] == events + 1
    assert rig.ctrl.counts['gap_samples_filled'] - filled == 9 * 40  # 9 missed per sample
    n = len(rig.diags)
    d = last_diag(rig, n)
    assert d.level == DiagnosticStatus.WARN and 'rate' in d.message
    u = np.array([c[1] for c in rig.commands[n_cmd:]])
    assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= PLANT.torque_max)
    rig.good(40, now=False)  # back to 1 kHz stamps
    assert not rig.ctrl.safe.low_rate


def test_reference_out_of_range_or_nan_is_rejected_and_the_old_one_kept(rig):
    rig.good(3)
    before = rig.ctrl.counts['rejected_references']
    for pos, vel in ((0.5, 0.0), (math.nan, 0.0), (0.01, 5.0), (-0.2, 0.0), (0.01, math.inf)):
        ref = JointState()
        ref.position, ref.velocity = [pos], [vel]
        rig.ref_pub.publish(ref)
    rig.spin_until(lambda: rig.ctrl.counts['rejected_references'] == before + 5)
    rig.good(2)
    assert rig.ctrl.safe.last_reference == (0.0, 0.0)
    ok = JointState()
    ok.position, ok.velocity = [0.02], [0.0]
    rig.ref_pub.publish(ok)
    rig.spin_until(lambda: len(rig.ctrl.runtime.reference) == 1)
    rig.good(2)
    assert rig.ctrl.safe.last_reference == (0.02, 0.0)
    back = JointState()
    back.position = [0.0]
    rig.ref_pub.publish(back)
    rig.spin_until(lambda: len(rig.ctrl.runtime.reference) == 1)
    rig.good(2)
