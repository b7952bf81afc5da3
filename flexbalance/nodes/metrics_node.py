"""
``metrics`` node: drives a step or impulse scenario (SPEC §3), records, computes SPEC §4 measures.

It records ``imu``, ``imu_ideal``, ``command``, ``reference``, ``disturbance`` and
``/diagnostics`` as received to an MCAP rosbag2 bag written by a child process (a killed node
still leaves a complete bag: :mod:`flexbalance.recording.bag_process`), or the first five to a
CSV file (:mod:`flexbalance.recording.csv_recorder`); optionally publishes the scenario itself
(reliable and transient-local, once the subscriber it is meant for is matched), and when the
window is complete publishes the measures as JSON on ``metrics`` and writes a JSON report
atomically.  A run that is no result is an error with its reason, the measures null.

The settings, the scenarios, the records and every decision (when to send, when the window is
complete, which error, the result) are :mod:`flexbalance.runtime.metrics`; this node
subscribes, publishes, logs and writes.  Topics and parameters: docs/NODES.md.
"""

from __future__ import annotations

import math
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from rclpy.node import Node
from rclpy.task import Future
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import String

from . import qos
from .controller_settings import load_plant
from .diagnostics import DiagnosticsPublisher, to_diagnostic
from .identify_scenario import identify_result
from .messages import CommandReader, ImuReader, scenario_message, UndecodableMessage
from .ros_params import dataclass_from_node, declare_dataclass, declare_mounting_parameters
from .ros_params import mounting_from_node
from .runner import destroyed_if_it_cannot_start, run_nodes
from .scenario_graph import ScenarioGraph
# the measures of a recorded run, plain functions: this module's API too
from ..analysis.recorded import aligned_series, evaluate, measures, read_csv  # noqa: F401
from ..files import write_json_atomic
from ..imu.frames import decode, ImuFrameError
from ..recording.bag import RUN_TOPICS
from ..recording.bag_process import BagWriterProcess, PIPE_PERIOD_S
from ..recording.csv_recorder import open_recorders
from ..runtime.log_limiter import LogLimiter
from ..runtime.metrics import MetricsRun, MetricsSettings, result_text
from ..runtime.status import ERROR
from ..topics import reference_values, stamp_ns, torque_about

FLUSH_PERIOD_S = 0.05  # recorders flushed (and the scenario's state looked at) this often
DIAGNOSTICS_PERIOD_S = 1.0
DIAGNOSTIC_NAME = 'flexbalance/metrics'  # the name of its DiagnosticStatus
PLANT_DIAGNOSTIC_NAME = 'flexbalance/plant'  # the plant's status: its command deadman


class MetricsNode(Node):
    """
    Scenario driver, recorder and measures.

    Keyword arguments go to :class:`rclpy.node.Node`.
    """

    bag, recorders = None, ()  # until made: a node that cannot start is destroyed half-built

    @destroyed_if_it_cannot_start
    def __init__(self, **kwargs):
        super().__init__('metrics', **kwargs)
        declare_dataclass(self, MetricsSettings)
        declare_mounting_parameters(self)
        self.settings = s = dataclass_from_node(self, MetricsSettings)
        self.plant, _ = load_plant(s.plant_config, self.get_parameter('plane').value)
        self.mounting, self.plane = mounting_from_node(self, self.plant.length, self.plant.gravity)
        self.warnings = LogLimiter()
        self.recorders = open_recorders(s.record_format, s.csv_file)
        self._use_sim_time = bool(self.get_parameter('use_sim_time').value)
        if s.record_format == 'mcap':
            self._open_bag(s.bag_path)
        self.result = None
        self.finished = Future()
        self.excitation_messages = 0  # on `excitation` (the identify scenario)

        self.reference_pub = self.create_publisher(JointState, 'reference', qos.SCENARIO)
        self.disturbance_pub = self.create_publisher(WrenchStamped, 'disturbance', qos.SCENARIO)
        self._event_pubs = {'reference': self.reference_pub, 'disturbance': self.disturbance_pub}
        self.metrics_pub = self.create_publisher(String, 'metrics', 10)
        # raw: the fields are read from the bytes, which go to the bag as received
        self._read_imu = ImuReader().sample
        self._read_command = CommandReader(self.plane).read
        self._imu_subs = [
            self.create_subscription(Imu, k, lambda data, k=k: self._on_imu(data, k), p, raw=True)
            for k, p in (('imu', qos.RECORD), ('imu_ideal', qos.IDEAL))
        ]
        self.imu_topic = self._imu_subs[0].topic_name
        self.run = MetricsRun(s, self.plant, time.monotonic(), self.imu_topic)
        # the run's records (the same objects): tests and tools read them here
        self.records, self.counts = self.run.records, self.run.counts
        self.undecodable = self.run.undecodable
        sub = self.create_subscription(WrenchStamped, 'command', self._on_command, qos.RECORD,
                                       raw=True)
        self.graph = ScenarioGraph(
            self, self.run, self._event_pubs.get(self.run.plan.topic), sub.topic_name,
            self.imu_topic,
        )
        self.imu_publisher_problem = self.graph.imu_publisher_problem  # tests ask it too
        self.create_subscription(JointState, 'reference', self._on_reference, qos.SCHEDULE)
        self.create_subscription(WrenchStamped, 'disturbance', self._on_disturbance, qos.SCHEDULE)
        if self.bag is not None:
            # the rare topics as received: rclpy's serializer pads a JointState's bytes
            for name, msg_type in (
                ('reference', JointState), ('disturbance', WrenchStamped),
                ('/diagnostics', DiagnosticArray),
            ):
                bag_it = lambda data, n=name: self._to_bag(n, data)  # noqa: E731
                self.create_subscription(msg_type, name, bag_it, qos.SCHEDULE, raw=True)
            self.create_subscription(
                WrenchStamped, 'excitation', self._on_excitation, qos.RECORD, raw=True
            )
            self.create_timer(PIPE_PERIOD_S, self.bag.flush_if_due)
        self.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics, 100)
        self.diag = DiagnosticsPublisher(self, self.warnings)
        self.create_timer(DIAGNOSTICS_PERIOD_S, self._publish_diagnostics)
        self.create_timer(FLUSH_PERIOD_S, self._poll)
        plan = self.run.plan
        self.get_logger().info(
            f'metrics: scenario {plan.name} '
            f'({"driving" if self.run.drive else "recording only"}), event at '
            f'{plan.event_time} s, window until {self.run.end_time} s'
        )

    # ---- recording -----------------------------------------------------------------------------
    def _open_bag(self, path):
        """Record every run topic to a crash-safe MCAP bag, written by a child process."""
        path = path or time.strftime('flexbalance_%Y_%m_%d-%H_%M_%S')
        self._bag_topics = {name: self.resolve_topic_name(name) for name in RUN_TOPICS}
        self.bag = BagWriterProcess(
            path, {self._bag_topics[n]: t for n, t in RUN_TOPICS.items()}, storage='mcap',
            offered_qos=lambda topic: qos.offered_qos_profiles(self, topic),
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
        self.run.record(kind, stamp_ns, values)
        for recorder in self.recorders:
            recorder.write(kind, stamp_ns, values)

    def _undecodable(self, kind, exc):
        self.run.reject(kind)
        line = self.warnings(f'{kind}: {exc}; not recorded')
        if line is not None:
            self.get_logger().warn(line)

    def _on_imu(self, data, kind):
        try:
            sec, nanosec, _, q, w, f, _, _ = self._read_imu(data)
        except UndecodableMessage as exc:
            self._undecodable(kind, exc)
            return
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
            self.run.imu_arrived(stamp, time.monotonic())
        self._record(kind, stamp, *y)

    def _on_command(self, data):
        try:
            sec, nanosec, _, torque = self._read_command(data)
        except UndecodableMessage as exc:
            self._undecodable('command', exc)
            return
        self._to_bag('command', data)
        self._record('command', sec * 1_000_000_000 + nanosec, torque)

    def _on_reference(self, msg):
        self._scheduled('reference', msg, *(reference_values(msg) or ()))

    def _on_disturbance(self, msg):
        self._scheduled('disturbance', msg, torque_about(msg, self.plane))

    def _scheduled(self, kind, msg, *values):
        if values and not self.run.refused(kind, values):  # out of bounds: counted, reported
            self._record(kind, self.run.effective(stamp_ns(msg.header.stamp)), *values)

    def _on_diagnostics(self, msg):
        for status in msg.status:
            if status.name == PLANT_DIAGNOSTIC_NAME:
                if self.run.plant_status({kv.key: kv.value for kv in status.values}):
                    self.get_logger().warn(
                        'the plant applied its command timeout action '
                        f'({self.run.plant_command_timeouts} so far)'
                    )

    def diagnostics(self):
        """Return the recorder's status (a DiagnosticStatus): messages, undecodable ones."""
        return to_diagnostic(self.run.status(), DIAGNOSTIC_NAME)

    def _publish_diagnostics(self):
        self.diag.publish(self.diagnostics())

    def _on_excitation(self, data):
        self._to_bag('excitation', data)
        self.excitation_messages += 1

    # ---- driving and finishing -----------------------------------------------------------------
    def _publish_event(self, topic, stamp_ns, value):
        self._event_pubs[topic].publish(scenario_message(topic, stamp_ns, value, self.plane))

    def _poll(self):
        for recorder in self.recorders:
            recorder.flush()
        if self.finished.done():
            return
        poll = self.run.poll(time.monotonic(), self.graph)
        for event in poll.events:
            self._publish_event(*event)
        for level, text in poll.notes:
            (self.get_logger().error if level == ERROR else self.get_logger().info)(text)
        if poll.finish is not None:
            self.finish(*poll.finish)

    def finish(self, end_ns=None, problems=()):
        """Compute, log, publish and write the report of the recorded window."""
        result = self.run.result(end_ns, problems, self.imu_publisher_problem)
        if self.run.plan.name == 'identify':  # can `flexbalance identify` take the bag?
            end = math.inf if end_ns is None else end_ns
            rows = self.run.window(end)['imu'] if self.run.t0 is not None else []
            problems = [*problems, *filter(None, [self.imu_publisher_problem()])]
            bag = None if self.bag is None else self.bag.path
            result.update(identify_result(rows, self.excitation_messages, bag, problems))
        self.result = result
        self._report(result)
        if not self.finished.done():
            self.finished.set_result(result)
        return result

    def _report(self, result):
        text = result_text(result)
        if result.get('status') == 'error':
            self.get_logger().error(f'no result: {result["reason"]}; report: {text}')
        else:
            self.get_logger().info(f'measures: {text}')
        self.metrics_pub.publish(String(data=text))
        if self.settings.report_file:
            write_json_atomic(self.settings.report_file, result)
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


def main(args=None) -> int:
    """Run the ``metrics`` executable; return the exit code."""
    return run_nodes([MetricsNode], args=args, name='metrics')


if __name__ == '__main__':
    raise SystemExit(main())
