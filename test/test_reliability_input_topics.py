"""
Every scheduled input topic bounded, over real DDS, with a second participant sending.

Plant, controller and metrics node run (the plant in real time, the controller balancing it)
while another node publishes on ``disturbance`` and ``reference``:

* 1e300, NaN, ±inf in every field the nodes read, and bytes rclpy cannot deserialise: each
  value dropped and counted (in ``/diagnostics`` too), no node exits, the plant's IMU samples
  stay finite; a forged plant status whose count is no number leaves the metrics node running;
* a flood of changes stamped far ahead: every schedule holds at most its capacity (the memory
  of the 300 000-message case is a benchmark: docs/BENCHMARKS.md);
* ``use_sim_time`` set on the controller: refused with the reason, diagnostics go on; a
  controller started with it and no ``/clock`` still publishes its diagnostics.
"""

import math
import time

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue  # noqa: E402, I100
from flexbalance.nodes.controller_node import ControllerNode  # noqa: E402
from flexbalance.nodes.messages import ns_to_stamp  # noqa: E402
from flexbalance.nodes.metrics_node import MetricsNode  # noqa: E402
from flexbalance.nodes.plant_node import DIAGNOSTIC_NAME as PLANT_STATUS  # noqa: E402
from flexbalance.nodes.plant_node import PlantNode  # noqa: E402
from flexbalance.runtime.metrics import PLANT_TIMEOUTS_KEY  # noqa: E402
from flexbalance.topics import SCHEDULE_CAPACITY  # noqa: E402
from geometry_msgs.msg import WrenchStamped  # noqa: E402
from rcl_interfaces.srv import SetParameters  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.serialization import deserialize_message  # noqa: E402
from ros_harness import Harness  # noqa: E402  (test/ helper)
from sensor_msgs.msg import Imu, JointState  # noqa: E402

BAD = [1e300, -1e300, math.nan, math.inf, -math.inf]
GARBAGE = [b'\x00\x01\x00\x00\xff\xff\xff\x7f', b'\x00\x01\x00\x00' + b'\x07' * 3]


class Rig(Harness):
    """Plant, controller and metrics node, and a driver node that publishes the inputs."""

    def __init__(self):
        super().__init__('input_topics_driver')
        self.plant = self.add(PlantNode(context=self.context, parameter_overrides=[
            Parameter('diagnostics_period', value=0.1),
        ]))
        self.ctrl = self.add(ControllerNode(context=self.context, parameter_overrides=[
            Parameter('diagnostics_period', value=0.1),
        ]))
        self.metrics = self.add(MetricsNode(context=self.context, parameter_overrides=[
            Parameter('scenario', value='step'),
            Parameter('drive', value=False),
            Parameter('record_format', value='csv'),
            Parameter('csv_file', value=''),
            Parameter('report_file', value=''),
        ]))
        self.dist_pub = self.node.create_publisher(WrenchStamped, 'disturbance', 1000)
        self.ref_pub = self.node.create_publisher(JointState, 'reference', 1000)
        self.imu = []
        self.node.create_subscription(Imu, 'imu', lambda m: self.imu.append(m), 100)
        self.diags = {}
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._diag, 100)
        self.spin_until(lambda: (
            self.dist_pub.get_subscription_count() >= 2
            and self.ref_pub.get_subscription_count() >= 2
        ))

    def _diag(self, msg):
        for status in msg.status:
            values = {kv.key: kv.value for kv in status.values}
            self.diags.setdefault(status.name, []).append(values)
            self.diags.setdefault(status.hardware_id, []).append(values)

    def disturbance(self, value, stamp_ns=0):
        m = WrenchStamped()
        m.header.stamp = ns_to_stamp(stamp_ns)
        m.wrench.torque.x = value
        self.dist_pub.publish(m)

    def reference(self, phi, dphi=0.0, stamp_ns=0):
        m = JointState()
        m.header.stamp = ns_to_stamp(stamp_ns)
        m.position, m.velocity = [phi], [dphi]
        self.ref_pub.publish(m)


@pytest.fixture(scope='module')
def rig():
    r = Rig()
    r.spin_until(lambda: len(r.imu) > 50)
    yield r
    r.close()


def test_non_finite_and_huge_values_on_every_input_are_dropped_and_counted(rig):
    for data in GARBAGE:  # bytes that are no message at all: rclpy drops them, nothing else
        for msg_type in (WrenchStamped, JointState):
            with pytest.raises(Exception):
                deserialize_message(data, msg_type)
        rig.dist_pub.publish(data)
        rig.ref_pub.publish(data)
    forged = rig.node.create_publisher(DiagnosticArray, '/diagnostics', 10)
    for text in ('²', '9' * 5000):  # what int() refuses: the metrics node reads this count
        forged.publish(DiagnosticArray(status=[DiagnosticStatus(
            name=PLANT_STATUS, values=[KeyValue(key=PLANT_TIMEOUTS_KEY, value=text)]
        )]))
    for value in BAD:
        rig.disturbance(value)
        rig.reference(value)  # the angle
        rig.reference(0.0, value)  # the rate
    n = len(BAD)
    rig.spin_until(lambda: (
        rig.plant.stats['rejected_disturbances'] >= n
        and rig.ctrl.counts['rejected_references'] >= 2 * n
        and rig.metrics.run.dropped['disturbance'] >= n
        and rig.metrics.run.dropped['reference'] >= 2 * n
    ), 20.0)
    assert rig.plant.stats['rejected_disturbances'] == n
    assert rig.ctrl.counts['rejected_references'] == 2 * n
    assert rig.metrics.run.dropped == {'reference': 2 * n, 'disturbance': n}
    assert rig.plant.disturbance.value == 0.0 and len(rig.plant.disturbance) == 0
    # every node still runs: the plant goes on publishing finite samples, all report the drops
    seen = len(rig.imu)
    rig.spin_until(lambda: len(rig.imu) > seen + 100, 20.0)
    for m in rig.imu[seen:]:
        v = m.orientation, m.angular_velocity, m.linear_acceleration
        assert all(math.isfinite(getattr(x, a)) for x in v for a in ('x', 'y', 'z'))
    expected = {
        'flexbalance/plant': ('rejected_disturbances', n),
        'flexbalance/controller': ('rejected_references', 2 * n),
        'flexbalance/metrics': ('dropped_reference', 2 * n),
    }
    rig.spin_until(lambda: all(
        rig.diags.get(name) and rig.diags[name][-1].get(key) == str(count)
        for name, (key, count) in expected.items()
    ), 10.0)


def test_a_flood_of_changes_stamped_ahead_is_held_within_the_schedule_capacity(rig):
    far = time.time_ns() + 3600 * 10**9
    n, chunk = 4 * SCHEDULE_CAPACITY, SCHEDULE_CAPACITY // 2
    before = rig.ctrl.counts['rejected_references'], rig.plant.stats['rejected_disturbances']

    def received():  # pending or counted as dropped: every message that came accounted for
        return (
            len(rig.ctrl.runtime.reference) + rig.ctrl.counts['rejected_references'] - before[0],
            len(rig.plant.disturbance) + rig.plant.stats['rejected_disturbances'] - before[1],
        )

    for sent in range(chunk, n + 1, chunk):  # a chunk within the writers' depth
        for k in range(sent - chunk, sent):
            rig.reference(0.01, 0.0, far + k)
            rig.disturbance(1.0, far + k)
        last, still = received(), time.monotonic()
        while min(last) < sent and time.monotonic() - still < 1.0:  # until all came, or none
            rig.spin_for(0.05)
            if received() != last:
                last, still = received(), time.monotonic()
    came = received()
    assert min(came) > SCHEDULE_CAPACITY and max(came) <= n  # DDS may lose some under load
    assert len(rig.ctrl.runtime.reference) == len(rig.plant.disturbance) == SCHEDULE_CAPACITY
    assert rig.ctrl.counts['rejected_references'] - before[0] == came[0] - SCHEDULE_CAPACITY
    assert rig.plant.stats['rejected_disturbances'] - before[1] == came[1] - SCHEDULE_CAPACITY
    assert len(rig.metrics.run.records['reference']) <= SCHEDULE_CAPACITY
    assert len(rig.metrics.run.records['disturbance']) <= SCHEDULE_CAPACITY


def _set(rig, name, value):
    client = rig.node.create_client(SetParameters, '/controller/set_parameters')
    rig.spin_until(client.service_is_ready)
    future = client.call_async(SetParameters.Request(
        parameters=[Parameter(name, value=value).to_parameter_msg()]
    ))
    rig.spin_until(future.done)
    rig.node.destroy_client(client)
    return future.result().results[0]


def test_use_sim_time_on_the_controller_is_refused_and_diagnostics_go_on(rig):
    result = _set(rig, 'use_sim_time', True)
    assert not result.successful
    assert 'use_sim_time' in result.reason and 'fixed at start' in result.reason
    assert rig.ctrl.get_parameter('use_sim_time').value is False
    seen = len(rig.diags['flexbalance/controller'])
    rig.spin_until(lambda: len(rig.diags['flexbalance/controller']) >= seen + 3, 10.0)
    assert _set(rig, 'use_sim_time', False).successful  # no change: nothing to refuse


def test_a_controller_started_on_sim_time_without_clock_still_reports(rig):
    ctrl = rig.add(ControllerNode(
        context=rig.context,
        cli_args=['--ros-args', '-r', '__ns:=/sim_time_check'],
        parameter_overrides=[
            Parameter('use_sim_time', value=True),
            Parameter('diagnostics_period', value=0.1),
            Parameter('frame_id', value='sim_time_check'),  # its diagnostics' hardware_id
        ],
    ))
    # its timers run on the steady clock: diagnostics every 0.1 s though /clock never comes
    rig.spin_until(lambda: len(rig.diags.get('sim_time_check', [])) >= 10, 10.0)
    assert ctrl.get_clock().now().nanoseconds == 0  # the simulated clock indeed never started
    assert rig.diags['sim_time_check'][-1]['clock'] == '/clock (use_sim_time)'  # and says so
    assert rig.diags['flexbalance/controller'][-1]['clock'] in ('system', '/clock (use_sim_time)')
    rig.executor.remove_node(ctrl)
    rig.nodes.remove(ctrl)
    ctrl.destroy_node()
    assert np.isfinite(rig.plant.loop.y_ideal).all()
