"""
The closed loop (plant + controller over DDS, lockstep) with another participant on the domain.

Judged on the truth: the plant's true state and ideal IMU (``imu_ideal``) against the offline
simulator's run of the same scheme, seed and scenario — the undisturbed run (the lockstep loop
reproduces it sample by sample: test_nodes.py).  An intruder's sample or command used even once
would move the trajectory; the receiving node counts what it dropped, and names the intruder in
``/diagnostics``.  On the nodes' default EventsExecutor and, for one case per topic, the
SingleThreadedExecutor (the source-checked take is a waitable both wait on).  The flood comes
from a process of its own (``tools/imu_flood.py``, tens of kHz); its rate and the real-time
loop's under it are benchmarks (bench_trust_flood.py).
"""

import json
import math
import os
from pathlib import Path
import signal
import subprocess
import sys

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402, I100
from flexbalance.imu.frames import encode, ImuMounting  # noqa: E402
from flexbalance.model.parameters import PlantParameters  # noqa: E402
from flexbalance.nodes.inprocess import InProcessLoop  # noqa: E402
from flexbalance.nodes.messages import fill_imu_message, ns_to_stamp, set_torque  # noqa: E402
from flexbalance.nodes.source_take import TAKE_ENVIRONMENT  # noqa: E402
from flexbalance.schemes import make_scheme  # noqa: E402
from flexbalance.simulation import simulate, step_scenario  # noqa: E402
from geometry_msgs.msg import WrenchStamped  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.experimental import EventsExecutor  # noqa: E402
from sensor_msgs.msg import Imu  # noqa: E402

PLANT = PlantParameters()
MOUNT = ImuMounting(length=PLANT.length, gravity=PLANT.gravity)
SCHEME, SEED = 'pd_plus', 5
SCENARIO = step_scenario(step_time=0.3, observe=0.9)
START = 200  # the intruder starts once the loop runs on its trusted writer
MS = 1_000_000
TOOLS = Path(__file__).resolve().parent.parent / 'tools'


@pytest.fixture(scope='module')
def undisturbed():
    """Return the offline simulator's run: the loop's with nobody else on the domain."""
    return simulate(PLANT, make_scheme(SCHEME, PLANT), SCENARIO, seed=SEED)


def imu_sample(stamp_ns, tilt, frame='imu_link'):
    msg = Imu()
    msg.header.stamp = ns_to_stamp(max(stamp_ns, 0))
    msg.header.frame_id = frame
    fill_imu_message(msg, encode([tilt, 0.0, 0.0], MOUNT))
    return msg


def command(stamp_ns, torque):
    msg = WrenchStamped()
    msg.header.stamp = ns_to_stamp(max(stamp_ns, 0))
    set_torque(msg, 'frontal', torque)
    return msg


# what the intruder sends at each of its 1 ms ticks: (topic, message or None) from the
# trusted stream's current stamp and the tick number
INTRUDERS = {
    'silent IMU publisher': ('imu', lambda stamp, k: None),
    'constant 5° at 1 kHz': ('imu', lambda stamp, k: imu_sample(stamp, math.radians(5.0))),
    'stamps +30 ms': ('imu', lambda stamp, k: imu_sample(stamp + 30 * MS, 0.1)),
    'stamps -30 ms': ('imu', lambda stamp, k: imu_sample(stamp - 30 * MS, 0.1)),
    'stamps -1 s': ('imu', lambda stamp, k: imu_sample(stamp - 1000 * MS, 0.1)),
    'another frame': ('imu', lambda stamp, k: imu_sample(stamp, 0.1, frame='intruder_link')),
    '12 ms bursts of 60° every 250 ms': (
        'imu', lambda stamp, k: imu_sample(stamp, math.radians(60.0)) if k % 250 < 12 else None
    ),
    '+100 N·m commands': ('command', lambda stamp, k: command(stamp, 100.0)),
    '40 ms bursts of +120 N·m every 300 ms': (
        'command', lambda stamp, k: command(stamp, 120.0) if k % 300 < 40 else None
    ),
}


@pytest.mark.parametrize(
    'case, executor',
    [(case, 'events') for case in INTRUDERS]
    + [('constant 5° at 1 kHz', 'single_threaded'), ('+100 N·m commands', 'single_threaded')],
)
def test_the_loop_balances_on_its_trusted_streams_whatever_another_participant_sends(
    case, executor, undisturbed
):
    topic, make = INTRUDERS[case]
    msg_type = Imu if topic == 'imu' else WrenchStamped
    executor_class = SingleThreadedExecutor if executor == 'single_threaded' else EventsExecutor
    with InProcessLoop(
        SCHEME, seed=SEED, n_samples=SCENARIO.n_samples, executor_class=executor_class
    ) as loop:
        diags = []
        loop.driver.create_subscription(
            DiagnosticArray, '/diagnostics', lambda m: diags.extend(m.status), 100
        )
        loop.schedule(SCENARIO)
        loop.run_until(START)
        intruder = rclpy.create_node('intruder', context=loop.context)
        loop.executor.add_node(intruder)
        pub = intruder.create_publisher(msg_type, topic, 100)
        sent, ticks = [], [0]

        def tick():
            msg = make(loop.plant.loop.now_ns(), ticks[0])
            ticks[0] += 1
            if msg is not None:
                pub.publish(msg)
                sent.append(msg)

        timer = intruder.create_timer(0.001, tick)
        receiver = loop.controller.imu_sub if topic == 'imu' else loop.plant.command_sub
        loop.spin_until(lambda: receiver.get_publisher_count() == 2, 10.0, 'the intruder')
        loop.run_until(None)
        ros = loop.result()
        timer.cancel()
        counts = loop.controller.counts if topic == 'imu' else loop.plant.stats
        key = 'foreign_samples' if topic == 'imu' else 'foreign_commands'
        loop.spin_until(lambda: counts[key] == len(sent), 10.0, 'every intruder sample')
        loop.spin_until(lambda: any('/intruder' in d.message for d in diags), 10.0, 'naming')
        intruder.destroy_node()
    # the truth: the undisturbed run, sample by sample (0.5° would be the goal's bound)
    assert len(ros.t) == SCENARIO.n_samples
    np.testing.assert_allclose(ros.x, undisturbed.x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(ros.y_ideal, undisturbed.y_ideal, rtol=0, atol=1e-9)
    assert np.max(np.abs(ros.y_ideal[:, 0] - undisturbed.y_ideal[:, 0])) < math.radians(0.5)
    # every intruder sample reached the receiving node and was dropped there, none used
    assert counts[key] == len(sent) and counts['source_switches'] == 0
    if case != 'silent IMU publisher':
        assert len(sent) >= 12  # one burst at least
    named = [d for d in diags if '/intruder' in d.message]
    assert named and all(d.level == DiagnosticStatus.WARN for d in named)


@pytest.mark.parametrize('topic, take', [
    ('imu', 'thread'), ('command', 'thread'), ('imu', 'executor'),
])
def test_a_flood_by_another_process_is_dropped_and_never_used(
    topic, take, undisturbed, monkeypatch
):
    # thread: the compiled fast path; executor: every sample on the executor's thread
    monkeypatch.setenv(TAKE_ENVIRONMENT, take)
    flood_seconds = 3.0
    # held at START while the flood starts, the trusted writers are silent for longer than
    # their timeouts: named, so that the flooder never qualifies (first seen, it would)
    named = {
        'controller_parameters': {'imu_source': 'plant'},
        'plant_parameters': {'command_source': '/controller'},
    }
    with InProcessLoop(SCHEME, seed=SEED, n_samples=SCENARIO.n_samples, **named) as loop:
        loop.schedule(SCENARIO)
        loop.run_until(START)
        flood = subprocess.Popen(
            [sys.executable, str(TOOLS / 'imu_flood.py'), '--topic', topic,
             '--seconds', str(flood_seconds)],
            stdout=subprocess.PIPE, text=True, start_new_session=True,
            env=dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path)),
        )
        try:
            counts = loop.controller.counts if topic == 'imu' else loop.plant.stats
            key = 'foreign_samples' if topic == 'imu' else 'foreign_commands'
            loop.spin_until(lambda: counts[key] > 1000, 30.0, 'the flood')
            loop.run_until(None)
            ros = loop.result()
            flooded_during_the_run = counts[key]
            out, _ = flood.communicate(timeout=30.0)
        finally:
            if flood.poll() is None:
                os.killpg(flood.pid, signal.SIGKILL)
                flood.wait()
    sent = json.loads(out.strip().splitlines()[-1])['sent']
    np.testing.assert_allclose(ros.x, undisturbed.x, rtol=0, atol=1e-9)
    np.testing.assert_allclose(ros.y_ideal, undisturbed.y_ideal, rtol=0, atol=1e-9)
    assert 1000 < flooded_during_the_run <= sent
