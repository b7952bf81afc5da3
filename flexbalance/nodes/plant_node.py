"""
``plant`` node: the simulated flexible pendulum with its IMU, as a robot would appear on ROS.

Per sample ``k`` (the offline simulator's order, :mod:`flexbalance.simulation.simulator`)::

    y_ideal[k], y[k] = IMU(x[k], d[k])            published on `imu` (and `imu_ideal`)
    u[k]             = command answering sample k  (held: the latest command received)
    x[k+1]           = plant(x[k], u[k], d[k])

Real-time mode: a steady-clock timer at ``sample_period`` advances the plant with the latest
command and publishes; commands that did not answer the previous sample in time are counted.
Lockstep mode: sample ``k+1`` is computed only when the command stamped with sample ``k``'s
stamp arrived; stamps are simulated time ``k·T_s`` (also published on ``/clock``), so a run is
deterministic and as fast as the loop allows.

Fault injection (``faults.*`` parameters, all off by default; :class:`flexbalance.safety.FaultModel`):
dropped samples (random and bursts), extra latency (real time: the message of sample j goes
out L samples later; lockstep: likewise, and the plant advances with the held command while
nothing is due), a bias step, a noise burst and a stuck sensor — seeded, so the offline
:func:`flexbalance.simulation.faults.simulate_with_faults` runs the same faults.

Topics: publishes ``imu``, ``imu_ideal`` (sensor_msgs/Imu), ``/clock`` (lockstep);
subscribes ``command``, ``disturbance`` (geometry_msgs/WrenchStamped).  See docs/NODES.md.
"""

from __future__ import annotations

import math
import time

from geometry_msgs.msg import WrenchStamped
import numpy as np
from rcl_interfaces.msg import ParameterType
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.task import Future
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import Imu

from .ros_params import (
    declare_mounting_parameters,
    declare_plant_parameters,
    descriptor,
    fill_imu_message,
    get_torque,
    mounting_from_node,
    ns_to_stamp,
    plant_parameters_from_node,
    Schedule,
    stamp_to_ns,
)
from .runner import run_nodes
from ..imu_frames import encode
from ..model.plant import FlexiblePendulum
from ..report.files import write_json_atomic
from ..simulation.fault_injection import FaultConfig, FaultModel

RELIABLE = QoSProfile(
    depth=10, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST
)
SCHEDULE_QOS = QoSProfile(
    depth=1000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST
)


STATS_WINDOW = 1 << 17  # samples kept for jitter/latency percentiles (≈ 2 min at 1 kHz)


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


class PlantNode(Node):
    """
    Simulated flexible pendulum publishing ``sensor_msgs/Imu``.

    Keyword arguments go to :class:`rclpy.node.Node` (``context``, ``parameter_overrides``,
    ``cli_args``...).
    """

    def __init__(self, **kwargs):
        super().__init__('plant', **kwargs)
        P, B, S, I = (
            ParameterType.PARAMETER_DOUBLE,
            ParameterType.PARAMETER_BOOL,
            ParameterType.PARAMETER_STRING,
            ParameterType.PARAMETER_INTEGER,
        )
        declare_plant_parameters(self)
        declare_mounting_parameters(self)
        self.declare_parameter('seed', 0, descriptor('IMU noise seed', read_only=True, type_=I))
        self.declare_parameter(
            'lockstep',
            False,
            descriptor(
                'advance one sample only when the command for the previous one arrived; stamps are '
                'simulated time, published on /clock',
                read_only=True,
                type_=B,
            ),
        )
        self.declare_parameter(
            'lockstep_resend_timeout',
            0.2,
            descriptor(
                'lockstep: republish the current sample if its command has not come back after this '
                'long (wall time)',
                's',
                0.001,
                60.0,
                read_only=True,
                type_=P,
            ),
        )
        self.declare_parameter(
            'initial_tilt',
            0.0,
            descriptor(
                'initial rigid angle phi(0), at rest', 'rad', -0.5, 0.5, read_only=True, type_=P
            ),
        )
        self.declare_parameter(
            'frame_id',
            'imu_link',
            descriptor('header.frame_id of the Imu messages', read_only=True, type_=S),
        )
        self.declare_parameter(
            'publish_ideal',
            True,
            descriptor(
                'also publish the noise-free IMU signals on imu_ideal (for measures)',
                read_only=True,
                type_=B,
            ),
        )
        self.declare_parameter(
            'max_samples',
            0,
            descriptor(
                'stop after this many samples (0 = run until shut down)',
                '',
                0,
                2**62,
                read_only=True,
                type_=I,
            ),
        )
        self.declare_parameter(
            'stats_file',
            '',
            descriptor(
                'write loop statistics (JSON) here when stopping; empty = no file',
                read_only=True,
                type_=S,
            ),
        )

        fd = FaultConfig()
        self.declare_parameter(
            'faults.seed',
            0,
            descriptor('seed of the random drops and noise bursts', read_only=True, type_=I),
        )
        for name, unit, text in (
            ('drop_probability', '', 'probability of dropping each IMU sample'),
            ('burst_probability', '', 'probability per sample that a drop burst starts'),
            ('latency', 's', 'extra delay of every IMU message (whole samples)'),
            ('bias_time', 's', 'time of a sensor bias step (< 0 = never)'),
            ('noise_time', 's', 'start of a noise burst (< 0 = never)'),
            ('noise_duration', 's', 'length of the noise burst'),
            ('stuck_time', 's', 'time the sensor freezes at its value (< 0 = never)'),
            ('stuck_duration', 's', 'how long it stays stuck'),
        ):
            self.declare_parameter(
                f'faults.{name}',
                float(getattr(fd, name)),
                descriptor(text, unit, read_only=True, type_=P),
            )
        self.declare_parameter(
            'faults.burst_length',
            0,
            descriptor('samples per drop burst', 'samples', 0, 10**9, read_only=True, type_=I),
        )
        for name, text in (
            ('bias', 'bias step added to (phi_m, dphi_m, a_m)'),
            ('noise_std', 'std of the noise burst on (phi_m, dphi_m, a_m)'),
        ):
            self.declare_parameter(
                f'faults.{name}',
                [0.0, 0.0, 0.0],
                descriptor(
                    text,
                    'rad, rad/s, m/s²',
                    read_only=True,
                    type_=ParameterType.PARAMETER_DOUBLE_ARRAY,
                ),
            )

        self.params = plant_parameters_from_node(self)
        self.mounting, self.plane = mounting_from_node(
            self, self.params.length, self.params.gravity
        )
        self.dt = self.params.sample_period
        self.dt_ns = int(round(self.dt * 1e9))
        self.lockstep = self.get_parameter('lockstep').value
        self.frame_id = self.get_parameter('frame_id').value
        self.max_samples = int(self.get_parameter('max_samples').value)
        self._noise_var = (
            self.params.imu.noise_variance if not self.params.imu.ideal else (0.0, 0.0, 0.0)
        )

        gp = lambda name: self.get_parameter(f'faults.{name}').value  # noqa: E731
        self.fault_config = FaultConfig(
            drop_probability=gp('drop_probability'),
            burst_probability=gp('burst_probability'),
            burst_length=int(gp('burst_length')),
            latency=gp('latency'),
            bias_time=gp('bias_time'),
            bias=tuple(gp('bias')),
            noise_time=gp('noise_time'),
            noise_duration=gp('noise_duration'),
            noise_std=tuple(gp('noise_std')),
            stuck_time=gp('stuck_time'),
            stuck_duration=gp('stuck_duration'),
        )
        self.faults = (
            FaultModel(self.fault_config, self.dt, seed=int(gp('seed')))
            if self.fault_config.active
            else None
        )
        self.plant = FlexiblePendulum(self.params, seed=int(self.get_parameter('seed').value))
        self.plant.reset(tilt=float(self.get_parameter('initial_tilt').value))
        self.disturbance = Schedule(0.0)

        self.imu_pub = self.create_publisher(Imu, 'imu', RELIABLE)
        self.ideal_pub = (
            self.create_publisher(Imu, 'imu_ideal', RELIABLE)
            if self.get_parameter('publish_ideal').value
            else None
        )
        self.clock_pub = (
            self.create_publisher(ClockMsg, '/clock', RELIABLE) if self.lockstep else None
        )
        self.command_sub = self.create_subscription(
            WrenchStamped, 'command', self._on_command, RELIABLE
        )
        self.create_subscription(WrenchStamped, 'disturbance', self._on_disturbance, SCHEDULE_QOS)

        self.k = -1  # index of the last published sample
        self.stamp_ns = None  # its stamp
        self.command = 0.0  # held command (N·m)
        self.finished = Future()  # done when max_samples were run
        self.hold_at = None  # in-process tests: do not publish sample `hold_at` yet
        self.recorder = None  # in-process tests: a _Recorder
        self._d = 0.0  # disturbance over the current sample
        self._y = self._y_ideal = None
        # loop statistics (steady clock)
        self.stats = {
            'samples': 0,
            'deadline_misses': 0,
            'late_commands': 0,
            'unmatched_commands': 0,
            'resends': 0,
            'rejected_commands': 0,
            'not_published': 0,
        }  # samples the fault model dropped (or still delays)
        self._last_msg = None  # the last IMU message published (lockstep resend)
        # bounded (long runs): the last STATS_WINDOW publish instants and latencies
        self._publish_ns = _Ring(STATS_WINDOW)  # steady-clock publish instants (for jitter)
        self._latency_ns = _Ring(STATS_WINDOW)  # publish → matching command (steady clock)
        self._sent_at = {}  # stamp → [steady ns, answered], last few samples
        self._first_answered = None  # index of the first answered sample
        self._answered_count = 0  # samples whose command came (on time or late)
        self._answered = True
        self._last_progress = time.monotonic()

        self.steady = Clock(clock_type=ClockType.STEADY_TIME)
        if self.lockstep:
            self._timer = self.create_timer(
                min(0.01, self.get_parameter('lockstep_resend_timeout').value),
                self._lockstep_watchdog,
                clock=self.steady,
            )
        else:
            self._timer = self.create_timer(self.dt, self._tick, clock=self.steady)
        self.get_logger().info(
            f'plant: {"lockstep" if self.lockstep else "real-time"} at {1 / self.dt:.0f} Hz, plane '
            f'{self.plane}, IMU axis {self.mounting.axis} sign {self.mounting.sign:+d}, '
            f'{"ideal" if self.params.imu.ideal else "noisy"} IMU'
        )

    # ---- publishing -------------------------------------------------------------------------
    def _imu_msg(self, y, stamp, noise_var):
        msg = Imu()
        msg.header.stamp = stamp
        msg.header.frame_id = self.frame_id
        fill_imu_message(msg, encode(y, self.mounting, noise_var))
        return msg

    def _publish_sample(self, stamp_ns):
        """
        Measure sample k = self.k + 1 at ``stamp_ns`` and publish it (or, with faults, what
        the fault model lets out now).  Returns whether an IMU message was published.
        """
        k = self.k + 1
        self._d = float(self.disturbance.at(stamp_ns))
        self._y_ideal, self._y = self.plant.measure(self._d)
        stamp = ns_to_stamp(stamp_ns)
        if self.clock_pub is not None:
            self.clock_pub.publish(ClockMsg(clock=stamp))
        self.k = k
        if self.faults is None:
            due = [(k, (stamp_ns, self._y))]
        else:
            sent = self.faults.apply(k, self._y)
            due = self.faults.delayed(k, None if sent is None else (stamp_ns, sent))
        for j, (out_ns, y_out) in due:
            msg = self._imu_msg(y_out, ns_to_stamp(out_ns), self._noise_var)
            self.stamp_ns = out_ns
            self._answered = False
            now = time.monotonic_ns()
            self._sent_at[out_ns] = [now, False, j]
            if len(self._sent_at) > 16:
                self._sent_at.pop(next(iter(self._sent_at)))
            self._last_msg = msg
            self.imu_pub.publish(msg)
            self._publish_ns.append(now)
        if not due:
            self.stats['not_published'] += 1
            self._answered = True  # nothing to answer: no deadline to miss
        if self.ideal_pub is not None:
            self.ideal_pub.publish(self._imu_msg(self._y_ideal, stamp, (0.0, 0.0, 0.0)))
        if self.recorder is not None:
            self.recorder.sample(k, stamp_ns, self.plant.x, self._y_ideal, self._y, self._d)
        self.stats['samples'] = k + 1
        return bool(due)

    def _advance(self, u):
        """Apply ``u`` over the current sample (k → k+1)."""
        if self.recorder is not None:
            self.recorder.command(self.k, u)
        self.plant.step(u, self._d)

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
        if self._done():
            return
        if self.k < 0 and not self._peers_ready():
            return  # start the loop when a controller is connected
        if self.k >= 0:
            if not self._answered and self._first_answered is not None:
                # counted from the first answered sample on (discovery may drop the first ones)
                self.stats['deadline_misses'] += 1
            self._advance(self.command)
        self._publish_sample(self.get_clock().now().nanoseconds)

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
            # nothing due (dropped or still delayed): the plant goes on with the held command
            self._advance(self.command)

    # ---- subscriptions ----------------------------------------------------------------------
    def _on_command(self, msg):
        u = get_torque(msg, self.plane)
        if not math.isfinite(u):
            self.stats['rejected_commands'] += 1
            return
        stamp = stamp_to_ns(msg.header.stamp)
        if self.lockstep:
            if self.k < 0 or stamp != self.stamp_ns or self._answered:
                self.stats['unmatched_commands'] += 1
                return
            self._answered = True
            self._note_answer(stamp)
            self.command = u
            self._advance(u)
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
        self.command = u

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

    # ---- statistics -------------------------------------------------------------------------
    def stats_summary(self) -> dict:
        """Counts, publish-period jitter and IMU→command latency (µs, steady clock)."""
        out = dict(self.stats)
        periods = np.diff(self._publish_ns.values().astype(float)) / 1e3
        lat = self._latency_ns.values().astype(float) / 1e3
        if len(periods):
            jitter = np.abs(periods - self.dt * 1e6)
            out.update(
                period_median_us=float(np.median(periods)),
                jitter_median_us=float(np.median(jitter)),
                jitter_p99_us=float(np.percentile(jitter, 99)),
                jitter_max_us=float(np.max(jitter)),
            )
        if len(lat):
            out.update(
                latency_median_us=float(np.median(lat)),
                latency_p99_us=float(np.percentile(lat, 99)),
                latency_max_us=float(np.max(lat)),
            )
        out['commands_answered'] = self._answered_count
        # from the first answered sample on (discovery may drop the very first ones), a sample
        # whose command never came is lost; with no answer at all, every sample is
        first = self._first_answered
        last = 1 if self._answered else 0  # the last sample may still be in flight: not counted
        out['samples_lost'] = (
            out['samples']
            if first is None
            else max(
                0,
                (out['samples'] - 1 - first - self.stats['not_published'])
                - (self._answered_count - last),
            )
        )
        out['lockstep'] = self.lockstep
        return out

    def write_stats(self):
        path = self.get_parameter('stats_file').value
        if path:
            write_json_atomic(path, self.stats_summary())

    def destroy_node(self):
        if not self.finished.done():
            try:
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
