"""
The metrics node reports a run that is no result as an error with its reason, never a number.

Driven by a test node over real DDS: a record of the unstable fall (closed form, exp(λt)), a
loop without a controller, two publishers on ``imu``.
"""

import json
import math

from flexbalance.imu.frames import encode, ImuMounting
from flexbalance.model import nominal_parameters
import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')

from flexbalance.nodes.messages import fill_imu_message, ns_to_stamp, set_torque  # noqa: E402,I100
from flexbalance.nodes.metrics_node import MetricsNode  # noqa: E402
from geometry_msgs.msg import WrenchStamped  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import Imu, JointState  # noqa: E402

PLANT = nominal_parameters()
DT_NS = 1_000_000


def imu_msg(y, stamp_ns):
    msg = Imu()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = 'imu_link'
    fill_imu_message(msg, encode(np.asarray(y, dtype=float), ImuMounting()))
    return msg


def metrics_node(harness, tmp_path, **params):
    values = {
        'scenario': 'step',
        'observe': 1.0,
        'record_format': 'csv',  # these tests are about the verdict, not the recording
        'csv_file': '',
        'report_file': str(tmp_path / 'report.json'),
        'exit_when_done': False,
    }
    values.update(params)
    return harness.add(
        MetricsNode(
            context=harness.context,
            parameter_overrides=[Parameter(k, value=v) for k, v in values.items()],
        )
    )


def wait_matched(harness, *publishers):
    for p in publishers:
        harness.spin_until(lambda p=p: p.get_subscription_count() > 0)


def test_a_fall_is_reported_as_an_error_with_null_measures(harness, tmp_path):
    node = metrics_node(harness, tmp_path, drive=False)
    imu = harness.node.create_publisher(Imu, 'imu', 100)
    ideal = harness.node.create_publisher(Imu, 'imu_ideal', 1000)  # reliable, as the plant's
    cmd = harness.node.create_publisher(WrenchStamped, 'command', 100)
    ref = harness.node.create_publisher(JointState, 'reference', 10)
    wait_matched(harness, imu, ideal, cmd, ref)
    step = JointState()
    step.header.stamp = ns_to_stamp(1000 * DT_NS)
    step.position = [math.radians(1.0)]
    ref.publish(step)
    # the uncontrolled rigid body: φ = φ0 exp(λ t), λ = sqrt(m g l / I_0); past 12.9° at 1.8 s
    lam = PLANT.unstable_pole
    for k in range(2000):
        phi = 1e-3 * math.exp(lam * k * 1e-3)
        imu.publish(imu_msg([phi, lam * phi, 0.0], k * DT_NS))
        ideal.publish(imu_msg([phi, lam * phi, 0.0], k * DT_NS))
        c = WrenchStamped()
        c.header.stamp = ns_to_stamp(k * DT_NS)
        set_torque(c, 'frontal', PLANT.torque_max)
        cmd.publish(c)
        if k % 10 == 0:  # keep the backlog far below the subscriptions' depth
            harness.spin_until(lambda k=k: node.counts['imu_ideal'] > k - 20)
    harness.spin_until(node.finished.done, 10.0)
    report = json.loads((tmp_path / 'report.json').read_text())
    assert report['status'] == 'error'
    peak = math.degrees(1e-3 * math.exp(lam * 1.999))  # the last sample of the window
    assert report['reason'].startswith(f'fell: |phi| reached {peak:.1f} deg, past the 12.9 deg')
    assert report['settling_time_s'] is None and report['overshoot_pct'] is None
    assert 'saturated' in report['reason']  # T_max on the whole window after the step


def test_no_controller_is_an_error_after_the_discovery_timeout(harness, tmp_path):
    node = metrics_node(harness, tmp_path, discovery_timeout=0.5)
    imu = harness.node.create_publisher(Imu, 'imu', 100)
    wait_matched(harness, imu)
    k = 0
    while not node.finished.done():
        imu.publish(imu_msg([0.0, 0.0, 0.0], k * DT_NS))
        k += 1
        harness.spin_for(0.002)
        assert k < 5000, 'the metrics node never gave up'
    result = node.result
    assert result['status'] == 'error'
    assert result['reason'] == (
        'waited 0.5 s for a command on /command (is the controller running?)'
    )
    assert result['settling_time_s'] is None


def test_two_imu_publishers_are_named_and_no_result(harness, tmp_path):
    node = metrics_node(harness, tmp_path)
    second = rclpy.create_node('second_plant', context=harness.context)
    harness.add(second)
    imus = [n.create_publisher(Imu, 'imu', 100) for n in (harness.node, second)]
    cmd = harness.node.create_publisher(WrenchStamped, 'command', 100)
    wait_matched(harness, *imus, cmd)
    k = 0
    while not node.finished.done():
        imus[k % 2].publish(imu_msg([0.0, 0.0, 0.0], k * DT_NS))
        c = WrenchStamped()
        c.header.stamp = ns_to_stamp(k * DT_NS)
        cmd.publish(c)
        k += 1
        harness.spin_for(0.002)
        assert k < 5000, 'the metrics node never gave up'
    assert node.result['status'] == 'error'
    assert node.result['reason'].startswith('2 publishers on /imu (')
    assert '/second_plant' in node.result['reason'] and '/test_driver' in node.result['reason']
