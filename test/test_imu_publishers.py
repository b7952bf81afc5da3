"""
A second publisher on the controller's IMU topic (a forgotten plant, a bag replay, an intruder).

The controller balances on one trusted writer (the first seen, or the one named by
``imu_source``): another writer's samples are dropped before decoding, counted and named in
``/diagnostics`` (WARN), and the loop goes on; a new writer is trusted only once the trusted one
was silent for ``timeout``.  Where the per-sample writer is unavailable (forced here), the
fallback: the safe state (zero torque) while more than ``max_imu_publishers`` publish, resuming
when the extra publisher is gone.  Real nodes over DDS in a private context.
"""

import time

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402, I100
from flexbalance.imu.frames import encode, ImuMounting  # noqa: E402
from flexbalance.model.parameters import PlantParameters  # noqa: E402
from flexbalance.nodes.controller_node import ControllerNode  # noqa: E402
from flexbalance.nodes.messages import fill_imu_message, ns_to_stamp  # noqa: E402
from flexbalance.topics import stamp_ns  # noqa: E402
from geometry_msgs.msg import WrenchStamped  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from ros_harness import Harness  # noqa: E402  (test/ helper)
from sensor_msgs.msg import Imu  # noqa: E402

PLANT = PlantParameters()
MOUNT = ImuMounting(length=PLANT.length, gravity=PLANT.gravity)
DT_NS = 1_000_000


class Rig(Harness):
    def __init__(self, timeout=5.0, **overrides):
        super().__init__('imu_driver')
        self.ctrl = self.add(
            ControllerNode(
                context=self.context,
                parameter_overrides=[
                    Parameter('scheme', value='pd_plus'),
                    Parameter('timeout', value=timeout),
                    Parameter('diagnostics_period', value=0.05),
                    # wall-clock stamps have no fixed rate: no start rate check here
                    Parameter('stamps.rate_tolerance', value=0.0),
                ]
                + [Parameter(k, value=v) for k, v in overrides.items()],
            )
        )
        self.imu_pub = self.node.create_publisher(Imu, 'imu', 100)
        self.commands, self.diags = [], []
        self.node.create_subscription(
            WrenchStamped,
            'command',
            lambda m: self.commands.append((stamp_ns(m.header.stamp), m.wrench.torque.x)),
            1000,
        )
        self.node.create_subscription(
            DiagnosticArray, '/diagnostics', lambda m: self.diags.append(m.status[0]), 100
        )
        self.spin_until(lambda: self.imu_pub.get_subscription_count() > 0)
        self.stamp = time.time_ns()

    def send(self, n, answered=True, publisher=None, tilt=0.02):
        """Publish n timely samples of a tilt, wait for each answer; return the stamps."""
        sent = []
        for _ in range(n):
            self.stamp = max(self.stamp + DT_NS, time.time_ns())
            msg = Imu()
            msg.header.stamp = ns_to_stamp(self.stamp)
            msg.header.frame_id = 'imu_link'
            fill_imu_message(msg, encode([tilt, 0.0, 0.0], MOUNT))
            (publisher or self.imu_pub).publish(msg)
            s = self.stamp
            sent.append(s)
            if answered:
                self.spin_until(lambda: any(c[0] == s for c in self.commands[-5:]))
            else:
                self.spin_for(0.003)
        return sent


@pytest.fixture
def rig():
    r = Rig()
    yield r
    r.close()


def status_values(diag):
    return {kv.key: kv.value for kv in diag.values}


def test_a_silent_second_publisher_is_named_and_the_loop_goes_on(rig):
    rig.send(30)
    intruder = rig.add(rclpy.create_node('forgotten_plant', context=rig.context))
    intruder.create_publisher(Imu, 'imu', 10)
    n_diag = len(rig.diags)
    rig.spin_until(
        lambda: any('/forgotten_plant' in d.message for d in rig.diags[n_diag:]), timeout=15.0
    )
    named = next(d for d in rig.diags[n_diag:] if '/forgotten_plant' in d.message)
    assert named.level == DiagnosticStatus.WARN
    assert status_values(named)['other_imu_publishers'] == '/forgotten_plant'
    assert status_values(named)['imu_source'].startswith('/imu_driver (')
    answered = rig.ctrl.counts['samples']
    rig.send(30)  # every one answered (send waits for each answer)
    assert rig.ctrl.counts['samples'] == answered + 30
    assert not rig.ctrl.runtime.imu_conflict and not rig.ctrl.runtime.timed_out
    assert abs(rig.commands[-1][1]) > 1.0


def test_a_second_writers_samples_are_dropped_counted_named_and_never_used(rig):
    rig.send(30)
    intruder = rig.add(rclpy.create_node('intruder', context=rig.context))
    pub = intruder.create_publisher(Imu, 'imu', 100)
    rig.spin_until(lambda: rig.ctrl.imu_sub.get_publisher_count() == 2)
    n_diag, answered = len(rig.diags), rig.ctrl.counts['samples']
    for _ in range(10):  # interleaved: 20 trusted, 20 foreign samples of a 5° tilt
        rig.send(2)
        rig.send(2, answered=False, publisher=pub, tilt=np.radians(5.0))
    rig.spin_until(lambda: rig.ctrl.counts['foreign_samples'] == 20)
    assert rig.ctrl.counts['samples'] == answered + 20  # only the trusted ones

    def dropped_from_intruder(d):
        return '/intruder (' in status_values(d).get('foreign_sources', '')

    rig.spin_until(lambda: any(dropped_from_intruder(d) for d in rig.diags[n_diag:]))
    named = next(d for d in rig.diags[n_diag:] if dropped_from_intruder(d))
    assert named.level == DiagnosticStatus.WARN and '/intruder' in named.message
    assert rig.ctrl.counts['source_switches'] == 0


def test_a_new_writer_is_trusted_once_the_trusted_one_was_silent_for_the_timeout():
    r = Rig(timeout=0.3, imu_source_timeout=0.3)
    try:
        r.send(30)
        intruder = r.add(rclpy.create_node('new_driver', context=r.context))
        pub = intruder.create_publisher(Imu, 'imu', 100)
        r.spin_until(lambda: r.ctrl.imu_sub.get_publisher_count() == 2)
        r.send(5, answered=False, publisher=pub)
        r.spin_until(lambda: r.ctrl.counts['foreign_samples'] == 5)
        r.spin_for(0.4)  # the trusted writer silent for longer than imu_source_timeout
        answered = r.ctrl.counts['samples']
        r.send(30, publisher=pub)
        assert r.ctrl.counts['samples'] == answered + 30
        assert r.ctrl.counts['source_switches'] == 1
        assert r.ctrl.runtime.source.name == '/new_driver'
    finally:
        r.close()


def test_without_the_per_sample_writer_a_second_publisher_means_the_safe_state(monkeypatch):
    from flexbalance.nodes import source_take

    monkeypatch.setattr(
        source_take, 'source_checked_subscription', lambda *a: (None, 'forced off (test)')
    )
    rig = Rig()
    try:
        second_publisher_safe_state_and_back(rig)
    finally:
        rig.close()


def second_publisher_safe_state_and_back(rig):
    rig.send(30)
    assert abs(rig.commands[-1][1]) > 1.0  # balancing a 0.02 rad tilt: a real torque
    intruder = rclpy.create_node('forgotten_plant', context=rig.context)
    rig.add(intruder)
    intruder_pub = intruder.create_publisher(Imu, 'imu', 10)
    n_diag = len(rig.diags)
    rig.spin_until(
        lambda: any(d.level == DiagnosticStatus.ERROR for d in rig.diags[n_diag:]), timeout=15.0
    )
    error = next(d for d in rig.diags[n_diag:] if d.level == DiagnosticStatus.ERROR)
    # the diagnostic names the count and both publishing nodes
    assert '2 publishers on /imu' in error.message
    assert '/forgotten_plant' in error.message and '/imu_driver' in error.message
    values = {kv.key: kv.value for kv in error.values}
    assert values['imu_publishers'] == '2' and values['publisher_conflicts'] == '1'
    # safe state: samples are not used, the command is zero torque
    answered = rig.ctrl.counts['samples']
    ignored = rig.ctrl.counts['ignored_samples']
    n_cmd = len(rig.commands)
    ignored_stamps = rig.send(20, answered=False)
    rig.spin_for(0.1)
    assert rig.ctrl.counts['samples'] == answered
    assert rig.ctrl.counts['ignored_samples'] - ignored == 20
    safe = rig.commands[n_cmd:]
    assert safe and all(u == 0.0 for _, u in safe)
    assert not {s for s, _ in safe} & set(ignored_stamps)  # none of them answered
    # the second publisher goes away: the controller resumes from the next sample
    intruder.destroy_publisher(intruder_pub)
    rig.spin_until(lambda: not rig.ctrl.runtime.imu_conflict, timeout=15.0)
    rig.send(30)
    assert rig.ctrl.counts['samples'] == answered + 30
    u = np.array([c[1] for c in rig.commands[-30:]])
    assert np.all(np.isfinite(u)) and abs(u[-1]) > 1.0
    # the stream goes on (a pause would be an IMU timeout): the next diagnostic is no ERROR
    # (a loaded host's slow sending may leave a low-rate WARN)
    deadline = time.monotonic() + 5.0
    while not (rig.diags and rig.diags[-1].level != DiagnosticStatus.ERROR):
        assert time.monotonic() < deadline, (
            'still an ERROR diagnostic after the conflict ended',
            [(d.level, d.message) for d in rig.diags[-5:]],
        )
        rig.send(10)


def test_the_fallback_check_can_be_switched_off(monkeypatch):
    from flexbalance.nodes import source_take

    monkeypatch.setattr(
        source_take, 'source_checked_subscription', lambda *a: (None, 'forced off (test)')
    )
    r = Harness('imu_driver_2')
    try:
        ctrl = r.add(
            ControllerNode(
                context=r.context, parameter_overrides=[Parameter('max_imu_publishers', value=0)]
            )
        )
        pubs = [r.node.create_publisher(Imu, 'imu', 10) for _ in range(2)]
        r.spin_until(lambda: ctrl.imu_sub.get_publisher_count() == len(pubs))
        r.spin_for(0.5)
        assert not ctrl.runtime.imu_conflict and ctrl.counts['publisher_conflicts'] == 0
    finally:
        r.close()
