"""
``plant`` node: the simulated flexible pendulum with its IMU, as a robot would appear on ROS.

Per sample ``k`` (the offline simulator's order, :mod:`flexbalance.simulation.simulator`)::

    y_ideal[k], y[k] = IMU(x[k], d[k])            published on `imu` (and `imu_ideal`)
    u[k]             = command answering sample k  (the latest, for at most command_timeout)
    x[k+1]           = plant(x[k], u[k], d[k])

Real-time mode: sample ``k`` is taken at ``t_0 + k·T_s`` (steady clock) and stamped with that
instant on the ROS clock, as an IMU stamps with its own sample clock; a steady-clock timer
publishes every sample that is due (the newest :data:`MAX_CATCH_UP` of them on ``imu``).
Lockstep mode: sample ``k+1`` is computed only when the command stamped with sample ``k``'s
stamp arrived; stamps are simulated time ``k·T_s`` (also on ``/clock``).  Fault injection
(``faults.*``, :class:`~flexbalance.simulation.fault_injection.FaultModel`) runs the faults of
the offline :func:`~flexbalance.simulation.faults.simulate_with_faults`.  The actuator's
deadman (:class:`~flexbalance.safety_checks.CommandDeadman`) applies a command for at most
``command_timeout``, and not at all while more than ``max_command_publishers`` publish on
``command``; bytes on ``command`` that are no WrenchStamped are counted and ignored.

The loop, its bookkeeping and its status are :mod:`flexbalance.runtime.plant_loop`; this node
publishes and subscribes.  Topics, parameters, modes: docs/NODES.md.
"""

from __future__ import annotations

import math
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import WrenchStamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos_overriding_options import QoSOverridingOptions
from rclpy.task import Future
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import Imu

from . import qos
from .messages import CommandReader, ImuWriter, UndecodableMessage
from .plant_parameters import declare_node_parameters, fault_config_from_node
from .ros_params import (
    dataclass_from_node,
    declare_mounting_parameters,
    declare_plant_parameters,
    get_torque,
    mounting_from_node,
    ns_to_stamp,
    plant_parameters_from_node,
    Schedule,
    stamp_to_ns,
)
from .runner import run_nodes
from ..model.plant import FlexiblePendulum
from ..report.files import write_json_atomic
from ..runtime.log_limiter import LogLimiter
from ..runtime.plant_loop import (
    actuator_status,
    LoopMonitor,
    PlantLoop,
    PlantNodeSettings,
    Recorder,
)
from ..runtime.status import publisher_conflict
from ..safety_checks import CommandDeadman
from ..simulation.fault_injection import FaultModel

# Real time: of the samples due at one wake-up, only the newest MAX_CATCH_UP go out on `imu`;
# the older ones are counted as skipped (imu_ideal, reliable, carries every sample for the
# measures).  Back-to-back bursts of 3 or more messages lose a large share at a best-effort
# subscriber in another process (docs/BENCHMARKS.md), and stale samples are no use to a
# controller anyway.
MAX_CATCH_UP = 2
DIAGNOSTIC_NAME = 'flexbalance/plant'  # the name of its DiagnosticStatus
PUBLISHER_CHECK_PERIOD_S = 0.2

__all__ = ['main', 'PlantNode', 'Recorder']


class PlantNode(Node):
    """
    Simulated flexible pendulum publishing ``sensor_msgs/Imu``.

    Keyword arguments go to :class:`rclpy.node.Node` (``context``, ``parameter_overrides``,
    ``cli_args``...).
    """

    def __init__(self, **kwargs):
        super().__init__('plant', **kwargs)
        declare_plant_parameters(self)
        declare_mounting_parameters(self)
        declare_node_parameters(self)
        self.settings = s = dataclass_from_node(self, PlantNodeSettings)
        self.params = plant_parameters_from_node(self)
        self.mounting, self.plane = mounting_from_node(
            self, self.params.length, self.params.gravity
        )
        self.dt = self.params.sample_period
        self.dt_ns = int(round(self.dt * 1e9))
        self.lockstep = s.lockstep
        self.wait_for_controller = self.lockstep or s.wait_for_controller
        self.max_samples = s.max_samples
        self.fault_config = fault_config_from_node(self)
        self.faults = (
            FaultModel(self.fault_config, self.dt, seed=self.get_parameter('faults.seed').value)
            if self.fault_config.active
            else None
        )
        self.plant = FlexiblePendulum(self.params, seed=s.seed)
        self.plant.reset(tilt=s.initial_tilt)
        self.disturbance = Schedule(0.0)
        self.deadman = CommandDeadman(s.command_timeout, s.command_timeout_action)
        self.monitor = LoopMonitor(self.dt_ns)
        self.stats = self.monitor.counts
        self.loop = PlantLoop(self.plant, self.deadman, self.monitor, self.faults)
        self.warnings = LogLimiter()
        self.finished = Future()  # done when max_samples were run
        self.hold_at = None  # in-process tests: do not publish sample `hold_at` yet
        # called (topic, stamp ns, serialised message, (φ_m, φ̇_m, a_m)) with every message sent
        # on imu and imu_ideal: a node of the same process takes the samples without DDS
        # (MetricsNode.take_samples_from)
        self.sample_listeners = []
        self._start_ns = self._stamp0_ns = None  # real time: steady / ROS time of sample 0
        self._last_msg = None  # the last IMU message published, serialised (lockstep resend)
        self._last_progress = time.monotonic()
        self._diag_counts = dict(self.stats)
        self._create_interfaces()
        self.get_logger().info(
            f'plant: {"lockstep" if self.lockstep else "real-time"} at {1 / self.dt:.0f} Hz, '
            f'plane {self.plane}, IMU axis {self.mounting.axis} sign {self.mounting.sign:+d}, '
            f'{"ideal" if self.params.imu.ideal else "noisy"} IMU'
            + (', waiting for a controller' if self.wait_for_controller else '')
        )

    def _create_interfaces(self):
        s = self.settings
        noise = self.params.imu.noise_variance if not self.params.imu.ideal else (0.0,) * 3
        # reliable (REP 2003: reliable and best-effort readers can connect); a user may trade
        # that for a cheaper publish: qos_overrides./imu.publisher.reliability: best_effort
        overridable = QoSOverridingOptions.with_default_policies()
        self.imu_pub = self.create_publisher(
            Imu, 'imu', qos.RELIABLE, qos_overriding_options=overridable
        )
        self._imu_out = ImuWriter(self.imu_pub, s.frame_id, self.mounting, noise)
        self._ideal_out = None
        if s.publish_ideal:
            self.ideal_pub = self.create_publisher(Imu, 'imu_ideal', qos.BUFFERED)
            self._ideal_out = ImuWriter(self.ideal_pub, s.frame_id, self.mounting, (0.0,) * 3)
        self.clock_pub = (
            self.create_publisher(ClockMsg, '/clock', qos.RELIABLE) if self.lockstep else None
        )
        self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self._read_command = CommandReader(self.plane).read  # raw: no message object per sample
        self.command_sub = self.create_subscription(
            WrenchStamped, 'command', self._on_command, qos.BUFFERED, raw=True
        )
        self.create_subscription(WrenchStamped, 'disturbance', self._on_disturbance, qos.SCHEDULE)
        self.steady = Clock(clock_type=ClockType.STEADY_TIME)
        if self.lockstep:
            period, callback = min(0.01, s.lockstep_resend_timeout), self._lockstep_watchdog
        else:
            period, callback = self.dt, self._tick
        self._timer = self.create_timer(period, callback, clock=self.steady)
        self.create_timer(s.diagnostics_period, self._publish_diagnostics, clock=self.steady)
        if s.max_command_publishers:
            self.create_timer(
                PUBLISHER_CHECK_PERIOD_S, self._check_command_publishers, clock=self.steady
            )

    @property
    def k(self) -> int:
        """Return the index of the last sample measured (−1 before the first)."""
        return self.loop.k

    @property
    def recorder(self):
        """Return the in-memory record of the run (in-process tests), or None."""
        return self.loop.recorder

    @recorder.setter
    def recorder(self, recorder):
        self.loop.recorder = recorder

    @property
    def stamp_ns(self):
        """Return the stamp of the last sample published on ``imu``."""
        return self.monitor.stamp_ns

    @property
    def applied_torque(self) -> float:
        """Return the torque applied over the current sample, N·m."""
        return self.deadman.applied_torque

    @property
    def answered(self) -> bool:
        """Whether the command answering the last published sample has come back."""
        return self.monitor.answered

    # ---- publishing -------------------------------------------------------------------------
    def _publish_sample(self, stamp_ns, publish=True):
        """
        Measure sample k = self.k + 1 at ``stamp_ns`` and publish what goes out now.

        (:meth:`~flexbalance.runtime.plant_loop.PlantLoop.measure`: with faults, what the fault
        model lets out; with ``publish`` false, nothing on ``imu`` — ``imu_ideal`` still carries
        the sample.)  Returns whether an ``imu`` message was published.
        """
        due = self.loop.measure(stamp_ns, float(self.disturbance.at(stamp_ns)), publish)
        if self.clock_pub is not None:
            self.clock_pub.publish(ClockMsg(clock=ns_to_stamp(stamp_ns)))
        k = self.loop.k
        for j, (out_ns, y_out) in due:
            now = time.monotonic_ns()
            delay = None if self._start_ns is None else now - self._start_ns - k * self.dt_ns
            self.monitor.sent(out_ns, now, j, delay)
            self._last_msg = self._imu_out.publish(out_ns, y_out)
            for listener in self.sample_listeners:
                listener('imu', out_ns, self._last_msg, self._imu_out.values)
        if self._ideal_out is not None:  # every sample: the measures need them all
            data = self._ideal_out.publish(stamp_ns, self.loop.y_ideal)
            for listener in self.sample_listeners:
                listener('imu_ideal', stamp_ns, data, self._ideal_out.values)
        return bool(due)

    def _advance(self, now_ns):
        """Apply the deadman's torque at ``now_ns`` over the current sample (k → k+1)."""
        if self.loop.advance(now_ns):
            action = 'zero torque' if self.deadman.action == 'zero' else 'the last command'
            self._warn(
                f'command timeout: no command for {self.deadman.age(now_ns):.3f} s; '
                f'applying {action}'
            )
            self._publish_diagnostics()

    def _deadman_now(self):
        # the actuator's clock at the current sample: its simulated time in lockstep, its
        # instant t_0 + k·T_s on the steady clock in real time (a late tick's catch-up judges
        # each sample by its own instant)
        if self.lockstep:
            return self.k * self.dt_ns
        if self._start_ns is None:
            return time.monotonic_ns()
        return self._start_ns + self.k * self.dt_ns

    def _done(self):
        if self.max_samples and self.k + 1 >= self.max_samples:
            if not self.finished.done():
                self._timer.cancel()
                self.write_stats()
                self.finished.set_result(self.stats_summary())
            return True
        return False

    # ---- real-time mode ---------------------------------------------------------------------
    def _tick(self):
        now = time.monotonic_ns()
        if self.k < 0:
            if self._done() or (self.wait_for_controller and not self._peers_ready()):
                return
            self._start_ns, self._stamp0_ns = now, self.get_clock().now().nanoseconds
            self._publish_sample(self._stamp0_ns)
            return
        # the sample due now, from the steady clock (half a period of timer jitter tolerated)
        due = (now - self._start_ns + self.dt_ns // 2) // self.dt_ns
        while self.k < due and not self._done():
            self.monitor.tick_missed()
            self._advance(self._deadman_now())
            k = self.k + 1
            self._publish_sample(self._stamp0_ns + k * self.dt_ns, due - k < MAX_CATCH_UP)

    # ---- lockstep mode ----------------------------------------------------------------------
    def _peers_ready(self):
        return (
            self.imu_pub.get_subscription_count() > 0
            and self.command_sub.get_publisher_count() > 0
        )

    def _lockstep_watchdog(self):
        if self.finished.done():
            return
        if self.k < 0:
            if self._peers_ready() and self.hold_at != 0:
                self._lockstep_next()
            return
        timeout = self.settings.lockstep_resend_timeout
        if not self.answered and time.monotonic() - self._last_progress > timeout:
            # the sample or its answer was lost (e.g. before discovery completed): send again
            self.stats['resends'] += 1
            self._last_progress = time.monotonic()
            self.imu_pub.publish(self._last_msg)

    def release(self):
        """In-process tests: continue a lockstep run held at ``hold_at``."""
        if self.k >= 0 and self.answered and not self.finished.done():
            self._lockstep_next()

    def _lockstep_next(self):
        while True:
            if self._done():
                return
            if self.hold_at is not None and self.k + 1 >= self.hold_at:
                return
            self._last_progress = time.monotonic()
            if self._publish_sample((self.k + 1) * self.dt_ns):
                return
            # nothing due (dropped or still delayed): the plant goes on with the latest command
            self._advance(self._deadman_now())

    # ---- subscriptions ----------------------------------------------------------------------
    def _on_command(self, data):
        try:
            sec, nanosec, _, u = self._read_command(data)
        except UndecodableMessage as exc:
            self.stats['rejected_undecodable'] += 1
            self._warn(f'command: {exc}; ignored')
            return
        if not math.isfinite(u):
            self.stats['rejected_commands'] += 1
            return
        stamp = sec * 1_000_000_000 + nanosec
        if self.lockstep:
            if self.monitor.lockstep_answer(stamp, time.monotonic_ns(), self.k >= 0):
                now = self._deadman_now()
                self._receive(u, now)
                self._advance(now)
                self._lockstep_next()
            return
        now = time.monotonic_ns()
        self.monitor.realtime_answer(stamp, now)
        self._receive(u, now)

    def _receive(self, u, now_ns):
        if not self.deadman.receive(u, now_ns):
            self.stats['ignored_commands'] += 1

    def _on_disturbance(self, msg):
        d = get_torque(msg, self.plane)
        if not math.isfinite(d):
            self._warn('disturbance: ignoring a non-finite torque')
            return
        self.disturbance.add(stamp_to_ns(msg.header.stamp), d)

    # ---- actuator safety: second command publisher, diagnostics ------------------------------
    def _warn(self, text):
        line = self.warnings(text)
        if line is not None:
            self.get_logger().warn(line)

    def _check_command_publishers(self):
        """Apply the timeout action while more than ``max_command_publishers`` publish."""
        limit = self.settings.max_command_publishers
        count = self.command_sub.get_publisher_count()
        topic = self.command_sub.topic_name
        if count > limit and not self.deadman.conflict:
            names = [
                f'{i.node_namespace.rstrip("/")}/{i.node_name}'
                for i in self.get_publishers_info_by_topic(topic)
            ]
            self.deadman.set_conflict(
                publisher_conflict(
                    topic, count, names, limit, f'commands ignored, {self.deadman.action} torque'
                )
            )
            self.stats['command_publisher_conflicts'] += 1
            self.get_logger().error(self.deadman.conflict)
            self._publish_diagnostics()
        elif count <= limit and self.deadman.conflict:
            self.deadman.set_conflict('')
            self.get_logger().warn(
                f'{count} publisher(s) on {topic} again: commands applied from the next one'
            )

    def diagnostics(self) -> DiagnosticStatus:
        """Return the actuator's status: deadman, command counts since the last call."""
        status = actuator_status(
            self.deadman, self.stats, self._diag_counts, self._deadman_now(),
            self.command_sub.get_publisher_count(),
        )
        self._diag_counts = dict(self.stats)
        out = DiagnosticStatus(
            name=DIAGNOSTIC_NAME, hardware_id='flexbalance_plant', level=bytes([status.level]),
            message=status.message,
        )
        out.values = [KeyValue(key=k, value=v) for k, v in status.values.items()]
        return out

    def _publish_diagnostics(self):
        for line in self.warnings.flush():
            self.get_logger().warn(line)
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status = [self.diagnostics()]
        self.diag_pub.publish(arr)

    # ---- statistics -------------------------------------------------------------------------
    def stats_summary(self) -> dict:
        """Return the loop statistics (:meth:`.LoopMonitor.summary`, deadman, mode, last angle)."""
        out = self.monitor.summary()
        out['command_timeouts'] = self.deadman.timeouts
        out['lockstep'] = self.lockstep
        out['final_phi_deg'] = math.degrees(float(self.loop.y_ideal[0])) if self.k >= 0 else 0.0
        return out

    def write_stats(self):
        path = self.settings.stats_file
        if path:
            write_json_atomic(path, self.stats_summary())

    def destroy_node(self):
        if not self.finished.done():
            try:
                try:
                    self.write_stats()
                except KeyboardInterrupt:  # a stop signal while stopping: write them anyway
                    self.write_stats()
            except Exception as exc:  # a failed statistics file must not hide the shutdown
                self.get_logger().error(f'stats_file: {exc}')
        return super().destroy_node()


def main(args=None) -> int:
    """Run the ``plant`` executable; return the exit code."""
    return run_nodes([PlantNode], args=args, name='plant')


if __name__ == '__main__':
    raise SystemExit(main())
