"""
The metrics node's policy, pure: its settings, the scenario's plan, the records and the verdict.

:data:`SCENARIOS` is the one place that maps a scenario's name to what is driven (the topic,
the events and their values, who must take them) and measured (:class:`Plan`).  A
:class:`MetricsRun` keeps the records of one run and decides, given the wall time and what the
ROS graph says (a :class:`Graph`), when the scenario is sent, when the window is complete, when
a missing stream or a missing peer makes the run an error, and what the result is
(:meth:`MetricsRun.result`: the measures of :func:`~flexbalance.analysis.recorded.evaluate`, or
an error with its reason).  The node translates messages and publishes what the run returns;
every decision here is reached by plain calls with a fake clock.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
import json
import math
from typing import Callable, Dict, List, Optional, Protocol, Tuple

from .status import ERROR, OK, Status, WARN
from ..analysis.recorded import aligned_series, error_result, evaluate, KINDS
from ..errors import ParameterError
from ..safety.checks import PhysicalBounds
from ..safety.inputs import check_disturbance, recorded_reference
from ..topics import effective_stamp, NO_SAMPLE, SCHEDULE_CAPACITY
from ..units import param

# the scenario must be sent this long (stamp time) before its event, else it is scheduled
# relative to the newest sample (discovery took longer than the event time)
MIN_LEAD_S = 0.2
# wall time the window's end waits for the ideal stream and the last commands to catch up
CATCH_UP_S = 0.5
RAW_KINDS = ('imu', 'imu_ideal', 'command')  # raw topics: bytes that are no message counted
# scheduled inputs: a value out of bounds dropped (safety.inputs), and at most
# SCHEDULE_CAPACITY records kept of each
SCHEDULED_KINDS = ('reference', 'disturbance')
PHYSICAL_BOUNDS = PhysicalBounds()  # what no torso can do (limits.max_angle, limits.max_rate)
RECORD_FORMATS = ('mcap', 'csv')
PLANT_TIMEOUTS_KEY = 'command_timeouts'  # the plant status' count of its deadman's timeouts


@dataclass(frozen=True)
class Plan:
    """
    What a scenario drives and measures.

    Attributes
    ----------
    name : str
        The scenario's name (in the result).
    topic : str or None
        The topic of its events (``'reference'``, ``'disturbance'``); None: nothing driven or
        measured, the run is recorded only.
    subscriber : str
        Who must take the events (named while the run waits for it).
    event_time : float
        The event, s after the scenario's start ``t0``; the window ends ``observe`` later.
    amplitude : float
        Step size (rad) or pulse torque (N·m), as :func:`evaluate` takes it.
    events : tuple of (float, float)
        ``(time after t0 in s, value)`` of each message sent on ``topic``.
    window : float or None
        s after ``t0`` the window ends (None: ``observe`` after the event).
    keep_records : bool
        Keep the records of a scenario that measures nothing (its verdict needs them).

    """

    name: str
    topic: Optional[str]
    subscriber: str
    event_time: float
    amplitude: float
    events: Tuple[Tuple[float, float], ...] = ()
    window: Optional[float] = None
    keep_records: bool = False

    @property
    def measured(self) -> bool:
        """Whether the window is measured; a run that measures nothing is only recorded."""
        return self.topic is not None


def _step(s: 'MetricsSettings') -> Plan:
    amplitude = math.radians(s.step_deg)
    return Plan(
        'step', 'reference', 'the controller', s.step_time, amplitude,
        ((s.step_time, amplitude),),
    )


def _impulse(s: 'MetricsSettings') -> Plan:
    start, torque = s.impulse_start, s.impulse_torque
    return Plan(
        'impulse', 'disturbance', 'the plant', start, torque,
        ((start, torque), (start + s.impulse_width, 0.0)),
    )


def _record_only(s: 'MetricsSettings') -> Plan:
    # the window of the impulse's times: the run ends (and reports its samples) after it
    return Plan('none', None, '', s.impulse_start, s.impulse_torque)


def _identify(s: 'MetricsSettings') -> Plan:
    # the controller excites (excitation.enabled); the recording is all there is to do
    return Plan('identify', None, '', 0.0, 0.0, window=s.identify_window, keep_records=True)


# scenario name → its plan from the settings: what is driven and measured
SCENARIOS: Dict[str, Callable[['MetricsSettings'], Plan]] = {
    'step': _step,
    'impulse': _impulse,
    'none': _record_only,
    'identify': _identify,
}


@dataclass(frozen=True)
class MetricsSettings:
    """The metrics node's parameters (read-only), validated on construction."""

    scenario: str = param(
        'step', '', "'step' (reference step) or 'impulse' (disturbance pulse); 'none' = "
        "record only; 'identify' = record the controller's excitation run"
    )
    drive: bool = param(
        True, '', "publish the scenario's reference / disturbance (false: only record and "
        'measure)'
    )
    step_deg: float = param(1.0, 'deg', 'reference step size', -10.0, 10.0)
    step_time: float = param(1.0, 's', 'step time after the first IMU sample', 0.0, 3600.0)
    impulse_torque: float = param(
        280.0, 'N·m', 'disturbance pulse torque', -10000.0, 10000.0
    )
    impulse_width: float = param(0.05, 's', 'disturbance pulse width', 0.0, 10.0)
    impulse_start: float = param(
        1.0, 's', 'pulse start after the first IMU sample', 0.0, 3600.0
    )
    observe: float = param(5.0, 's', 'observation window after the event', 0.0, 3600.0)
    signal: str = param(
        'auto', '', "phi_m for the measures: 'auto' (ideal if imu_ideal is published), "
        "'ideal', 'measured'"
    )
    record_format: str = param(
        'mcap', '', "'mcap': record the topics as a rosbag2 bag (bag_path); 'csv': to csv_file"
    )
    bag_path: str = param(
        '', '', 'rosbag2 directory to create; empty = flexbalance_<date>-<time> here'
    )
    csv_file: str = param(
        'flexbalance_record.csv', '', "record of all topics with record_format 'csv'; "
        'empty = none'
    )
    report_file: str = param(
        'flexbalance_metrics.json', '', 'JSON report of the measures (written atomically); '
        'empty = none'
    )
    plant_config: str = param(
        '', '', 'plant parameter file (T_max, l, g); empty = installed config/plant.yaml'
    )
    exit_when_done: bool = param(
        True, '', 'stop the node (main returns) when the measures are out'
    )
    discovery_timeout: float = param(
        10.0, 's', 'report an error if the IMU stream, the loop (commands) or the '
        "scenario's subscriber is not there this long after the start", 0.1, 3600.0
    )
    data_timeout: float = param(
        2.0, 's', 'report an error if the IMU stream stops this long within the window',
        0.01, 3600.0
    )
    identify_window: float = param(
        61.5, 's', "scenario 'identify': recording window from the first IMU sample "
        '(excitation start + duration + a tail)', 1.0, 3600.0
    )

    def __post_init__(self):
        for f in fields(self):
            lo, hi = f.metadata.get('min'), f.metadata.get('max')
            value = getattr(self, f.name)
            if (lo is not None and not value >= lo) or (hi is not None and not value <= hi):
                raise ParameterError(f'{f.name}: expected a value in [{lo}, {hi}], got {value}')
        if self.scenario not in SCENARIOS:
            names = ', '.join(repr(n) for n in SCENARIOS)
            raise ParameterError(f'scenario: expected one of {names}, got {self.scenario!r}')
        if self.record_format not in RECORD_FORMATS:
            raise ParameterError(
                f"record_format: expected 'mcap' or 'csv', got {self.record_format!r}"
            )

    @property
    def plan(self) -> Plan:
        """Return the scenario's :class:`Plan`."""
        return SCENARIOS[self.scenario](self)


class Graph(Protocol):
    """What a run asks the ROS graph (the node answers; a test fakes it)."""

    def not_ready(self) -> Optional[str]:
        """Return what the scenario still waits for (a command, its subscriber), or None."""

    def imu_publisher_problem(self) -> Optional[str]:
        """Return why the IMU stream is no result (several publishers), or None."""


@dataclass
class Poll:
    """
    What one look at the run asks of the node.

    Attributes
    ----------
    events : list of (str, int, float)
        ``(topic, stamp ns, value)`` to publish now: the scenario.
    notes : list of (int, str)
        Log lines with their level (:data:`~.status.OK` info, :data:`~.status.ERROR` error).
    finish : tuple or None
        ``(end ns or None, problems)``: build the result now (:meth:`MetricsRun.result`).

    """

    events: List[Tuple[str, int, float]]
    notes: List[Tuple[int, str]]
    finish: Optional[Tuple[Optional[int], List[str]]] = None


class MetricsRun:
    """
    The records of one run and the decisions on them (stamps in ns; wall times in s).

    Parameters
    ----------
    settings : MetricsSettings
        The node's settings.
    plant : PlantParameters
        The plant measured (sample period, the checks' limits).
    started : float
        Wall time of the start (steady clock, s): the discovery timeout counts from it.
    imu_topic : str
        The resolved IMU topic (named while the run waits for its first sample).

    Attributes
    ----------
    records : dict
        Kind (:data:`KINDS`) → ``[(stamp ns, *values)]``; kept only for a measured scenario
        (a recorded-only run stays in constant memory).
    counts : dict
        Kind → messages recorded.
    undecodable : dict
        Raw kind (:data:`RAW_KINDS`) → bytes that were no message of its type.
    dropped : dict
        Scheduled kind (:data:`SCHEDULED_KINDS`) → messages dropped: a value out of bounds,
        or beyond the :data:`~flexbalance.topics.SCHEDULE_CAPACITY` records kept.
    t0 : int or None
        The stamp the scenario's times count from: the first IMU sample, or the newest one
        when discovery took longer than the event's lead (:data:`MIN_LEAD_S`).
    plant_command_timeouts : int or None
        The plant's count of its deadman's timeouts, from its status.

    """

    def __init__(self, settings: MetricsSettings, plant, started: float, imu_topic='imu'):
        self.settings, self.plant, self.started = settings, plant, started
        self.plan = settings.plan
        self.drive = settings.drive and self.plan.measured
        self.end_time = (
            self.plan.window
            if self.plan.window is not None
            else self.plan.event_time + settings.observe
        )
        self.dt_ns = int(round(plant.sample_period * 1e9))
        self.records = {k: [] for k in KINDS}
        self.counts = dict.fromkeys(KINDS, 0)
        self.undecodable = dict.fromkeys(RAW_KINDS, 0)
        self.dropped = dict.fromkeys(SCHEDULED_KINDS, 0)
        self._reported_dropped = 0
        self.last_dropped = ''  # why the last scheduled input was dropped
        self.plant_command_timeouts = None
        self._plant_timeouts_at_start = None
        self._reported_undecodable = 0  # the total at the last status
        self.t0 = None
        self.last_imu_stamp = NO_SAMPLE
        self._last_imu_wall = None
        self.driven = False
        self.reached = False  # sent matched, and its subscriber still matched at the event
        self._delivery_pending = False  # sent, event not yet due
        self._event_seen = False  # a sample at or after the event arrived (delivery to check)
        self.scenario_stamp = None  # stamp of the event
        self._end_seen_at = None  # wall time the window's last sample was seen
        self.waiting_for = f'the first IMU sample on {imu_topic}'

    # ---- what arrives --------------------------------------------------------------------------
    def imu_arrived(self, stamp_ns: int, now: float) -> None:
        """Note a sample on ``imu`` stamped ``stamp_ns``, received at wall time ``now``."""
        if self.t0 is None:
            self.t0 = stamp_ns
        self.last_imu_stamp = max(self.last_imu_stamp, stamp_ns)
        self._last_imu_wall = now
        if self._delivery_pending and stamp_ns >= self.scenario_stamp:
            self._event_seen = True  # checked at the next poll: no graph query per sample

    def record(self, kind: str, stamp_ns: int, values) -> None:
        """Count (and for a measured scenario keep) one message ``(stamp, *values)``."""
        if kind in SCHEDULED_KINDS and len(self.records[kind]) >= SCHEDULE_CAPACITY:
            self.dropped[kind] += 1
            self.last_dropped = f'{kind}: {SCHEDULE_CAPACITY} records kept already'
            return
        self.counts[kind] += 1
        if self.plan.measured or self.plan.keep_records:
            self.records[kind].append((stamp_ns, *values))

    def refused(self, kind: str, values) -> bool:
        """
        Return whether a message on scheduled topic ``kind`` is dropped (counted) for its values.

        A reference ``(φ_des, φ̇_des)`` is recorded if finite and physically possible (the IMU
        plausibility bounds: the controller decides what it uses), a disturbance ``(d,)`` if the
        plant would use it (:mod:`flexbalance.safety.inputs`).
        """
        if kind == 'reference':
            why = recorded_reference(*values, PHYSICAL_BOUNDS)
        else:
            why = check_disturbance(values[0], self.plant.torque_max)
        if why is not None:
            self.dropped[kind] += 1
            self.last_dropped = why
        return why is not None

    def effective(self, stamp_ns: int) -> int:
        """Return when a schedule stamped ``stamp_ns`` takes effect (0: after the last sample)."""
        return effective_stamp(stamp_ns, self.last_imu_stamp)

    def reject(self, kind: str) -> None:
        """Count bytes on raw topic ``kind`` that are no message of its type."""
        self.undecodable[kind] += 1

    def plant_status(self, values: Dict[str, str]) -> bool:
        """Take the plant status' ``values``; return whether its deadman timed out again."""
        value = values.get(PLANT_TIMEOUTS_KEY, '')
        # text from the network: int() refuses '²' (a digit to isdigit) and 4300+ digits
        if not (value.isascii() and value.isdigit()) or len(value) > 18:
            return False
        count = int(value)
        again = self.plant_command_timeouts is not None and count > self.plant_command_timeouts
        self.plant_command_timeouts = count
        if self._plant_timeouts_at_start is None:
            self._plant_timeouts_at_start = count
        return again

    # ---- the decisions -------------------------------------------------------------------------
    def poll(self, now: float, graph: Graph) -> Poll:
        """Look at the run at wall time ``now``: the scenario to send, an error, the end."""
        out = Poll([], [])
        s = self.settings
        if self._event_seen and self._delivery_pending:
            # at the event: the subscriber the scenario was sent to must still be there
            self._delivery_pending = False
            lost = graph.not_ready()
            self.reached = lost is None
            if lost is not None:
                out.notes.append((ERROR, f'at the {self.plan.name}: no longer {lost}'))
        if self.t0 is not None and self.drive and not self.driven:
            problem = graph.imu_publisher_problem()
            if problem is not None:
                out.finish = (None, [problem])
                return out
            self.waiting_for = graph.not_ready()
            if self.waiting_for is None:
                self._drive(now, out)
        if self.t0 is None or (self.drive and not self.driven):
            if now - self.started > s.discovery_timeout:
                why = f'waited {s.discovery_timeout:g} s for {self.waiting_for}'
                out.finish = (None, [why])
            return out
        if now - self._last_imu_wall > s.data_timeout:
            at = (self.last_imu_stamp - self.t0) * 1e-9
            why = f'the IMU stream stopped at {at:.3f} s of the {self.end_time:g} s window'
            out.finish = (None, [why])
            return out
        end_ns = self._window_end(now)
        if end_ns is not None:
            out.finish = (end_ns, [])
        return out

    def _drive(self, now, out):
        plan = self.plan
        if self.t0 + _ns(plan.event_time) - self.last_imu_stamp < MIN_LEAD_S * 1e9:
            self.t0 = self.last_imu_stamp
            out.notes.append((OK, (
                f'scenario re-based on the sample at {self.t0 * 1e-9:.3f} s (the loop and its '
                f'subscribers were found {now - self.started:.1f} s after start)'
            )))
        self.scenario_stamp = self.t0 + _ns(plan.event_time)
        out.events += [(plan.topic, self.t0 + _ns(t), value) for t, value in plan.events]
        self.driven = self._delivery_pending = True
        out.notes.append((OK, f'scenario {plan.name} scheduled at t0 + {plan.event_time} s'))

    def _window_end(self, now) -> Optional[int]:
        """Return the window's end stamp once it is complete (caught up), else None."""
        dt_ns = self.dt_ns
        last_ns = self.t0 + _ns(self.end_time) - dt_ns  # the window's last sample
        if self.last_imu_stamp < last_ns - dt_ns // 2:
            return None
        if self._end_seen_at is None:
            self._end_seen_at = now
        caught_up = all(
            max((r[0] for r in self.records[k][-5:]), default=last_ns) >= last_ns - dt_ns // 2
            for k in ('imu_ideal', 'command')
        )
        if not caught_up and now - self._end_seen_at < CATCH_UP_S:
            return None
        return last_ns + dt_ns // 2

    def window(self, end_ns) -> dict:
        """Return the records of the scenario's window ``[t0, end_ns]``."""
        out = {}
        for kind, rows in self.records.items():
            if kind in ('reference', 'disturbance'):
                out[kind] = list(rows)  # changes before t0 set the value in force at t0
            else:
                out[kind] = [r for r in rows if self.t0 <= r[0] <= end_ns]
        return out

    def delivered(self) -> bool:
        """Whether the scenario reached its subscriber (recording only: seen on its topic)."""
        if self.drive:
            return self.reached
        return bool(self.records[self.plan.topic])

    def result(self, end_ns=None, problems=(), imu_publisher_problem=lambda: None) -> dict:
        """
        Return the result of the window up to ``end_ns`` (None: all recorded).

        An error with its reason when ``problems`` (or ``imu_publisher_problem()``, asked for a
        measured scenario) name any, no sample was recorded or the scenario was never sent;
        else :func:`evaluate`'s checked measures.  Both carry ``rejected_undecodable`` and,
        once the plant's status was seen, ``plant_command_timeouts`` (during the recording).
        """
        plan, problems = self.plan, list(problems)
        if not plan.measured:
            result = {'status': 'ok', 'scenario': plan.name, 'samples': int(self.counts['imu'])}
        else:
            problems += [p for p in (imu_publisher_problem(),) if p and p not in problems]
            recs = {} if self.t0 is None else self.window(math.inf if end_ns is None else end_ns)
            if not recs.get('imu') or (self.drive and not self.driven):
                # the scenario never started: the reason is all there is to say
                result = error_result(
                    plan.name,
                    '; '.join(problems or ['no IMU samples']),
                    samples=len(recs.get('imu', ())),
                )
            else:
                result = evaluate(
                    aligned_series(recs),
                    plan.name,
                    plan.event_time,
                    self.end_time,
                    plan.amplitude,
                    self.plant,
                    self.settings.signal,
                    delivered=self.delivered(),
                    impulse_width=self.settings.impulse_width,
                    problems=problems,
                )
        result['rejected_undecodable'] = sum(self.undecodable.values())
        if self.plant_command_timeouts is not None:
            result['plant_command_timeouts'] = (
                self.plant_command_timeouts - self._plant_timeouts_at_start
            )
        return result

    def status(self) -> Status:
        """Return the recorder's status: messages recorded, undecodable ones since the last."""
        total = sum(self.undecodable.values())
        new, self._reported_undecodable = total - self._reported_undecodable, total
        dropped = sum(self.dropped.values())
        new_dropped, self._reported_dropped = dropped - self._reported_dropped, dropped
        if new:
            level, message = WARN, f'{new} undecodable messages since the last report'
        elif new_dropped:
            level, message = WARN, (
                f'{new_dropped} inputs dropped since the last report (latest: {self.last_dropped})'
            )
        else:
            level, message = OK, f'recording ({self.plan.name})'
        values = {f'received_{k}': str(v) for k, v in self.counts.items()}
        values['rejected_undecodable'] = str(total)
        values.update({f'rejected_undecodable_{k}': str(v) for k, v in self.undecodable.items()})
        values.update({f'dropped_{k}': str(v) for k, v in self.dropped.items()})
        return Status(level, message, values)


def result_text(result: dict) -> str:
    """Return ``result`` as JSON, a number that is not finite as null."""
    finite = {
        k: None if isinstance(v, float) and not math.isfinite(v) else v for k, v in result.items()
    }
    return json.dumps(finite)


def _ns(seconds: float) -> int:
    return int(round(seconds * 1e9))
