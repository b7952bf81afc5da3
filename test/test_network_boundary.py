"""
Undecodable bytes on every raw topic, over real DDS: no node stops, nothing is computed from them.

Each raw subscription (the controller's ``imu``, the plant's ``command``, the metrics node's
``imu``, ``imu_ideal`` and ``command``) gets payloads that rclpy itself cannot deserialise —
as published raw by any participant of the domain — and must count every one
(``rejected_undecodable``), compute nothing from it, take its timeout action as for silence,
and resume on good data.  The plant also meets a second command publisher.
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
from flexbalance.nodes.metrics_node import MetricsNode  # noqa: E402
from flexbalance.nodes.plant_node import PlantNode  # noqa: E402
from geometry_msgs.msg import WrenchStamped  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from ros_harness import Harness  # noqa: E402  (test/ helper)
from sensor_msgs.msg import Imu  # noqa: E402

PLANT = PlantParameters()
MOUNT = ImuMounting(length=PLANT.length, gravity=PLANT.gravity)


def undecodable_payloads(msg_type, good: bytes, n_random=40, seed=0):
    """
    Payloads rclpy cannot deserialise as ``msg_type``, even zero-padded to 4 bytes as DDS does.

    The issue's 16 bytes, header-only and truncated messages, a huge string length, a bad
    encapsulation, random bytes; each kept only if rclpy refuses it (the independent judge).
    """
    rng = np.random.default_rng(seed)
    candidates = [
        bytes.fromhex('00010000000000000000000009000000'),
        b'\x00\x01\x00\x00',
        good[:12],
        good[:20],
        good[: len(good) // 2],
        good[:-8],
        good[:12] + (0xFFFFFFF0).to_bytes(4, 'little') + good[16:],
        b'\x00\x05\x00\x00' + good[4:],
    ]
    candidates += [rng.bytes(int(rng.integers(1, 400))) for _ in range(n_random)]
    out = []
    for data in candidates:
        padded = data + b'\x00' * (-len(data) % 4)
        try:
            deserialize_message(padded, msg_type)
        except Exception:
            out.append(data)
    assert len(out) >= n_random // 2
    return out


def imu_message(stamp_ns, y=(0.01, 0.0, 0.0), frame='imu_link'):
    m = Imu()
    m.header.stamp = ns_to_stamp(stamp_ns)
    m.header.frame_id = frame
    fill_imu_message(m, encode(np.asarray(y), MOUNT))
    return m


def command_message(u, stamp_ns=0):
    c = WrenchStamped()
    c.header.stamp = ns_to_stamp(stamp_ns)
    c.wrench.torque.x = float(u)
    return c


@pytest.fixture
def harness():
    h = Harness('boundary_driver')
    yield h
    h.close()


def _statuses(harness, name):
    seen = []
    harness.node.create_subscription(
        DiagnosticArray, '/diagnostics',
        lambda m: seen.extend(s for s in m.status if s.name == name), 100,
    )
    return seen


def _value(status, key):
    return next(kv.value for kv in status.values if kv.key == key)


def test_controller_counts_undecodable_imu_bytes_times_out_and_resumes(harness):
    ctrl = harness.add(
        ControllerNode(
            context=harness.context,
            parameter_overrides=[
                Parameter('scheme', value='pd_plus'),
                Parameter('timeout', value=0.2),
                Parameter('diagnostics_period', value=0.05),
                Parameter('stamps.rate_tolerance', value=0.0),
            ],
        )
    )
    pub = harness.node.create_publisher(Imu, 'imu', 100)
    commands = []
    harness.node.create_subscription(
        WrenchStamped, 'command', lambda m: commands.append(m.wrench.torque.x), 1000
    )
    diags = _statuses(harness, 'flexbalance/controller')
    harness.spin_until(lambda: pub.get_subscription_count() > 0)

    def good_samples(n):
        for _ in range(n):
            pub.publish(imu_message(time.time_ns()))
            harness.spin_for(0.002)

    good_samples(50)
    harness.spin_until(lambda: ctrl.counts['samples'] > 20)
    harness.spin_for(0.1)  # the last good samples taken
    assert ctrl.safe.last_command != 0.0
    payloads = undecodable_payloads(Imu, serialize_message(imu_message(time.time_ns())))
    answered = ctrl.counts['samples']
    t0 = time.monotonic()
    for i, data in enumerate(payloads):
        pub.publish(data)
        harness.spin_until(lambda i=i: ctrl.counts['rejected_undecodable'] == i + 1, 5.0)
    harness.spin_until(lambda: time.monotonic() - t0 > 0.3)  # past the 0.2 s timeout
    assert ctrl.counts['rejected_undecodable'] == len(payloads)
    assert ctrl.counts['samples'] == answered  # nothing computed from them
    assert ctrl.runtime.timed_out and ctrl.counts['timeouts'] == 1
    n = len(commands)
    harness.spin_until(lambda: len(commands) > n + 2)
    assert commands[-1] == 0.0  # the timeout action, as for silence
    harness.spin_until(
        lambda: any(_value(s, 'rejected_undecodable') == str(len(payloads)) for s in diags)
    )
    good_samples(50)  # good data resumes the loop
    harness.spin_until(lambda: ctrl.counts['samples'] > answered + 20)
    assert not ctrl.runtime.timed_out and commands[-1] != 0.0


def test_plant_counts_undecodable_commands_and_its_deadman_zeroes_the_torque(harness):
    timeout = 0.1  # s: longer than this host's stalls of the test loop, under load
    plant = harness.add(
        PlantNode(
            context=harness.context,
            parameter_overrides=[
                Parameter('command_timeout', value=timeout),
                Parameter('diagnostics_period', value=0.05),
            ],
        )
    )
    pub = harness.node.create_publisher(WrenchStamped, 'command', 100)
    diags = _statuses(harness, 'flexbalance/plant')
    harness.spin_until(lambda: pub.get_subscription_count() > 0)
    for _ in range(30):
        pub.publish(command_message(0.5))
        harness.spin_for(0.002)
    harness.spin_until(lambda: plant.applied_torque == 0.5)
    before = plant.deadman.timeouts
    payloads = undecodable_payloads(WrenchStamped, serialize_message(command_message(1.0)))
    for i, data in enumerate(payloads):
        pub.publish(data)
        harness.spin_until(lambda i=i: plant.stats['rejected_undecodable'] == i + 1, 5.0)
    harness.spin_until(lambda: plant.applied_torque == 0.0, 5.0)
    assert plant.stats['rejected_undecodable'] == len(payloads)
    assert plant.deadman.timeouts == before + 1
    # zero from the first sample whose command is older than the timeout (sample instants)
    assert timeout < plant.deadman.age_at_timeout <= timeout + plant.dt + 1e-9
    harness.spin_until(lambda: any(_value(s, 'command_timed_out') == 'True' for s in diags))
    status = next(s for s in reversed(diags) if _value(s, 'command_timed_out') == 'True')
    assert status.level == DiagnosticStatus.ERROR and 'command timeout' in status.message
    assert _value(status, 'applied_torque_nm') == '0.0000'
    for _ in range(10):  # good commands resume
        pub.publish(command_message(-0.25))
        harness.spin_for(0.002)
    harness.spin_until(lambda: plant.applied_torque == -0.25)
    assert not plant.deadman.timed_out


def plant_with_a_commander(harness):
    plant = harness.add(
        PlantNode(
            context=harness.context,
            parameter_overrides=[
                Parameter('command_timeout', value=1.0),
                Parameter('diagnostics_period', value=0.05),
            ],
        )
    )
    pub = harness.node.create_publisher(WrenchStamped, 'command', 100)
    diags = _statuses(harness, 'flexbalance/plant')
    harness.spin_until(lambda: pub.get_subscription_count() > 0)
    pub.publish(command_message(0.5))
    harness.spin_until(lambda: plant.applied_torque == 0.5)
    other = harness.add(rclpy.create_node('second_controller', context=harness.context))
    return plant, pub, diags, other, other.create_publisher(WrenchStamped, 'command', 10)


def test_plant_applies_only_its_trusted_commander_and_names_a_second_one(harness):
    plant, pub, diags, other, other_pub = plant_with_a_commander(harness)
    harness.spin_until(lambda: plant.command_sub.get_publisher_count() == 2)
    for k in range(20):  # the second commander's +100 N·m, interleaved with the trusted one's
        other_pub.publish(command_message(100.0))
        pub.publish(command_message(0.7 + 0.01 * k))
    harness.spin_until(lambda: plant.stats['foreign_commands'] == 20)
    harness.spin_until(lambda: plant.applied_torque == pytest.approx(0.89))
    assert plant.deadman.conflict == '' and not plant.deadman.timed_out
    harness.spin_until(lambda: any('second_controller' in s.message for s in diags))
    named = next(s for s in diags if 'second_controller' in s.message)
    assert named.level == DiagnosticStatus.WARN
    assert {kv.key: kv.value for kv in named.values}['command_source'].startswith(
        '/boundary_driver ('
    )


def test_without_the_per_sample_writer_a_second_commander_means_the_timeout_action(
    harness, monkeypatch
):
    from flexbalance.nodes import source_take

    monkeypatch.setattr(
        source_take, 'source_checked_subscription', lambda *a: (None, 'forced off (test)')
    )
    plant, pub, diags, other, other_pub = plant_with_a_commander(harness)
    harness.spin_until(lambda: plant.deadman.conflict != '', 5.0)
    harness.spin_until(lambda: plant.applied_torque == 0.0, 1.0)  # from the next sample on
    pub.publish(command_message(0.7))
    harness.spin_for(0.05)
    assert plant.applied_torque == 0.0 and plant.stats['ignored_commands'] >= 1
    harness.spin_until(
        lambda: any(s.level == DiagnosticStatus.ERROR and 'publishers' in s.message for s in diags)
    )
    message = next(s.message for s in diags if 'publishers' in s.message)
    assert 'boundary_driver' in message and 'second_controller' in message
    other.destroy_publisher(other_pub)
    harness.spin_until(lambda: plant.deadman.conflict == '', 5.0)
    pub.publish(command_message(0.3))
    harness.spin_until(lambda: plant.applied_torque == 0.3)


def test_metrics_node_counts_undecodable_bytes_on_each_raw_topic(harness, tmp_path):
    node = harness.add(
        MetricsNode(
            context=harness.context,
            parameter_overrides=[
                Parameter('scenario', value='none'),
                Parameter('record_format', value='mcap'),
                Parameter('bag_path', value=str(tmp_path / 'bag')),
            ],
        )
    )
    diags = _statuses(harness, 'flexbalance/metrics')
    pubs = {
        'imu': harness.node.create_publisher(Imu, 'imu', 100),
        'imu_ideal': harness.node.create_publisher(Imu, 'imu_ideal', 100),
        'command': harness.node.create_publisher(WrenchStamped, 'command', 100),
    }
    for p in pubs.values():
        harness.spin_until(lambda p=p: p.get_subscription_count() > 0)
    good = {
        'imu': serialize_message(imu_message(1)),
        'imu_ideal': serialize_message(imu_message(1)),
        'command': serialize_message(command_message(1.0)),
    }
    sent = {}
    for kind, pub in pubs.items():
        payloads = undecodable_payloads(pub.msg_type, good[kind], n_random=10, seed=1)
        for i, data in enumerate(payloads):
            pub.publish(data)
            harness.spin_until(lambda k=kind, i=i: node.undecodable[k] == i + 1, 5.0)
        sent[kind] = len(payloads)
        pub.publish(good[kind])  # and good data is still recorded
        harness.spin_until(lambda k=kind: node.counts[k] == 1, 5.0)
    assert node.undecodable == sent
    total = str(sum(sent.values()))
    harness.spin_until(lambda: any(_value(s, 'rejected_undecodable') == total for s in diags))


def test_a_hostile_frame_id_is_rejected_and_logged_escaped_on_short_lines(harness, capfd):
    ctrl = harness.add(
        ControllerNode(
            context=harness.context,
            parameter_overrides=[
                Parameter('scheme', value='pd_plus'),
                Parameter('imu_frame_id', value='imu_link'),
                Parameter('diagnostics_period', value=0.05),
                Parameter('stamps.rate_tolerance', value=0.0),
            ],
        )
    )
    pub = harness.node.create_publisher(Imu, 'imu', 100)
    harness.spin_until(lambda: pub.get_subscription_count() > 0)
    frames = ['imu_link' + 'X' * 10_000, 'imu_link\n[FATAL] [0] [controller]: forged', 'é' * 3000]
    for i, frame in enumerate(frames):
        pub.publish(imu_message(time.time_ns(), frame=frame))
        harness.spin_until(lambda i=i: ctrl.counts['rejected_frame'] == i + 1, 5.0)
    harness.spin_for(0.2)  # diagnostics and any pending log line
    lines = capfd.readouterr().err.splitlines()
    rejected = [line for line in lines if 'frame_id' in line]
    assert rejected, lines
    assert max(len(line) for line in lines) <= 200
    assert not any(line.startswith('[FATAL]') for line in lines)
    assert ctrl.counts['samples'] == 0


@pytest.mark.parametrize('name', ['frame_id', 'imu_frame_id'])
def test_a_frame_id_parameter_with_a_nul_is_refused(name):
    from flexbalance.model.parameters import ParameterError
    from flexbalance.nodes.controller_settings import ControllerSettings

    with pytest.raises(ParameterError, match=name):
        ControllerSettings(**{name: 'base\0link'})
