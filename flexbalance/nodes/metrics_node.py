"""
``metrics`` node: drives a step or impulse scenario (SPEC §3), records, computes SPEC §4 measures.

It records ``imu``, ``imu_ideal``, ``command``, ``reference``, ``disturbance`` and
``/diagnostics`` as received to a rosbag2 bag (``record_format: mcap``, the default; MCAP,
flushed at least every 0.5 s so a kill loses at most that — :mod:`flexbalance.recording.bag`)
or the first five to a CSV file written line by line (``csv``), optionally publishes the scenario itself
(reference step or disturbance pulse, scheduled by stamp relative to the first IMU sample it
sees), and when the observation window is complete computes the measures with
:mod:`flexbalance.analysis.time_domain` — the functions the offline tools use — on the
recorded data, logs them, publishes them as JSON (std_msgs/String on ``metrics``) and writes
a JSON report atomically.

The alignment of the recorded topics on the IMU samples (:func:`aligned_series`) and the
measures (:func:`measures`) are plain functions, usable on a CSV written by this node.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
import numpy as np
from rcl_interfaces.msg import ParameterType
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.task import Future
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import String

from .controller_node import load_plant
from .ros_params import (
    declare_mounting_parameters,
    descriptor,
    get_torque,
    imu_message_vectors,
    mounting_from_node,
    ns_to_stamp,
    set_torque,
    stamp_to_ns,
)
from .runner import run_nodes
from ..analysis.time_domain import impulse_metrics, step_metrics
from ..imu_frames import decode, ImuFrameError
from ..recording.bag import BagWriter, DEFAULT_FLUSH_PERIOD_S, RUN_TOPICS
from ..report.files import write_json_atomic

RECORD_QOS = QoSProfile(
    depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST
)
SCHEDULE_QOS = QoSProfile(
    depth=1000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST
)
KINDS = ('imu', 'imu_ideal', 'command', 'reference', 'disturbance')
CSV_HEADER = ['kind', 'stamp_ns', 'v0', 'v1', 'v2']


def aligned_series(records: dict) -> dict:
    """
    Put the recorded topics on the IMU sample times.

    Parameters
    ----------
    records : dict
        ``kind → list of (stamp_ns, values...)`` for the kinds of :data:`KINDS`.  Reference and
        disturbance stamps are the times they take effect.

    Returns
    -------
    dict
        ``stamp_ns`` (N,) int, ``t`` (N,) s from the first sample, ``y`` (N, 3) measured and
        ``y_ideal`` (N, 3) ideal (NaN where not recorded) ``(φ_m, φ̇_m, a_m)``, ``u`` (N,)
        command answering each sample (the held one if none answered), ``reference`` (N, 2),
        ``disturbance`` (N,).

    """
    imu = sorted(records.get('imu', []), key=lambda r: r[0])
    if not imu:
        raise ValueError('aligned_series: no IMU samples recorded')
    stamps = np.array([r[0] for r in imu], dtype=np.int64)
    stamps, first = np.unique(stamps, return_index=True)
    y = np.array([imu[i][1:4] for i in first], dtype=float)
    n = len(stamps)

    def held(kind, width, initial):
        rows = sorted(records.get(kind, []), key=lambda r: r[0])
        out = np.tile(np.asarray(initial, dtype=float), (n, 1))
        if rows:
            rs = np.array([r[0] for r in rows], dtype=np.int64)
            vals = np.array([r[1: 1 + width] for r in rows], dtype=float)
            idx = np.searchsorted(rs, stamps, side='right') - 1  # last change with stamp ≤ t
            ok = idx >= 0
            out[ok] = vals[idx[ok]]
        return out

    ideal = np.full((n, 3), np.nan)
    for row in records.get('imu_ideal', []):
        i = np.searchsorted(stamps, row[0])
        if i < n and stamps[i] == row[0]:
            ideal[i] = row[1:4]
    return {
        'stamp_ns': stamps,
        't': (stamps - stamps[0]) * 1e-9,
        'y': y,
        'y_ideal': ideal,
        'u': held('command', 1, [0.0])[:, 0],
        'reference': held('reference', 2, [0.0, 0.0]),
        'disturbance': held('disturbance', 1, [0.0])[:, 0],
    }


def measures(
    series: dict,
    scenario: str,
    event_time: float,
    amplitude: float,
    torque_max: float,
    signal: str = 'auto',
) -> dict:
    """
    SPEC §4 measures of an aligned record (same calls as ``flexbalance simulate``).

    Parameters
    ----------
    series : dict
        From :func:`aligned_series`.
    scenario : {'step', 'impulse'}
    event_time : float
        Step / impulse time after the first sample, s.
    amplitude : float
        Step size (rad) for 'step'; unused for 'impulse'.
    torque_max : float
        N·m, for the saturation time.
    signal : {'auto', 'ideal', 'measured'}
        Which φ_m: the ideal one (SPEC §4 time-domain measures) if recorded ('auto').

    """
    ideal_ok = bool(np.all(np.isfinite(series['y_ideal'][:, 0])))
    if signal == 'ideal' and not ideal_ok:
        raise ValueError(
            "measures: signal 'ideal' requested but imu_ideal was not recorded completely"
        )
    use_ideal = signal == 'ideal' or (signal == 'auto' and ideal_ok)
    phi = series['y_ideal'][:, 0] if use_ideal else series['y'][:, 0]
    t = series['t']
    out = {
        'scenario': scenario,
        'signal': 'ideal' if use_ideal else 'measured',
        'samples': int(len(t)),
        'event_time_s': event_time,
    }
    if scenario == 'step':
        out.update(step_metrics(t, phi, event_time, phi[0], phi[0] + amplitude).as_dict())
    elif scenario == 'impulse':
        out.update(impulse_metrics(t, phi, series['u'], event_time, torque_max, phi[0]).as_dict())
    else:
        raise ValueError(f"scenario: expected 'step' or 'impulse', got {scenario!r}")
    return out


def read_csv(path) -> dict:
    """Records (as :func:`aligned_series` takes them) from a CSV written by the node."""
    records = {k: [] for k in KINDS}
    with open(path, newline='') as fh:
        for row in csv.DictReader(fh):
            vals = [float(row[c]) for c in ('v0', 'v1', 'v2') if row[c] != '']
            records[row['kind']].append((int(row['stamp_ns']), *vals))
    return records


class MetricsNode(Node):
    """
    Scenario driver, recorder and measures.

    Keyword arguments go to :class:`rclpy.node.Node`.
    """

    def __init__(self, **kwargs):
        super().__init__('metrics', **kwargs)
        D, S, B = (
            ParameterType.PARAMETER_DOUBLE,
            ParameterType.PARAMETER_STRING,
            ParameterType.PARAMETER_BOOL,
        )
        ro = {'read_only': True}
        self.declare_parameter(
            'scenario',
            'step',
            descriptor(
                "'step' (reference step) or 'impulse' (disturbance pulse); 'none' = record only",
                type_=S,
                **ro,
            ),
        )
        self.declare_parameter(
            'drive',
            True,
            descriptor(
                "publish the scenario's reference / disturbance (false: only record and measure)",
                type_=B,
                **ro,
            ),
        )
        self.declare_parameter(
            'step_deg', 1.0, descriptor('reference step size', 'deg', -10.0, 10.0, type_=D, **ro)
        )
        self.declare_parameter(
            'step_time',
            1.0,
            descriptor('step time after the first IMU sample', 's', 0.0, 3600.0, type_=D, **ro),
        )
        self.declare_parameter(
            'impulse_torque',
            280.0,
            descriptor('disturbance pulse torque', 'N·m', -10000.0, 10000.0, type_=D, **ro),
        )
        self.declare_parameter(
            'impulse_width',
            0.05,
            descriptor('disturbance pulse width', 's', 0.0, 10.0, type_=D, **ro),
        )
        self.declare_parameter(
            'impulse_start',
            1.0,
            descriptor('pulse start after the first IMU sample', 's', 0.0, 3600.0, type_=D, **ro),
        )
        self.declare_parameter(
            'observe',
            5.0,
            descriptor('observation window after the event', 's', 0.0, 3600.0, type_=D, **ro),
        )
        self.declare_parameter(
            'signal',
            'auto',
            descriptor(
                "phi_m for the measures: 'auto' (ideal if imu_ideal is published), 'ideal', 'measured'",
                type_=S,
                **ro,
            ),
        )
        self.declare_parameter(
            'csv_file',
            'flexbalance_record.csv',
            descriptor('record of all topics (written line by line); empty = none', type_=S, **ro),
        )
        self.declare_parameter(
            'record_format',
            'mcap',
            descriptor(
                "'mcap': record the topics as a rosbag2 bag (bag_path); 'csv': to csv_file",
                type_=S,
                **ro,
            ),
        )
        self.declare_parameter(
            'bag_path',
            '',
            descriptor(
                'rosbag2 directory to create; empty = flexbalance_<date>-<time> here',
                type_=S,
                **ro,
            ),
        )
        self.declare_parameter(
            'report_file',
            'flexbalance_metrics.json',
            descriptor(
                'JSON report of the measures (written atomically); empty = none', type_=S, **ro
            ),
        )
        self.declare_parameter(
            'plant_config',
            '',
            descriptor(
                'plant parameter file (T_max, l, g); empty = installed config/plant.yaml',
                type_=S,
                **ro,
            ),
        )
        self.declare_parameter(
            'exit_when_done',
            True,
            descriptor('stop the node (main returns) when the measures are out', type_=B, **ro),
        )
        declare_mounting_parameters(self)
        self.plant, _ = load_plant(
            self.get_parameter('plant_config').value, self.get_parameter('plane').value
        )
        self.mounting, self.plane = mounting_from_node(self, self.plant.length, self.plant.gravity)

        g = lambda name: self.get_parameter(name).value  # noqa: E731
        self.scenario = g('scenario')
        if self.scenario not in ('step', 'impulse', 'none'):
            raise ValueError(
                f"scenario: expected 'step', 'impulse' or 'none', got {self.scenario!r}"
            )
        self.drive = g('drive') and self.scenario != 'none'
        if self.scenario == 'step':
            self.event_time, self.amplitude = g('step_time'), math.radians(g('step_deg'))
        else:
            self.event_time, self.amplitude = g('impulse_start'), g('impulse_torque')
        self.end_time = self.event_time + g('observe')
        self.dt = self.plant.sample_period

        self.records = {k: [] for k in KINDS}
        self.counts = dict.fromkeys(KINDS, 0)
        self.t0 = None
        self._last_imu_stamp = 0
        self._driven = False
        self.result = None
        self.finished = Future()
        self._csv_fh = None
        self._csv = None
        self.bag = None
        record_format = g('record_format')
        if record_format not in ('mcap', 'csv'):
            raise ValueError(f"record_format: expected 'mcap' or 'csv', got {record_format!r}")
        if record_format == 'mcap':
            self._open_bag(g('bag_path'))
        elif g('csv_file'):
            path = Path(g('csv_file'))
            path.parent.mkdir(parents=True, exist_ok=True)
            self._csv_fh = open(path, 'w', newline='', buffering=1)  # line-buffered: Ctrl-C safe
            self._csv = csv.writer(self._csv_fh)
            self._csv.writerow(CSV_HEADER)

        self.reference_pub = self.create_publisher(JointState, 'reference', SCHEDULE_QOS)
        self.disturbance_pub = self.create_publisher(WrenchStamped, 'disturbance', SCHEDULE_QOS)
        self.metrics_pub = self.create_publisher(String, 'metrics', 10)
        self.create_subscription(Imu, 'imu', lambda m: self._on_imu(m, 'imu'), RECORD_QOS)
        self.create_subscription(
            Imu, 'imu_ideal', lambda m: self._on_imu(m, 'imu_ideal'), RECORD_QOS
        )
        self.create_subscription(WrenchStamped, 'command', self._on_command, RECORD_QOS)
        self.create_subscription(JointState, 'reference', self._on_reference, SCHEDULE_QOS)
        self.create_subscription(WrenchStamped, 'disturbance', self._on_disturbance, SCHEDULE_QOS)
        self.create_timer(0.05, self._poll)
        self._end_seen_at = None
        self.get_logger().info(
            f'metrics: scenario {self.scenario} ({"driving" if self.drive else "recording only"}), '
            f'event at {self.event_time} s, window until {self.end_time} s'
        )

    # ---- recording -----------------------------------------------------------------------------
    def _open_bag(self, path):
        """Record every run topic, serialised as received, to a crash-safe MCAP bag."""
        path = path or time.strftime('flexbalance_%Y_%m_%d-%H_%M_%S')
        qos = {'reference': SCHEDULE_QOS, 'disturbance': SCHEDULE_QOS}
        subs = {
            name: self.create_subscription(
                msg_type, name, lambda data, n=name: self._on_raw(n, data),
                qos.get(name, RECORD_QOS), raw=True,
            )
            for name, msg_type in (
                ('imu', Imu), ('imu_ideal', Imu), ('command', WrenchStamped),
                ('reference', JointState), ('disturbance', WrenchStamped),
                ('/diagnostics', DiagnosticArray),
            )
        }
        self._bag_topics = {name: sub.topic_name for name, sub in subs.items()}
        self.bag = BagWriter(
            path, {self._bag_topics[n]: t for n, t in RUN_TOPICS.items()}, storage='mcap'
        )
        self.create_timer(DEFAULT_FLUSH_PERIOD_S / 2, self.bag.flush_if_due)
        self.get_logger().info(f'recording to the bag {path} (MCAP)')

    def _on_raw(self, name, data):
        if self.bag is not None:
            self.bag.write(self._bag_topics[name], self.get_clock().now().nanoseconds, data)

    def _record(self, kind, stamp_ns, *values):
        self.counts[kind] += 1
        if self.scenario != 'none':  # 'none' records to the CSV only: constant memory
            self.records[kind].append((stamp_ns, *values))
        if self._csv is not None:
            self._csv.writerow(
                [kind, stamp_ns] + [repr(float(v)) for v in values] + [''] * (3 - len(values))
            )

    def _on_imu(self, msg, kind):
        try:
            y = decode(*imu_message_vectors(msg), self.mounting)
        except ImuFrameError:
            return
        stamp = stamp_to_ns(msg.header.stamp)
        if kind == 'imu':
            if self.t0 is None:
                self.t0 = stamp
            self._last_imu_stamp = max(self._last_imu_stamp, stamp)
        self._record(kind, stamp, *y)

    def _effective(self, stamp_ns):
        # stamp 0 = "at the next sample": take effect after the last sample seen
        return stamp_ns if stamp_ns else self._last_imu_stamp + 1

    def _on_command(self, msg):
        self._record('command', stamp_to_ns(msg.header.stamp), get_torque(msg, self.plane))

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

    # ---- driving and finishing -----------------------------------------------------------------
    def _drive(self):
        t0 = self.t0
        if self.scenario == 'step':
            if self.reference_pub.get_subscription_count() < 1:
                return
            msg = JointState()
            msg.header.stamp = ns_to_stamp(t0 + int(round(self.event_time * 1e9)))
            msg.name = ['balance']
            msg.position = [self.amplitude]
            msg.velocity = [0.0]
            self.reference_pub.publish(msg)
        else:
            if self.disturbance_pub.get_subscription_count() < 1:
                return
            width = self.get_parameter('impulse_width').value
            for start, torque in (
                (self.event_time, self.amplitude),
                (self.event_time + width, 0.0),
            ):
                msg = WrenchStamped()
                msg.header.stamp = ns_to_stamp(t0 + int(round(start * 1e9)))
                set_torque(msg, self.plane, torque)
                self.disturbance_pub.publish(msg)
        self._driven = True
        self.get_logger().info(f'scenario {self.scenario} scheduled at t0 + {self.event_time} s')

    def _poll(self):
        if self.t0 is None or self.finished.done():
            return
        if self.drive and not self._driven:
            self._drive()
        dt_ns = int(round(self.dt * 1e9))
        last_ns = (
            self.t0 + int(round(self.end_time * 1e9)) - dt_ns
        )  # stamp of the window's last sample
        end_ns = last_ns + dt_ns // 2
        if self._last_imu_stamp < last_ns - dt_ns // 2:
            return
        # wait briefly for the ideal stream and the last commands to catch up
        now = self.get_clock().now().nanoseconds
        self._end_seen_at = self._end_seen_at or now
        caught_up = all(
            max((r[0] for r in self.records[k][-5:]), default=last_ns) >= last_ns - dt_ns // 2
            for k in ('imu_ideal', 'command')
        )
        if not caught_up and now - self._end_seen_at < 5e8:
            return
        self.finish(end_ns)

    def finish(self, end_ns=None):
        """Compute, log, publish and write the measures of the recorded window."""
        recs = self.records
        if end_ns is not None:
            recs = {k: [r for r in v if r[0] <= end_ns] for k, v in self.records.items()}
        series = aligned_series(recs) if self.scenario != 'none' else None
        if self.scenario == 'none':
            result = {'scenario': 'none', 'samples': int(self.counts['imu'])}
        else:
            result = measures(
                series,
                self.scenario,
                self.event_time,
                self.amplitude,
                self.plant.torque_max,
                self.get_parameter('signal').value,
            )
        self.result = result
        text = json.dumps(
            {
                k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                for k, v in result.items()
            }
        )
        self.get_logger().info(f'measures: {text}')
        self.metrics_pub.publish(String(data=text))
        path = self.get_parameter('report_file').value
        if path:
            write_json_atomic(path, result)
        if self.bag is not None:  # the result next to the recording
            write_json_atomic(self.bag.path / 'metrics.json', result)
        if self._csv_fh is not None:
            self._csv_fh.flush()
        if not self.finished.done():
            self.finished.set_result(result)
        return result

    def destroy_node(self):
        if self.bag is not None:
            self.bag.close()
            self.bag = None
        if self._csv_fh is not None:
            self._csv_fh.close()
            self._csv_fh = None
        return super().destroy_node()


def main(args=None) -> int:
    """Run the ``metrics`` executable; return the exit code."""
    return run_nodes([MetricsNode], args=args, name='metrics')


if __name__ == '__main__':
    raise SystemExit(main())
