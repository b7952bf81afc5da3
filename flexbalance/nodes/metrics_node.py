"""
``metrics`` node: drives a step or impulse scenario (SPEC §3), records, computes SPEC §4 measures.

It records ``imu``, ``imu_ideal``, ``command``, ``reference``, ``disturbance`` and
``/diagnostics`` as received to a rosbag2 bag (``record_format: mcap``, the default; MCAP,
written by a child process so that the bag costs the loop nothing and a killed node still
leaves a complete bag — :mod:`flexbalance.recording.bag_process`),
or the first five to a CSV file flushed every 50 ms and at the stop (``csv``), optionally publishes
the scenario itself (reference step or disturbance pulse, scheduled by stamp relative to the
first IMU sample it sees), and when the observation window is complete computes the measures with
:mod:`flexbalance.analysis.time_domain` — the functions the offline tools use — on the
recorded data, logs them, publishes them as JSON (std_msgs/String on ``metrics``) and writes
a JSON report atomically.

A run that is no result is reported as an error, never as numbers: ``"status": "error"`` with
a ``"reason"`` and the measures null, when the pendulum fell, the scenario never reached the
loop, the actuator saturated for most of the window, samples are missing
(:func:`flexbalance.analysis.run_checks.check_run`), when the loop or the scenario's
subscriber was not found in time, when the IMU stream stopped, or when two nodes publish on
``imu``.  The scenario is published reliably and transient-local only once the subscriber it
is meant for (the controller for ``reference``, the plant for ``disturbance``) is matched —
a reliable writer then delivers it — and that subscriber must still be matched when the event
is due.  (DDS acknowledgements are no use here: Fast DDS acknowledges on its heartbeat, every
3 s, and ``Publisher.wait_for_all_acked`` holds the GIL while it waits.)

The alignment of the recorded topics on the IMU samples (:func:`aligned_series`), the measures
(:func:`measures`) and the checked result (:func:`evaluate`) are plain functions, usable on a
CSV written by this node (:func:`read_csv`).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.msg import ParameterType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.task import Future
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import String

from .controller_node import load_plant
from .identify_scenario import IDENTIFY_PARAMETER, identify_result
from .messages import CommandReader, ImuReader
from .ros_params import (
    declare_mounting_parameters,
    descriptor,
    get_torque,
    mounting_from_node,
    ns_to_stamp,
    set_torque,
    stamp_to_ns,
)
from .runner import run_nodes
from ..analysis.recorded import (  # noqa: F401 (read_csv, measures: this module's API)
    aligned_series,
    CSV_HEADER,
    error_result,
    evaluate,
    KINDS,
    measures,
    read_csv,
)
from ..imu_frames import decode, ImuFrameError
from ..recording.bag import RUN_TOPICS
from ..recording.bag_process import BagWriterProcess, PIPE_PERIOD_S
from ..report.files import write_json_atomic

RECORD_QOS = QoSProfile(
    depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST
)
# imu_ideal (published only by the plant node, reliably): the samples the measures use
IDEAL_QOS = QoSProfile(
    depth=1000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST
)
SCHEDULE_QOS = QoSProfile(
    depth=1000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST
)
# The scenario's publishers: reliable and transient-local, which every reliable subscriber
# accepts (volatile ones too), so a late-joining transient-local reader still gets it.
SCENARIO_QOS = QoSProfile(
    depth=100,
    reliability=ReliabilityPolicy.RELIABLE,
    history=HistoryPolicy.KEEP_LAST,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
# the scenario must be sent this long (stamp time) before its event, else it is scheduled
# relative to the newest sample (discovery took longer than the event time)
MIN_LEAD_S = 0.2
FLUSH_PERIOD_S = 0.05  # recorders flushed (and the scenario's state looked at) this often


# ---- recorders: where every recorded message goes (one place, one interface) ----------------
class CsvRecorder:
    """
    Every message as one CSV line ``kind,stamp_ns,v0,v1,v2``.

    The recorder interface of the node: ``write(kind, stamp_ns, values)``, ``flush()``,
    ``close()``.  Block-buffered and flushed by the node every :data:`FLUSH_PERIOD_S` and at
    the stop: a write per line would cost a system call per message (26 of the 32 µs an IMU
    message took), and a killed process (SIGKILL) loses at most the last flush period.
    """

    def __init__(self, path):
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = open(path, 'w', newline='')
        self._fh.write(','.join(CSV_HEADER) + '\n')
        self._fh.flush()

    def write(self, kind, stamp_ns, values):
        cells = [repr(float(v)) for v in values] + [''] * (3 - len(values))
        self._fh.write(f'{kind},{stamp_ns},{",".join(cells)}\n')

    def flush(self):
        self._fh.flush()

    def close(self):
        self._fh.close()


def open_recorders(node) -> list:
    """Return the line recorders the node's parameters ask for (``csv_file`` with ``csv``)."""
    record_format = node.get_parameter('record_format').value
    if record_format not in ('mcap', 'csv'):
        raise ValueError(f"record_format: expected 'mcap' or 'csv', got {record_format!r}")
    path = node.get_parameter('csv_file').value
    return [CsvRecorder(path)] if record_format == 'csv' and path else []


# Node parameters (read-only; ROS type from the default): name, default, description, unit,
# minimum, maximum
NODE_PARAMETERS = (
    ('scenario', 'step', "'step' (reference step) or 'impulse' (disturbance pulse); 'none' = "
        "record only; 'identify' = record the controller's excitation run", '', None, None),
    ('drive', True, "publish the scenario's reference / disturbance (false: only record and "
        'measure)', '', None, None),
    ('step_deg', 1.0, 'reference step size', 'deg', -10.0, 10.0),
    ('step_time', 1.0, 'step time after the first IMU sample', 's', 0.0, 3600.0),
    ('impulse_torque', 280.0, 'disturbance pulse torque', 'N·m', -10000.0, 10000.0),
    ('impulse_width', 0.05, 'disturbance pulse width', 's', 0.0, 10.0),
    ('impulse_start', 1.0, 'pulse start after the first IMU sample', 's', 0.0, 3600.0),
    ('observe', 5.0, 'observation window after the event', 's', 0.0, 3600.0),
    ('signal', 'auto', "phi_m for the measures: 'auto' (ideal if imu_ideal is published), "
        "'ideal', 'measured'", '', None, None),
    ('record_format', 'mcap', "'mcap': record the topics as a rosbag2 bag (bag_path); 'csv': "
        'to csv_file', '', None, None),
    ('bag_path', '', 'rosbag2 directory to create; empty = flexbalance_<date>-<time> here', '',
        None, None),
    ('csv_file', 'flexbalance_record.csv', "record of all topics with record_format 'csv'; "
        'empty = none', '', None, None),
    ('report_file', 'flexbalance_metrics.json', 'JSON report of the measures (written '
        'atomically); empty = none', '', None, None),
    ('plant_config', '', 'plant parameter file (T_max, l, g); empty = installed '
        'config/plant.yaml', '', None, None),
    ('exit_when_done', True, 'stop the node (main returns) when the measures are out', '',
        None, None),
    ('discovery_timeout', 10.0, 'report an error if the IMU stream, the loop (commands) or the '
        "scenario's subscriber is not there this long after the start", 's', 0.1, 3600.0),
    ('data_timeout', 2.0, 'report an error if the IMU stream stops this long within the '
        'window', 's', 0.01, 3600.0),
    IDENTIFY_PARAMETER,
)
_ROS_TYPES = {
    bool: ParameterType.PARAMETER_BOOL,
    float: ParameterType.PARAMETER_DOUBLE,
    str: ParameterType.PARAMETER_STRING,
}


class MetricsNode(Node):
    """
    Scenario driver, recorder and measures.

    Keyword arguments go to :class:`rclpy.node.Node`.
    """

    def __init__(self, **kwargs):
        super().__init__('metrics', **kwargs)
        for name, default, text, unit, lo, hi in NODE_PARAMETERS:
            d = descriptor(text, unit, lo, hi, read_only=True, type_=_ROS_TYPES[type(default)])
            self.declare_parameter(name, default, d)
        declare_mounting_parameters(self)
        g = lambda name: self.get_parameter(name).value  # noqa: E731
        self.plant, _ = load_plant(g('plant_config'), g('plane'))
        self.mounting, self.plane = mounting_from_node(self, self.plant.length, self.plant.gravity)
        self.scenario = g('scenario')
        if self.scenario not in ('step', 'impulse', 'none', 'identify'):
            raise ValueError(
                f"scenario: expected 'step', 'impulse', 'none' or 'identify', got "
                f'{self.scenario!r}'
            )
        self.drive = g('drive') and self.scenario not in ('none', 'identify')
        if self.scenario == 'identify':  # the controller excites; the window is all there is
            self.event_time, self.amplitude = 0.0, 0.0
            self.end_time = g('identify_window')
        elif self.scenario == 'step':
            self.event_time, self.amplitude = g('step_time'), math.radians(g('step_deg'))
        else:
            self.event_time, self.amplitude = g('impulse_start'), g('impulse_torque')
        if self.scenario != 'identify':
            self.end_time = self.event_time + g('observe')
        self.dt_ns = int(round(self.plant.sample_period * 1e9))

        self.records = {k: [] for k in KINDS}
        self.counts = dict.fromkeys(KINDS, 0)
        self.recorders = open_recorders(self)
        self.bag = None
        self._use_sim_time = bool(g('use_sim_time'))
        if g('record_format') == 'mcap':
            self._open_bag(g('bag_path'))
        self.t0 = None  # stamp the scenario's times count from (first IMU sample, or re-based)
        self._last_imu_stamp = 0
        self._last_imu_wall = None
        self._driven = False
        self._reached = False  # sent matched, and its subscriber still matched at the event
        self._delivery_pending = False  # sent, event not yet due
        self._event_seen = False  # a sample at or after the event arrived (delivery to check)
        self._scenario_stamp = None  # stamp of the event
        self._started = time.monotonic()
        self.result = None
        self.finished = Future()

        self.reference_pub = self.create_publisher(JointState, 'reference', SCENARIO_QOS)
        self.disturbance_pub = self.create_publisher(WrenchStamped, 'disturbance', SCENARIO_QOS)
        self.metrics_pub = self.create_publisher(String, 'metrics', 10)
        # raw: the fields are read from the bytes, which go to the bag as received
        self._read_imu = ImuReader().sample
        self._read_command = CommandReader(self.plane).read
        self._imu_subs = [
            self.create_subscription(
                Imu, kind, lambda data, k=kind: self._on_imu(data, k), qos, raw=True
            )
            for kind, qos in (('imu', RECORD_QOS), ('imu_ideal', IDEAL_QOS))
        ]
        self.imu_topic = self._imu_subs[0].topic_name
        sub = self.create_subscription(
            WrenchStamped, 'command', self._on_command, RECORD_QOS, raw=True
        )
        self._command_topic = sub.topic_name
        self._waiting_for = f'the first IMU sample on {self.imu_topic}'
        self.create_subscription(JointState, 'reference', self._on_reference, SCHEDULE_QOS)
        self.create_subscription(WrenchStamped, 'disturbance', self._on_disturbance, SCHEDULE_QOS)
        if self.bag is not None:
            # the rare topics as received: rclpy's serializer pads a JointState's bytes
            for name, msg_type in (
                ('reference', JointState),
                ('disturbance', WrenchStamped),
                ('/diagnostics', DiagnosticArray),
            ):
                self.create_subscription(
                    msg_type, name, lambda data, n=name: self._to_bag(n, data), SCHEDULE_QOS,
                    raw=True,
                )
            self.excitation_messages = 0
            self.create_subscription(
                WrenchStamped, 'excitation', self._on_excitation, RECORD_QOS, raw=True
            )
            self.create_timer(PIPE_PERIOD_S, self.bag.flush_if_due)
        self.create_timer(FLUSH_PERIOD_S, self._poll)
        self._end_seen_at = None
        self.get_logger().info(
            f'metrics: scenario {self.scenario} '
            f'({"driving" if self.drive else "recording only"}), event at {self.event_time} s, '
            f'window until {self.end_time} s'
        )

    # ---- recording -----------------------------------------------------------------------------
    def _open_bag(self, path):
        """Record every run topic to a crash-safe MCAP bag, written by a child process."""
        path = path or time.strftime('flexbalance_%Y_%m_%d-%H_%M_%S')
        self._bag_topics = {name: self.resolve_topic_name(name) for name in RUN_TOPICS}
        self.bag = BagWriterProcess(
            path, {self._bag_topics[n]: t for n, t in RUN_TOPICS.items()}, storage='mcap'
        )
        self.get_logger().info(f'recording to the bag {path} (MCAP, by a child process)')

    def _to_bag(self, kind, data):
        # every message as received (serialised): raw subscriptions, or the plant's bytes in sim
        if self.bag is not None:
            self.bag.write(self._bag_topics[kind], self._log_time_ns(), data)

    def _log_time_ns(self):
        # receive time on the node's clock (system time unless use_sim_time: cheaper read)
        if self._use_sim_time:
            return self.get_clock().now().nanoseconds
        return time.time_ns()

    def take_samples_from(self, plant) -> None:
        """
        Receive ``plant``'s IMU samples by a call instead of over DDS (one process: ``sim``).

        The plant hands over every message it publishes on ``imu`` and ``imu_ideal``
        (serialised, with the measurement it encodes: :meth:`_on_imu_sample`); the DDS
        subscriptions of those topics are dropped.  The publishers of ``imu`` are still looked
        at in the ROS graph (a second plant on the topic is still an error).
        """
        for sub in self._imu_subs:
            self.destroy_subscription(sub)
        self._imu_subs = []
        plant.sample_listeners.append(self._on_imu_sample)

    def _record(self, kind, stamp_ns, *values):
        self.counts[kind] += 1
        if self.scenario != 'none':  # 'none' records to the files only: constant memory
            self.records[kind].append((stamp_ns, *values))
        for recorder in self.recorders:
            recorder.write(kind, stamp_ns, values)

    def _on_imu(self, data, kind):
        sec, nanosec, _, q, w, f, _, _ = self._read_imu(data)
        try:
            y = decode(q, w, f, self.mounting).tolist()
        except ImuFrameError:
            self._to_bag(kind, data)  # recorded as received, not measured
            return
        self._on_imu_sample(kind, sec * 1_000_000_000 + nanosec, data, y)

    def _on_imu_sample(self, kind, stamp, data, y):
        """Record one IMU sample: its serialised message ``data``, ``y = (φ_m, φ̇_m, a_m)``."""
        self._to_bag(kind, data)
        if kind == 'imu':
            if self.t0 is None:
                self.t0 = stamp
            self._last_imu_stamp = max(self._last_imu_stamp, stamp)
            self._last_imu_wall = time.monotonic()
            if self._delivery_pending and stamp >= self._scenario_stamp:
                self._event_seen = True  # checked by _poll: no graph query in the sample path
        self._record(kind, stamp, *y)

    def _effective(self, stamp_ns):
        # stamp 0 = "at the next sample": take effect after the last sample seen
        return stamp_ns if stamp_ns else self._last_imu_stamp + 1

    def _on_command(self, data):
        self._to_bag('command', data)
        sec, nanosec, _, torque = self._read_command(data)
        self._record('command', sec * 1_000_000_000 + nanosec, torque)

    def _on_excitation(self, data):
        self._to_bag('excitation', data)
        self.excitation_messages += 1

    def _on_reference(self, msg):
        if len(msg.position):
            dphi = msg.velocity[0] if len(msg.velocity) else 0.0
            self._record(
                'reference', self._effective(stamp_to_ns(msg.header.stamp)), msg.position[0], dphi
            )

    def _on_disturbance(self, msg):
        self._record(
            'disturbance',
            self._effective(stamp_to_ns(msg.header.stamp)),
            get_torque(msg, self.plane),
        )

    # ---- the ROS graph -------------------------------------------------------------------------
    def _scenario_publisher(self):
        return self.reference_pub if self.scenario == 'step' else self.disturbance_pub

    def _not_ready(self):
        """Return what the scenario still waits for, or None if it can be sent."""
        if self.counts['command'] == 0:
            return f'a command on {self._command_topic} (is the controller running?)'
        pub = self._scenario_publisher()
        topic = pub.topic_name
        endpoints = self.get_subscriptions_info_by_topic(topic)
        me = (self.get_name(), self.get_namespace())
        others = [e for e in endpoints if (e.node_name, e.node_namespace) != me]
        if not others:
            who = 'the controller' if self.scenario == 'step' else 'the plant'
            return f'a subscriber of {topic} besides this node ({who})'
        if pub.get_subscription_count() < len(endpoints):
            return f'the match with the subscribers of {topic} ({", ".join(_names(others))})'
        return None

    def imu_publisher_problem(self):
        """Return a reason if more than one node publishes on ``imu``, else None."""
        endpoints = self.get_publishers_info_by_topic(self.imu_topic)
        if len(endpoints) > 1:
            return (
                f'{len(endpoints)} publishers on {self.imu_topic} '
                f'({", ".join(_names(endpoints))}): interleaved streams, no result'
            )
        return None

    # ---- driving and finishing -----------------------------------------------------------------
    def _drive(self):
        lead_ns = self.t0 + int(round(self.event_time * 1e9)) - self._last_imu_stamp
        if lead_ns < MIN_LEAD_S * 1e9:
            # discovery took longer than the event time: count the scenario from the newest sample
            self.t0 = self._last_imu_stamp
            self.get_logger().info(
                f'scenario re-based on the sample at {self.t0 * 1e-9:.3f} s (the loop and its '
                f'subscribers were found {(time.monotonic() - self._started):.1f} s after start)'
            )
        t0 = self.t0
        self._scenario_stamp = t0 + int(round(self.event_time * 1e9))
        if self.scenario == 'step':
            msg = JointState()
            msg.header.stamp = ns_to_stamp(self._scenario_stamp)
            msg.name = ['balance']
            msg.position = [self.amplitude]
            msg.velocity = [0.0]
            self.reference_pub.publish(msg)
        else:
            width = self.get_parameter('impulse_width').value
            for start, torque in (
                (self.event_time, self.amplitude),
                (self.event_time + width, 0.0),
            ):
                msg = WrenchStamped()
                msg.header.stamp = ns_to_stamp(t0 + int(round(start * 1e9)))
                set_torque(msg, self.plane, torque)
                self.disturbance_pub.publish(msg)
        self._driven = self._delivery_pending = True
        self.get_logger().info(f'scenario {self.scenario} scheduled at t0 + {self.event_time} s')

    def _check_delivered(self):
        # at the event: the subscriber the scenario was sent to must still be there
        self._delivery_pending = False
        lost = self._not_ready()
        self._reached = lost is None
        if lost is not None:
            self.get_logger().error(f'at the {self.scenario}: no longer {lost}')

    def _poll(self):
        for recorder in self.recorders:
            recorder.flush()
        if self.finished.done():
            return
        if self._event_seen and self._delivery_pending:
            self._check_delivered()
        timeout = self.get_parameter('discovery_timeout').value
        waited = time.monotonic() - self._started
        if self.t0 is not None and self.drive and not self._driven:
            problem = self.imu_publisher_problem()
            if problem is not None:
                self.finish(problems=[problem])
                return
            self._waiting_for = self._not_ready()
            if self._waiting_for is None:
                self._drive()
        if self.t0 is None or (self.drive and not self._driven):
            if waited > timeout:
                self.finish(problems=[f'waited {timeout:g} s for {self._waiting_for}'])
            return
        if time.monotonic() - self._last_imu_wall > self.get_parameter('data_timeout').value:
            at = (self._last_imu_stamp - self.t0) * 1e-9
            why = f'the IMU stream stopped at {at:.3f} s of the {self.end_time:g} s window'
            self.finish(problems=[why])
            return
        self._finish_when_complete()

    def _finish_when_complete(self):
        dt_ns = self.dt_ns
        last_ns = self.t0 + int(round(self.end_time * 1e9)) - dt_ns  # the window's last sample
        if self._last_imu_stamp < last_ns - dt_ns // 2:
            return
        # wait briefly for the ideal stream and the last commands to catch up
        now = time.monotonic()
        self._end_seen_at = self._end_seen_at or now
        caught_up = all(
            max((r[0] for r in self.records[k][-5:]), default=last_ns) >= last_ns - dt_ns // 2
            for k in ('imu_ideal', 'command')
        )
        if not caught_up and now - self._end_seen_at < 0.5:
            return
        self.finish(last_ns + dt_ns // 2)

    def _window(self, end_ns):
        """Return the records of the scenario's window ``[t0, end_ns]``."""
        out = {}
        for kind, rows in self.records.items():
            if kind in ('reference', 'disturbance'):
                out[kind] = list(rows)  # changes before t0 set the value in force at t0
            else:
                out[kind] = [r for r in rows if self.t0 <= r[0] <= end_ns]
        return out

    def finish(self, end_ns=None, problems=()):
        """Compute, log, publish and write the report of the recorded window."""
        problems = list(problems)
        if self.scenario == 'none':
            result = {'status': 'ok', 'scenario': 'none', 'samples': int(self.counts['imu'])}
        elif self.scenario == 'identify':
            recs = {} if self.t0 is None else self._window(math.inf if end_ns is None else end_ns)
            result = identify_result(
                recs.get('imu', []), getattr(self, 'excitation_messages', 0),
                None if self.bag is None else self.bag.path,
                problems + [p for p in (self.imu_publisher_problem(),) if p],
            )
        else:
            problems += [p for p in (self.imu_publisher_problem(),) if p and p not in problems]
            recs = {} if self.t0 is None else self._window(math.inf if end_ns is None else end_ns)
            if not recs.get('imu') or (self.drive and not self._driven):
                # the scenario never started: the reason is all there is to say
                result = error_result(
                    self.scenario,
                    '; '.join(problems or ['no IMU samples']),
                    samples=len(recs.get('imu', ())),
                )
            else:
                result = evaluate(
                    aligned_series(recs),
                    self.scenario,
                    self.event_time,
                    self.end_time,
                    self.amplitude,
                    self.plant,
                    self.get_parameter('signal').value,
                    delivered=self._delivered(),
                    impulse_width=self.get_parameter('impulse_width').value,
                    problems=problems,
                )
        self.result = result
        self._report(result)
        if not self.finished.done():
            self.finished.set_result(result)
        return result

    def _delivered(self):
        if self.drive:
            return self._reached
        # recording only: the event was seen on its topic
        return bool(self.records['reference' if self.scenario == 'step' else 'disturbance'])

    def _report(self, result):
        text = json.dumps(
            {
                k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                for k, v in result.items()
            }
        )
        if result.get('status') == 'error':
            self.get_logger().error(f'no result: {result["reason"]}; report: {text}')
        else:
            self.get_logger().info(f'measures: {text}')
        self.metrics_pub.publish(String(data=text))
        path = self.get_parameter('report_file').value
        if path:
            write_json_atomic(path, result)
        if self.bag is not None:  # the result next to the recording
            write_json_atomic(self.bag.path / 'metrics.json', result)
        for recorder in self.recorders:
            recorder.flush()

    def destroy_node(self):
        for recorder in self.recorders:
            recorder.close()
        self.recorders = []
        if self.bag is not None:
            self.bag.close()
            self.bag = None
        return super().destroy_node()


def _names(endpoints):
    return [f'{e.node_namespace.rstrip("/")}/{e.node_name}' for e in endpoints]


def main(args=None) -> int:
    """Run the ``metrics`` executable; return the exit code."""
    return run_nodes([MetricsNode], args=args, name='metrics')


if __name__ == '__main__':
    raise SystemExit(main())
