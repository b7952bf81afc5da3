"""
``plant`` node: the simulated flexible pendulum with its IMU, as a robot would appear on ROS.

Per sample ``k`` (the offline simulator's order, :mod:`flexbalance.simulation.simulator`)::

    y_ideal[k], y[k] = IMU(x[k], d[k])            published on `imu` (and `imu_ideal`)
    u[k]             = command answering sample k  (the latest, for at most command_timeout)
    x[k+1]           = plant(x[k], u[k], d[k])

Real-time mode: sample ``k`` is taken at ``t_0 + k·T_s`` (steady clock) and stamped with that
instant on the ROS clock, as an IMU stamps with its own sample clock; a steady-clock timer
publishes every sample that is due.
Lockstep mode: sample ``k+1`` is computed only when the command stamped with sample ``k``'s
stamp arrived; stamps are simulated time ``k·T_s`` (also on ``/clock``).  Fault injection
(``faults.*``, :class:`~flexbalance.simulation.fault_injection.FaultModel`) runs the faults of
the offline :func:`~flexbalance.simulation.fault_runs.simulate_with_faults`.  The actuator's
deadman (:class:`~flexbalance.safety.checks.CommandDeadman`) applies a command for at most
``command_timeout``, and not at all while more than ``max_command_publishers`` publish on
``command``; bytes on ``command`` that are no WrenchStamped are counted and ignored.

The loop, its bookkeeping and its status are :mod:`flexbalance.runtime.plant_loop`; this node
publishes and subscribes.  Topics, parameters, modes: docs/NODES.md.
"""

from __future__ import annotations

import math

from geometry_msgs.msg import WrenchStamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos_overriding_options import QoSOverridingOptions
from rclpy.task import Future
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import Imu

from . import qos
from .diagnostics import (
    DiagnosticsPublisher,
    to_diagnostic,
)
from .messages import CommandReader, ImuWriter, ns_to_stamp, UndecodableMessage
from .plant_parameters import declare_node_parameters, fault_config_from_node
from .ros_params import (
    dataclass_from_node,
    declare_mounting_parameters,
    declare_plant_parameters,
    mounting_from_node,
    plant_parameters_from_node,
)
from .runner import destroyed_if_it_cannot_start, run_nodes
from .source_take import TrustedInput
from ..files import write_json_atomic
from ..model.plant import FlexiblePendulum
from ..runtime.log_limiter import LogLimiter
from ..runtime.plant_loop import (
    actuator_status,
    LoopMonitor,
    PlantLoop,
    PlantNodeSettings,
    Recorder,
)
from ..safety.checks import CommandDeadman
from ..safety.inputs import check_disturbance
from ..simulation.fault_injection import FaultModel
from ..topics import Schedule, stamp_ns, torque_about

DIAGNOSTIC_NAME = 'flexbalance/plant'  # the name of its DiagnosticStatus

__all__ = ['main', 'PlantNode', 'Recorder']


class PlantNode(Node):
    """
    Simulated flexible pendulum publishing ``sensor_msgs/Imu``.

    Keyword arguments go to :class:`rclpy.node.Node` (``context``, ``parameter_overrides``,
    ``cli_args``...).
    """

    finished = None  # until made: a node that cannot start is destroyed half-built

    @destroyed_if_it_cannot_start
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
        self.fault_config = fault_config_from_node(self)
        fault_seed, active = self.get_parameter('faults.seed').value, self.fault_config.active
        self.faults = FaultModel(self.fault_config, self.dt, seed=fault_seed) if active else None
        self.plant = FlexiblePendulum(self.params, seed=s.seed)
        self.plant.reset(tilt=s.initial_tilt)
        self.disturbance = Schedule(0.0)
        self.deadman = CommandDeadman(s.command_timeout, s.command_timeout_action)
        self.monitor = LoopMonitor(self.dt_ns)
        self.stats = self.monitor.counts
        self.loop = PlantLoop(
            self.plant, self.deadman, self.monitor, self, lockstep=s.lockstep,
            wait_for_controller=s.wait_for_controller, max_samples=s.max_samples,
            faults=self.faults,
        )
        self.warnings = LogLimiter()
        self.finished = Future()  # done when max_samples were run
        # called (topic, stamp, bytes, (φ_m, φ̇_m, a_m)) with every message on imu and imu_ideal:
        # a node of the same process takes the samples without DDS (take_samples_from)
        self.sample_listeners = []
        self._last_msg = None  # the last IMU message published, serialised (lockstep resend)
        self._diag_counts = dict(self.stats)
        self._create_interfaces()
        self.get_logger().info(
            f'plant: {"lockstep" if self.lockstep else "real-time"} at {1 / self.dt:.0f} Hz, '
            f'plane {self.plane}, IMU axis {self.mounting.axis} sign {self.mounting.sign:+d}, '
            f'{"ideal" if self.params.imu.ideal else "noisy"} IMU'
            + (', waiting for a controller' if self.loop.wait_for_controller else '')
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
        self.diag = DiagnosticsPublisher(self, self.warnings)
        self._read_command = CommandReader(self.plane).read  # raw: no message object per sample
        # each command's writer checked before it is decoded (source_take)
        self.commands = TrustedInput(
            self, WrenchStamped, 'command', qos.TRUSTED_COMMANDS, self._on_command,
            s.command_source_timeout, s.command_source, self._warn, self._publish_diagnostics,
            counts=self.stats, dropped_key='foreign_commands',
            fallback=(
                s.max_command_publishers, f'commands ignored, {s.command_timeout_action} torque',
                'commands applied from the next one', self._publishers_conflict,
            ),
        )
        self.command_sub, self.trust = self.commands.subscription, self.commands.trust
        self.create_subscription(WrenchStamped, 'disturbance', self._on_disturbance, qos.SCHEDULE)
        self.steady = Clock(clock_type=ClockType.STEADY_TIME)
        if self.lockstep:
            period, callback = min(0.01, s.lockstep_resend_timeout), self._lockstep_watchdog
        else:
            period, callback = self.dt, self.loop.tick
        self._timer = self.create_timer(period, callback, clock=self.steady)
        self.create_timer(s.diagnostics_period, self._publish_diagnostics, clock=self.steady)

    @property
    def applied_torque(self) -> float:
        """Return the torque applied over the current sample, N·m."""
        return self.deadman.applied_torque

    # ---- the loop's outputs (PlantLoop calls these) ----------------------------------------
    def disturbance_at(self, stamp_ns):
        return self.disturbance.at(stamp_ns)

    def peers_ready(self):
        return (
            self.imu_pub.get_subscription_count() > 0
            and self.command_sub.get_publisher_count() > 0
        )

    def ros_now_ns(self):
        return self.get_clock().now().nanoseconds

    def publish_clock(self, stamp_ns):
        self.clock_pub.publish(ClockMsg(clock=ns_to_stamp(stamp_ns)))

    def publish_imu(self, stamp_ns, y):
        self._last_msg = self._imu_out.publish(stamp_ns, y)
        for listener in self.sample_listeners:
            listener('imu', stamp_ns, self._last_msg, self._imu_out.values)

    def publish_ideal(self, stamp_ns, y):
        if self._ideal_out is not None:  # every sample: the measures need them all
            data = self._ideal_out.publish(stamp_ns, y)
            for listener in self.sample_listeners:
                listener('imu_ideal', stamp_ns, data, self._ideal_out.values)

    def command_timed_out(self, now_ns):
        action = 'zero torque' if self.deadman.action == 'zero' else 'the last command'
        self._warn(
            f'command timeout: no command for {self.deadman.age(now_ns):.3f} s; '
            f'applying {action}'
        )
        self._publish_diagnostics()

    def loop_finished(self):
        self._timer.cancel()
        self.write_stats()
        self.finished.set_result(self.stats_summary())

    def _lockstep_watchdog(self):
        timeout_ns = int(self.settings.lockstep_resend_timeout * 1e9)
        if self.loop.resend_due(timeout_ns):
            self.imu_pub.publish(self._last_msg)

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
        self.loop.on_command(sec * 1_000_000_000 + nanosec, u)

    def _on_disturbance(self, msg):
        why = check_disturbance(d := torque_about(msg, self.plane), self.params.torque_max)
        if why is None and not self.disturbance.add(stamp_ns(msg.header.stamp), d):
            why = 'disturbance: the schedule is full; the latest-stamped change dropped'
        if why is not None:
            self.stats['rejected_disturbances'] += 1
            self._warn(why)

    # ---- actuator safety: second command publisher, diagnostics ------------------------------
    def _warn(self, text):
        line = self.warnings(text)
        if line is not None:
            self.get_logger().warn(line)

    def _publishers_conflict(self, why):
        """Apply the timeout action while several commanders publish (the fallback check)."""
        self.deadman.set_conflict(why)
        if why:
            self.stats['command_publisher_conflicts'] += 1
            self._publish_diagnostics()

    def diagnostics(self):
        """Return the actuator's status (a DiagnosticStatus): deadman, commands since the last."""
        intruders = self.trust.recent_foreign(self.commands.other_writers) if self.trust else ()
        status = actuator_status(
            self.deadman, self.stats, self._diag_counts, self.loop.now_ns(),
            self.command_sub.get_publisher_count(), intruders,
        )
        if self.trust is not None:
            status.values['command_source'] = self.trust.trusted_text()
        self._diag_counts = dict(self.stats)
        return to_diagnostic(status, DIAGNOSTIC_NAME, 'flexbalance_plant')

    def _publish_diagnostics(self):
        self.diag.publish(self.diagnostics())

    # ---- statistics -------------------------------------------------------------------------
    def stats_summary(self) -> dict:
        """Return the loop statistics (:meth:`.LoopMonitor.summary`, deadman, mode, last angle)."""
        out = self.monitor.summary()
        out['command_timeouts'] = self.deadman.timeouts
        out['lockstep'] = self.lockstep
        y_ideal = self.loop.y_ideal
        out['final_phi_deg'] = math.degrees(float(y_ideal[0])) if y_ideal is not None else 0.0
        return out

    def write_stats(self):
        path = self.settings.stats_file
        if path:
            write_json_atomic(path, self.stats_summary())

    def destroy_node(self):
        if getattr(self, 'commands', None) is not None:
            self.commands.destroy()
        if self.finished is not None and not self.finished.done():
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
