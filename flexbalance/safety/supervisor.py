"""
Safety layer between the IMU and any balance scheme (pure).

No ROS imports: the controller node calls :class:`SafeController` per IMU message, and the
offline fault study (:mod:`flexbalance.simulation.fault_runs`) runs the very same object, so the
tolerance figures of docs/RELIABILITY.md describe the node's behaviour.

Per received IMU sample (stamp ``t_k``, arrival time ``a_k`` on the node clock)::

    reject   if a used field is NaN/Inf, |‖q‖ − 1| > tol, a decoded value is outside the
             physical bounds (|φ_m| ≤ φ_lim, |φ̇_m| ≤ ω_lim, |a_m| ≤ α_lim), or the stamp is older
             than the last accepted one / from the future (:mod:`flexbalance.safety.stamps`)
    refuse   (zero torque, :attr:`SafeController.refusal` says why) while the stream cannot be
             balanced on: no gyro or no usable angle (the decoder), a stamp rate that is not
             the design rate (checked at start), two interleaved stamp streams
    gap      n_k periods from the stamps (:class:`~flexbalance.safety.stamps.SampleClock`: n_k =
             round((t_k − t_last) / T_s) for a regular stream, 1 per message for a bursty one)
    angle    φ_m from the message, or the tilt estimate advanced n_k periods (no orientation)
    fill     for n_k − 1 missed samples (1 < n_k ≤ N_fill): x ← scheme step with the last
             accepted measurement held (the schemes' filters keep their time base)
    u_k      = scheme.step(y_k, r_k)
    check    u_k finite, x finite and |x_i| ≤ X_i (peak-to-peak bound, below) else reset
             x from y_k and the last command; a step that raises → fallback scheme
    u_out    = clip(u_k, −T_max, T_max)                                  (counted if clipped)

State bound.  A scheme's state obeys ``x⁺ = A x + [B E] [v; u_out]`` with ``v`` the five inputs
and ``|u_out| ≤ T_max``.  If ``A`` is stable (spectral radius < 1), for every admissible input
history ``|v_j| ≤ V_j`` (the physical bounds; reference bounds for φ_des, φ̇_des)

    |x_i[k]| ≤ Σ_k Σ_j |(A^k [B E])_ij| · w_j  =: X_i      (ℓ1 norm of the impulse response)

which is the exact worst-case (peak-to-peak) gain, so a state beyond ``margin·X_i`` cannot come
from valid data: it is a numerical or injected fault.  For an unstable ``A`` no such bound
exists and only finiteness is checked.

The plant-side fault models are in :mod:`flexbalance.simulation.fault_injection`.
"""

from __future__ import annotations

from collections import deque
import math
from typing import Callable, Dict, Optional, Tuple

import numpy as np

from .checks import (
    check_measurement,
    COUNTERS,
    SafetyConfig,
    state_bound,
    TorqueClamp,
)
from .stamps import InterleaveDetector, RateCheck, SampleClock, StampMonitor
from ..errors import NonFiniteInputError
from ..imu.decoder import ImuSample, REFUSALS

_HUGE = np.finfo(float).max


def _state_fault(state, bound) -> str:
    """Return why ``state`` fails its ``bound`` (non-finite, or the worst entry beyond it)."""
    if not np.isfinite(state).all():
        return 'non-finite state'
    i = int(np.argmax(np.abs(state) / bound))
    return f'state x[{i}] = {state[i]:.3g} beyond its bound {bound[i]:.3g}'


# ---- the supervised controller ----------------------------------------------------------------
class SafeController:
    """
    A scheme wrapped with input checks, gap filling, fault detection, fallback and clamp.

    Parameters
    ----------
    scheme : Scheme
        The running scheme.
    make_fallback : callable () -> Scheme
        Builds the safe scheme (PD+ nominal in the node) when needed.
    torque_max : float
        N·m.
    sample_period : float
        s, nominal IMU period.
    config : SafetyConfig
    log : callable(str), optional
        Receives one line per notable event (rate-limited by the caller).
    tilt : TiltEstimator, optional
        Estimates ``φ_m`` for samples without orientation
        (:class:`flexbalance.imu.tilt.TiltEstimator`, designed at ``sample_period``).

    Notes
    -----
    :meth:`process` takes the *decoded* sample — ``(φ_m, φ̇_m, a_m)`` or an
    :class:`~flexbalance.imu.decoder.ImuSample` — ; the caller checks the message's frame and
    fields first (:class:`~flexbalance.imu.decoder.ImuDecoder`) and calls :meth:`reject` or
    :meth:`refuse` for those.  A refused stream (no gyro, no usable angle, a stamp rate that
    is not ``sample_period``'s, two interleaved streams) is answered with zero torque and
    :attr:`refusal` says why, until the stream is right again (a rate refusal until
    :meth:`restart`).

    """

    def __init__(
        self,
        scheme,
        make_fallback: Callable[[], object],
        torque_max: float,
        sample_period: float,
        config: SafetyConfig = SafetyConfig(),
        log: Optional[Callable[[str], None]] = None,
        tilt=None,
    ):
        self.config = config
        self.make_fallback = make_fallback
        self.dt_ns = int(round(sample_period * 1e9))
        self.clamp = TorqueClamp(torque_max)
        sp = config.stamps
        self.stamps = StampMonitor(sp)
        self.clock = SampleClock(self.dt_ns, int(round(sp.burst_window * 1e9)))
        self.rate_check = RateCheck(self.dt_ns, sp.rate_tolerance, sp.rate_check_time)
        self.interleave = InterleaveDetector(self.dt_ns, sp.interleave_window)
        self.tilt = tilt
        self.refusal: Optional[str] = None
        self.refusal_kind = ''
        self._last_input = None
        self.counts: Dict[str, int] = dict.fromkeys(COUNTERS, 0)
        self.log = log or (lambda text: None)
        self.last_command = 0.0
        self.last_measurement: Optional[np.ndarray] = None
        self.last_reference = (0.0, 0.0)
        self.needs_reset = True
        self.fallback_active = False
        self.fallback_reason = ''
        self.low_rate = False
        self._intervals = deque(maxlen=config.rate_window)
        self._interval_sum = 0  # ns: of _intervals, kept as samples come and go
        self._since_reset = 10**9
        self._bound = None
        self._bound_values = None  # the bound as floats: a loop beats numpy on a few states
        self._bound_core = None  # the core the bound was computed for
        self._bound_age = 0
        self._nominal = None  # the scheme replaced while the rate is low
        self.install(scheme)

    # ---- schemes ------------------------------------------------------------------------------
    def install(self, scheme, reset: bool = False):
        """Run ``scheme`` from now on (bumpless from the last command if ``reset``)."""
        self.scheme = scheme
        self._refresh_bound()
        if reset and self.last_measurement is not None:
            scheme.reset(self.last_measurement, self.last_command, self.last_reference)
            self.needs_reset = False
        elif reset:
            self.needs_reset = True

    def prepare(self, scheme):
        """
        Compute ``scheme``'s state bound now and keep it on the object.

        The computation takes milliseconds (docs/NODES.md), so a later swap in the sample loop
        would stall it; the node calls this where it designs a candidate, in the parameter
        callback.
        """
        core = getattr(scheme, 'core', None)
        cached = getattr(scheme, '_safety_bound', None)
        if cached is None or cached[0] is not core:
            bound = state_bound(
                scheme, self.config.bounds, self.clamp.torque_max, self.config.state_margin
            )
            if bound is not None:  # finite, so that ``|x| <= bound`` also rejects x = ±inf
                bound = np.nan_to_num(bound, nan=_HUGE, posinf=_HUGE)
            try:
                scheme._safety_bound = (core, bound)
            except AttributeError:  # a scheme object that takes no attributes: no cache
                return bound
            return bound
        return cached[1]

    def _refresh_bound(self):
        """State bound of the running scheme's current core (cached per core)."""
        core = getattr(self.scheme, 'core', None)
        if core is not self._bound_core:
            self._bound = self.prepare(self.scheme)
            self._bound_values = None if self._bound is None else self._bound.tolist()
            self._bound_core = core
        self._bound_age = 0

    def _current_bound(self):
        """
        Return the bound, or None while a self-retuning scheme's new core has none yet.

        Recomputed at most every 1000 samples, so retuning never costs a design per sample.
        """
        core = getattr(self.scheme, 'core', None)
        if core is self._bound_core:
            return self._bound
        self._bound_age += 1
        if self._bound_age >= 1000:
            self._refresh_bound()
            return self._bound
        return None

    def swap(self, scheme, measurement, reference):
        """Swap ``scheme`` in for an operator change, bumplessly; this ends a fallback."""
        scheme.reset(measurement, self.last_command, reference)
        self.scheme = scheme
        self._refresh_bound()
        self.fallback_active, self.fallback_reason, self._nominal = False, '', None
        self.needs_reset = False

    def _fall_back(self, reason, y, reference):
        fb = self.make_fallback()
        fb.reset(y, self.last_command, reference)
        old = self.scheme
        self.scheme = fb
        self._refresh_bound()
        self.fallback_active, self.fallback_reason = True, reason
        self.counts['fallbacks'] += 1
        self.needs_reset = False
        self.log(
            f'{getattr(old, "name", "?")}: {reason}; running the fallback scheme '
            f'{getattr(fb, "name", "?")}'
        )
        return old

    # ---- samples ----------------------------------------------------------------------------
    def reject(self, kind: str, why: str):
        """Count a rejected sample of ``kind`` (a COUNTERS key, e.g. 'rejected_frame')."""
        self.counts['rejected_samples'] += 1
        self.counts[kind] += 1
        n = self.counts['rejected_samples']
        if n <= 10 or n % 1000 == 0:
            self.log(f'rejected IMU sample ({n} so far): {why}')

    def refuse(self, kind: str, why: str) -> Tuple[str, float]:
        """
        Refuse the stream (``kind`` a COUNTERS key); return ``('refused', 0.0)``.

        The scheme restarts from the next usable sample; the caller sends zero torque.
        """
        self.counts['refused_samples'] += 1
        self.counts[kind] += 1
        if self.refusal != why:
            self.log(f'refusing the IMU stream: {why}')
        self.refusal, self.refusal_kind = why, kind
        self.last_command = 0.0
        self.needs_reset = True
        return 'refused', 0.0

    def _clear_refusal(self, why: str):
        self.log(f'IMU stream accepted again ({why})')
        self.refusal, self.refusal_kind = None, ''

    def restart(self):
        """
        Restart after a timeout.

        The next sample restarts the scheme, any stamp is accepted, the rate is checked again.
        """
        self.needs_reset = True
        self.stamps.reset()
        self.clock.reset()
        self.rate_check.reset()
        self.interleave.reset()
        self._intervals.clear()
        self._interval_sum = 0
        self._last_input = None
        if self.refusal is not None:
            self._clear_refusal('restart')

    def process(
        self, stamp_ns: int, arrival_ns: int, y, reference, pending=None
    ) -> Tuple[str, float]:
        """
        Handle one decoded sample.

        Parameters
        ----------
        stamp_ns, arrival_ns : int
            Sample stamp and arrival time (any clock; only offsets are compared), ns.
        y : array_like, shape (3,), or ImuSample
            ``(φ_m, φ̇_m, a_m)``, or a decoded message whose angle may be missing (then the
            tilt estimator gives it).
        reference : (2,) or callable(stamp_ns) -> (2,)
            ``(φ_des, φ̇_des)``; a callable is evaluated only for an accepted sample.
        pending : Scheme, optional
            A scheme to swap in (bumplessly) at this sample if it is accepted.

        Returns
        -------
        (status, u)
            status ``'ok'`` (u to send), ``'duplicate'`` (answer with ``u`` = the last
            command, nothing stepped), ``'refused'`` (send ``u`` = 0: see :attr:`refusal`) or
            ``'rejected'`` (no command).

        """
        sample = y if isinstance(y, ImuSample) else None
        if sample is None:
            y = np.asarray(y, dtype=float)
        why = self._check_input(y, sample)
        if why is not None:
            self.reject('rejected_nonfinite' if 'non-finite' in why else 'rejected_bounds', why)
            return 'rejected', self.last_command
        if self.refusal_kind in REFUSALS:  # a per-message refusal: this message is usable
            self._clear_refusal('the messages carry what the controller needs')
        last = self.stamps.last_stamp
        verdict = self._classify(stamp_ns, arrival_ns, y)
        if verdict == 'duplicate':
            self.counts['duplicates'] += 1
            return 'duplicate', self.last_command
        self._watch_stream(stamp_ns, verdict)
        if verdict in ('old', 'future'):
            self.reject(
                f'rejected_{verdict}',
                f'stamp {stamp_ns} ns is {"older than" if verdict == "old" else "ahead of"} '
                f'the stream (last accepted {last} ns)',
            )
            return 'rejected', self.last_command
        if self.refusal is not None:
            return self.refuse(self.refusal_kind, self.refusal)
        self._last_input = y
        periods = self._periods(stamp_ns)
        y = self._measurement(y, sample, periods)
        if y is None:
            return 'rejected', self.last_command
        if callable(reference):
            reference = reference(stamp_ns)
        reference = (float(reference[0]), float(reference[1]))
        if pending is not None:
            self.swap(pending, y, reference)
        self._update_rate(stamp_ns, last, y, reference)
        if self.needs_reset:
            periods = 1
        elif periods - 1 > self.config.gap_fill_max:
            self.counts['gap_restarts'] += 1
            self.needs_reset = True
            periods = 1
        u = self._step(y, reference, periods)
        return 'ok', self._send(u, y, reference)

    def _check_input(self, y, sample) -> Optional[str]:
        """Reason to reject the sample's values before its stamp is looked at, or None."""
        if sample is None:
            return check_measurement(y, self.config.bounds)
        if sample.has_orientation:
            return check_measurement(sample[:3], self.config.bounds)
        b = self.config.bounds
        for name, value in (('dphi_m', sample.rate), ('f_t', sample.f_t), ('f_u', sample.f_u)):
            if not math.isfinite(value):
                return f'{name}: non-finite value {value!r}'
        if abs(sample.rate) > b.max_rate:
            return f'dphi_m: {sample.rate:.6g} outside the physical bound ±{b.max_rate:g}'
        return None

    def _classify(self, stamp_ns, arrival_ns, y) -> str:
        """Return the stamp's class; a repeated stamp with new data is a new sample, ``repeat``."""
        verdict = self.stamps.classify(stamp_ns, arrival_ns)
        if verdict == 'duplicate' and self._last_input is not None:
            same = (
                y == self._last_input
                if isinstance(y, ImuSample)
                else np.array_equal(y, self._last_input)
            )
            if not same:
                self.counts['repeated_stamps'] += 1
                return 'repeat'
        if verdict == 'late':
            self.counts['late_samples'] += 1
        elif verdict == 'resync':
            self.counts['stamp_resyncs'] += 1
            self.log(f'IMU stamps re-based at {stamp_ns} ns; following the new stream')
            self.needs_reset = True
            self.clock.reset()
        return verdict

    def _watch_stream(self, stamp_ns, verdict):
        """Interleaved streams (refused while seen) and the start rate check (refused, latched)."""
        reason = self.interleave.observe(stamp_ns, verdict)
        if reason is not None and self.refusal is None:
            self.refuse('refused_interleaved', reason)
        elif reason is None and self.refusal_kind == 'refused_interleaved':
            self._clear_refusal('one stamp stream again')
        if verdict in ('old', 'future'):
            return
        checked = self.rate_check.add(stamp_ns)
        if checked and self.refusal_kind != 'refused_rate':
            self.refuse('refused_rate', checked)

    def _periods(self, stamp_ns) -> int:
        """Return the periods this sample advances the time base (``n − 1`` were missed)."""
        return self.clock.advance(stamp_ns)  # a repeated stamp gives 1

    def _measurement(self, y, sample, periods):
        """Return ``(φ_m, φ̇_m, a_m)`` to run on; the tilt estimate where the angle is missing."""
        if sample is None:
            return y
        tilt = self.tilt
        if tilt is not None:
            rate, f_t, f_u = sample[1], sample[3], sample[4]
            if self.needs_reset or not tilt.initialised or periods - 1 > self.config.gap_fill_max:
                tilt.reset(rate, f_t, f_u)
            else:
                for _ in range(periods - 1):
                    tilt.hold()
                tilt.update(rate, f_t, f_u)
        if sample.has_orientation:
            return np.array(sample[:3], dtype=float)
        phi = tilt.angle
        y = np.array([phi, sample.rate, sample.f_t + tilt.gravity * math.sin(phi)])
        why = check_measurement(y, self.config.bounds)
        if why is not None:
            self.reject('rejected_bounds', f'{why} (estimated tilt)')
            return None
        return y

    def _step(self, y, reference, periods) -> float:
        """Reset if due, fill ``periods − 1`` missed samples with the held input, step."""
        scheme = self.scheme
        try:
            if self.needs_reset:
                scheme.reset(y, self.last_command, reference)
                self.needs_reset = False
                self._since_reset = 0
            if periods > 1 and self.last_measurement is not None:
                # missed samples: the filters advance with the measurement held (ZOH of y)
                held, held_ref = self.last_measurement, self.last_reference
                for _ in range(periods - 1):
                    scheme.step(held, held_ref)
                self.counts['gap_samples_filled'] += periods - 1
            try:
                return scheme.step(y, reference)
            except NonFiniteInputError:
                # the inputs were checked finite: the scheme's own state is not
                self.counts['state_faults'] += 1
                self.log(
                    f'{getattr(scheme, "name", "?")}: non-finite state; reset from the measurement'
                )
                scheme.reset(y, self.last_command, reference)
                self._since_reset = 0
                return scheme.step(y, reference)
        except Exception as exc:  # a scheme bug must not take the node (or the robot) down
            self.counts['scheme_exceptions'] += 1
            self._fall_back(f'step raised {type(exc).__name__}: {exc}', y, reference)
            return self.scheme.step(y, reference)

    def _send(self, u, y, reference) -> float:
        """Check the scheme, clamp, remember; return the command to send."""
        u = self._check_scheme(u, y, reference)
        u = self.clamp(u, fallback=self.last_command)
        self.counts['clamped'] = self.clamp.clamped
        self.counts['nonfinite_commands'] = self.clamp.nonfinite
        self.last_command = u
        self.last_measurement = y
        self.last_reference = reference
        self.counts['samples'] += 1
        self._since_reset += 1
        return u

    def _check_scheme(self, u, y, reference):
        """Detect a non-finite or diverged scheme state/output; reset or fall back."""
        fault = None
        state = self.scheme.state
        bound = self._current_bound()
        if not math.isfinite(float(u)):
            fault = f'non-finite output {u!r}'
        elif bound is not None and state.shape == bound.shape:
            # NaN and ±inf fail ``<=`` as a state beyond its bound does
            for value, limit in zip(state.tolist(), self._bound_values):
                if not -limit <= value <= limit:
                    fault = _state_fault(state, bound)
                    break
        elif state.size and not np.isfinite(state).all():
            fault = 'non-finite state'
        if fault is None:
            return u
        self.counts['state_faults'] += 1
        if self._since_reset <= self.config.fault_window and not self.fallback_active:
            self._fall_back(
                f'{fault} again within {self.config.fault_window} samples of a reset', y, reference
            )
        else:
            self.log(f'{getattr(self.scheme, "name", "?")}: {fault}; reset from the measurement')
            try:
                self.scheme.reset(y, self.last_command, reference)
            except Exception as exc:
                self._fall_back(f'reset raised {type(exc).__name__}: {exc}', y, reference)
        self._since_reset = 0
        return self.last_command  # this sample: hold the last (finite, clamped) command

    def _update_rate(self, stamp_ns, last, y, reference):
        if last is None:
            return
        intervals = self._intervals
        if len(intervals) == intervals.maxlen:
            self._interval_sum -= intervals[0]  # the append drops it
        interval = stamp_ns - last
        intervals.append(interval)
        self._interval_sum += interval
        if len(intervals) < intervals.maxlen:
            return
        mean = self._interval_sum / len(intervals)
        if self.low_rate:  # hysteresis: recover only clearly above the threshold
            slow = mean > self.dt_ns / self.config.recover_rate_fraction
        else:
            slow = mean > self.dt_ns / self.config.min_rate_fraction
        if slow and not self.low_rate:
            self.low_rate = True
            self.counts['low_rate_events'] += 1
            self.log(
                f'IMU rate {1e9 / mean:.1f} Hz below {self.config.min_rate_fraction:.0%} of '
                f'nominal {1e9 / self.dt_ns:.0f} Hz'
            )
            if self.config.low_rate_action == 'fallback' and not self.fallback_active:
                self._nominal = self._fall_back('IMU rate too low', y, reference)
        elif not slow and self.low_rate:
            self.low_rate = False
            self.log(f'IMU rate back to {1e9 / mean:.1f} Hz')
            if self._nominal is not None and self.fallback_reason == 'IMU rate too low':
                self.swap(self._nominal, y, reference)

    @property
    def imu_rate_hz(self) -> float:
        """Rate from the mean stamp interval of the last ``rate_window`` accepted samples."""
        if not self._intervals:
            return math.nan
        return 1e9 * len(self._intervals) / max(self._interval_sum, 1)


__all__ = ['SafeController']
