"""
``plant`` node: the simulated flexible pendulum with its IMU, as a robot would appear on ROS.

Per sample ``k`` (the offline simulator's order, :mod:`flexbalance.simulation.simulator`)::

    y_ideal[k], y[k] = IMU(x[k], d[k])            published on `imu` (and `imu_ideal`)
    u[k]             = command answering sample k  (held: the latest command received)
    x[k+1]           = plant(x[k], u[k], d[k])

Real-time mode: sample ``k`` is taken at ``t_0 + k·T_s`` (steady clock from the first sample
on) and stamped with that instant on the ROS clock, like an IMU stamping with its own sample
clock; a steady-clock timer publishes every sample that is due, so a late wake-up publishes
the samples it owes (up to :data:`MAX_CATCH_UP` of them) instead of slowing the simulated
time down.  It publishes from the start (``wait_for_controller`` false) or once a controller
is connected; commands that did not answer a sample before the next one went out are counted.
Lockstep mode: sample ``k+1`` is computed only when the command stamped with sample ``k``'s
stamp arrived; stamps are simulated time ``k·T_s`` (also published on ``/clock``), so a run is
deterministic and as fast as the loop allows.

Fault injection (``faults.*`` parameters, all off by default;
:class:`flexbalance.simulation.fault_injection.FaultModel`): dropped samples (random and
bursts), extra latency (real time: the message of sample j goes out L samples later; lockstep:
likewise, and the plant advances with the latest command while nothing is due), a bias step, a
noise burst and a stuck sensor — seeded, so the offline
:func:`flexbalance.simulation.faults.simulate_with_faults` runs the same faults.  Node
parameters: :mod:`flexbalance.nodes.plant_parameters`.

Actuator side (:class:`~flexbalance.safety_checks.CommandDeadman`): a command older than
``command_timeout`` is no longer applied — the torque goes to zero (or the command is held,
``command_timeout_action``) until a new one comes; with more than ``max_command_publishers``
publishers on ``command`` every command is ignored and the timeout action applies.  Age is
judged at each sample's instant: ``t_0 + k·T_s`` on the steady clock in real-time mode,
simulated time in lockstep mode (there the plant waits for the command of each sample, so the
deadman acts only while faults withhold samples).  Bytes on
``command`` that are no WrenchStamped are counted (``rejected_undecodable``) and ignored.

Topics: publishes ``imu``, ``imu_ideal`` (sensor_msgs/Imu), ``/clock`` (lockstep),
``/diagnostics`` (status ``flexbalance/plant``); subscribes ``command``, ``disturbance``
(geometry_msgs/WrenchStamped).  See docs/NODES.md.
"""

from __future__ import annotations

from collections import deque
import math
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import WrenchStamped
import numpy as np
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.qos_overriding_options import QoSOverridingOptions
from rclpy.task import Future
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import Imu

from .log_limiter import cut_line, LogLimiter, quoted
from .messages import CommandReader, SerializedImu, UndecodableMessage
from .plant_parameters import declare_node_parameters, fault_config_from_node
from .ros_params import (
    declare_mounting_parameters,
    declare_plant_parameters,
    fill_imu_message,
    get_torque,
    mounting_from_node,
    ns_to_stamp,
    plant_parameters_from_node,
    Schedule,
    stamp_to_ns,
)
from .runner import run_nodes
from ..imu_frames import encode, encode_vectors
from ..model.plant import FlexiblePendulum
from ..report.files import write_json_atomic
from ..safety_checks import CommandDeadman
from ..simulation.fault_injection import FaultModel

RELIABLE = QoSProfile(
    depth=10, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST
)
SCHEDULE_QOS = QoSProfile(
    depth=1000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST
)
# commands and imu_ideal: a reliable reader stalled for up to 0.1 s loses none
BUFFERED_QOS = QoSProfile(
    depth=100, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST
)


STATS_WINDOW = 1 << 17  # samples kept for jitter/latency percentiles (≈ 2 min at 1 kHz)
ANSWER_WINDOW = 1000  # real time: a command this many samples late still counts as an answer
IN_FLIGHT_S = 0.2  # unanswered samples this recent when the statistics are taken are not lost
# Real time: of the samples due at one wake-up, only the newest MAX_CATCH_UP go out on `imu`;
# the older ones are counted as skipped (imu_ideal, reliable, carries every sample for the
# measures).  Back-to-back bursts of 3 or more messages lose about 40 % at a best-effort
# subscriber in another process (docs/BENCHMARKS.md), and stale samples are no use to a
# controller anyway.
MAX_CATCH_UP = 2
DIAGNOSTIC_NAME = 'flexbalance/plant'  # the name of its DiagnosticStatus
PUBLISHER_CHECK_PERIOD_S = 0.2


class _Ring:
    """Fixed-size int64 ring buffer: constant memory however long the run."""

    def __init__(self, size):
        self._buf = np.zeros(size, dtype=np.int64)
        self._n = 0

    def append(self, value):
        self._buf[self._n % len(self._buf)] = value
        self._n += 1

    def values(self) -> np.ndarray:
        """Return the kept values in arrival order."""
        n, size = self._n, len(self._buf)
        if n <= size:
            return self._buf[:n].copy()
        i = n % size
        return np.concatenate([self._buf[i:], self._buf[:i]])

    def __len__(self):
        return min(self._n, len(self._buf))


class _ImuWriter:
    """
    One topic's ``sensor_msgs/Imu`` kept serialised and patched per sample (SerializedImu).

    Frame id and covariances are constant and set once; per sample only the stamp and the ten
    numbers change (:func:`~flexbalance.imu_frames.encode_vectors`), and the bytes are
    published as they are.  ``values`` holds the last sample's ``(φ_m, φ̇_m, a_m)`` for the
    plant's sample listeners (the measurement the message encodes, so they need not decode it).
    """

    def __init__(self, publisher, frame_id, mounting, noise_variance):
        self.publisher = publisher
        self.mounting = mounting
        template = Imu()
        template.header.frame_id = frame_id
        fill_imu_message(template, encode((0.0, 0.0, 0.0), mounting, noise_variance))
        self._encode = SerializedImu(template).encode
        self.values = None

    def publish(self, stamp_ns, y):
        self.values = phi, dphi, acc = y.tolist()
        data = self._encode(stamp_ns, *encode_vectors(phi, dphi, acc, self.mounting))
        self.publisher.publish(data)
        return data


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
        g = lambda name: self.get_parameter(name).value  # noqa: E731
        self.params = plant_parameters_from_node(self)
        self.mounting, self.plane = mounting_from_node(
            self, self.params.length, self.params.gravity
        )
        self.dt = self.params.sample_period
        self.dt_ns = int(round(self.dt * 1e9))
        self.lockstep = g('lockstep')
        self.wait_for_controller = self.lockstep or g('wait_for_controller')
        self.max_samples = int(g('max_samples'))
        self.fault_config = fault_config_from_node(self)
        self.faults = (
            FaultModel(self.fault_config, self.dt, seed=int(g('faults.seed')))
            if self.fault_config.active
            else None
        )
        self.plant = FlexiblePendulum(self.params, seed=int(g('seed')))
        self.plant.reset(tilt=float(g('initial_tilt')))
        self.disturbance = Schedule(0.0)

        noise = self.params.imu.noise_variance if not self.params.imu.ideal else (0.0,) * 3
        # reliable (REP 2003: reliable and best-effort readers can connect); a user may trade
        # that for a cheaper publish: qos_overrides./imu.publisher.reliability: best_effort
        overridable = QoSOverridingOptions.with_default_policies()
        self.imu_pub = self.create_publisher(
            Imu, 'imu', RELIABLE, qos_overriding_options=overridable
        )
        self._imu_out = _ImuWriter(self.imu_pub, g('frame_id'), self.mounting, noise)
        self._ideal_out = None
        if g('publish_ideal'):
            self.ideal_pub = self.create_publisher(Imu, 'imu_ideal', BUFFERED_QOS)
            self._ideal_out = _ImuWriter(self.ideal_pub, g('frame_id'), self.mounting, (0.0,) * 3)
        self.clock_pub = (
            self.create_publisher(ClockMsg, '/clock', RELIABLE) if self.lockstep else None
        )
        self._read_command = CommandReader(self.plane).read  # raw: no message object per sample
        self.command_sub = self.create_subscription(
            WrenchStamped, 'command', self._on_command, BUFFERED_QOS, raw=True
        )
        self.create_subscription(WrenchStamped, 'disturbance', self._on_disturbance, SCHEDULE_QOS)

        self.k = -1  # index of the last published sample
        self.stamp_ns = None  # its stamp
        self.deadman = CommandDeadman(g('command_timeout'), g('command_timeout_action'))
        self.applied_torque = 0.0  # N·m, the torque applied over the current sample
        self.warnings = LogLimiter()
        self.finished = Future()  # done when max_samples were run
        self.hold_at = None  # in-process tests: do not publish sample `hold_at` yet
        self.recorder = None  # in-process tests: a Recorder
        # called (topic, stamp ns, serialised message, (φ_m, φ̇_m, a_m)) with every message sent
        # on imu and imu_ideal: a node of the same process takes the samples without DDS
        # (MetricsNode.take_samples_from)
        self.sample_listeners = []
        self._d = 0.0  # disturbance over the current sample
        self._y = self._y_ideal = None
        self._start_ns = self._stamp0_ns = None  # real time: steady / ROS time of sample 0
        self._reset_statistics()

        self.steady = Clock(clock_type=ClockType.STEADY_TIME)
        if self.lockstep:
            period, callback = min(0.01, g('lockstep_resend_timeout')), self._lockstep_watchdog
        else:
            period, callback = self.dt, self._tick
        self._timer = self.create_timer(period, callback, clock=self.steady)
        self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self._diag_stats = dict(self.stats)
        self.create_timer(g('diagnostics_period'), self._publish_diagnostics, clock=self.steady)
        if g('max_command_publishers'):
            self.create_timer(
                PUBLISHER_CHECK_PERIOD_S, self._check_command_publishers, clock=self.steady
            )
        self.get_logger().info(
            f'plant: {"lockstep" if self.lockstep else "real-time"} at {1 / self.dt:.0f} Hz, '
            f'plane {self.plane}, IMU axis {self.mounting.axis} sign {self.mounting.sign:+d}, '
            f'{"ideal" if self.params.imu.ideal else "noisy"} IMU'
            + (', waiting for a controller' if self.wait_for_controller else '')
        )

    def _reset_statistics(self):
        # loop statistics (steady clock)
        self.stats = {
            'samples': 0,
            'deadline_misses': 0,
            'late_commands': 0,
            'unmatched_commands': 0,
            'resends': 0,
            'rejected_commands': 0,
            'rejected_undecodable': 0,  # bytes on command that are no WrenchStamped
            'ignored_commands': 0,  # commands that came while several publishers were on
            'command_publisher_conflicts': 0,
            'not_published': 0,  # samples the fault model dropped (or still delays)
            'skipped': 0,  # real time: samples simulated but not published (MAX_CATCH_UP)
        }
        self._last_msg = None  # the last IMU message published, serialised (lockstep resend)
        # bounded (long runs): the last STATS_WINDOW publish instants and latencies
        self._publish_ns = _Ring(STATS_WINDOW)  # steady-clock publish instants (for jitter)
        self._delay_ns = _Ring(STATS_WINDOW)  # real time: publish instant − sample instant
        self._latency_ns = _Ring(STATS_WINDOW)  # publish → matching command (steady clock)
        self._published = 0
        self._first_publish_ns = self._last_publish_ns = None
        self._sent_at = {}  # stamp → [steady ns, answered, sample index], last ANSWER_WINDOW
        self._sent_order = deque()  # their stamps, oldest first
        self._max_abs_phi = 0.0  # largest |φ_m| (ideal) so far, rad
        self._first_answered = None  # index of the first answered sample
        self._answered_count = 0  # samples whose command came (on time or late)
        self._answered = True
        self._last_progress = time.monotonic()

    # ---- publishing -------------------------------------------------------------------------
    def _publish_sample(self, stamp_ns, publish=True):
        """
        Measure sample k = self.k + 1 at ``stamp_ns`` and publish it.

        With faults, publish what the fault model lets out now; with ``publish`` false
        (real time, too far behind) ``imu`` skips the sample (``imu_ideal`` still carries it).
        Returns whether an ``imu`` message was published.
        """
        k = self.k + 1
        self._d = d = float(self.disturbance.at(stamp_ns))
        self._y_ideal, self._y = self.plant.measure(d)
        phi = abs(float(self._y_ideal[0]))
        if not phi <= self._max_abs_phi:  # (NaN too)
            self._max_abs_phi = phi
        if self.clock_pub is not None:
            self.clock_pub.publish(ClockMsg(clock=ns_to_stamp(stamp_ns)))
        self.k = k
        if not publish:
            due = ()
            self.stats['skipped'] += 1
        elif self.faults is None:
            due = ((k, (stamp_ns, self._y)),)
        else:
            sent = self.faults.apply(k, self._y)
            due = self.faults.delayed(k, None if sent is None else (stamp_ns, sent))
            if not due:
                self.stats['not_published'] += 1
        for j, (out_ns, y_out) in due:
            self.stamp_ns = out_ns
            self._answered = False
            now = time.monotonic_ns()
            self._sent_at[out_ns] = [now, False, j]
            self._sent_order.append(out_ns)
            if len(self._sent_order) > ANSWER_WINDOW:
                del self._sent_at[self._sent_order.popleft()]
            self._last_msg = self._imu_out.publish(out_ns, y_out)
            self._note_publish(now)
            for listener in self.sample_listeners:
                listener('imu', out_ns, self._last_msg, self._imu_out.values)
        if not due:
            self._answered = True  # nothing to answer: no deadline to miss
        if self._ideal_out is not None:  # every sample: the measures need them all
            data = self._ideal_out.publish(stamp_ns, self._y_ideal)
            for listener in self.sample_listeners:
                listener('imu_ideal', stamp_ns, data, self._ideal_out.values)
        if self.recorder is not None:
            self.recorder.sample(k, stamp_ns, self.plant.x, self._y_ideal, self._y, d)
        self.stats['samples'] = k + 1
        return bool(due)

    def _note_publish(self, now):
        self._publish_ns.append(now)
        if self._start_ns is not None:
            self._delay_ns.append(now - self._start_ns - self.k * self.dt_ns)
        self._published += 1
        if self._first_publish_ns is None:
            self._first_publish_ns = now
        self._last_publish_ns = now

    def _advance(self, now_ns):
        """Apply the deadman's torque at ``now_ns`` over the current sample (k → k+1)."""
        was_timed_out = self.deadman.timed_out
        self.applied_torque = u = self.deadman.applied(now_ns)
        if self.deadman.timed_out and not was_timed_out:
            action = 'zero torque' if self.deadman.action == 'zero' else 'the last command'
            self._warn(
                f'command timeout: no command for {self.deadman.age(now_ns):.3f} s; '
                f'applying {action}'
            )
            self._publish_diagnostics()
        if self.recorder is not None:
            self.recorder.command(self.k, u)
        self.plant.step(u, self._d)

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
            if not self._answered and self._first_answered is not None:
                # counted from the first answered sample on (discovery may drop the first ones)
                self.stats['deadline_misses'] += 1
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
        timeout = self.get_parameter('lockstep_resend_timeout').value
        if not self._answered and time.monotonic() - self._last_progress > timeout:
            # the sample or its answer was lost (e.g. before discovery completed): send again
            self.stats['resends'] += 1
            self._last_progress = time.monotonic()
            self.imu_pub.publish(self._last_msg)

    def release(self):
        """In-process tests: continue a lockstep run held at ``hold_at``."""
        if self.k >= 0 and self._answered and not self.finished.done():
            self._lockstep_next()

    @property
    def answered(self) -> bool:
        """Whether the command answering the last published sample has come back."""
        return self._answered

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
            if self.k < 0 or stamp != self.stamp_ns or self._answered:
                self.stats['unmatched_commands'] += 1
                return
            self._answered = True
            self._note_answer(stamp)
            now = self._deadman_now()
            self._receive(u, now)
            self._advance(now)
            self._lockstep_next()
            return
        sent = self._sent_at.get(stamp)
        if sent is not None and not sent[1]:
            if stamp == self.stamp_ns:
                self._answered = True
            else:
                self.stats['late_commands'] += 1  # arrived after the next sample went out
            self._note_answer(stamp)
        elif sent is None:
            self.stats['unmatched_commands'] += 1  # e.g. the controller's timeout command
        self._receive(u, time.monotonic_ns())

    def _receive(self, u, now_ns):
        if not self.deadman.receive(u, now_ns):
            self.stats['ignored_commands'] += 1

    def _note_answer(self, stamp):
        sent = self._sent_at[stamp]
        sent[1] = True
        self._latency_ns.append(time.monotonic_ns() - sent[0])
        self._answered_count += 1
        if self._first_answered is None:
            self._first_answered = sent[2]

    def _on_disturbance(self, msg):
        d = get_torque(msg, self.plane)
        if not math.isfinite(d):
            self.get_logger().warn('disturbance: ignoring a non-finite torque')
            return
        self.disturbance.add(stamp_to_ns(msg.header.stamp), d)

    # ---- actuator safety: second command publisher, diagnostics ------------------------------
    def _warn(self, text):
        line = self.warnings(text)
        if line is not None:
            self.get_logger().warn(line)

    def _check_command_publishers(self):
        """Apply the timeout action while more than ``max_command_publishers`` publish commands."""
        limit = self.get_parameter('max_command_publishers').value
        count = self.command_sub.get_publisher_count()
        topic = self.command_sub.topic_name
        if count > limit and not self.deadman.conflict:
            names = sorted(
                quoted(f'{i.node_namespace.rstrip("/")}/{i.node_name}')
                for i in self.get_publishers_info_by_topic(topic)
            )
            self.deadman.set_conflict(
                cut_line(
                    f'{count} publishers on {topic} ({", ".join(names[:4])}; at most {limit} '
                    f'allowed): commands ignored, {self.deadman.action} torque'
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
        deadman = self.deadman
        delta = {k: v - self._diag_stats.get(k, 0) for k, v in self.stats.items()}
        self._diag_stats = dict(self.stats)
        rejected = delta['rejected_undecodable'] + delta['rejected_commands']
        if deadman.conflict:
            level, message = DiagnosticStatus.ERROR, deadman.conflict
        elif deadman.timed_out:
            level, message = DiagnosticStatus.ERROR, f'command timeout ({deadman.action})'
        elif rejected:
            level, message = DiagnosticStatus.WARN, f'{rejected} commands rejected'
        else:
            level, message = DiagnosticStatus.OK, 'applying commands'
        values = {
            'applied_torque_nm': f'{self.applied_torque:.4f}',
            'last_command_nm': f'{deadman.command:.4f}',
            'command_age_s': f'{deadman.age(self._deadman_now()):.4f}',
            'command_timeouts': str(deadman.timeouts),
            'command_timed_out': str(deadman.timed_out),
            'command_age_at_timeout_s': f'{deadman.age_at_timeout:.5f}',
            'command_timeout_s': f'{deadman.timeout:g}',
            'command_timeout_action': deadman.action,
            'command_publishers': str(self.command_sub.get_publisher_count()),
            'samples': str(self.stats['samples']),
            **{k: str(self.stats[k]) for k in (
                'rejected_undecodable', 'rejected_commands', 'ignored_commands',
                'command_publisher_conflicts', 'unmatched_commands', 'late_commands',
            )},
        }
        status = DiagnosticStatus(
            name=DIAGNOSTIC_NAME, hardware_id='flexbalance_plant', level=level, message=message
        )
        status.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        return status

    def _publish_diagnostics(self):
        for line in self.warnings.flush():
            self.get_logger().warn(line)
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status = [self.diagnostics()]
        self.diag_pub.publish(arr)

    # ---- statistics -------------------------------------------------------------------------
    def stats_summary(self) -> dict:
        """
        Return counts, publish rate, period jitter and IMU→command latency.

        Times in µs on the steady clock: ``period_*`` and ``jitter_*`` (``|period − T_s|``) of
        the publish instants, ``publish_delay_*`` (real time: publish instant − the sample's
        instant ``t_0 + k·T_s``, the age of a sample when it goes out), ``latency_*`` (publish
        → matching command back).  ``publish_rate_hz``: IMU messages per second.
        """
        out = dict(self.stats)
        out['command_timeouts'] = self.deadman.timeouts
        periods = np.diff(self._publish_ns.values().astype(float)) / 1e3
        out['published'] = self._published
        if self._published > 1:
            span = (self._last_publish_ns - self._first_publish_ns) * 1e-9
            out['publish_rate_hz'] = (self._published - 1) / span if span > 0 else math.nan
        if len(periods):
            jitter = np.abs(periods - self.dt * 1e6)
            out.update(
                period_median_us=float(np.median(periods)),
                period_p99_us=float(np.percentile(periods, 99)),
                period_max_us=float(np.max(periods)),
                jitter_median_us=float(np.median(jitter)),
                jitter_p99_us=float(np.percentile(jitter, 99)),
                jitter_max_us=float(np.max(jitter)),
            )
        for name, ring in (('latency', self._latency_ns), ('publish_delay', self._delay_ns)):
            values = ring.values().astype(float) / 1e3
            if len(values):
                out.update(
                    {
                        f'{name}_median_us': float(np.median(values)),
                        f'{name}_p99_us': float(np.percentile(values, 99)),
                        f'{name}_max_us': float(np.max(values)),
                    }
                )
        out['commands_answered'] = self._answered_count
        # from the first answered sample on (discovery may drop the very first ones), a sample
        # whose command never came is lost, except the last ones, still in flight when the
        # statistics are taken; with no answer at all, every sample is
        first = self._first_answered
        unpublished = self.stats['not_published'] + self.stats['skipped']
        since = time.monotonic_ns() - int(IN_FLIGHT_S * 1e9)
        in_flight = sum(1 for t, done, _ in self._sent_at.values() if not done and t > since)
        out['samples_in_flight'] = in_flight
        out['samples_lost'] = (
            out['samples']
            if first is None
            else max(
                0, out['samples'] - first - unpublished - self._answered_count - in_flight
            )
        )
        out['lockstep'] = self.lockstep
        out['max_abs_phi_deg'] = math.degrees(self._max_abs_phi)
        out['final_phi_deg'] = math.degrees(float(self._y_ideal[0])) if self.k >= 0 else 0.0
        return out

    def write_stats(self):
        path = self.get_parameter('stats_file').value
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


class Recorder:
    """In-memory record of a run (in-process tests and demo): one row per sample."""

    def __init__(self, n_max: int):
        self.t_ns = np.zeros(n_max, dtype=np.int64)
        self.x = np.full((n_max, 9), np.nan)
        self.y_ideal = np.full((n_max, 3), np.nan)
        self.y = np.full((n_max, 3), np.nan)
        self.d = np.full(n_max, np.nan)
        self.u = np.full(n_max, np.nan)
        self.n = 0

    def sample(self, k, stamp_ns, x, y_ideal, y, d):
        if k < len(self.t_ns):
            self.t_ns[k], self.x[k], self.y_ideal[k], self.y[k], self.d[k] = (
                stamp_ns,
                x,
                y_ideal,
                y,
                d,
            )
            self.n = max(self.n, k + 1)

    def command(self, k, u):
        if 0 <= k < len(self.u):
            self.u[k] = u


def main(args=None) -> int:
    """Run the ``plant`` executable; return the exit code."""
    return run_nodes([PlantNode], args=args, name='plant')


if __name__ == '__main__':
    raise SystemExit(main())
