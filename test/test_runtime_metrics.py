"""
The metrics node's policy without DDS: plain calls, a scripted ROS graph and a fake clock.

Each test scripts samples and wall times and checks when the run sends its scenario, when the
result comes and why, against what the settings say (the window's last sample, the timeouts,
the lead before the event) and closed forms for the measures.
"""

import json
import math

from flexbalance.analysis.recorded import read_csv
from flexbalance.errors import ParameterError
from flexbalance.model import nominal_parameters
from flexbalance.recording.csv_recorder import CsvRecorder, open_recorders
from flexbalance.runtime.metrics import (
    CATCH_UP_S,
    MetricsRun,
    MetricsSettings,
    MIN_LEAD_S,
    result_text,
    SCENARIOS,
)
from flexbalance.runtime.status import ERROR, OK, WARN
from flexbalance.safety.checks import PhysicalBounds
from flexbalance.safety.inputs import DISTURBANCE_LIMIT_FACTOR
from flexbalance.topics import SCHEDULE_CAPACITY
import pytest

PLANT = nominal_parameters()
MS = 1_000_000  # ns


class ScriptedGraph:
    """The ROS graph as a test says it is."""

    def __init__(self, waiting=None, problem=None):
        self.waiting, self.problem = waiting, problem
        self.asked = 0

    def not_ready(self):
        self.asked += 1
        return self.waiting

    def imu_publisher_problem(self):
        return self.problem


def run_of(started=100.0, **settings):
    return MetricsRun(MetricsSettings(**settings), PLANT, started, '/imu')


def feed(run, k, now, kinds=('imu', 'imu_ideal', 'command')):
    """Sample ``k`` (stamp k ms) on every one of ``kinds``, received at wall time ``now``."""
    stamp = k * MS
    for kind in kinds:
        if kind == 'imu':
            run.imu_arrived(stamp, now)
        run.record(kind, stamp, (0.0, 0.0, 0.0) if kind.startswith('imu') else (0.0,))


# ---- settings -----------------------------------------------------------------------------------
def test_settings_validate_the_scenario_the_format_and_the_ranges():
    MetricsSettings()  # the defaults are valid
    with pytest.raises(ParameterError, match="scenario: expected one of 'step', 'impulse'"):
        MetricsSettings(scenario='sweep')
    with pytest.raises(ParameterError, match='record_format'):
        MetricsSettings(record_format='bag')
    with pytest.raises(ParameterError, match=r'observe: expected a value in \[0.0, 3600.0\]'):
        MetricsSettings(observe=-1.0)
    with pytest.raises(ParameterError, match='data_timeout'):
        MetricsSettings(data_timeout=math.nan)


def test_each_scenario_plans_its_topic_and_events():
    step = MetricsSettings(scenario='step', step_deg=2.0, step_time=0.5).plan
    assert (step.topic, step.event_time) == ('reference', 0.5)
    assert step.events == ((0.5, math.radians(2.0)),)
    pulse = MetricsSettings(scenario='impulse', impulse_start=2.0, impulse_width=0.1,
                            impulse_torque=-50.0).plan
    assert pulse.topic == 'disturbance' and pulse.subscriber == 'the plant'
    assert pulse.events == ((2.0, -50.0), (2.0 + 0.1, 0.0))  # on, then off after the width
    assert not MetricsSettings(scenario='none').plan.measured
    identify = MetricsSettings(scenario='identify', identify_window=12.0).plan
    assert not identify.measured and identify.keep_records and identify.window == 12.0
    assert set(SCENARIOS) == {'step', 'impulse', 'none', 'identify'}


# ---- sending the scenario -----------------------------------------------------------------------
def test_the_scenario_is_sent_once_its_subscriber_is_there_stamped_from_the_first_sample():
    run = run_of(scenario='step', step_time=1.0, step_deg=1.0)
    graph = ScriptedGraph(waiting='a command on /command (is the controller running?)')
    assert run.poll(100.0, graph).finish is None and graph.asked == 0  # no sample yet
    feed(run, 5, 100.1)  # the first sample seen: the scenario counts from its stamp
    poll = run.poll(100.1, graph)
    assert poll.events == [] and poll.finish is None
    assert run.waiting_for == graph.waiting
    graph.waiting = None
    feed(run, 6, 100.2)
    poll = run.poll(100.2, graph)
    assert poll.events == [('reference', 5 * MS + 1_000_000_000, math.radians(1.0))]
    assert run.t0 == 5 * MS and run.driven
    assert run.poll(100.25, graph).events == []  # sent once


def test_a_scenario_found_late_is_re_based_on_the_newest_sample():
    run = run_of(scenario='impulse', impulse_start=1.0, impulse_width=0.05)
    graph = ScriptedGraph(waiting='a subscriber')
    feed(run, 0, 100.0)
    last = int((1.0 - MIN_LEAD_S) * 1000) + 1  # less than the lead left before the event
    feed(run, last, 101.0)
    graph.waiting = None
    poll = run.poll(101.0, graph)
    assert run.t0 == last * MS
    assert poll.events == [
        ('disturbance', last * MS + 1_000_000_000, 280.0),
        ('disturbance', last * MS + 1_050_000_000, 0.0),
    ]
    assert 're-based' in poll.notes[0][1] and poll.notes[0][0] == OK
    # one sample earlier the lead is still enough: no re-basing
    run = run_of(scenario='impulse')
    feed(run, 0, 100.0)
    feed(run, last - 1, 101.0)
    run.poll(101.0, ScriptedGraph())
    assert run.t0 == 0


def test_a_subscriber_lost_by_the_event_is_an_error_note_and_no_delivery():
    run = run_of(scenario='step', step_time=0.1, observe=0.2)
    graph = ScriptedGraph()
    feed(run, 0, 100.0)
    run.poll(100.0, graph)
    asked = graph.asked
    feed(run, 99, 100.1)  # before the event: nothing asked
    assert run.poll(100.1, graph).notes == [] and graph.asked == asked
    graph.waiting = 'a subscriber of /reference besides this node (the controller)'
    feed(run, 100, 100.2)  # the event's sample
    poll = run.poll(100.2, graph)
    assert poll.notes == [(ERROR, f'at the step: no longer {graph.waiting}')]
    assert not run.delivered()


# ---- when the result comes ----------------------------------------------------------------------
def test_the_result_comes_with_the_window_s_last_sample():
    run = run_of(scenario='impulse', drive=False, impulse_start=0.1, observe=0.2)
    graph = ScriptedGraph()
    # the window: event + observe = 0.3 s of 1 ms samples from t0, the last stamped 299 ms
    for k in range(299):
        feed(run, k, 100.0 + k * 1e-3)
        assert run.poll(100.0 + k * 1e-3, graph).finish is None, k
    feed(run, 299, 100.3)
    poll = run.poll(100.3, graph)
    assert poll.finish == (299 * MS + MS // 2, [])  # half a sample past it: the last one in


def test_the_window_waits_briefly_for_the_ideal_stream_to_catch_up():
    run = run_of(scenario='impulse', drive=False, impulse_start=0.1, observe=0.2)
    graph = ScriptedGraph()
    for k in range(250):
        feed(run, k, 100.0)
    for k in range(250, 300):
        feed(run, k, 100.0, kinds=('imu', 'command'))  # imu_ideal behind
    assert run.poll(100.0, graph).finish is None  # the end is seen now
    assert run.poll(100.0 + CATCH_UP_S - 0.01, graph).finish is None
    assert run.poll(100.0 + CATCH_UP_S + 0.01, graph).finish == (299 * MS + MS // 2, [])


def test_a_stream_that_stops_is_an_error_after_the_data_timeout():
    run = run_of(scenario='step', drive=False, step_time=1.0, observe=1.0, data_timeout=2.0)
    graph = ScriptedGraph()
    for k in range(0, 501):
        feed(run, k, 100.0)
    assert run.poll(102.0, graph).finish is None  # not yet longer than the timeout
    finish = run.poll(102.01, graph).finish
    assert finish == (None, ['the IMU stream stopped at 0.500 s of the 2 s window'])
    result = run.result(*finish)
    # the stop first, then what the checks of the window found (501 of its 2000 samples)
    assert result['status'] == 'error' and result['reason'].startswith(finish[1][0] + '; ')
    assert 'too few samples: 501 of the 2000' in result['reason']
    assert result['settling_time_s'] is None and result['overshoot_pct'] is None


def test_no_sample_or_no_peer_is_an_error_after_the_discovery_timeout():
    run = run_of(scenario='step', discovery_timeout=0.5)
    graph = ScriptedGraph()
    assert run.poll(100.5, graph).finish is None
    finish = run.poll(100.51, graph).finish
    assert finish == (None, ['waited 0.5 s for the first IMU sample on /imu'])
    result = run.result(*finish)
    assert result['status'] == 'error' and result['samples'] == 0
    # samples, but the loop never answered: the reason names what was missing
    run = run_of(scenario='step', discovery_timeout=0.5)
    feed(run, 0, 100.0, kinds=('imu',))
    graph.waiting = 'a command on /command (is the controller running?)'
    finish = run.poll(100.51, graph).finish
    assert finish == (None, [f'waited 0.5 s for {graph.waiting}'])
    assert run.result(*finish)['samples'] == 1


def test_two_imu_publishers_end_the_run_before_anything_is_sent():
    run = run_of(scenario='impulse')
    graph = ScriptedGraph(problem='2 publishers on /imu (/a, /b): interleaved streams, no result')
    feed(run, 0, 100.0)
    poll = run.poll(100.0, graph)
    assert poll.events == [] and poll.finish == (None, [graph.problem])
    result = run.result(*poll.finish, graph.imu_publisher_problem)
    assert result['reason'] == graph.problem  # named once


# ---- the result ---------------------------------------------------------------------------------
def test_a_recorded_pulse_response_gives_its_closed_form_peak():
    # φ(t) = A·s·exp(−s/τ), s = t − t_event: the peak A·τ/e at s = τ (a sample instant)
    a, tau, start = 0.05, 0.1, 0.2
    run = run_of(scenario='impulse', drive=False, impulse_start=start, observe=0.6)
    run.record('disturbance', int(start * 1e9), (280.0,))
    run.record('disturbance', int((start + 0.05) * 1e9), (0.0,))
    n = int((start + 0.6) * 1000)
    for k in range(n):
        s = max(0.0, k * 1e-3 - start)
        phi = a * s * math.exp(-s / tau)
        run.imu_arrived(k * MS, 100.0)
        for kind in ('imu', 'imu_ideal'):
            run.record(kind, k * MS, (phi, 0.0, 0.0))
        run.record('command', k * MS, (10.0,))
    finish = run.poll(100.0, ScriptedGraph()).finish
    assert finish == ((n - 1) * MS + MS // 2, [])
    result = run.result(*finish)
    assert result['status'] == 'ok', result['reason']
    assert result['samples'] == n
    assert result['impulse_max_deg'] == pytest.approx(math.degrees(a * tau / math.e), rel=1e-12)
    assert result['impulse_min_deg'] == 0.0
    assert result['effort_peak_nm'] == pytest.approx(10.0) and result['saturation_time_s'] == 0
    assert json.loads(result_text(result))['impulse_max_deg'] == result['impulse_max_deg']


def test_a_fall_is_an_error_with_null_measures():
    lam = PLANT.unstable_pole  # the uncontrolled rigid body: φ = φ0 exp(λ t)
    run = run_of(scenario='step', drive=False, step_time=1.0, observe=1.0)
    run.record('reference', 1_000_000_000, (math.radians(1.0), 0.0))
    for k in range(2000):
        phi = 1e-3 * math.exp(lam * k * 1e-3)
        run.imu_arrived(k * MS, 100.0)
        for kind in ('imu', 'imu_ideal'):
            run.record(kind, k * MS, (phi, lam * phi, 0.0))
        run.record('command', k * MS, (0.0,))
    result = run.result(*run.poll(100.0, ScriptedGraph()).finish)
    peak = math.degrees(1e-3 * math.exp(lam * 1.999))
    assert result['status'] == 'error'
    assert result['reason'].startswith(f'fell: |phi| reached {peak:.1f} deg')
    assert result['settling_time_s'] is None
    assert 'null' in result_text({'x': math.nan})


def test_the_plant_s_timeouts_during_the_recording_and_the_undecodable_count_are_reported():
    run = run_of(scenario='none')
    assert run.plant_status({'command_timeouts': '3'}) is False  # the first seen: the start
    assert run.plant_status({'command_timeouts': 'n/a'}) is False
    assert run.plant_status({'command_timeouts': '3'}) is False
    assert run.plant_status({'command_timeouts': '5'}) is True  # timed out again
    run.reject('command')
    result = run.result()
    assert result == {'status': 'ok', 'scenario': 'none', 'samples': 0,
                      'rejected_undecodable': 1, 'plant_command_timeouts': 2}


def test_record_only_keeps_counts_not_records():
    run = run_of(scenario='none')
    for k in range(10):
        feed(run, k, 100.0)
    assert run.counts['imu'] == 10 and run.records['imu'] == []
    assert run.effective(0) == 9 * MS + 1 and run.effective(5) == 5  # stamp 0: after the last


# ---- status -------------------------------------------------------------------------------------
def test_the_status_warns_of_undecodable_bytes_since_the_last_one():
    run = run_of(scenario='step')
    run.reject('imu')
    run.reject('imu')
    run.reject('imu_ideal')
    feed(run, 0, 100.0, kinds=('imu',))
    status = run.status()
    assert (status.level, status.message) == (WARN, '3 undecodable messages since the last report')
    assert status.values['rejected_undecodable'] == '3'
    assert status.values['rejected_undecodable_imu'] == '2'
    assert status.values['received_imu'] == '1'
    again = run.status()
    assert (again.level, again.message) == (OK, 'recording (step)')
    assert again.values['rejected_undecodable'] == '3'


def test_scheduled_inputs_beyond_what_a_torso_or_the_plant_can_do_are_dropped_and_named():
    run = run_of(scenario='step')
    bounds = PhysicalBounds()
    limit = DISTURBANCE_LIMIT_FACTOR * PLANT.torque_max
    # beyond the controller's reference limit but within a torso's: recorded as it was sent
    assert not run.refused('reference', (2 * bounds.max_reference_angle, 0.0))
    assert run.refused('reference', (1.01 * bounds.max_angle, 0.0))
    assert run.refused('reference', (0.0, math.nan))
    assert not run.refused('disturbance', (limit,))
    assert run.refused('disturbance', (1.01 * limit,))
    assert run.dropped == {'reference': 2, 'disturbance': 1}
    status = run.status()
    assert status.level == WARN and status.message.startswith('3 inputs dropped since the last')
    assert 'disturbance' in run.last_dropped and status.values['dropped_reference'] == '2'
    assert run.status().level == OK


def test_a_scheduled_topic_keeps_at_most_a_schedules_capacity_of_records():
    run = run_of(scenario='step')
    for k in range(SCHEDULE_CAPACITY + 3):
        run.record('reference', k * MS, (0.0, 0.0))
    assert len(run.records['reference']) == SCHEDULE_CAPACITY
    assert run.counts['reference'] == SCHEDULE_CAPACITY and run.dropped['reference'] == 3
    assert run.last_dropped == f'reference: {SCHEDULE_CAPACITY} records kept already'


# ---- the CSV recorder ---------------------------------------------------------------------------
def test_csv_lines_read_back_as_the_records(tmp_path):
    assert open_recorders('mcap', 'x.csv') == [] and open_recorders('csv', '') == []
    (rec,) = open_recorders('csv', str(tmp_path / 'sub' / 'r.csv'))
    assert isinstance(rec, CsvRecorder)
    rec.write('imu', 7, (0.1, -2.5, 9.81))
    rec.write('command', 8, (1.0 / 3.0,))
    rec.close()
    records = read_csv(tmp_path / 'sub' / 'r.csv')
    assert records['imu'] == [(7, 0.1, -2.5, 9.81)]
    assert records['command'] == [(8, 1.0 / 3.0)]
