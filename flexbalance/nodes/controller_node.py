"""
``controller`` node: runs one balance scheme of :mod:`flexbalance.schemes` on IMU messages.

Per valid IMU sample (stamp ``t``)::

    (φ_m, φ̇_m, a_m) = ImuDecoder.decode(msg)       (REP 145 fields, NED, mounting; issue 12)
                      φ_m from the tilt estimator when the message has no orientation
    r               = reference in force at t          (sensor_msgs/JointState, scheduled by stamp)
    u               = scheme.step((φ_m, φ̇_m, a_m), r)
    publish WrenchStamped(stamp = t, torque about the plane's axis = u) on `command`

Parameter changes (``ros2 param set /controller scheme kalman_lqr``, gains ``<scheme>.<field>``)
are validated — the candidate design is built — in the set-parameters callback; the candidate
is swapped in at the next IMU sample, reset bumplessly from that measurement and the last
command.  A rejected change leaves the running scheme untouched and says why.

Safety (:class:`flexbalance.safety.SafeController`, docs/RELIABILITY.md): samples on the wrong
frame, with non-finite fields, a non-unit quaternion, values outside physical bounds or stamps
that are old or from the future are rejected and counted; missed samples are filled (the
scheme's filters advance with the measurement held); a non-finite or diverged scheme state is
reset from the measurement, a scheme whose step raises is replaced by the fallback scheme
(PD+ nominal); every command passes a final clamp to ±T_max.  With no valid sample for
``timeout`` seconds the node commands zero torque (or holds the last command,
``timeout_action``) and restarts the scheme from the first sample when data returns.
Every scheme is designed at ``sample_rate`` (the IMU's rate, checked against the stamps at
start); a stream that cannot be balanced on is refused with zero torque and the reason
(docs/NODES.md, "Connecting a real IMU").  Diagnostics go to ``/diagnostics`` at ~2 Hz.
"""

from __future__ import annotations

import math
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.msg import ParameterType, SetParametersResult
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.task import Future
from sensor_msgs.msg import Imu, JointState

from .imu_input import declare_imu_input_parameters, imu_input_from_node
from .ros_params import (
    declare_mounting_parameters,
    declare_scheme_parameters,
    descriptor,
    imu_message_vectors,
    mounting_from_node,
    Schedule,
    scheme_parameters_from_values,
    scheme_values_from_node,
    set_torque,
    stamp_to_ns,
)
from ..imu_frames import ImuDecoder, ImuFrameError
from ..model.parameters import (
    default_config_dir,
    load_ros_parameters,
    nominal_parameters,
    ParameterError,
    PlantParameters,
)
from ..safety import (
    check_reference,
    PhysicalBounds,
    SafeController,
    SafetyConfig,
    SafetyError,
    StampPolicy,
)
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
TIMEOUT_ACTIONS = ('zero', 'hold')
NODE_COUNTERS = ('timeouts', 'swaps', 'saturated')


def unknown_parameter_names(node) -> list:
    """
    Overrides (params file, ``-p``) naming no declared parameter.

    Each with the closest declared name: a typo'd key would otherwise be silently ignored by rclpy.
    """
    import difflib

    declared = set(node._parameters)
    out = []
    for name in sorted(getattr(node, '_parameter_overrides', {})):
        if name in declared or name.startswith('qos_overrides.'):
            continue
        close = difflib.get_close_matches(name, sorted(declared), n=1, cutoff=0.6)
        out.append(f'{name}' + (f' (did you mean {close[0]}?)' if close else ''))
    return out


def load_plant(path: str, plane: str):
    """
    Plant parameters the schemes are designed for, and a note on where they came from.

    Frontal: section ``plant`` of ``path`` (default ``config/plant.yaml``).  Sagittal: section
    ``plant_sagittal`` if the file has one, else the nominal (frontal) constants — the source
    gives no sagittal data.
    """
    path = path or str(default_config_dir() / 'plant.yaml')
    section = 'plant' if plane == 'frontal' else 'plant_sagittal'
    try:
        return PlantParameters.from_dict(load_ros_parameters(path, section)), f'{path} [{section}]'
    except ParameterError:
        if plane == 'frontal':
            raise
        return nominal_parameters(), f"nominal constants (no '{section}' section in {path})"


class ControllerNode(Node):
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
        D, S, B = (
            ParameterType.PARAMETER_DOUBLE,
            ParameterType.PARAMETER_STRING,
            ParameterType.PARAMETER_BOOL,
        )
        self.declare_parameter(
            'scheme',
            'pd_plus',
            descriptor(f'active balance scheme; one of {", ".join(scheme_names())}', type_=S),
        )
        self.declare_parameter(
            'plant_config',
            '',
            descriptor(
                'plant parameter file the schemes are designed for; empty = installed config/plant.yaml',
                read_only=True,
                type_=S,
            ),
        )
        declare_mounting_parameters(self)
        plane = self.get_parameter('plane').value
        if plant is None:
            self.plant, plant_source = load_plant(self.get_parameter('plant_config').value, plane)
        else:
            self.plant, plant_source = plant, 'the caller'
        self.declare_parameter(
            'gravity',
            self.plant.gravity,
            descriptor(
                'g used to remove gravity from the specific force',
                'm/s²',
                0.0,
                100.0,
                read_only=True,
                type_=D,
            ),
        )
        self.declare_parameter(
            'imu.length',
            self.plant.length,
            descriptor(
                'distance joint → IMU (lever arm of the tilt estimator; centripetal term)',
                'm',
                0.0,
                10.0,
                read_only=True,
                type_=D,
            ),
        )
        declare_imu_input_parameters(self, self.plant)  # issue 12: rate, conventions, tilt
        self.declare_parameter(
            'timeout',
            0.1,
            descriptor(
                'no valid IMU sample for this long → timeout_action', 's', 0.001, 60.0, type_=D
            ),
        )
        self.declare_parameter(
            'timeout_action',
            'zero',
            descriptor("on IMU timeout: 'zero' torque or 'hold' the last command", type_=S),
        )
        self.declare_parameter(
            'frame_id',
            'base_link',
            descriptor('header.frame_id of the command', read_only=True, type_=S),
        )
        self.declare_parameter(
            'diagnostics_period',
            0.5,
            descriptor(
                'period of /diagnostics messages', 's', 0.05, 60.0, read_only=True, type_=D
            ),
        )
        I = ParameterType.PARAMETER_INTEGER
        ro = {'read_only': True}
        b, sp = PhysicalBounds(), StampPolicy()
        self.declare_parameter(
            'imu_frame_id',
            '',
            descriptor(
                'expected header.frame_id of the IMU messages; others are rejected; empty = any',
                type_=S,
                **ro,
            ),
        )
        for name, unit, text in (
            ('max_angle', 'rad', '|phi_m| above this is physically impossible: sample rejected'),
            ('max_rate', 'rad/s', '|dphi_m| above this: sample rejected'),
            ('max_acceleration', 'm/s²', '|a_m| above this: sample rejected'),
            ('quaternion_tolerance', '', '| |q| - 1 | above this: sample rejected'),
            ('max_reference_angle', 'rad', '|phi_des| above this: reference rejected'),
            ('max_reference_rate', 'rad/s', '|dphi_des| above this: reference rejected'),
        ):
            self.declare_parameter(
                f'limits.{name}', getattr(b, name), descriptor(text, unit, 0.0, 1e6, type_=D, **ro)
            )
        self.declare_parameter(
            'stamps.max_future',
            sp.max_future,
            descriptor(
                "a stamp this far ahead of the stream's clock offset is rejected",
                's',
                0.0,
                1e6,
                type_=D,
                **ro,
            ),
        )
        self.declare_parameter(
            'stamps.max_latency',
            sp.max_latency,
            descriptor(
                'arrival this much later than the best seen → counted as late',
                's',
                0.0,
                1e6,
                type_=D,
                **ro,
            ),
        )
        self.declare_parameter(
            'stamps.baseline_leak',
            sp.baseline_leak,
            descriptor(
                'rise of the latency baseline (clock drift, lasting latency change)',
                's/s',
                0.0,
                1.0,
                type_=D,
                **ro,
            ),
        )
        self.declare_parameter(
            'stamps.resync_after',
            sp.resync_after,
            descriptor(
                'consecutive old/future stamps after which the stream is followed (restart)',
                '',
                1,
                10**9,
                type_=I,
                **ro,
            ),
        )
        sd = SafetyConfig()
        self.declare_parameter(
            'gap_fill_max',
            sd.gap_fill_max,
            descriptor(
                'missed samples filled by stepping the scheme with the measurement held; larger '
                'gaps restart the scheme',
                'samples',
                0,
                10**6,
                type_=I,
                **ro,
            ),
        )
        self.declare_parameter(
            'min_rate_fraction',
            sd.min_rate_fraction,
            descriptor(
                'IMU rate below this fraction of nominal → WARN (and low_rate_action)',
                '',
                0.001,
                1.0,
                type_=D,
                **ro,
            ),
        )
        self.declare_parameter(
            'low_rate_action',
            sd.low_rate_action,
            descriptor(
                "on a low IMU rate: 'warn' only, or run the 'fallback' scheme until it recovers",
                type_=S,
                **ro,
            ),
        )
        self.declare_parameter(
            'state_margin',
            sd.state_margin,
            descriptor(
                'factor on the worst-case state bound beyond which a scheme state is diverged',
                '',
                1.0,
                1e9,
                type_=D,
                **ro,
            ),
        )
        self.declare_parameter(
            'fault_window',
            sd.fault_window,
            descriptor(
                'a scheme faulting again within this many samples of a reset is replaced by the '
                'fallback',
                'samples',
                0,
                10**9,
                type_=I,
                **ro,
            ),
        )
        self.declare_parameter(
            'fallback_scheme',
            'pd_plus',
            descriptor('safe scheme run after a scheme fault', type_=S, **ro),
        )
        self.declare_parameter(
            'fallback_preset',
            'nominal',
            descriptor("preset of the fallback scheme ('' = its default preset)", type_=S, **ro),
        )
        self.declare_parameter(
            'strict_parameters',
            True,
            descriptor(
                'refuse to start when an override (params file, -p) names no declared parameter',
                type_=B,
                **ro,
            ),
        )
        declare_scheme_parameters(self)
        unknown = unknown_parameter_names(self)
        if unknown:
            text = f'controller: unknown parameter(s) {", ".join(unknown)}'
            if self.get_parameter('strict_parameters').value:
                raise ParameterError(text)
            self.get_logger().warn(text + ' (ignored)')

        self.mounting, self.plane = mounting_from_node(
            self, self.get_parameter('imu.length').value, self.get_parameter('gravity').value
        )
        # issue 12: every scheme (and the fallback) is designed at the IMU's sample_rate
        self.imu_input = imu_input_from_node(self, self.plant, self.mounting)
        self.plant = self.imu_input.plant
        self.timeout = float(self.get_parameter('timeout').value)
        self.timeout_action = self._check_timeout_action(
            self.get_parameter('timeout_action').value
        )
        self.frame_id = self.get_parameter('frame_id').value

        name = self.get_parameter('scheme').value
        g = lambda key: self.get_parameter(key).value  # noqa: E731
        try:
            scheme = self._build(name, {})
            self.bounds = PhysicalBounds(
                **{
                    k: g(f'limits.{k}')
                    for k in (
                        'max_angle',
                        'max_rate',
                        'max_acceleration',
                        'quaternion_tolerance',
                        'max_reference_angle',
                        'max_reference_rate',
                    )
                }
            )
            safety = SafetyConfig(
                bounds=self.bounds,
                stamps=StampPolicy(
                    g('stamps.max_future'),
                    g('stamps.max_latency'),
                    g('stamps.baseline_leak'),
                    int(g('stamps.resync_after')),
                    **self.imu_input.stamp_options,
                ),
                gap_fill_max=int(g('gap_fill_max')),
                min_rate_fraction=g('min_rate_fraction'),
                low_rate_action=g('low_rate_action'),
                state_margin=g('state_margin'),
                fault_window=int(g('fault_window')),
                rate_hysteresis=self.imu_input.rate_hysteresis,
            )
            self._fallback_name, self._fallback_preset = (
                g('fallback_scheme'),
                g('fallback_preset') or None,
            )
            self._make_fallback()  # check it can be built now, not at the first fault
        except (SchemeParameterError, SafetyError, ValueError) as exc:
            raise SchemeParameterError(f'controller: cannot start: {exc}') from None
        self.expected_frame = g('imu_frame_id')
        self.safe = SafeController(
            scheme,
            self._make_fallback,
            self.plant.torque_max,
            self.plant.sample_period,
            safety,
            log=self.get_logger().warn,
            tilt=self.imu_input.make_tilt() if self.imu_input.make_tilt else None,
        )
        self.decoder = ImuDecoder(
            self.mounting, self.imu_input.decoder, self.bounds.quaternion_tolerance
        )

        self.reference = Schedule((0.0, 0.0))
        self._lock = (
            threading.Lock()
        )  # parameter service vs IMU callback (multi-threaded executors)
        self._candidate = None  # built and validated in the parameter callback
        self._pending = None  # swapped in at the next IMU sample
        self._last_valid_time = None  # node clock, s
        self.timed_out = False
        self.counts = self.safe.counts  # one dict: safety-layer and node counters
        self.counts.update(dict.fromkeys(NODE_COUNTERS, 0))
        self._diag_counts = dict(self.counts)
        self._compute_ns = []  # since the last diagnostics message
        self._diag_samples = 0
        self._diag_time = time.monotonic()
        self.finished = Future()  # never completes: the node runs until shut down

        self.command_pub = self.create_publisher(WrenchStamped, 'command', RELIABLE)
        self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.create_subscription(Imu, 'imu', self._on_imu, SENSOR_QOS)
        self.create_subscription(JointState, 'reference', self._on_reference, SCHEDULE_QOS)
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._parameters_set)
        self._watchdog = self.create_timer(min(0.01, self.timeout / 4), self._check_timeout)
        self.create_timer(
            self.get_parameter('diagnostics_period').value, self._publish_diagnostics
        )
        self.get_logger().info(
            f'controller: scheme {name}, plane {self.plane} (IMU axis {self.mounting.axis}, sign '
            f'{self.mounting.sign:+d}), plant from {plant_source}'
        )

    # ---- schemes ------------------------------------------------------------------------------
    @property
    def scheme(self):
        """Return the scheme running now (the fallback after a scheme fault)."""
        return self.safe.scheme

    @property
    def last_command(self) -> float:
        return self.safe.last_command

    @property
    def last_measurement(self):
        return self.safe.last_measurement

    def _make_fallback(self):
        cls = scheme_class(self._fallback_name)
        return cls(self.plant, cls.preset_parameters(self._fallback_preset))

    def _build(self, name, proposed):
        """Scheme ``name`` designed from the current ROS values overlaid with ``proposed``."""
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

    def set_parameters_atomically(self, parameter_list):
        # rclpy's reason for an undeclared name is "...undeclared parameter(s): []": name it
        import difflib

        unknown = [p.name for p in parameter_list if not self.has_parameter(p.name)]
        if unknown:
            hints = []
            for name in unknown:
                close = difflib.get_close_matches(name, sorted(self._parameters), n=1, cutoff=0.6)
                hints.append(name + (f' (did you mean {close[0]}?)' if close else ''))
            reason = f'unknown parameter(s) {", ".join(hints)}'
            self.get_logger().warn(f'rejected parameter change: {reason}')
            return SetParametersResult(successful=False, reason=reason)
        return super().set_parameters_atomically(parameter_list)

    def _apply_descriptor(self, parameter, descriptor=None, check_read_only=True):
        # rclpy's type-mismatch reason does not name the parameter; ours must
        result = super()._apply_descriptor(parameter, descriptor, check_read_only)
        if not result.successful and parameter.name not in result.reason:
            result.reason = f'{parameter.name}: {result.reason}'
        return result

    @staticmethod
    def _check_timeout_action(action):
        if action not in TIMEOUT_ACTIONS:
            raise ValueError(f'timeout_action: expected one of {TIMEOUT_ACTIONS}, got {action!r}')
        return action

    def _validate_parameters(self, params):
        """Validate a set-parameters request; build (design) the candidate scheme. No swap here."""
        proposed = {p.name: p.value for p in params}
        try:
            for p in params:
                if p.name == 'timeout' and not (math.isfinite(p.value) and p.value > 0):
                    raise ValueError(
                        f'timeout: must be a positive number of seconds, got {p.value}'
                    )
                if p.name == 'timeout_action':
                    self._check_timeout_action(p.value)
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
        if 'timeout' in names:
            self.timeout = float(self.get_parameter('timeout').value)
        if 'timeout_action' in names:
            self.timeout_action = self.get_parameter('timeout_action').value

    # ---- the loop -------------------------------------------------------------------------------
    def _on_imu(self, msg):
        start = time.perf_counter_ns()
        safe = self.safe
        stamp = stamp_to_ns(msg.header.stamp)
        if self.expected_frame and msg.header.frame_id != self.expected_frame:
            safe.reject(
                'rejected_frame',
                f'frame_id {msg.header.frame_id!r}, expected {self.expected_frame!r}',
            )
            return
        q, w, f = imu_message_vectors(msg)
        now = self.get_clock().now().nanoseconds
        try:  # issue 12: REP 145 availability, NED, mounting rotation (imu_frames.ImuDecoder)
            y = self.decoder.decode(
                q,
                w,
                f,
                msg.orientation_covariance[0],
                msg.angular_velocity_covariance[0],
                msg.header.frame_id,
            )
        except ImuFrameError as exc:
            if exc.kind.startswith('refused'):  # the stream cannot be balanced on: zero torque
                safe.refuse(exc.kind, str(exc))
                self._answer_refused(msg, now)
            else:
                safe.reject(exc.kind, str(exc))
            return
        with self._lock:
            pending = self._pending
        old = safe.scheme.name
        status, u = safe.process(stamp, now, y, self.reference.at, pending=pending)
        if status == 'rejected':
            return
        if status == 'refused':
            self._answer_refused(msg, now)
            return
        if status == 'duplicate':
            self._publish(u, msg.header.stamp)
            return
        if pending is not None:
            with self._lock:
                if self._pending is pending:
                    self._pending = None
            self.counts['swaps'] += 1
            self.get_logger().info(
                f'switched scheme {old} → {pending.name} at t = {stamp * 1e-9:.3f} s'
            )
        self._last_valid_time = now * 1e-9
        if self.timed_out:
            self.timed_out = False
            self.get_logger().info('IMU data back: resuming (scheme reset from the new sample)')
        self._diag_samples += 1
        if abs(u) >= self.plant.torque_max * (1 - 1e-9):
            self.counts['saturated'] += 1
        self._publish(u, msg.header.stamp)
        self._compute_ns.append(time.perf_counter_ns() - start)

    def _answer_refused(self, msg, now_ns):
        # issue 12: zero torque for a refused stream; data is arriving, so no IMU timeout
        self._last_valid_time = now_ns * 1e-9
        self.timed_out = False
        self._publish(0.0, msg.header.stamp)

    def _publish(self, u, stamp):
        cmd = WrenchStamped()
        cmd.header.stamp = stamp
        cmd.header.frame_id = self.frame_id
        set_torque(cmd, self.plane, u)
        self.command_pub.publish(cmd)

    def _on_reference(self, msg):
        try:
            phi = float(msg.position[0])
            dphi = float(msg.velocity[0]) if len(msg.velocity) else 0.0
        except IndexError:
            self.counts['rejected_references'] += 1
            self.get_logger().warn('reference: JointState without position[0]; ignored')
            return
        why = check_reference(phi, dphi, self.bounds)
        if why is not None:
            self.counts['rejected_references'] += 1
            if (
                self.counts['rejected_references'] <= 10
                or self.counts['rejected_references'] % 1000 == 0
            ):
                self.get_logger().warn(f'{why}; ignored (the reference in force is kept)')
            return
        self.reference.add(stamp_to_ns(msg.header.stamp), (phi, dphi))

    # ---- watchdog and diagnostics ------------------------------------------------------------
    def _check_timeout(self):
        if self._last_valid_time is None:
            return  # never had data: nothing to protect yet
        now = self.get_clock().now()
        age = now.nanoseconds * 1e-9 - self._last_valid_time
        if age < self.timeout:
            return
        if not self.timed_out:
            self.timed_out = True
            self.counts['timeouts'] += 1
            self.safe.restart()
            self.get_logger().warn(
                f'IMU timeout: no valid sample for {age:.3f} s; commanding '
                f'{"zero torque" if self.timeout_action == "zero" else "the last command"}'
            )
            self._publish_diagnostics()
        if self.timeout_action == 'zero':
            self.safe.last_command = 0.0
        self._publish(self.last_command, now.to_msg())

    def diagnostics(self) -> DiagnosticStatus:
        now = time.monotonic()
        rate = self._diag_samples / max(now - self._diag_time, 1e-9)
        self._diag_samples, self._diag_time = 0, now
        comp = sorted(self._compute_ns)
        self._compute_ns = []
        age = (
            self.get_clock().now().nanoseconds * 1e-9 - self._last_valid_time
            if self._last_valid_time is not None
            else math.inf
        )
        status = DiagnosticStatus(name='flexbalance/controller', hardware_id=self.frame_id)
        safe = self.safe
        delta = {k: self.counts[k] - self._diag_counts.get(k, 0) for k in self.counts}
        self._diag_counts = dict(self.counts)
        problems = [
            f'{delta[k]} {k.replace("_", " ")}'
            for k in (
                'rejected_samples',
                'late_samples',
                'state_faults',
                'clamped',
                'gap_restarts',
                'rejected_references',
            )
            if delta[k] > 0
        ]
        if self._last_valid_time is None:
            status.level, status.message = DiagnosticStatus.WARN, 'waiting for IMU data'
        elif self.timed_out:
            status.level, status.message = (
                DiagnosticStatus.ERROR,
                f'IMU timeout ({self.timeout_action})',
            )
        elif safe.refusal is not None:  # issue 12: zero torque, the reason named
            status.level, status.message = DiagnosticStatus.ERROR, f'refused: {safe.refusal}'
        elif safe.fallback_active:
            status.level = DiagnosticStatus.ERROR
            status.message = f'running fallback {safe.scheme.name}: {safe.fallback_reason}'
        elif safe.low_rate:
            status.level = DiagnosticStatus.WARN
            status.message = (
                f'IMU rate {safe.imu_rate_hz:.1f} Hz too low; running {safe.scheme.name}'
            )
        elif problems:
            status.level = DiagnosticStatus.WARN
            status.message = (
                f'running {safe.scheme.name}; since the last report: {", ".join(problems)}'
            )
        else:
            status.level, status.message = DiagnosticStatus.OK, f'running {self.scheme.name}'
        values = {
            'scheme': self.scheme.name,
            'requested_scheme': self.get_parameter('scheme').value,
            'fallback_active': str(safe.fallback_active),
            'low_rate': str(safe.low_rate),
            'imu_stamp_rate_hz': f'{safe.imu_rate_hz:.1f}',
            'imu_rate_hz': f'{rate:.1f}',
            'imu_age_s': f'{age:.4f}',
            'sample_rate_hz': f'{1.0 / self.plant.sample_period:.1f}',
            'stamp_rate_check': {None: 'measuring', '': 'passed'}.get(
                safe.rate_check.verdict, 'failed'
            ),
            'measured_stamp_rate_hz': f'{safe.rate_check.rate_hz:.1f}',
            'stamp_jitter_s': f'{safe.rate_check.jitter_s:.4f}',
            'orientation_source': self.imu_input.decoder.orientation_source,
            'tilt_estimate_rad': f'{safe.tilt.angle:.5f}' if safe.tilt else 'off',
            'gyro_bias_estimate_rad_s': f'{safe.tilt.bias:.5f}' if safe.tilt else 'off',
            'compute_time_median_us': f'{comp[len(comp) // 2] / 1e3:.1f}' if comp else 'nan',
            'compute_time_max_us': f'{comp[-1] / 1e3:.1f}' if comp else 'nan',
            'last_command_nm': f'{self.last_command:.4f}',
            'timed_out': str(self.timed_out),
        }
        values.update({k: str(v) for k, v in self.counts.items()})
        # schemes with online estimation (pd_adaptive_notch*) report their estimates and confidence
        scheme_diagnostics = getattr(self.scheme, 'diagnostics', None)
        if callable(scheme_diagnostics):
            for k, v in scheme_diagnostics().items():
                text = (
                    ', '.join(f'{x:.4g}' if isinstance(x, float) else str(x) for x in v)
                    if isinstance(v, (list, tuple))
                    else (f'{v:.4g}' if isinstance(v, float) else str(v))
                )
                values[f'{self.scheme.name}.{k}'] = text
        status.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        return status

    def _publish_diagnostics(self):
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status = [self.diagnostics()]
        self.diag_pub.publish(arr)


def main(args=None):
    rclpy.init(args=args)
    node = None
    code = 0
    try:
        from .plant_node import make_executor

        node = ControllerNode()
        executor = make_executor(args)
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ParameterError, SchemeParameterError) as exc:  # bad configuration: say why, exit 2
        import sys

        print(f'[controller] {exc}', file=sys.stderr)
        code = 2
    except Exception:
        # SIGINT/SIGTERM shut the context down while the executor was building its wait set:
        # rclpy raises RCLError instead of ExternalShutdownException — still a clean stop
        if rclpy.ok():
            raise
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == '__main__':
    raise SystemExit(main())
