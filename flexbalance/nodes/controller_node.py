"""
``controller`` node: runs one balance scheme of :mod:`flexbalance.schemes` on IMU messages.

Per valid IMU sample (stamp ``t``)::

    (φ_m, φ̇_m, a_m) = ImuDecoder.decode(fields)    (REP 145 fields, NED, mounting)
                      φ_m from the tilt estimator when the message has no orientation
    r               = reference in force at t          (sensor_msgs/JointState, scheduled by stamp)
    u               = scheme.step((φ_m, φ̇_m, a_m), r)
    publish WrenchStamped(stamp = t, torque about the plane's axis = u) on `command`

The IMU callback is the hot path: decode, the safety layer's checks, ``Scheme.step`` and the
publish, nothing else — no logging, no message objects (the subscription is raw: the fields are
read from the serialised bytes, :class:`~.messages.ImuReader`; the command is patched bytes,
:class:`~.messages.SerializedCommand`), the callback's cost appended to a list.  Statistics
and diagnostics are aggregated from that list by a low-rate timer (``diagnostics_period``).

Parameter changes (``ros2 param set /controller scheme kalman_lqr``, gains ``<scheme>.<field>``)
are validated — the candidate design is built — in the set-parameters callback; the candidate
is swapped in at the next IMU sample, reset bumplessly from that measurement and the last
command.  A rejected change leaves the running scheme untouched and says why.

Safety (:class:`flexbalance.safety.SafeController`, docs/RELIABILITY.md): samples on the wrong
frame, with non-finite fields, a non-unit quaternion, values outside physical bounds or stamps
that are old or from the future are rejected and counted; missed samples are filled; a
non-finite or diverged scheme state is reset from the measurement, a scheme whose step raises
is replaced by the fallback scheme (PD+ nominal); every command passes a final clamp to
±T_max.  With no valid sample for ``timeout`` seconds, or with more than
``max_imu_publishers`` publishers on the IMU topic (two plants, a forgotten bag replay), the
node holds the safe state: it commands zero torque (or holds the last command,
``timeout_action``) and restarts the scheme from the first sample when the condition ends.
Repeated warnings are rate-limited (:mod:`.log_limiter`).  Diagnostics go to ``/diagnostics``.

Every scheme is designed at ``sample_rate`` (the IMU's rate, checked against the stamps at
start); a stream that cannot be balanced on is refused with zero torque and the reason
(docs/NODES.md, "Connecting a real IMU").
"""

from __future__ import annotations

import dataclasses
import threading
from time import monotonic, perf_counter_ns, time_ns

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.task import Future
from sensor_msgs.msg import Imu, JointState

from .controller_settings import (
    declare_controller_parameters,
    load_plant,
    safety_config_from_node,
)
from .excitation_output import ExcitationOutput
from .imu_input import imu_input_from_node
from .log_limiter import LogLimiter
from .messages import ImuReader, PLANE_TORQUE_AXIS, SerializedCommand, stamp_to_ns
from .rclpy_compat import NamedReasons
from .ros_params import (
    mounting_from_node,
    scheme_parameters_from_values,
    scheme_values_from_node,
)
from .runner import run_nodes
from .schedule import Schedule
from ..imu_frames import ImuDecoder, ImuFrameError
from ..model.parameters import ParameterError, PlantParameters
from ..safety import check_reference, SafeController, SafetyError
from ..schemes.base import SchemeParameterError
from ..schemes.registry import scheme_class, scheme_names

SENSOR_QOS = QoSProfile(
    depth=10, reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST
)
RELIABLE = QoSProfile(
    depth=10, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST
)
SCHEDULE_QOS = QoSProfile(
    depth=1000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST
)
NODE_COUNTERS = ('timeouts', 'swaps', 'saturated', 'publisher_conflicts', 'ignored_samples')
PROBLEM_COUNTERS = (
    'rejected_samples',
    'late_samples',
    'state_faults',
    'clamped',
    'gap_restarts',
    'rejected_references',
    'ignored_samples',
)
DIAGNOSTIC_NAME = 'flexbalance/controller'  # the name of its DiagnosticStatus
COST_KEYS = ('compute_time_median_us', 'compute_time_p99_us', 'compute_time_max_us')
WARNING_PERIOD_S = 10.0  # a kind of warning is logged at most once per this period
PUBLISHER_CHECK_PERIOD_S = 0.2

__all__ = ['ControllerNode', 'load_plant', 'main']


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
        self._fallback_name, self._fallback_preset = s.fallback_scheme, s.fallback_preset or None
        try:
            scheme = self._build(s.scheme, {})
            safety = safety_config_from_node(self)
            self._make_fallback()  # check it can be built now, not at the first fault
        except (SchemeParameterError, SafetyError, ValueError) as exc:
            raise SchemeParameterError(f'controller: cannot start: {exc}') from None
        self.bounds = safety.bounds
        self.expected_frame = s.imu_frame_id
        self.warnings = LogLimiter(WARNING_PERIOD_S)
        self.safe = SafeController(
            scheme, self._make_fallback, self.plant.torque_max, self.plant.sample_period, safety,
            log=self._warn,
            tilt=self.imu_input.make_tilt() if self.imu_input.make_tilt else None,
        )
        self.decoder = ImuDecoder(
            self.mounting, self.imu_input.decoder, self.bounds.quaternion_tolerance
        )
        self.reference = Schedule((0.0, 0.0))
        self._lock = threading.Lock()  # parameter service vs IMU callback (multi-threaded)
        self._candidate = None  # built and validated in the parameter callback
        self._pending = None  # swapped in at the next IMU sample
        self._last_valid_ns = None  # node clock of the last valid sample
        self.timed_out = False
        self.imu_conflict = ''  # why the IMU topic is not trusted (several publishers), or ''
        self.counts = self.safe.counts  # one dict: safety-layer and node counters
        self.counts.update(dict.fromkeys(NODE_COUNTERS, 0))
        self._diag_counts = dict(self.counts)
        self._costs = []  # ns per answered sample since the last diagnostics message
        self._diag_time = monotonic()
        self._saturation = self.plant.torque_max * (1 - 1e-9)
        self._sim_time = bool(self.get_parameter('use_sim_time').value)
        self._clock = self.get_clock()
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
        self.command_pub = self.create_publisher(WrenchStamped, 'command', RELIABLE)
        # identification experiment (docs/IDENTIFY.md): off unless excitation.enabled
        self.excitation = ExcitationOutput(self, self.plant, self._encode, RELIABLE)
        self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        # raw: the fields are read from the bytes (ImuReader), no message object per sample
        self._read_imu = ImuReader().sample
        self.imu_sub = self.create_subscription(Imu, 'imu', self._on_imu, SENSOR_QOS, raw=True)
        self.create_subscription(JointState, 'reference', self._on_reference, SCHEDULE_QOS)
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._parameters_set)
        self._watchdog = self.create_timer(
            min(0.01, self.settings.timeout / 4), self._check_timeout
        )
        self.create_timer(self.settings.diagnostics_period, self._publish_diagnostics)
        if self.settings.max_imu_publishers:
            self.create_timer(PUBLISHER_CHECK_PERIOD_S, self._check_publishers)

    # ---- schemes ------------------------------------------------------------------------------
    @property
    def scheme(self):
        """Return the scheme running now (the fallback after a scheme fault)."""
        return self.safe.scheme

    @property
    def last_command(self) -> float:
        """Return the last command sent, N·m."""
        return self.safe.last_command

    @property
    def last_measurement(self):
        """Return the last accepted ``(φ_m, φ̇_m, a_m)``."""
        return self.safe.last_measurement

    @property
    def timeout(self) -> float:
        """Return the IMU timeout, s."""
        return self.settings.timeout

    @property
    def timeout_action(self) -> str:
        """Return the timeout action, 'zero' or 'hold'."""
        return self.settings.timeout_action

    def _make_fallback(self):
        cls = scheme_class(self._fallback_name)
        return cls(self.plant, cls.preset_parameters(self._fallback_preset))

    def _build(self, name, proposed):
        """Design scheme ``name`` from the current ROS values overlaid with ``proposed``."""
        values = scheme_values_from_node(self, name)
        values.update({k: v for k, v in proposed.items() if k.startswith(f'{name}.')})
        cls = scheme_class(name)
        params = scheme_parameters_from_values(name, values)
        try:
            return cls(self.plant, params)
        except SchemeParameterError as exc:  # a failed design: name the ROS parameter
            text = str(exc)
            raise SchemeParameterError(
                text if text.startswith(f'{name}.') else f'{name}.{text}'
            ) from None

    def _validate_parameters(self, params):
        """Validate a set-parameters request; build (design) the candidate scheme. No swap here."""
        proposed = {p.name: p.value for p in params}
        try:
            settings = {k: v for k, v in proposed.items() if k in ('timeout', 'timeout_action')}
            dataclasses.replace(self.settings, **settings)  # its checks name the parameter
            current = self.get_parameter('scheme').value
            name = proposed.get('scheme', current)
            scheme_class(name)  # unknown name → the reason lists the valid ones
            touched = {k.split('.', 1)[0] for k in proposed if '.' in k} & set(scheme_names())
            candidate = None
            for other in sorted(touched - {name}):
                self._build(other, proposed)  # validate (and trial-design) inactive schemes too
            if name != current or name in touched or self.safe.fallback_active:
                # (after a fault, setting the scheme again restores it from the fallback)
                candidate = self._build(name, proposed)
        except (SchemeParameterError, ParameterError, ValueError) as exc:
            self.get_logger().warn(f'rejected parameter change: {exc}')
            return SetParametersResult(successful=False, reason=str(exc))
        if candidate is not None:
            self.safe.prepare(candidate)  # its state bound, here rather than in the sample loop
        with self._lock:
            self._candidate = candidate
        return SetParametersResult(successful=True)

    def _parameters_set(self, params):
        names = {p.name for p in params}
        with self._lock:
            if self._candidate is not None:
                self._pending, self._candidate = self._candidate, None
        changed = {p.name: p.value for p in params if p.name in ('timeout', 'timeout_action')}
        if changed:
            self.settings = dataclasses.replace(self.settings, **changed)
        if 'use_sim_time' in names:
            self._sim_time = bool(self.get_parameter('use_sim_time').value)

    # ---- the loop (hot path) -------------------------------------------------------------------
    def _on_imu(self, data):
        """Answer one IMU sample, ``data`` the serialised ``sensor_msgs/Imu`` (raw take)."""
        start = perf_counter_ns()
        if self.imu_conflict:
            self.counts['ignored_samples'] += 1  # the safe state holds: the watchdog commands
            return
        sec, nanosec, frame_id, q, w, f, cov_o, cov_w = self._read_imu(data)
        stamp = sec * 1_000_000_000 + nanosec
        safe = self.safe
        if self.expected_frame and frame_id != self.expected_frame:
            expected = self.expected_frame
            safe.reject('rejected_frame', f'frame_id {frame_id!r}, expected {expected!r}')
            return
        now = self._clock.now().nanoseconds if self._sim_time else time_ns()
        try:  # REP 145 availability, NED, mounting rotation (imu_frames.ImuDecoder)
            y = self.decoder.decode(q, w, f, cov_o, cov_w, frame_id)
        except ImuFrameError as exc:
            if exc.kind.startswith('refused'):  # the stream cannot be balanced on: zero torque
                safe.refuse(exc.kind, str(exc))
                self._answer_refused(sec, nanosec, now)
            else:
                safe.reject(exc.kind, str(exc))
            return
        pending = self._pending
        old = safe.scheme if pending is not None else None
        status, u = safe.process(stamp, now, y, self.reference.at, pending=pending)
        if status != 'ok':
            if status == 'duplicate':
                self._publish(u, sec, nanosec)
            elif status == 'refused':
                self._answer_refused(sec, nanosec, now)
            return
        if pending is not None:
            self._swapped(pending, old, stamp)
        self._last_valid_ns = now
        if self.timed_out:
            self._resume()
        u = self.excitation.add(stamp, u, sec, nanosec)  # before the final clamp ±T_max
        if u >= self._saturation or u <= -self._saturation:
            self.counts['saturated'] += 1
        self._publish(u, sec, nanosec)
        self._costs.append(perf_counter_ns() - start)

    def _answer_refused(self, sec, nanosec, now_ns):
        # zero torque for a refused stream; data is arriving, so no IMU timeout
        self._last_valid_ns = now_ns
        self.timed_out = False
        self._publish(0.0, sec, nanosec)

    def _publish(self, u, sec, nanosec):
        """Publish command ``u`` (N·m, a float) stamped ``sec``/``nanosec``."""
        self.command_pub.publish(self._encode(sec, nanosec, u))

    def _command_message(self, sec, nanosec, u):
        """Return the command as a new WrenchStamped (where SerializedCommand is unusable)."""
        cmd = WrenchStamped()
        cmd.header.stamp = Time(sec=sec, nanosec=nanosec)
        cmd.header.frame_id = self.settings.frame_id
        setattr(cmd.wrench.torque, self._axis, float(u))
        return cmd

    def _swapped(self, pending, old, stamp):
        with self._lock:
            if self._pending is pending:
                self._pending = None
        self.counts['swaps'] += 1
        self.get_logger().info(
            f'switched scheme {old.name} → {pending.name} at t = {stamp * 1e-9:.3f} s'
        )

    def _resume(self):
        self.timed_out = False
        self.get_logger().info('IMU data back: resuming (scheme reset from the new sample)')

    def _on_reference(self, msg):
        try:
            phi = float(msg.position[0])
            dphi = float(msg.velocity[0]) if len(msg.velocity) else 0.0
        except IndexError:
            self.counts['rejected_references'] += 1
            self._warn('reference: JointState without position[0]; ignored')
            return
        why = check_reference(phi, dphi, self.bounds)
        if why is not None:
            self.counts['rejected_references'] += 1
            self._warn(f'{why}; ignored (the reference in force is kept)')
            return
        self.reference.add(stamp_to_ns(msg.header.stamp), (phi, dphi))

    # ---- safe state: IMU timeout, several IMU publishers ----------------------------------------
    def _warn(self, text):
        """Log a warning, at most once per WARNING_PERIOD_S for each kind (LogLimiter)."""
        line = self.warnings(text)
        if line is not None:
            self.get_logger().warn(line)

    def _safe_command(self, now):
        """Publish the safe-state command: zero torque, or the last one ('hold')."""
        if self.settings.timeout_action == 'zero':
            self.safe.last_command = 0.0
        sec, nanosec = divmod(now.nanoseconds, 1_000_000_000)
        # a message object, not the IMU callback's buffer: a timer may run concurrently
        self.command_pub.publish(self._command_message(sec, nanosec, self.safe.last_command))

    def _check_timeout(self):
        now = self._clock.now()
        if self.imu_conflict:
            self._safe_command(now)
            return
        if self._last_valid_ns is None:
            return  # never had data: nothing to protect yet
        age = (now.nanoseconds - self._last_valid_ns) * 1e-9
        if age < self.settings.timeout:
            return
        if not self.timed_out:
            self.timed_out = True
            self.counts['timeouts'] += 1
            self.safe.restart()
            zero = self.settings.timeout_action == 'zero'
            action = 'zero torque' if zero else 'the last command'
            self._warn(f'IMU timeout: no valid sample for {age:.3f} s; commanding {action}')
            self._publish_diagnostics()
        self._safe_command(now)

    def _check_publishers(self):
        """Safe state while more than ``max_imu_publishers`` publish on the IMU topic."""
        limit = self.settings.max_imu_publishers
        count = self.imu_sub.get_publisher_count()
        if count > limit and not self.imu_conflict:
            topic = self.imu_sub.topic_name
            names = sorted(
                f'{i.node_namespace.rstrip("/")}/{i.node_name}'
                for i in self.get_publishers_info_by_topic(topic)
            )
            self.imu_conflict = (
                f'{count} publishers on {topic} ({", ".join(names)}; at most {limit} allowed): '
                'IMU ignored, safe state'
            )
            self.counts['publisher_conflicts'] += 1
            self.safe.restart()
            self.get_logger().error(self.imu_conflict)
            self._safe_command(self._clock.now())
            self._publish_diagnostics()
        elif count <= limit and self.imu_conflict:
            self.get_logger().warn(
                f'{count} publisher(s) on {self.imu_sub.topic_name} again: resuming (scheme '
                'reset from the next sample)'
            )
            self.imu_conflict = ''
            # the safe command goes on until a valid sample comes (as after a timeout)
            self.timed_out = self._last_valid_ns is not None

    # ---- diagnostics (low rate) ----------------------------------------------------------------
    def _status(self, problems):
        """Return ``(level, message)`` of the diagnostics status."""
        safe = self.safe
        if self.imu_conflict:
            return DiagnosticStatus.ERROR, self.imu_conflict
        if self._last_valid_ns is None:
            return DiagnosticStatus.WARN, 'waiting for IMU data'
        if self.timed_out:
            return DiagnosticStatus.ERROR, f'IMU timeout ({self.settings.timeout_action})'
        if safe.refusal is not None:  # zero torque, the reason named
            return DiagnosticStatus.ERROR, f'refused: {safe.refusal}'
        if safe.fallback_active:
            return (
                DiagnosticStatus.ERROR,
                f'running fallback {safe.scheme.name}: {safe.fallback_reason}',
            )
        if safe.low_rate:
            return (
                DiagnosticStatus.WARN,
                f'IMU rate {safe.imu_rate_hz:.1f} Hz too low; running {safe.scheme.name}',
            )
        if problems:
            return (
                DiagnosticStatus.WARN,
                f'running {safe.scheme.name}; since the last report: {", ".join(problems)}',
            )
        return DiagnosticStatus.OK, f'running {safe.scheme.name}'

    def diagnostics(self) -> DiagnosticStatus:
        """Return the status since the last call (rates, costs, counts, scheme values)."""
        now = monotonic()
        costs, self._costs = sorted(self._costs), []
        rate = len(costs) / max(now - self._diag_time, 1e-9)
        self._diag_time = now
        delta = {k: self.counts[k] - self._diag_counts.get(k, 0) for k in self.counts}
        self._diag_counts = dict(self.counts)
        problems = [f'{delta[k]} {k.replace("_", " ")}' for k in PROBLEM_COUNTERS if delta[k] > 0]
        level, message = self._status(problems)
        status = DiagnosticStatus(
            name=DIAGNOSTIC_NAME,
            hardware_id=self.settings.frame_id,
            level=level,
            message=message,
        )
        safe = self.safe
        age = (
            (self._clock.now().nanoseconds - self._last_valid_ns) * 1e-9
            if self._last_valid_ns is not None
            else float('inf')
        )
        values = {
            'scheme': safe.scheme.name,
            'requested_scheme': self.get_parameter('scheme').value,
            'fallback_active': str(safe.fallback_active),
            'low_rate': str(safe.low_rate),
            'imu_stamp_rate_hz': f'{safe.imu_rate_hz:.1f}',
            'imu_rate_hz': f'{rate:.1f}',
            'imu_age_s': f'{age:.4f}',
            'imu_publishers': str(self.imu_sub.get_publisher_count()),
            'last_command_nm': f'{safe.last_command:.4f}',
            'timed_out': str(self.timed_out),
            'warnings_suppressed': str(self.warnings.suppressed),
            'sample_rate_hz': f'{1.0 / self.plant.sample_period:.1f}',
            'stamp_rate_check': {None: 'measuring', '': 'passed'}.get(
                safe.rate_check.verdict, 'failed'
            ),
            'measured_stamp_rate_hz': f'{safe.rate_check.rate_hz:.1f}',
            'stamp_jitter_s': f'{safe.rate_check.jitter_s:.4f}',
            'orientation_source': self.imu_input.decoder.orientation_source,
            'tilt_estimate_rad': f'{safe.tilt.angle:.5f}' if safe.tilt else 'off',
            'gyro_bias_estimate_rad_s': f'{safe.tilt.bias:.5f}' if safe.tilt else 'off',
        }
        values.update(_cost_values(costs))
        values.update({k: str(v) for k, v in self.counts.items()})
        values.update(_scheme_values(safe.scheme))
        status.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        return status

    def _publish_diagnostics(self):
        for line in self.warnings.flush():
            self.get_logger().warn(line)
        arr = DiagnosticArray()
        arr.header.stamp = self._clock.now().to_msg()
        arr.status = [self.diagnostics()]
        self.diag_pub.publish(arr)


def _cost_values(costs) -> dict:
    """Diagnostics values of the IMU callback's cost: median, p99, max (µs) of sorted ``costs``."""
    if not costs:
        return dict.fromkeys(COST_KEYS, 'nan')
    n = len(costs)
    picked = (costs[n // 2], costs[min(n - 1, (99 * n) // 100)], costs[-1])
    return {key: f'{ns / 1e3:.1f}' for key, ns in zip(COST_KEYS, picked)}


def _scheme_values(scheme) -> dict:
    """Values of a scheme with online estimation (pd_adaptive_notch*), prefixed with its name."""
    scheme_diagnostics = getattr(scheme, 'diagnostics', None)
    if not callable(scheme_diagnostics):
        return {}
    out = {}
    for k, v in scheme_diagnostics().items():
        out[f'{scheme.name}.{k}'] = (
            ', '.join(f'{x:.4g}' if isinstance(x, float) else str(x) for x in v)
            if isinstance(v, (list, tuple))
            else (f'{v:.4g}' if isinstance(v, float) else str(v))
        )
    return out


def main(args=None) -> int:
    """Run the ``controller`` executable; return the exit code."""
    return run_nodes([ControllerNode], args=args, name='controller')


if __name__ == '__main__':
    raise SystemExit(main())
