"""
``controller`` node: runs one balance scheme of :mod:`flexbalance.schemes` on IMU messages.

Per valid IMU sample (stamp ``t``)::

    (φ_m, φ̇_m, a_m) = ImuDecoder.decode(fields)    (REP 145 fields, NED, mounting)
                      φ_m from the tilt estimator when the message has no orientation
    r               = reference in force at t          (sensor_msgs/JointState, scheduled by stamp)
    u               = scheme.step((φ_m, φ̇_m, a_m), r)
    publish WrenchStamped(stamp = t, torque about the plane's axis = u) on `command`

The policy — checks, supervision, the safe state (IMU timeout, several IMU publishers), the swap at
the loop boundary, the status — is :class:`~flexbalance.runtime.controller.ControllerRuntime`; this
node reads the raw IMU bytes (:class:`~.messages.ImuReader`; bytes that are no Imu are rejected and
counted), calls it and publishes patched command bytes (:class:`~.messages.SerializedCommand`).
Parameter changes (``ros2 param set /controller scheme kalman_lqr``, gains ``<scheme>.<field>``)
are validated — the candidate designed — in the set-parameters callback and swapped in at the next
sample. docs/NODES.md, docs/RELIABILITY.md.
"""

from __future__ import annotations

import dataclasses
from time import perf_counter_ns, time_ns

from builtin_interfaces.msg import Time
from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.task import Future
from sensor_msgs.msg import Imu, JointState

from . import qos
from .controller_settings import (
    ControllerSettings,
    declare_controller_parameters,
    safety_config_from_node,
    SchemeBuilder,
    USE_SIM_TIME_FIXED,
)
from .diagnostics import DiagnosticsPublisher, to_diagnostic
from .excitation_output import ExcitationOutput
from .imu_input import imu_input_from_node
from .messages import ImuReader, SerializedCommand
from .rclpy_compat import NamedReasons, parameter_overrides
from .ros_params import mounting_from_node
from .runner import destroyed_if_it_cannot_start, run_nodes
from .source_take import TrustedInput
from ..imu.decoder import ImuDecoder
from ..model.parameters import ParameterError, PlantParameters
from ..runtime.controller import ControllerRuntime, COST_KEYS
from ..runtime.log_limiter import LogLimiter
from ..safety.checks import SafetyError
from ..safety.supervisor import SafeController
from ..schemes.base import SchemeParameterError
from ..topics import PLANE_TORQUE_AXIS, Schedule, stamp_ns
from ..units import writable_names

DIAGNOSTIC_NAME = 'flexbalance/controller'  # the name of its DiagnosticStatus
# the writable settings besides the scheme (swapped by SchemeBuilder): copied into the runtime
RUNTIME_SETTINGS = tuple(n for n in writable_names(ControllerSettings) if n != 'scheme')

__all__ = ['COST_KEYS', 'ControllerNode', 'DIAGNOSTIC_NAME', 'main']


class ControllerNode(NamedReasons, Node):
    """
    Balance controller: IMU in, torque command out.

    Parameters
    ----------
    plant : PlantParameters, optional
        Design plant given directly (in-process use); by default it is read from
        ``plant_config``.
    **kwargs
        Go to :class:`rclpy.node.Node` (``context``, ``parameter_overrides``...).

    """

    @destroyed_if_it_cannot_start
    def __init__(self, plant: PlantParameters | None = None, **kwargs):
        super().__init__('controller', **kwargs)
        self.settings, self.plant, plant_source = declare_controller_parameters(self, plant)
        s = self.settings
        self.mounting, self.plane = mounting_from_node(
            self, self.get_parameter('imu.length').value, self.get_parameter('gravity').value
        )
        # every scheme (and the fallback) is designed at the IMU's sample_rate
        self.imu_input = imu_input_from_node(self, self.plant, self.mounting)
        self.plant = self.imu_input.plant
        self.schemes = SchemeBuilder(self, self.plant, s.fallback_scheme, s.fallback_preset)
        try:
            scheme = self.schemes.build(s.scheme, {})
            safety = safety_config_from_node(self)
            # the fallback built now, not at the first fault; every launch-time gain checked
            self.schemes.check_at_start(parameter_overrides(self))
        except (SchemeParameterError, SafetyError, ValueError) as exc:
            raise SchemeParameterError(f'controller: cannot start: {exc}') from None
        self.bounds = safety.bounds
        self.warnings = LogLimiter()
        self.safe = SafeController(
            scheme, self.schemes.fallback, self.plant.torque_max, self.plant.sample_period,
            safety, log=self._warn,
            tilt=self.imu_input.make_tilt() if self.imu_input.make_tilt else None,
        )
        self.runtime = ControllerRuntime(
            self.safe,
            ImuDecoder(self.mounting, self.imu_input.decoder, self.bounds.quaternion_tolerance),
            Schedule((0.0, 0.0)),
            s.imu_frame_id,
            s.timeout,
            s.timeout_action,
            log=self._warn,
            info=self.get_logger().info,
        )
        self.counts = self.runtime.counts  # one dict: safety-layer and node counters
        self._candidate = None  # built and validated in the parameter callback
        self._sim_time = bool(self.get_parameter('use_sim_time').value)  # fixed at start
        self._clock = self.get_clock()
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)  # the timers: whatever /clock does
        self.finished = Future()  # never completes: the node runs until shut down
        self._create_interfaces()
        self.get_logger().info(
            f'controller: scheme {s.scheme}, plane {self.plane} (IMU axis '
            f'{self.mounting.axis}, sign {self.mounting.sign:+d}), plant from {plant_source}'
        )

    def _create_interfaces(self):
        """Create the publishers, subscriptions, timers and parameter callbacks."""
        self._axis = PLANE_TORQUE_AXIS[self.plane]
        try:  # the command kept serialised: per sample 16 bytes patched (SerializedCommand)
            self._encode = SerializedCommand(self.settings.frame_id, self.plane).encode
        except ValueError as exc:
            self.get_logger().warn(f'{exc}; publishing message objects')
            self._encode = self._command_message
        self.command_pub = self.create_publisher(WrenchStamped, 'command', qos.RELIABLE)
        self.diag = DiagnosticsPublisher(self, self.warnings)
        # identification experiment (docs/IDENTIFY.md): off unless excitation.enabled
        self.excitation = ExcitationOutput(self, self.plant, self._encode, qos.RELIABLE)
        # raw: the fields are read from the bytes (ImuReader), no message object per sample
        self._read_imu = ImuReader().sample
        self._create_imu_input()
        self.create_subscription(JointState, 'reference', self._on_reference, qos.SCHEDULE)
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._parameters_set)
        steady, period = self._steady, self.settings.diagnostics_period
        self._watchdog = self.create_timer(
            min(0.01, self.settings.timeout / 4), self._check_timeout, clock=steady
        )
        self.create_timer(period, self._publish_diagnostics, clock=steady)

    def _create_imu_input(self):
        """Subscribe to the IMU: each sample's writer checked before decoding (source_take)."""
        s = self.settings
        self.trusted_imu = TrustedInput(
            self, Imu, 'imu', qos.TRUSTED_SENSOR, self._on_imu, s.imu_source_timeout,
            s.imu_source, self._warn, self._publish_diagnostics,
            on_switch=self.runtime.source_switched, counts=self.counts,
            fallback=(
                s.max_imu_publishers, 'IMU ignored, safe state',
                'resuming (scheme reset from the next sample)', self._publishers_conflict,
            ),
        )
        self.imu_sub = self.trusted_imu.subscription
        self.runtime.source = self.trusted_imu.trust
        self.runtime.other_writers = self.trusted_imu.other_writers

    @property
    def scheme(self):
        """Return the scheme running now (the fallback after a scheme fault)."""
        return self.safe.scheme

    # ---- parameters --------------------------------------------------------------------------
    def _validate_parameters(self, params):
        """Validate a set-parameters request; build (design) the candidate scheme. No swap here."""
        proposed = {p.name: p.value for p in params}
        try:
            if proposed.get('use_sim_time', self._sim_time) != self._sim_time:
                raise ParameterError(USE_SIM_TIME_FIXED)
            changed = {k: v for k, v in proposed.items() if k in RUNTIME_SETTINGS}
            dataclasses.replace(self.settings, **changed)  # its checks name the parameter
            candidate = self.schemes.candidate(
                proposed, self.get_parameter('scheme').value, self.safe.fallback_active
            )
        except (SchemeParameterError, ParameterError, ValueError) as exc:
            self.get_logger().warn(f'rejected parameter change: {exc}')
            return SetParametersResult(successful=False, reason=str(exc))
        if candidate is not None:
            self.safe.prepare(candidate)  # its state bound, here rather than in the sample loop
        with self.runtime.lock:
            self._candidate = candidate
        return SetParametersResult(successful=True)

    def _parameters_set(self, params):
        with self.runtime.lock:
            if self._candidate is not None:  # swapped in at the next IMU sample
                self.runtime.pending, self._candidate = self._candidate, None
        changed = {p.name: p.value for p in params if p.name in RUNTIME_SETTINGS}
        if changed:
            self.settings = dataclasses.replace(self.settings, **changed)
            self.runtime.timeout = self.settings.timeout
            self.runtime.timeout_action = self.settings.timeout_action

    # ---- the loop (hot path) -------------------------------------------------------------------
    def _on_imu(self, data):
        """Answer one IMU sample, ``data`` the serialised ``sensor_msgs/Imu`` (raw take)."""
        start = perf_counter_ns()
        runtime = self.runtime
        now = self._clock.now().nanoseconds if self._sim_time else time_ns()
        u, sec, nanosec = runtime.on_message(self._read_imu, data, now)
        if u is not None:
            if runtime.answered:  # the excitation, before the final clamp ±T_max
                u = self.excitation.add(sec * 1_000_000_000 + nanosec, u, sec, nanosec)
            self.command_pub.publish(self._encode(sec, nanosec, u))
            if runtime.answered:
                runtime.costs.append(perf_counter_ns() - start)

    def _command_message(self, sec, nanosec, u):
        """Return the command as a new WrenchStamped (where SerializedCommand is unusable)."""
        cmd = WrenchStamped()
        cmd.header.stamp = Time(sec=sec, nanosec=nanosec)
        cmd.header.frame_id = self.settings.frame_id
        setattr(cmd.wrench.torque, self._axis, float(u))
        return cmd

    def _on_reference(self, msg):
        why = self.runtime.on_reference(
            stamp_ns(msg.header.stamp), msg.position, msg.velocity, self.bounds
        )
        if why is not None:
            self._warn(why)

    # ---- safe state: IMU timeout, several IMU publishers ----------------------------------------
    def _warn(self, text):
        """Log a warning, at most once per period for each kind (LogLimiter)."""
        line = self.warnings(text)
        if line is not None:
            self.get_logger().warn(line)

    def _safe_command(self, u, now):
        sec, nanosec = divmod(now.nanoseconds, 1_000_000_000)
        # a message object, not the IMU callback's buffer: a timer may run concurrently
        self.command_pub.publish(self._command_message(sec, nanosec, u))

    def _check_timeout(self):
        now = self._clock.now()
        u, began = self.runtime.check_timeout(now.nanoseconds)
        if began:
            self._publish_diagnostics()
        if u is not None:
            self._safe_command(u, now)

    def _publishers_conflict(self, why):
        """Enter (``why``) or leave ('') the safe state of several IMU publishers (fallback)."""
        if self.runtime.publishers_changed(why) and why:
            self._safe_command(self.runtime.safe_command(), self._clock.now())
            self._publish_diagnostics()

    # ---- diagnostics (low rate) ----------------------------------------------------------------
    def diagnostics(self):
        """Return the status since the last call (a DiagnosticStatus: rates, costs, counts)."""
        status = self.runtime.status(self._clock.now().nanoseconds)
        status.values.update(
            requested_scheme=self.get_parameter('scheme').value,
            imu_publishers=str(self.imu_sub.get_publisher_count()),
            warnings_suppressed=str(self.warnings.suppressed),
            sample_rate_hz=f'{1.0 / self.plant.sample_period:.1f}',
            orientation_source=self.imu_input.decoder.orientation_source,
            clock='/clock (use_sim_time)' if self._sim_time else 'system',
        )
        return to_diagnostic(status, DIAGNOSTIC_NAME, self.settings.frame_id)

    def _publish_diagnostics(self):
        self.diag.publish(self.diagnostics())

    def destroy_node(self):
        if getattr(self, 'trusted_imu', None) is not None:
            self.trusted_imu.destroy()
        return super().destroy_node()


def main(args=None) -> int:
    """Run the ``controller`` executable; return the exit code."""
    return run_nodes([ControllerNode], args=args, name='controller')


if __name__ == '__main__':
    raise SystemExit(main())
