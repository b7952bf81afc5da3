"""
The controller node's policy, pure: one IMU sample in, the command to send (or none) out.

:class:`ControllerRuntime` combines the supervised scheme
(:class:`~flexbalance.safety.supervisor.SafeController`), the IMU decoder, the reference schedule,
the
safe state (IMU timeout, several IMU publishers), the scheme swap at the loop boundary and the
cost statistics.  Per sample (stamp ``t``, node time ``now``)::

    frame check  → reject (no command)
    decode       → reject (no command) | refuse the stream (0 N·m)
    supervise    → u = clip(scheme.step(y, r(t)))          (SafeController.process)
    send u (stamped t);  no valid sample for `timeout` → the timeout action every watchdog tick

The node reads the message, calls :meth:`ControllerRuntime.on_sample`, publishes what it
returns, and turns :meth:`ControllerRuntime.status` into a ``DiagnosticStatus``.
"""

from __future__ import annotations

import threading
from time import monotonic, time_ns

from .log_limiter import quoted
from .status import ERROR, OK, Status, WARN
from ..imu.frames import ImuFrameError
from ..safety.checks import check_reference
from ..topics import reference_from

NODE_COUNTERS = (
    'timeouts',
    'swaps',
    'saturated',
    'publisher_conflicts',
    'ignored_samples',
    # the trusted source's (TrustedSource): 0 where none is set
    'foreign_samples',
    'source_switches',
)
PROBLEM_COUNTERS = (
    'rejected_samples',
    'rejected_undecodable',
    'late_samples',
    'state_faults',
    'clamped',
    'gap_restarts',
    'rejected_references',
    'ignored_samples',
    'foreign_samples',
)
COST_KEYS = ('compute_time_median_us', 'compute_time_p99_us', 'compute_time_max_us')
NO_COMMAND = None  # on_sample: nothing to send for this sample


class ControllerRuntime:
    """
    The controller's loop policy (no ROS).

    Parameters
    ----------
    safe : SafeController
        The supervised scheme.
    decoder : ImuDecoder
        REP 145 fields → ``(φ_m, φ̇_m, a_m)``.
    reference : Schedule
        The reference ``(φ_des, φ̇_des)`` in force at a stamp.
    expected_frame : str
        ``header.frame_id`` every sample must have ('' = any).
    timeout : float
        s without a valid sample → the timeout action.
    timeout_action : {'zero', 'hold'}
        What the safe state commands.
    log : callable (str) -> None
        Where warnings go (rate-limited by the caller).
    info : callable (str) -> None
        Where the loop's events go (a swap, data back).

    Attributes
    ----------
    counts : dict
        The safety layer's and the node's counters (one dict).
    timed_out : bool
        In the safe state after an IMU timeout.
    imu_conflict : str
        Why the IMU topic is not trusted (several publishers, where samples do not carry their
        writer), or ''.
    source : TrustedSource or None
        Which IMU writer is trusted (the node drops the others' samples before decoding).
    other_writers : list of str
        The IMU topic's other publishers (named in the status, never a safe state).
    pending : Scheme or None
        A validated scheme, swapped in at the next sample (bumpless); set it under
        :attr:`lock` (the parameter service may run on another thread).
    answered : bool
        Whether the last sample was answered by the scheme (the cost statistics count those).
    costs : list of int
        ns per answered sample since the last :meth:`status` (the node appends them).

    """

    def __init__(
        self, safe, decoder, reference, expected_frame, timeout, timeout_action, log, info
    ):
        self.safe = safe
        self.decoder = decoder
        self.reference = reference
        self.expected_frame = expected_frame
        self.timeout = timeout
        self.timeout_action = timeout_action
        self.log, self.info = log, info
        self.lock = threading.Lock()
        self.pending = None
        self.answered = False
        self.last_valid_ns = None  # node time of the last valid sample
        self.timed_out = False
        self.imu_conflict = ''
        self.source = None  # the TrustedSource of the IMU topic, where samples carry their writer
        self.other_writers = []  # names of the IMU topic's other publishers (the graph)
        self.counts = safe.counts
        self.counts.update(dict.fromkeys(NODE_COUNTERS, 0))
        self._saturation = safe.clamp.torque_max * (1 - 1e-9)
        self.costs = []
        self._status_counts = dict(self.counts)
        self._status_time = monotonic()

    # ---- the loop (hot path) -------------------------------------------------------------------
    def on_message(self, read, data, now_ns):
        """
        Answer one serialised IMU message: return ``(command or None, sec, nanosec)``.

        ``read(data)`` returns the fields :meth:`on_sample` takes (stamp first) or raises a
        ``ValueError`` for bytes that are no IMU message: those are rejected and counted
        (``rejected_undecodable``) and get no command — the watchdog acts as for silence.
        """
        try:
            fields = read(data)
        except ValueError as exc:
            self.answered = False
            self.safe.reject('rejected_undecodable', str(exc))
            return NO_COMMAND, 0, 0
        return self.on_sample(*fields, now_ns), fields[0], fields[1]

    def on_sample(self, sec, nanosec, frame_id, q, w, f, cov_o, cov_w, now_ns):
        """Answer one IMU sample: return the command to send (stamped as the sample) or None."""
        self.answered = False
        if self.imu_conflict:
            self.counts['ignored_samples'] += 1  # the safe state holds: the watchdog commands
            return NO_COMMAND
        safe = self.safe
        if self.expected_frame and frame_id != self.expected_frame:
            expected = quoted(self.expected_frame)
            safe.reject('rejected_frame', f'frame_id {quoted(frame_id)}, expected {expected}')
            return NO_COMMAND
        try:  # REP 145 availability, NED, mounting rotation (imu.decoder.ImuDecoder)
            y = self.decoder.decode(q, w, f, cov_o, cov_w, frame_id)
        except ImuFrameError as exc:
            if exc.kind.startswith('refused'):  # the stream cannot be balanced on: zero torque
                safe.refuse(exc.kind, str(exc))
                return self._answer_refused(now_ns)
            safe.reject(exc.kind, str(exc))
            return NO_COMMAND
        pending = self.pending
        old = safe.scheme if pending is not None else None
        status, u = safe.process(
            sec * 1_000_000_000 + nanosec, now_ns, y, self.reference.at, pending=pending
        )
        if status != 'ok':
            if status == 'duplicate':
                return u
            if status == 'refused':
                return self._answer_refused(now_ns)
            return NO_COMMAND
        if pending is not None:
            self._swapped(pending, old, sec * 1_000_000_000 + nanosec)
        self.last_valid_ns = now_ns
        if self.timed_out:
            self.timed_out = False
            self.info('IMU data back: resuming (scheme reset from the new sample)')
        if u >= self._saturation or u <= -self._saturation:
            self.counts['saturated'] += 1
        self.answered = True
        return u

    def on_reference(self, stamp_ns, position, velocity, bounds):
        """
        Schedule the reference ``(φ_des, φ̇_des)`` of a ``JointState`` at its stamp.

        Return why it was refused (counted in ``rejected_references``), or None.
        """
        values = reference_from(position, velocity)
        if values is None:
            why = 'reference: JointState without position[0]; ignored'
        else:
            why = check_reference(*values, bounds)
            if why is not None:
                why = f'{why}; ignored (the reference in force is kept)'
            elif not self.reference.add(stamp_ns, values):
                why = 'reference: the schedule is full; the latest-stamped change dropped'
        if why is not None:
            self.counts['rejected_references'] += 1
        return why

    def _answer_refused(self, now_ns):
        # zero torque for a refused stream; data is arriving, so no IMU timeout
        self.last_valid_ns = now_ns
        self.timed_out = False
        return 0.0

    def _swapped(self, pending, old, stamp):
        with self.lock:
            if self.pending is pending:
                self.pending = None
        self.counts['swaps'] += 1
        self.info(f'switched scheme {old.name} → {pending.name} at t = {stamp * 1e-9:.3f} s')

    # ---- safe state ----------------------------------------------------------------------------
    def safe_command(self) -> float:
        """Return the safe state's command: zero torque, or the last one ('hold')."""
        if self.timeout_action == 'zero':
            self.safe.last_command = 0.0
        return self.safe.last_command

    def check_timeout(self, now_ns):
        """
        Return the safe-state command due at ``now_ns`` (a watchdog tick), or None.

        The second value is True when the timeout has just begun (the node reports it at once).
        """
        if self.imu_conflict:
            return self.safe_command(), False
        if self.last_valid_ns is None:
            return None, False  # never had data: nothing to protect yet
        age = (now_ns - self.last_valid_ns) * 1e-9
        if age < self.timeout:
            return None, False
        began = not self.timed_out
        if began:
            self.timed_out = True
            self.counts['timeouts'] += 1
            self.safe.restart()
            action = 'zero torque' if self.timeout_action == 'zero' else 'the last command'
            self.log(f'IMU timeout: no valid sample for {age:.3f} s; commanding {action}')
        return self.safe_command(), began

    def publishers_changed(self, conflict: str) -> bool:
        """
        Enter (``conflict``, the reason) or leave (``''``) the safe state of several publishers.

        Returns whether the state changed.
        """
        if conflict and not self.imu_conflict:
            self.imu_conflict = conflict
            self.counts['publisher_conflicts'] += 1
            self.safe.restart()
            return True
        if not conflict and self.imu_conflict:
            self.imu_conflict = ''
            # the safe command goes on until a valid sample comes (as after a timeout)
            self.timed_out = self.last_valid_ns is not None
            return True
        return False

    def source_switched(self):
        """Start afresh on a newly trusted IMU writer: its own stamps, a reset scheme."""
        self.safe.restart()
        self.last_valid_ns = None

    # ---- status (low rate) ---------------------------------------------------------------------
    def status(self, now_ns) -> Status:
        """Return the status since the last call: level, message, rates, costs, counts."""
        now = monotonic()
        costs, self.costs = sorted(self.costs), []
        rate = len(costs) / max(now - self._status_time, 1e-9)
        self._status_time = now
        delta = {k: self.counts[k] - self._status_counts.get(k, 0) for k in self.counts}
        self._status_counts = dict(self.counts)
        problems = [f'{delta[k]} {k.replace("_", " ")}' for k in PROBLEM_COUNTERS if delta[k] > 0]
        level, message = self._level(problems)
        intruders = self._intruders()
        if intruders:  # named whatever else the status says
            level, message = max(level, WARN), message + intruders
        safe = self.safe
        age = (
            (now_ns - self.last_valid_ns) * 1e-9
            if self.last_valid_ns is not None
            else float('inf')
        )
        values = {
            'scheme': safe.scheme.name,
            'fallback_active': str(safe.fallback_active),
            'low_rate': str(safe.low_rate),
            'imu_stamp_rate_hz': f'{safe.imu_rate_hz:.1f}',
            'imu_rate_hz': f'{rate:.1f}',
            'imu_age_s': f'{age:.4f}',
            'last_command_nm': f'{safe.last_command:.4f}',
            'timed_out': str(self.timed_out),
            'stamp_rate_check': {None: 'measuring', '': 'passed'}.get(
                safe.rate_check.verdict, 'failed'
            ),
            'measured_stamp_rate_hz': f'{safe.rate_check.rate_hz:.1f}',
            'stamp_jitter_s': f'{safe.rate_check.jitter_s:.4f}',
            'tilt_estimate_rad': f'{safe.tilt.angle:.5f}' if safe.tilt else 'off',
            'gyro_bias_estimate_rad_s': f'{safe.tilt.bias:.5f}' if safe.tilt else 'off',
        }
        if self.source is not None:
            values['imu_source'] = self.source.trusted_text()
            values['foreign_sources'] = '; '.join(self.source.foreign_names(time_ns()))
        values['other_imu_publishers'] = ', '.join(self.other_writers)
        values.update(cost_values(costs))
        values.update({k: str(v) for k, v in self.counts.items()})
        values.update(scheme_values(safe.scheme))
        return Status(level, message, values)

    def _level(self, problems):
        safe = self.safe
        if self.imu_conflict:
            return ERROR, self.imu_conflict
        if self.last_valid_ns is None:
            return WARN, 'waiting for IMU data'
        if self.timed_out:
            return ERROR, f'IMU timeout ({self.timeout_action})'
        if safe.refusal is not None:  # zero torque, the reason named
            return ERROR, f'refused: {safe.refusal}'
        if safe.fallback_active:
            return ERROR, f'running fallback {safe.scheme.name}: {safe.fallback_reason}'
        if safe.low_rate:
            return WARN, f'IMU rate {safe.imu_rate_hz:.1f} Hz too low; running {safe.scheme.name}'
        if problems:
            since = ', '.join(problems)
            return WARN, f'running {safe.scheme.name}; since the last report: {since}'
        return OK, f'running {safe.scheme.name}'

    def _intruders(self):
        """Name the other publishers now in the graph and those whose samples were dropped."""
        names = self.source.recent_foreign(self.other_writers) if self.source else []
        return f'; other IMU publishers, not used: {", ".join(names)}' if names else ''


def cost_values(costs) -> dict:
    """Status values of the IMU callback's cost: median, p99, max (µs) of sorted ``costs``."""
    if not costs:
        return dict.fromkeys(COST_KEYS, 'nan')
    n = len(costs)
    picked = (costs[n // 2], costs[min(n - 1, (99 * n) // 100)], costs[-1])
    return {key: f'{ns / 1e3:.1f}' for key, ns in zip(COST_KEYS, picked)}


def scheme_values(scheme) -> dict:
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
