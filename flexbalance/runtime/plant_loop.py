"""
The plant node's policy, pure: its settings, sample loop, bookkeeping and actuator status.

:class:`PlantLoop` is the loop of one simulated sample — measure, the fault model's say on what
goes out, the deadman's torque, the step — in the offline simulator's order
(:mod:`flexbalance.simulation.simulator`); the node publishes what it returns.

:class:`LoopMonitor` keeps what a run of the loop needs counted — samples sent, commands
matched to them (on time, late, unmatched), publish instants and latencies in fixed-size rings
(constant memory however long the run) — and turns it into the statistics of the node's stats
file (:meth:`LoopMonitor.summary`).  :func:`actuator_status` is the ``flexbalance/plant``
status of the command deadman (:class:`~flexbalance.safety.checks.CommandDeadman`).
:class:`Recorder` keeps a run in memory (in-process tests, demo).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
import math
import time

import numpy as np

from .status import ERROR, OK, percentile_values, Status, WARN
from ..errors import ParameterError
from ..safety.checks import COMMAND_TIMEOUT, COMMAND_TIMEOUT_ACTIONS
from ..safety.sources import source_switch_param, trusted_source_param
from ..units import param

STATS_WINDOW = 1 << 17  # samples kept for the period and latency percentiles
ANSWER_WINDOW = 1000  # real time: a command this many samples late still counts as an answer
IN_FLIGHT_S = 0.2  # unanswered samples this recent when the statistics are taken are not lost
COUNTERS = (
    'samples',
    'deadline_misses',
    'late_commands',
    'unmatched_commands',
    'resends',
    'rejected_commands',
    'rejected_undecodable',  # bytes on command that are no WrenchStamped
    'ignored_commands',  # commands that came while several publishers were on
    'command_publisher_conflicts',
    'foreign_commands',  # commands of a publisher other than the trusted commander: dropped
    'source_switches',
    'not_published',  # samples the fault model dropped (or still delays)
    'skipped',  # real time: samples simulated but not published (MAX_CATCH_UP)
)
# the disturbance topic: values not finite or beyond the bound (safety.inputs), and changes
# the full schedule dropped
INPUT_COUNTERS = ('rejected_disturbances',)


@dataclass(frozen=True)
class PlantNodeSettings:
    """The plant node's own parameters (the physical ones and ``faults.*`` aside)."""

    seed: int = param(0, '', 'IMU noise seed')
    lockstep: bool = param(
        False, '', 'advance one sample only when the command for the previous one arrived; '
        'stamps are simulated time, published on /clock'
    )
    wait_for_controller: bool = param(
        False, '', 'real time: start publishing only once a controller is connected (imu '
        'subscribed, command published); lockstep always waits'
    )
    lockstep_resend_timeout: float = param(
        0.2, 's', 'lockstep: republish the current sample if its command has not come back '
        'after this long (wall time)', 0.001, 60.0
    )
    initial_tilt: float = param(0.0, 'rad', 'initial rigid angle phi(0), at rest', -0.5, 0.5)
    frame_id: str = param('imu_link', '', 'header.frame_id of the Imu messages')
    publish_ideal: bool = param(
        True, '', 'also publish the noise-free IMU signals on imu_ideal (for measures)'
    )
    max_samples: int = param(
        0, '', 'stop after this many samples (0 = run until shut down)', 0, 2**62
    )
    command_timeout: float = param(
        COMMAND_TIMEOUT, 's', 'deadman: a command older than this is no longer applied '
        '(command_timeout_action); steady time, lockstep: simulated time', 0.0005, 10.0
    )
    command_timeout_action: str = param(
        'zero', '', 'torque applied once the latest command is older than command_timeout: '
        'zero | hold'
    )
    command_source: str = trusted_source_param('commander', 'Commands')
    command_source_timeout: float = source_switch_param('commander')
    max_command_publishers: int = param(
        1, '', 'only where the per-sample source check is unavailable: more publishers than '
        'this on command: commands ignored, command_timeout_action (0 = not checked)', 0, 1000
    )
    diagnostics_period: float = param(
        1.0, 's', 'period of the flexbalance/plant status on /diagnostics', 0.05, 60.0
    )
    stats_file: str = param(
        '', '', 'write loop statistics (JSON) here when stopping; empty = no file'
    )

    def __post_init__(self):
        if self.command_timeout_action not in COMMAND_TIMEOUT_ACTIONS:
            raise ParameterError(
                f'command_timeout_action: expected one of {COMMAND_TIMEOUT_ACTIONS}, got '
                f'{self.command_timeout_action!r}'
            )


class Ring:
    """Fixed-size int64 ring buffer: constant memory however long the run."""

    def __init__(self, size):
        self._buf = np.zeros(size, dtype=np.int64)
        self._n = 0

    def append(self, value):
        """Keep ``value`` (the oldest one goes once the ring is full)."""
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


class LoopMonitor:
    """
    The bookkeeping of one run of the plant's loop (steady-clock ns throughout).

    Parameters
    ----------
    dt_ns : int
        The sample period.

    Attributes
    ----------
    counts : dict
        :data:`COUNTERS` → int.
    answered : bool
        Whether the command answering the last sample sent has come.

    """

    def __init__(self, dt_ns: int):
        self.dt_ns = dt_ns
        self.counts = dict.fromkeys(COUNTERS + INPUT_COUNTERS, 0)
        self.answered = True
        self._publish_ns = Ring(STATS_WINDOW)  # publish instants (for the period)
        self._delay_ns = Ring(STATS_WINDOW)  # real time: publish instant − sample instant
        self._latency_ns = Ring(STATS_WINDOW)  # publish → matching command
        self._published = 0
        self._first_publish_ns = self._last_publish_ns = None
        self._sent_at = {}  # stamp → [ns, answered, sample index], the last ANSWER_WINDOW
        self._sent_order = deque()  # their stamps, oldest first
        self._max_abs_phi = 0.0  # largest |φ_m| (ideal) so far, rad
        self._first_answered = None  # index of the first answered sample
        self._answered_count = 0  # samples whose command came (on time or late)
        self.stamp_ns = None  # the stamp of the last sample sent

    def observe(self, phi: float) -> None:
        """Note the sample's ideal angle (rad) for the largest |φ| of the run."""
        phi = abs(phi)
        if not phi <= self._max_abs_phi:  # (NaN too)
            self._max_abs_phi = phi

    def sent(self, stamp_ns: int, now_ns: int, k: int, delay_ns=None) -> None:
        """Note sample ``k`` sent with ``stamp_ns`` at ``now_ns`` (``delay_ns``: its age)."""
        self.stamp_ns = stamp_ns
        self.answered = False
        self._sent_at[stamp_ns] = [now_ns, False, k]
        self._sent_order.append(stamp_ns)
        if len(self._sent_order) > ANSWER_WINDOW:
            del self._sent_at[self._sent_order.popleft()]
        self._publish_ns.append(now_ns)
        if delay_ns is not None:
            self._delay_ns.append(delay_ns)
        self._published += 1
        if self._first_publish_ns is None:
            self._first_publish_ns = now_ns
        self._last_publish_ns = now_ns

    def nothing_due(self) -> None:
        """Note that no sample went out (dropped, delayed, skipped): no deadline to miss."""
        self.answered = True

    def tick_missed(self) -> None:
        """Note a sample advanced before its command came (real time)."""
        if not self.answered and self._first_answered is not None:
            # counted from the first answered sample on (discovery may drop the first ones)
            self.counts['deadline_misses'] += 1

    def lockstep_answer(self, stamp_ns: int, now_ns: int, started: bool) -> bool:
        """Return whether a command stamped ``stamp_ns`` answers the pending sample (lockstep)."""
        if not started or stamp_ns != self.stamp_ns or self.answered:
            self.counts['unmatched_commands'] += 1
            return False
        self.answered = True
        self._note_answer(stamp_ns, now_ns)
        return True

    def realtime_answer(self, stamp_ns: int, now_ns: int) -> None:
        """Match a command stamped ``stamp_ns`` to its sample (real time: on time, late, none)."""
        sent = self._sent_at.get(stamp_ns)
        if sent is not None and not sent[1]:
            if stamp_ns == self.stamp_ns:
                self.answered = True
            else:
                self.counts['late_commands'] += 1  # after the next sample went out
            self._note_answer(stamp_ns, now_ns)
        elif sent is None:
            self.counts['unmatched_commands'] += 1  # e.g. the controller's timeout command

    def _note_answer(self, stamp_ns, now_ns):
        sent = self._sent_at[stamp_ns]
        sent[1] = True
        self._latency_ns.append(now_ns - sent[0])
        self._answered_count += 1
        if self._first_answered is None:
            self._first_answered = sent[2]

    def summary(self, now_ns: int | None = None) -> dict:
        """
        Return counts, publish rate, period jitter and IMU→command latency.

        Times in µs on the steady clock: ``period_*`` and ``jitter_*`` (``|period − T_s|``) of
        the publish instants, ``publish_delay_*`` (real time: publish instant − the sample's
        instant ``t_0 + k·T_s``, the age of a sample when it goes out), ``latency_*`` (publish
        → matching command back).  ``publish_rate_hz``: IMU messages per second.  From the
        first answered sample on (discovery may drop the very first ones), a sample whose
        command never came is lost, except those still in flight (sent less than
        :data:`IN_FLIGHT_S` before ``now_ns``); with no answer at all, every sample is.
        """
        now_ns = time.monotonic_ns() if now_ns is None else now_ns
        out = dict(self.counts)
        periods = np.diff(self._publish_ns.values().astype(float)) / 1e3
        out['published'] = self._published
        if self._published > 1:
            span = (self._last_publish_ns - self._first_publish_ns) * 1e-9
            out['publish_rate_hz'] = (self._published - 1) / span if span > 0 else math.nan
        if len(periods):
            out.update(percentile_values('period', periods))
            out.update(percentile_values('jitter', np.abs(periods - self.dt_ns / 1e3)))
        out.update(percentile_values('latency', self._latency_ns.values(), 1e-3))
        out.update(percentile_values('publish_delay', self._delay_ns.values(), 1e-3))
        out['commands_answered'] = self._answered_count
        first = out['first_answered_sample'] = self._first_answered
        unpublished = self.counts['not_published'] + self.counts['skipped']
        since = now_ns - int(IN_FLIGHT_S * 1e9)
        in_flight = sum(1 for t, done, _ in self._sent_at.values() if not done and t > since)
        out['samples_in_flight'] = in_flight
        out['samples_lost'] = (
            out['samples']
            if first is None
            else max(
                0, out['samples'] - first - unpublished - self._answered_count - in_flight
            )
        )
        out['max_abs_phi_deg'] = math.degrees(self._max_abs_phi)
        return out


def actuator_status(
    deadman, counts: dict, since: dict, now_ns: int, publishers: int, intruders=()
) -> Status:
    """
    Return the ``flexbalance/plant`` status: the command deadman, commands since ``since``.

    ERROR while the deadman applies its timeout action (a timeout, several publishers without
    the per-sample source check), WARN when commands were rejected since the last report or
    other commanders (``intruders``, their names) are about, else OK.
    """
    rejected = sum(
        counts[k] - since.get(k, 0)
        for k in ('rejected_undecodable', 'rejected_commands', 'foreign_commands')
    )
    inputs_dropped = sum(counts[k] - since.get(k, 0) for k in INPUT_COUNTERS)
    if deadman.conflict:
        level, message = ERROR, deadman.conflict
    elif deadman.timed_out:
        level, message = ERROR, f'command timeout ({deadman.action})'
    elif rejected:
        level, message = WARN, f'{rejected} commands rejected'
    elif inputs_dropped:
        level, message = WARN, f'{inputs_dropped} disturbances dropped'
    else:
        level, message = OK, 'applying commands'
    if intruders:  # named whatever else the status says
        level = max(level, WARN)
        message += f'; other commanders, not applied: {", ".join(intruders)}'
    values = {
        'applied_torque_nm': f'{deadman.applied_torque:.4f}',
        'last_command_nm': f'{deadman.command:.4f}',
        'command_age_s': f'{deadman.age(now_ns):.4f}',
        'command_timeouts': str(deadman.timeouts),
        'command_timed_out': str(deadman.timed_out),
        'command_age_at_timeout_s': f'{deadman.age_at_timeout:.5f}',
        'command_timeout_s': f'{deadman.timeout:g}',
        'command_timeout_action': deadman.action,
        'command_publishers': str(publishers),
        'samples': str(counts['samples']),
    }
    for key in (
        'rejected_undecodable', 'rejected_commands', 'ignored_commands',
        'command_publisher_conflicts', 'unmatched_commands', 'late_commands',
        'foreign_commands', 'source_switches', *INPUT_COUNTERS,
    ):
        values[key] = str(counts[key])
    return Status(level, message, values)


MAX_CATCH_UP = 2  # real time: of the samples due at one wake-up, the newest this many go out


class PlantLoop:
    """
    The simulated plant's sample loop, in real time or lockstep (no ROS).

    Per sample: measure, let the fault model say what goes out, send it, and step with the
    deadman's torque.  Real time (:meth:`tick`, on a steady-clock timer): sample ``k`` is taken
    at ``t_0 + k·T_s`` and every sample due is simulated, the newest :data:`MAX_CATCH_UP` sent
    on ``imu`` (older ones are ``skipped``: stale samples are no use to a controller, and
    back-to-back bursts lose messages at a best-effort reader).  Lockstep (:meth:`on_command`):
    sample ``k+1`` is computed only when the command stamped with sample ``k``'s stamp came;
    stamps are simulated time ``k·T_s``.

    Parameters
    ----------
    plant : FlexiblePendulum
        The plant, reset.
    deadman : CommandDeadman
        The actuator's deadman: the torque applied per sample.
    monitor : LoopMonitor
        The loop's bookkeeping.
    io : object
        The node's side: ``disturbance_at(stamp)`` (N·m), ``peers_ready()``, ``ros_now_ns()``,
        ``publish_clock(stamp)``, ``publish_imu(stamp, y)``, ``publish_ideal(stamp, y)``,
        ``command_timed_out(now_ns)``, ``loop_finished()``.
    lockstep : bool
        Lockstep instead of real time.
    wait_for_controller : bool
        Real time: start only once ``io.peers_ready()`` (lockstep always waits).
    max_samples : int
        Stop after this many samples (0: never).
    faults : FaultModel, optional
        What the IMU stream loses, delays and corrupts.
    clock : callable () -> int
        The steady clock, ns.

    Attributes
    ----------
    k : int
        The index of the last measured sample (−1 before the first).
    recorder : Recorder or None
        Keeps every sample and the torque applied over it.
    hold_at : int or None
        Lockstep, in-process tests: do not measure sample ``hold_at`` yet (:meth:`release`).

    """

    def __init__(
        self, plant, deadman, monitor: LoopMonitor, io, *, lockstep=False,
        wait_for_controller=False, max_samples=0, faults=None, clock=time.monotonic_ns,
    ):
        self.plant, self.deadman, self.monitor, self.io = plant, deadman, monitor, io
        self.lockstep, self.max_samples, self.faults = lockstep, max_samples, faults
        self.wait_for_controller = lockstep or wait_for_controller
        self.clock = clock
        self.dt_ns = monitor.dt_ns
        self.k = -1
        self.recorder = None
        self.hold_at = None
        self.finished = False
        self.d = 0.0  # disturbance over the current sample, N·m
        self.y = self.y_ideal = None
        self.start_ns = self.stamp0_ns = None  # real time: steady / ROS time of sample 0
        self.last_progress_ns = clock()

    def now_ns(self) -> int:
        """Return the actuator's time at the current sample (what the deadman judges by)."""
        # simulated time in lockstep; real time: the sample's instant t_0 + k·T_s on the steady
        # clock, so a late tick's catch-up judges each sample by its own instant
        if self.lockstep:
            return self.k * self.dt_ns
        if self.start_ns is None:
            return self.clock()
        return self.start_ns + self.k * self.dt_ns

    def sample(self, stamp_ns: int, publish: bool = True) -> bool:
        """
        Measure sample ``k + 1`` at ``stamp_ns`` and send what goes out now.

        With faults, what the fault model lets out (earlier samples, delayed; nothing,
        dropped); with ``publish`` false nothing on ``imu`` (``imu_ideal`` still carries the
        sample).  Returns whether an ``imu`` message went out.
        """
        k = self.k + 1
        self.d = d = float(self.io.disturbance_at(stamp_ns))
        self.y_ideal, self.y = self.plant.measure(d)
        self.monitor.observe(float(self.y_ideal[0]))
        if self.lockstep:
            self.io.publish_clock(stamp_ns)
        self.k = k
        counts = self.monitor.counts
        if not publish:
            due = ()
            counts['skipped'] += 1
        elif self.faults is None:
            due = ((k, (stamp_ns, self.y)),)
        else:
            sent = self.faults.apply(k, self.y)
            due = self.faults.delayed(k, None if sent is None else (stamp_ns, sent))
            if not due:
                counts['not_published'] += 1
        for j, (out_ns, y_out) in due:
            now = self.clock()
            delay = None if self.start_ns is None else now - self.start_ns - k * self.dt_ns
            self.monitor.sent(out_ns, now, j, delay)
            self.io.publish_imu(out_ns, y_out)
        if not due:
            self.monitor.nothing_due()
        self.io.publish_ideal(stamp_ns, self.y_ideal)
        if self.recorder is not None:
            self.recorder.sample(k, stamp_ns, self.plant.x, self.y_ideal, self.y, d)
        counts['samples'] = k + 1
        return bool(due)

    def advance(self) -> None:
        """Step over sample ``k`` with the deadman's torque at :meth:`now_ns`."""
        now = self.now_ns()
        was_timed_out = self.deadman.timed_out
        u = self.deadman.applied(now)
        if self.recorder is not None:
            self.recorder.command(self.k, u)
        self.plant.step(u, self.d)
        if self.deadman.timed_out and not was_timed_out:
            self.io.command_timed_out(now)

    def done(self) -> bool:
        """Whether ``max_samples`` were run (the first time: ``io.loop_finished()``)."""
        if self.max_samples and self.k + 1 >= self.max_samples:
            if not self.finished:
                self.finished = True
                self.io.loop_finished()
            return True
        return False

    # ---- real time ----------------------------------------------------------------------------
    def tick(self) -> None:
        """Real time: simulate (and send) every sample due by now."""
        now = self.clock()
        if self.k < 0:
            if self.done() or (self.wait_for_controller and not self.io.peers_ready()):
                return
            self.start_ns, self.stamp0_ns = now, self.io.ros_now_ns()
            self.sample(self.stamp0_ns)
            return
        # the sample due now, from the steady clock (half a period of timer jitter tolerated)
        due = (now - self.start_ns + self.dt_ns // 2) // self.dt_ns
        while self.k < due and not self.done():
            self.monitor.tick_missed()
            self.advance()
            k = self.k + 1
            self.sample(self.stamp0_ns + k * self.dt_ns, due - k < MAX_CATCH_UP)

    # ---- lockstep ---------------------------------------------------------------------------
    def resend_due(self, timeout_ns: int) -> bool:
        """Lockstep watchdog: start once the peers are there; whether to send the sample again."""
        if self.finished:
            return False
        if self.k < 0:
            if self.io.peers_ready() and self.hold_at != 0:
                self.next_lockstep()
            return False
        if not self.monitor.answered and self.clock() - self.last_progress_ns > timeout_ns:
            # the sample or its answer was lost (e.g. before discovery completed)
            self.monitor.counts['resends'] += 1
            self.last_progress_ns = self.clock()
            return True
        return False

    def release(self) -> None:
        """In-process tests: continue a lockstep run held at ``hold_at``."""
        if self.k >= 0 and self.monitor.answered and not self.finished:
            self.next_lockstep()

    def next_lockstep(self) -> None:
        """Measure and send the next sample (samples nothing answers: stepped on at once)."""
        while True:
            if self.done():
                return
            if self.hold_at is not None and self.k + 1 >= self.hold_at:
                return
            self.last_progress_ns = self.clock()
            if self.sample((self.k + 1) * self.dt_ns):
                return
            # nothing due (dropped or still delayed): the plant goes on with the latest command
            self.advance()

    # ---- commands -----------------------------------------------------------------------------
    def on_command(self, stamp_ns: int, u: float) -> None:
        """Take a (finite) command stamped ``stamp_ns``; in lockstep, step on if it answers."""
        if self.lockstep:
            if self.monitor.lockstep_answer(stamp_ns, self.clock(), self.k >= 0):
                self._receive(u, self.now_ns())
                self.advance()
                self.next_lockstep()
            return
        now = self.clock()
        self.monitor.realtime_answer(stamp_ns, now)
        self._receive(u, now)

    def _receive(self, u, now_ns):
        if not self.deadman.receive(u, now_ns):
            self.monitor.counts['ignored_commands'] += 1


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
        """Keep sample ``k`` (beyond the record's length: dropped)."""
        if k < len(self.t_ns):
            self.t_ns[k], self.x[k], self.y_ideal[k], self.y[k], self.d[k] = (
                stamp_ns, x, y_ideal, y, d
            )
            self.n = max(self.n, k + 1)

    def command(self, k, u):
        """Keep the torque applied over sample ``k``."""
        if 0 <= k < len(self.u):
            self.u[k] = u
