"""
The plant's loop without DDS: :class:`PlantLoop` and :class:`LoopMonitor` on a clock set by hand.

The loop runs the real plant, deadman and fault model; what it publishes is checked against a
second plant stepped with the same torques (the offline simulator's order: measure, send,
step), its schedule against the sample instants ``t_0 + k·T_s`` the test chooses, its
statistics against the sequence the test constructs.
"""

import math

from flexbalance.errors import ParameterError
from flexbalance.model import nominal_parameters
from flexbalance.model.plant import FlexiblePendulum
from flexbalance.runtime.plant_loop import (
    actuator_status,
    ANSWER_WINDOW,
    IN_FLIGHT_S,
    LoopMonitor,
    MAX_CATCH_UP,
    PlantLoop,
    PlantNodeSettings,
    Recorder,
    Ring,
)
from flexbalance.runtime.status import ERROR, OK, WARN
from flexbalance.safety.checks import CommandDeadman
from flexbalance.simulation.fault_injection import FaultConfig, FaultModel
from flexbalance.topics import Schedule
import numpy as np
import pytest

PLANT = nominal_parameters()
DT_NS = int(round(PLANT.sample_period * 1e9))
T0 = 5 * 10**9  # ns: the steady clock at the start (any offset)
ROS_T0 = 7 * 10**9  # ns: the ROS clock at the start: the real-time stamps' origin
TILT = math.radians(1.0)
GAIN = 2000.0, 300.0  # N·m/rad, N·m·s/rad: a PD the test commands with (not a scheme)


class Clock:
    """A steady clock the test sets."""

    def __init__(self, now=T0):
        self.now = now

    def __call__(self):
        return self.now


class Node:
    """The node's side of the loop: what it would publish, kept."""

    def __init__(self, disturbance=None, ready=True):
        self.disturbance = disturbance or Schedule(0.0)
        self.ready = ready
        self.imu, self.ideal, self.clock, self.timeouts = [], [], [], []
        self.finished = 0

    def disturbance_at(self, stamp_ns):
        return self.disturbance.at(stamp_ns)

    def peers_ready(self):
        return self.ready

    def ros_now_ns(self):
        return ROS_T0

    def publish_clock(self, stamp_ns):
        self.clock.append(stamp_ns)

    def publish_imu(self, stamp_ns, y):
        self.imu.append((stamp_ns, np.array(y)))

    def publish_ideal(self, stamp_ns, y):
        self.ideal.append((stamp_ns, np.array(y)))

    def command_timed_out(self, now_ns):
        self.timeouts.append(now_ns)

    def loop_finished(self):
        self.finished += 1


def loop_of(lockstep, n_max=0, action='zero', faults=None, node=None, wait=False):
    plant = FlexiblePendulum(PLANT, seed=3)
    plant.reset(tilt=TILT)
    clock = Clock()
    loop = PlantLoop(
        plant, CommandDeadman(action=action), LoopMonitor(DT_NS), node or Node(),
        lockstep=lockstep, wait_for_controller=wait, max_samples=n_max, faults=faults,
        clock=clock,
    )
    loop.recorder = Recorder(max(n_max, 1000))
    return loop, clock


def pd(y):
    return -GAIN[0] * y[0] - GAIN[1] * y[1]


def twin_run(us, disturbances, n):
    """Return what a second plant of the same seed measures, stepped with ``us``."""
    plant = FlexiblePendulum(PLANT, seed=3)
    plant.reset(tilt=TILT)
    ys = []
    for k in range(n):
        ys.append(plant.measure(disturbances[k])[1])
        if k < len(us):
            plant.step(us[k], disturbances[k])
    return np.array(ys)


# ---- lockstep ---------------------------------------------------------------------------------
def test_lockstep_steps_only_on_the_answer_and_publishes_what_a_second_plant_measures():
    n, d_at, d = 60, 20, 15.0
    node = Node(ready=False)
    node.disturbance.add(d_at * DT_NS, d)
    loop, clock = loop_of(True, n, node=node)
    assert not loop.resend_due(10**9) and loop.k == -1  # no peers: nothing sent
    node.ready = True
    assert not loop.resend_due(10**9) and loop.k == 0  # the peers came: sample 0 sent
    us = []
    while not loop.finished:
        stamp, y = node.imu[-1]
        assert stamp == loop.k * DT_NS == node.clock[-1]  # simulated time, on /clock too
        clock.now += 300_000  # the command comes 300 µs after the sample went out
        loop.on_command(stamp + DT_NS, 1.0)  # not its stamp: unmatched, nothing stepped
        us.append(pd(y))
        loop.on_command(stamp, us[-1])
    assert len(node.imu) == n and node.finished == 1
    disturbances = [d if k >= d_at else 0.0 for k in range(n)]
    expected = twin_run(us, disturbances, n)
    np.testing.assert_array_equal(np.array([y for _, y in node.imu]), expected)
    np.testing.assert_array_equal(loop.recorder.u[:n], us)  # applied at once, no deadman
    np.testing.assert_array_equal(loop.recorder.d[:n], disturbances)
    stats = loop.monitor.summary(clock.now)
    assert stats['samples'] == stats['published'] == stats['commands_answered'] == n
    assert stats['unmatched_commands'] == n and stats['samples_lost'] == 0
    assert stats['latency_median_us'] == stats['latency_max_us'] == pytest.approx(300.0)
    assert stats['max_abs_phi_deg'] == pytest.approx(
        math.degrees(max(abs(y[0]) for _, y in node.ideal)))
    loop.on_command(node.imu[-1][0], 0.0)  # after the end: unmatched
    assert loop.monitor.counts['unmatched_commands'] == n + 1 and loop.done()
    assert not loop.resend_due(0) and node.finished == 1


def test_lockstep_resends_a_sample_whose_answer_did_not_come_within_the_timeout():
    loop, clock = loop_of(True, 10)
    timeout_ns = 200 * 10**6
    loop.resend_due(timeout_ns)
    clock.now += timeout_ns
    assert not loop.resend_due(timeout_ns)  # exactly the timeout: not yet
    clock.now += 1
    assert loop.resend_due(timeout_ns) and loop.monitor.counts['resends'] == 1
    assert not loop.resend_due(timeout_ns)  # the timeout starts again from the resend
    loop.on_command(0, 0.0)
    assert loop.k == 1  # answered: sample 1 sent, its timeout counted from now
    clock.now += timeout_ns
    assert not loop.resend_due(timeout_ns)
    clock.now += 1
    assert loop.resend_due(timeout_ns) and loop.monitor.counts['resends'] == 2


def test_lockstep_held_at_a_sample_continues_on_release():
    loop, _ = loop_of(True, 10)
    loop.hold_at = 3
    loop.resend_due(0)
    for k in range(3):
        loop.on_command(k * DT_NS, 0.0)
    assert loop.k == 2 and loop.monitor.answered  # sample 3 not measured yet
    loop.release()
    assert loop.k == 2
    loop.hold_at = None
    loop.release()
    assert loop.k == 3


def test_lockstep_with_latency_steps_over_the_samples_nothing_answers():
    latency = 3
    faults = FaultModel(FaultConfig(latency=latency * PLANT.sample_period), PLANT.sample_period)
    node = Node()
    loop, _ = loop_of(True, 20, faults=faults, node=node)
    loop.resend_due(0)
    assert loop.k == latency and node.imu[0][0] == 0  # samples 0…2 went nowhere yet
    while not loop.finished:
        loop.on_command(node.imu[-1][0], 0.0)
    stamps = [s for s, _ in node.imu]
    assert stamps == [k * DT_NS for k in range(20 - latency)]
    assert loop.monitor.counts['not_published'] == latency


# ---- real time --------------------------------------------------------------------------------
def test_real_time_sends_each_sample_at_its_instant_and_catches_up_with_the_newest_only():
    node = Node(ready=False)
    loop, clock = loop_of(False, node=node, wait=True)
    loop.tick()
    assert loop.k == -1 and not node.imu  # waiting for the controller
    clock.now += 123
    assert loop.now_ns() == clock.now  # the deadman's time before sample 0: the steady clock
    clock.now = T0
    node.ready = True
    loop.tick()
    assert node.imu[0][0] == ROS_T0 and loop.start_ns == T0
    clock.now = T0 + DT_NS + DT_NS // 2 - 1  # half a period of timer jitter: still sample 1
    loop.tick()
    assert loop.k == 1
    late = 5  # a tick that comes 5 samples late simulates them all, sends the newest
    clock.now = T0 + (1 + late) * DT_NS
    loop.tick()
    assert loop.k == 1 + late
    sent = [s for s, _ in node.imu]
    newest = list(range(2 + late - MAX_CATCH_UP, 2 + late))
    assert sent == [ROS_T0 + k * DT_NS for k in [0, 1] + newest]
    assert len(node.ideal) == 2 + late  # the ideal signals of every sample
    stats = loop.monitor.summary(clock.now)
    assert stats['skipped'] == late - MAX_CATCH_UP and stats['samples'] == 2 + late
    # a sample's age when it went out: sample 1 half a period late, the caught-up ones sent at
    # sample 1 + late's instant
    delays = [0, DT_NS // 2 - 1] + [(1 + late - k) * DT_NS for k in newest]
    assert stats['publish_delay_max_us'] == pytest.approx(max(delays) / 1e3)
    assert stats['publish_delay_median_us'] == pytest.approx(np.median(delays) / 1e3)
    assert stats['samples_lost'] == stats['samples']  # no command ever came


def test_real_time_answers_are_on_time_late_or_unmatched_and_the_statistics_follow():
    loop, clock = loop_of(False)
    loop.tick()
    n, late_at = 40, 10
    for k in range(1, n):
        if k - 1 != late_at:
            clock.now = T0 + (k - 1) * DT_NS + 100_000  # on time, 100 µs after the sample
            loop.on_command(ROS_T0 + (k - 1) * DT_NS, 0.0)
        clock.now = T0 + k * DT_NS
        loop.tick()
    clock.now += 100_000
    loop.on_command(ROS_T0 + late_at * DT_NS, 0.0)  # after the next ones went out: late
    loop.on_command(ROS_T0 + 10**9, 0.0)  # no sample of that stamp: unmatched
    stats = loop.monitor.summary(clock.now)
    assert stats['late_commands'] == 1 and stats['unmatched_commands'] == 1
    assert stats['deadline_misses'] == 1  # sample 10 not answered by the next tick
    assert stats['commands_answered'] == n - 1  # the late one counts; the last one not yet
    assert stats['latency_median_us'] == pytest.approx(100.0)
    assert stats['period_median_us'] == stats['period_max_us'] == pytest.approx(DT_NS / 1e3)
    assert stats['jitter_max_us'] == pytest.approx(0.0)
    assert stats['publish_rate_hz'] == pytest.approx(1e9 / DT_NS)
    assert stats['samples_lost'] == 0 and stats['samples_in_flight'] == 1  # the last one
    assert loop.monitor.summary(clock.now + int(IN_FLIGHT_S * 1e9))['samples_lost'] == 1


@pytest.mark.parametrize('action', ['zero', 'hold'])
def test_the_deadman_applies_a_command_for_command_timeout_then_its_action(action):
    node = Node()
    loop, clock = loop_of(False, action=action, node=node)
    timeout_samples = int(round(loop.deadman.timeout * 1e9 / DT_NS))
    loop.tick()
    u = 40.0
    clock.now = T0 + DT_NS // 4
    loop.on_command(ROS_T0, u)  # received a quarter of a period after sample 0
    for k in range(1, timeout_samples + 5):
        clock.now = T0 + k * DT_NS
        loop.tick()
    # applied over sample k while k·T_s − T_s/4 ≤ command_timeout
    applied = loop.recorder.u[:timeout_samples + 4]
    np.testing.assert_array_equal(applied[:timeout_samples + 1], u)
    np.testing.assert_array_equal(applied[timeout_samples + 1:], u if action == 'hold' else 0.0)
    assert node.timeouts == [T0 + (timeout_samples + 1) * DT_NS]  # once, at that sample's instant
    status = actuator_status(loop.deadman, loop.monitor.counts, {}, loop.now_ns(), 1)
    assert (status.level, status.message) == (ERROR, f'command timeout ({action})')
    assert status.values['command_timeouts'] == '1'
    assert float(status.values['command_age_at_timeout_s']) == pytest.approx(
        (timeout_samples + 0.75) * DT_NS * 1e-9)


def test_a_command_during_a_conflict_is_ignored_and_counted():
    loop, clock = loop_of(False)
    loop.tick()
    loop.deadman.set_conflict('2 publishers on /command')
    loop.on_command(ROS_T0, 30.0)
    assert loop.monitor.counts['ignored_commands'] == 1 and loop.deadman.command == 0.0


def test_real_time_stops_after_max_samples():
    node = Node()
    loop, clock = loop_of(False, 5, node=node)
    for k in range(10):
        clock.now = T0 + k * DT_NS
        loop.tick()
    assert loop.k == 4 and len(node.imu) == 5 and node.finished == 1


# ---- statistics and status --------------------------------------------------------------------
def test_the_ring_keeps_the_newest_values_in_arrival_order():
    ring = Ring(4)
    for v in range(3):
        ring.append(v)
    assert ring.values().tolist() == [0, 1, 2] and len(ring) == 3
    for v in range(3, 10):
        ring.append(v)
    assert ring.values().tolist() == [6, 7, 8, 9] and len(ring) == 4


def test_a_command_older_than_the_answer_window_is_unmatched():
    monitor = LoopMonitor(DT_NS)
    for k in range(ANSWER_WINDOW + 1):
        monitor.sent(k * DT_NS, T0 + k * DT_NS, k)
    monitor.realtime_answer(0, T0)
    monitor.realtime_answer(DT_NS, T0)
    assert monitor.counts['unmatched_commands'] == 1 and monitor.counts['late_commands'] == 1
    assert monitor.summary(T0)['published'] == ANSWER_WINDOW + 1


def test_the_actuator_status_levels():
    deadman = CommandDeadman()
    counts = LoopMonitor(DT_NS).counts
    status = actuator_status(deadman, counts, {}, T0, 1)
    assert (status.level, status.message) == (OK, 'applying commands')
    assert status.values['command_age_s'] == 'inf'
    since = dict(counts)
    counts['rejected_commands'] += 2
    counts['foreign_commands'] += 1
    assert actuator_status(deadman, counts, since, T0, 1).message == '3 commands rejected'
    since = dict(counts)
    counts['rejected_disturbances'] += 1
    status = actuator_status(deadman, counts, since, T0, 1)
    assert (status.level, status.message) == (WARN, '1 disturbances dropped')
    status = actuator_status(deadman, counts, dict(counts), T0, 2, ('rogue',))
    assert status.level == WARN and status.message.endswith('not applied: rogue')
    deadman.set_conflict('2 publishers on /command')
    status = actuator_status(deadman, counts, dict(counts), T0, 2)
    assert (status.level, status.message) == (ERROR, '2 publishers on /command')


def test_the_node_settings_refuse_an_unknown_timeout_action():
    with pytest.raises(ParameterError, match='command_timeout_action'):
        PlantNodeSettings(command_timeout_action='brake')


def test_the_recorder_drops_rows_beyond_its_length():
    recorder = Recorder(2)
    for k in range(3):
        recorder.sample(k, k, np.zeros(9), np.zeros(3), np.zeros(3), 0.0)
        recorder.command(k, 1.0)
    assert recorder.n == 2 and recorder.u.tolist() == [1.0, 1.0]
