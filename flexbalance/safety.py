"""
Safety layer between the IMU and any balance scheme, and fault models for the plant (pure).

No ROS imports: the controller node calls :class:`SafeController` per IMU message, and the
offline fault study (:mod:`flexbalance.simulation.faults`) runs the very same object, so the
tolerance figures of docs/RELIABILITY.md describe the node's behaviour.

Per received IMU sample (stamp ``t_k``, arrival time ``a_k`` on the node clock)::

    reject   if a used field is NaN/Inf, |‖q‖ − 1| > tol, a decoded value is outside the
             physical bounds (|φ_m| ≤ φ_lim, |φ̇_m| ≤ ω_lim, |a_m| ≤ α_lim), or the stamp is older
             than the last accepted one / from the future (see :class:`StampMonitor`)
    gap      n_k = round((t_k − t_last) / T_s)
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

Fault models (plant side, seeded, per sample ``k``): random drop with probability ``p`` and
drop bursts (start probability per sample, fixed length), extra latency of ``L`` samples, a
bias step ``b`` from ``t_b``, a noise burst ``σ`` over ``[t_n, t_n + T_n)``, a sensor stuck at
its value over ``[t_s, t_s + T_s)`` — :class:`FaultModel`.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field, fields
import math
from typing import Callable, Dict, Optional, Tuple

import numpy as np

from .schemes.base import NonFiniteInputError, param


class SafetyError(ValueError):
    """An invalid safety or fault configuration (the message names the field)."""


# ---- bounds -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class PhysicalBounds:
    """
    Plausibility limits of the decoded IMU signals and of the reference.

    Defaults for the nominal plant (m g l = 537.6 N·m, J = I_CoG + m l² = 60.0 kg·m²,
    T_max = 120 N·m, l = 0.9 m):

    * ``max_angle`` = π/2 rad: beyond it the torso would be below the horizontal; a standing
      robot cannot report that except through a sensor fault.
    * ``max_rate`` = 10 rad/s: the kinetic energy gained falling from upright to horizontal
      with full torque helping, ½ J ω² = m g l + T_max·π/2, gives ω = 4.9 rad/s; ×2 margin for
      the structural modes seen by the gyro.
    * ``max_acceleration`` = 50 m/s²: l·(T_max + m g l + 280 N·m impulse)/J = 14 m/s² rigid,
      ×3.5 for the spine modes (the simulated 280 N·m impulse peaks below 15 m/s²).
    * ``quaternion_tolerance`` = 0.01: drivers publish unit quaternions (float32 rounding is
      10⁻⁷); a norm off by more than 1 % is corrupt data, including the zero quaternion.
    * ``max_reference_angle`` = 0.1 rad (5.7°): holding it costs m g l sin φ = 54 N·m, leaving
      55 % of T_max for balancing (the static limit asin(T_max / m g l) is 12.9°).
    * ``max_reference_rate`` = 0.5 rad/s.
    """

    max_angle: float = param(
        math.pi / 2, 'rad', '|phi_m| above this is physically impossible: sample rejected', 0.0
    )
    max_rate: float = param(10.0, 'rad/s', '|dphi_m| above this: sample rejected', 0.0)
    max_acceleration: float = param(50.0, 'm/s²', '|a_m| above this: sample rejected', 0.0)
    quaternion_tolerance: float = param(
        0.01, '', '| |q| - 1 | above this: sample rejected', 0.0
    )
    max_reference_angle: float = param(
        0.1, 'rad', '|phi_des| above this: reference rejected', 0.0
    )
    max_reference_rate: float = param(
        0.5, 'rad/s', '|dphi_des| above this: reference rejected', 0.0
    )

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if (
                isinstance(v, bool)
                or not isinstance(v, (int, float))
                or not math.isfinite(v)
                or v <= 0
            ):
                raise SafetyError(f'{f.name}: expected a positive finite number, got {v!r}')
            object.__setattr__(self, f.name, float(v))

    @property
    def input_bounds(self) -> np.ndarray:
        """``|v_j|`` bounds of the scheme inputs ``[φ_m, φ̇_m, a_m, φ_des, φ̇_des]``, shape (5,)."""
        return np.array(
            [
                self.max_angle,
                self.max_rate,
                self.max_acceleration,
                self.max_reference_angle,
                self.max_reference_rate,
            ]
        )


def check_quaternion(q, tolerance: float) -> Optional[str]:
    """Reason to reject the orientation ``q = (w, x, y, z)``, or None if it is usable."""
    try:
        w, x, y, z = (float(c) for c in q)
    except (TypeError, ValueError):
        return f'orientation: expected 4 numbers, got {q!r}'
    n2 = w * w + x * x + y * y + z * z
    if not math.isfinite(n2):
        return f'orientation: non-finite quaternion {(w, x, y, z)!r}'
    n = math.sqrt(n2)
    if abs(n - 1.0) > tolerance:
        return f'orientation: quaternion norm {n:.6g} is not 1 (tolerance {tolerance:g})'
    return None


def check_measurement(y, bounds: PhysicalBounds) -> Optional[str]:
    """Reason to reject a decoded sample ``(φ_m, φ̇_m, a_m)``, or None if it is plausible."""
    phi, dphi, acc = (float(v) for v in y)
    for name, value, limit in (
        ('phi_m', phi, bounds.max_angle),
        ('dphi_m', dphi, bounds.max_rate),
        ('a_m', acc, bounds.max_acceleration),
    ):
        if not math.isfinite(value):
            return f'{name}: non-finite value {value!r}'
        if abs(value) > limit:
            return f'{name}: {value:.6g} outside the physical bound ±{limit:g}'
    return None


def check_reference(phi_des, dphi_des, bounds: PhysicalBounds) -> Optional[str]:
    """Reason to reject a reference ``(φ_des [rad], φ̇_des [rad/s])``, or None."""
    for name, value, limit in (
        ('phi_des', phi_des, bounds.max_reference_angle),
        ('dphi_des', dphi_des, bounds.max_reference_rate),
    ):
        value = float(value)
        if not math.isfinite(value):
            return f'reference {name}: non-finite value {value!r}'
        if abs(value) > limit:
            return f'reference {name}: {value:.6g} outside the allowed range ±{limit:g}'
    return None


def state_bound(
    scheme, bounds: PhysicalBounds, torque_max: float, margin: float = 2.0, max_terms: int = 20000
) -> Optional[np.ndarray]:
    """
    Worst-case bound ``margin · X`` on each state of ``scheme`` for admissible inputs.

    ``X_i = Σ_k Σ_j |(A^k [B E])_ij| w_j`` with ``w = [input bounds, T_max]`` (module
    docstring).  Returns None if the scheme has no state or ``A`` is not stable (no bound
    exists); the tail beyond ``max_terms`` is bounded geometrically.

    Returns
    -------
    ndarray, shape (n,), or None
    """
    core = getattr(scheme, 'core', None)
    if core is None or core.n_states == 0:
        return None
    A = core.A
    rho = float(np.max(np.abs(np.linalg.eigvals(A))))
    if not rho < 1.0:
        return None
    G = np.hstack([core.B, core.E[:, None]])
    w = np.concatenate([bounds.input_bounds, [float(torque_max)]])
    n, m = G.shape
    # terms in blocks of 64: block_{j+1} = A^64 · block_j, one product per 64 terms
    block = np.empty((n, 64, m))
    M = G.copy()
    for i in range(64):
        block[:, i, :] = M
        M = A @ M
    A64 = np.linalg.matrix_power(A, 64)
    flat = block.reshape(n, 64 * m)
    total = np.zeros(n)
    k = 0
    while True:
        terms = np.abs(flat.reshape(n, 64, m)) @ w  # (n, 64)
        total += terms.sum(axis=1)
        k += 64
        last = terms[:, -1].max()
        if last <= 1e-12 * max(total.max(), 1e-300) or k >= max_terms:
            break
        flat = A64 @ flat
    # the rest: ‖A^k G‖ decays like rho^k asymptotically; bound the tail geometrically
    total += terms.max(axis=1) * rho / (1.0 - rho)
    return margin * total


# ---- stamps -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class StampPolicy:
    """
    How stamps are judged.

    ``max_future`` (s): a sample whose *arrival − stamp* offset drops by more than this below
    the running baseline is from the future (its stamp jumped ahead of the clock).
    ``max_latency`` (s): arrival − stamp more than this above the baseline → late (used, counted).
    ``baseline_leak`` (s per s): the baseline (minimum offset) rises this fast so a lasting
    latency change or clock drift becomes the new normal.
    ``resync_after``: consecutive samples rejected as old/future after which the stream is
    accepted as re-based (an IMU or plant restart).
    """

    max_future: float = param(
        0.05, 's', "a stamp this far ahead of the stream's clock offset is rejected", 0.0
    )
    max_latency: float = param(
        0.02, 's', 'arrival this much later than the best seen → counted as late', 0.0
    )
    baseline_leak: float = param(
        1e-3, 's/s', 'rise of the latency baseline (clock drift, lasting latency change)', 0.0, 1.0
    )
    resync_after: int = param(
        200,
        '',
        'consecutive old/future stamps after which the stream is followed (restart)',
        1,
        10**9,
    )

    def __post_init__(self):
        for name in ('max_future', 'max_latency', 'baseline_leak'):
            v = getattr(self, name)
            if (
                isinstance(v, bool)
                or not isinstance(v, (int, float))
                or not math.isfinite(v)
                or v < 0
            ):
                raise SafetyError(f'stamps.{name}: expected a finite number ≥ 0, got {v!r}')
        if (
            isinstance(self.resync_after, bool)
            or not isinstance(self.resync_after, int)
            or self.resync_after < 1
        ):
            raise SafetyError(
                f'stamps.resync_after: expected an integer ≥ 1, got {self.resync_after!r}'
            )


class StampMonitor:
    """
    Classifies IMU stamps against the last accepted one and the arrival clock.

    Works with any pair of clocks (IMU hardware time vs node time): only differences of the
    offset ``arrival − stamp`` are used.  Classes: ``ok``, ``duplicate`` (same stamp as the
    last accepted), ``old`` (older), ``future`` (offset dropped > max_future below baseline),
    ``late`` (offset > baseline + max_latency; the sample is still used, in order).
    """

    def __init__(self, policy: StampPolicy = StampPolicy()):
        self.policy = policy
        self.reset()

    def reset(self):
        self.last_stamp: Optional[int] = None
        self._baseline: Optional[int] = None  # ns, minimum of arrival − stamp (leaky)
        self._baseline_at: Optional[int] = None
        self._consecutive_rejects = 0

    def classify(self, stamp_ns: int, arrival_ns: int) -> str:
        """Class of a sample; ``ok``/``late`` samples become the last accepted one."""
        p = self.policy
        offset = int(arrival_ns) - int(stamp_ns)
        last = self.last_stamp
        if last is not None and stamp_ns == last:
            return 'duplicate'
        verdict = None
        if last is not None and stamp_ns < last:
            verdict = 'old'
        elif self._baseline is not None:
            base = self._baseline + int(p.baseline_leak * max(0, arrival_ns - self._baseline_at))
            if offset < base - int(p.max_future * 1e9):
                verdict = 'future'
        if verdict is not None:
            self._consecutive_rejects += 1
            if self._consecutive_rejects < p.resync_after:
                return verdict
            self.reset()  # the stream re-based itself (restart, clock jump): follow it
            verdict = 'resync'
        self._consecutive_rejects = 0
        if self._baseline is None:
            self._baseline, self._baseline_at = offset, arrival_ns
            late = False
        else:
            base = self._baseline + int(p.baseline_leak * max(0, arrival_ns - self._baseline_at))
            late = offset > base + int(p.max_latency * 1e9)
            if offset <= base:
                self._baseline, self._baseline_at = offset, arrival_ns
        self.last_stamp = int(stamp_ns)
        if verdict == 'resync':
            return 'resync'
        return 'late' if late else 'ok'


# ---- the supervised controller ------------------------------------------------------------------
@dataclass(frozen=True)
class SafetyConfig:
    """
    Everything :class:`SafeController` needs besides the schemes.

    ``gap_fill_max``: missed samples (stamp gap − 1) filled by stepping the scheme with the
    held measurement; a larger gap restarts the scheme bumplessly instead (0 = never fill).
    ``min_rate_fraction``: below this fraction of the nominal IMU rate the stream is "slow"
    (diagnostics WARN; ``low_rate_action`` 'fallback' also runs the fallback scheme meanwhile).
    ``rate_window``: samples of the stamp-interval average.
    ``state_margin``: factor on the ℓ1 state bound.  ``fault_window``: a scheme that faults
    again within this many samples after a reset is replaced by the fallback scheme.
    """

    bounds: PhysicalBounds = field(default_factory=PhysicalBounds)
    stamps: StampPolicy = field(default_factory=StampPolicy)
    gap_fill_max: int = param(
        50,
        'samples',
        'missed samples filled by stepping the scheme with the measurement held; larger gaps '
        'restart the scheme',
        0,
        10**6,
    )
    min_rate_fraction: float = param(
        0.5, '', 'IMU rate below this fraction of nominal → WARN (and low_rate_action)', 0.0, 1.0
    )
    rate_window: int = param(
        20, 'samples', 'stamp intervals averaged for the IMU rate', 2, 10**6
    )
    low_rate_action: str = param(
        'warn', '', "on a low IMU rate: 'warn' only, or run the 'fallback' scheme until it recovers"
    )
    state_margin: float = param(
        2.0,
        '',
        'factor on the worst-case state bound beyond which a scheme state is diverged',
        1.0,
        1e9,
    )
    fault_window: int = param(
        100,
        'samples',
        'a scheme faulting again within this many samples of a reset is replaced by the fallback',
        0,
        10**9,
    )

    def __post_init__(self):
        if (
            isinstance(self.gap_fill_max, bool)
            or not isinstance(self.gap_fill_max, int)
            or self.gap_fill_max < 0
        ):
            raise SafetyError(f'gap_fill_max: expected an integer ≥ 0, got {self.gap_fill_max!r}')
        if not (0.0 < float(self.min_rate_fraction) <= 1.0):
            raise SafetyError(
                f'min_rate_fraction: expected 0 < value ≤ 1, got {self.min_rate_fraction!r}'
            )
        if not isinstance(self.rate_window, int) or self.rate_window < 2:
            raise SafetyError(f'rate_window: expected an integer ≥ 2, got {self.rate_window!r}')
        if self.low_rate_action not in ('warn', 'fallback'):
            raise SafetyError(
                f"low_rate_action: expected 'warn' or 'fallback', got {self.low_rate_action!r}"
            )
        if not (math.isfinite(self.state_margin) and self.state_margin >= 1.0):
            raise SafetyError(f'state_margin: expected a number ≥ 1, got {self.state_margin!r}')
        if not isinstance(self.fault_window, int) or self.fault_window < 0:
            raise SafetyError(f'fault_window: expected an integer ≥ 0, got {self.fault_window!r}')


COUNTERS = (
    'samples',
    'rejected_samples',
    'rejected_nonfinite',
    'rejected_quaternion',
    'rejected_bounds',
    'rejected_frame',
    'rejected_old',
    'rejected_future',
    'duplicates',
    'late_samples',
    'stamp_resyncs',
    'gap_samples_filled',
    'gap_restarts',
    'clamped',
    'nonfinite_commands',
    'state_faults',
    'scheme_exceptions',
    'fallbacks',
    'low_rate_events',
    'rejected_references',
)


class TorqueClamp:
    """
    Final clamp ``u ← clip(u, −T_max, T_max)``; a non-finite ``u`` becomes ``fallback``.

    Counts values that needed clipping (``clamped``) and non-finite ones (``nonfinite``).
    """

    def __init__(self, torque_max: float):
        if not (math.isfinite(torque_max) and torque_max > 0):
            raise SafetyError(f'torque_max: expected a positive finite number, got {torque_max!r}')
        self.torque_max = float(torque_max)
        self.clamped = 0
        self.nonfinite = 0

    def __call__(self, u, fallback: float = 0.0) -> float:
        u = float(u)
        if not math.isfinite(u):
            self.nonfinite += 1
            u = float(fallback) if math.isfinite(fallback) else 0.0
        t = self.torque_max
        if u > t or u < -t:
            self.clamped += 1
            u = t if u > t else -t
        return u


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

    Notes
    -----
    :meth:`process` takes the *decoded* sample; the caller checks the message fields
    (quaternion, frame) first and calls :meth:`reject` for those.
    """

    def __init__(
        self,
        scheme,
        make_fallback: Callable[[], object],
        torque_max: float,
        sample_period: float,
        config: SafetyConfig = SafetyConfig(),
        log: Optional[Callable[[str], None]] = None,
    ):
        self.config = config
        self.make_fallback = make_fallback
        self.dt_ns = int(round(sample_period * 1e9))
        self.clamp = TorqueClamp(torque_max)
        self.stamps = StampMonitor(config.stamps)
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
        self._since_reset = 10**9
        self._bound = None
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
        Compute ``scheme``'s state bound now (5–50 ms) and keep it on the object.

        So that a later swap in the sample loop does not stall it (the node calls this where it
        designs a candidate, in the parameter callback).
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
            self._bound_core = core
        self._bound_age = 0

    def _current_bound(self):
        """
        The bound, or None while a self-retuning scheme's new core has no bound yet
        (recomputed at most every 1000 samples so retuning never costs a design per sample).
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
        """Operator swap (parameter change): ``scheme`` takes over bumplessly; ends a fallback."""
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

    def restart(self):
        """After a timeout: the next sample restarts the scheme and any stamp is accepted."""
        self.needs_reset = True
        self.stamps.reset()
        self._intervals.clear()

    def process(
        self, stamp_ns: int, arrival_ns: int, y, reference, pending=None
    ) -> Tuple[str, float]:
        """
        Handle one decoded sample.

        Parameters
        ----------
        stamp_ns, arrival_ns : int
            Sample stamp and arrival time (any clock; only offsets are compared), ns.
        y : array_like, shape (3,)
            ``(φ_m, φ̇_m, a_m)``.
        reference : (2,) or callable(stamp_ns) -> (2,)
            ``(φ_des, φ̇_des)``; a callable is evaluated only for an accepted sample.
        pending : Scheme, optional
            A scheme to swap in (bumplessly) at this sample if it is accepted.

        Returns
        -------
        (status, u)
            status ``'ok'`` (u to send), ``'duplicate'`` (answer with ``u`` = the last
            command, nothing stepped) or ``'rejected'`` (no command).
        """
        why = check_measurement(y, self.config.bounds)
        if why is not None:
            self.reject('rejected_nonfinite' if 'non-finite' in why else 'rejected_bounds', why)
            return 'rejected', self.last_command
        last = self.stamps.last_stamp
        verdict = self.stamps.classify(stamp_ns, arrival_ns)
        if verdict == 'duplicate':
            self.counts['duplicates'] += 1
            return 'duplicate', self.last_command
        if verdict in ('old', 'future'):
            self.reject(
                f'rejected_{verdict}',
                f'stamp {stamp_ns} ns is {"older than" if verdict == "old" else "ahead of"} '
                f'the stream (last accepted {last} ns)',
            )
            return 'rejected', self.last_command
        if verdict == 'late':
            self.counts['late_samples'] += 1
        if verdict == 'resync':
            self.counts['stamp_resyncs'] += 1
            self.log(f'IMU stamps re-based at {stamp_ns} ns; following the new stream')
            self.needs_reset = True
            last = None
        y = np.asarray(y, dtype=float)
        if callable(reference):
            reference = reference(stamp_ns)
        reference = (float(reference[0]), float(reference[1]))
        if pending is not None:
            self.swap(pending, y, reference)
        gap = 1 if last is None else max(1, int(round((stamp_ns - last) / self.dt_ns)))
        self._update_rate(stamp_ns, last, y, reference)
        scheme = self.scheme
        if self.needs_reset:
            gap = 1
        elif gap - 1 > self.config.gap_fill_max:
            self.counts['gap_restarts'] += 1
            self.needs_reset = True
            gap = 1
        try:
            if self.needs_reset:
                scheme.reset(y, self.last_command, reference)
                self.needs_reset = False
                self._since_reset = 0
            if gap > 1 and self.last_measurement is not None:
                # missed samples: the filters advance with the measurement held (ZOH of y)
                held, held_ref = self.last_measurement, self.last_reference
                for _ in range(gap - 1):
                    scheme.step(held, held_ref)
                self.counts['gap_samples_filled'] += gap - 1
            try:
                u = scheme.step(y, reference)
            except NonFiniteInputError:
                # the inputs were checked finite: the scheme's own state is not
                self.counts['state_faults'] += 1
                self.log(
                    f'{getattr(scheme, "name", "?")}: non-finite state; reset from the measurement'
                )
                scheme.reset(y, self.last_command, reference)
                self._since_reset = 0
                u = scheme.step(y, reference)
        except Exception as exc:  # a scheme bug must not take the node (or the robot) down
            self.counts['scheme_exceptions'] += 1
            self._fall_back(f'step raised {type(exc).__name__}: {exc}', y, reference)
            u = self.scheme.step(y, reference)
        u = self._check_scheme(u, y, reference)
        u = self.clamp(u, fallback=self.last_command)
        self.counts['clamped'] = self.clamp.clamped
        self.counts['nonfinite_commands'] = self.clamp.nonfinite
        self.last_command = u
        self.last_measurement = y
        self.last_reference = reference
        self.counts['samples'] += 1
        self._since_reset += 1
        return 'ok', u

    def _check_scheme(self, u, y, reference):
        """Detect a non-finite or diverged scheme state/output; reset or fall back."""
        fault = None
        state = self.scheme.state
        bound = self._current_bound()
        if not math.isfinite(float(u)):
            fault = f'non-finite output {u!r}'
        elif bound is not None and state.shape == bound.shape:
            # one comparison per sample: NaN and ±inf fail ``<=`` as a state beyond its bound does
            if not (np.abs(state) <= bound).all():
                fault = _state_fault(state, bound)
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
        self._intervals.append(stamp_ns - last)
        if len(self._intervals) < self._intervals.maxlen:
            return
        mean = sum(self._intervals) / len(self._intervals)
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
        return 1e9 * len(self._intervals) / max(sum(self._intervals), 1)


_HUGE = np.finfo(float).max


def _state_fault(state, bound) -> str:
    """Return why ``state`` fails its ``bound`` (non-finite, or the worst entry beyond it)."""
    if not np.isfinite(state).all():
        return 'non-finite state'
    i = int(np.argmax(np.abs(state) / bound))
    return f'state x[{i}] = {state[i]:.3g} beyond its bound {bound[i]:.3g}'


# ---- fault models for the plant --------------------------------------------------------------------
@dataclass(frozen=True)
class FaultConfig:
    """
    Faults the plant injects into its IMU stream (all off by default).

    drop_probability : probability of dropping each sample (independent).
    burst_probability : probability per sample that a drop burst starts.
    burst_length : samples per burst.
    latency : extra delay of every sample, s (rounded to whole samples).
    bias_time, bias : from ``bias_time`` s on, ``bias`` (rad, rad/s, m/s²) is added.
    noise_time, noise_duration, noise_std : Gaussian noise of std ``noise_std`` (rad, rad/s,
        m/s²) added over ``[noise_time, noise_time + noise_duration)`` s.
    stuck_time, stuck_duration : the measurement is frozen at its value at ``stuck_time`` over
        ``[stuck_time, stuck_time + stuck_duration)`` s (stamps keep advancing).
    Negative times mean "never".
    """

    drop_probability: float = 0.0
    burst_probability: float = 0.0
    burst_length: int = 0
    latency: float = 0.0
    bias_time: float = -1.0
    bias: Tuple[float, float, float] = (0.0, 0.0, 0.0)
    noise_time: float = -1.0
    noise_duration: float = 0.0
    noise_std: Tuple[float, float, float] = (0.0, 0.0, 0.0)
    stuck_time: float = -1.0
    stuck_duration: float = 0.0

    def __post_init__(self):
        for name in ('drop_probability', 'burst_probability'):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0.0 <= v <= 1.0):
                raise SafetyError(f'faults.{name}: expected a probability in [0, 1], got {v!r}')
        if (
            isinstance(self.burst_length, bool)
            or not isinstance(self.burst_length, int)
            or self.burst_length < 0
        ):
            raise SafetyError(
                f'faults.burst_length: expected an integer ≥ 0, got {self.burst_length!r}'
            )
        for name in ('latency', 'noise_duration', 'stuck_duration'):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise SafetyError(f'faults.{name}: expected a finite number ≥ 0, got {v!r}')
        for name in ('bias_time', 'noise_time', 'stuck_time'):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise SafetyError(f'faults.{name}: expected a finite number, got {v!r}')
        for name in ('bias', 'noise_std'):
            v = tuple(float(c) for c in getattr(self, name))
            if len(v) != 3 or not all(math.isfinite(c) for c in v):
                raise SafetyError(f'faults.{name}: expected 3 finite numbers, got {v!r}')
            if name == 'noise_std' and any(c < 0 for c in v):
                raise SafetyError(f'faults.noise_std: expected values ≥ 0, got {v!r}')
            object.__setattr__(self, name, v)

    @property
    def active(self) -> bool:
        return (
            self.drop_probability > 0
            or (self.burst_probability > 0 and self.burst_length > 0)
            or self.latency > 0
            or self.bias_time >= 0
            or self.noise_time >= 0
            or self.stuck_time >= 0
        )


class FaultModel:
    """
    Applies a :class:`FaultConfig` to the IMU samples, one call per sample (seeded).

    ``apply(k, y)`` returns the sample to publish — ``None`` if dropped — and :meth:`delayed`
    turns a stream into the latency-shifted one: samples emerge ``latency_samples`` later.
    """

    def __init__(self, config: FaultConfig, sample_period: float, seed: int = 0):
        self.config = config
        self.dt = float(sample_period)
        self.rng = np.random.default_rng(seed)
        self.latency_samples = int(round(config.latency / self.dt))
        self._burst_left = 0
        self._stuck_value = None
        self._queue: deque = deque()
        self.counts = {
            'dropped': 0,
            'bursts': 0,
            'biased': 0,
            'noisy': 0,
            'stuck': 0,
            'delayed': 0,
        }

    def _in(self, t, start, duration):
        return start >= 0 and start <= t < start + duration

    def corrupt(self, k: int, y) -> np.ndarray:
        """Bias, noise burst and stuck sensor applied to sample ``k`` (no drop, no delay)."""
        c = self.config
        t = k * self.dt
        out = np.array(y, dtype=float)
        if self._in(t, c.stuck_time, c.stuck_duration):
            if self._stuck_value is None:
                self._stuck_value = out.copy()
            self.counts['stuck'] += 1
            out = self._stuck_value.copy()
        else:
            self._stuck_value = None
        if c.bias_time >= 0 and t >= c.bias_time:
            out += c.bias
            self.counts['biased'] += 1
        if self._in(t, c.noise_time, c.noise_duration):
            out += self.rng.standard_normal(3) * np.asarray(c.noise_std)
            self.counts['noisy'] += 1
        return out

    def dropped(self, k: int) -> bool:
        """Whether sample ``k`` is lost (random drop or inside a burst)."""
        c = self.config
        if self._burst_left > 0:
            self._burst_left -= 1
            self.counts['dropped'] += 1
            return True
        if (
            c.burst_probability > 0
            and c.burst_length > 0
            and self.rng.random() < c.burst_probability
        ):
            self._burst_left = c.burst_length - 1
            self.counts['bursts'] += 1
            self.counts['dropped'] += 1
            return True
        if c.drop_probability > 0 and self.rng.random() < c.drop_probability:
            self.counts['dropped'] += 1
            return True
        return False

    def apply(self, k: int, y) -> Optional[np.ndarray]:
        """Sample ``k`` as it leaves the sensor: corrupted, or None if dropped."""
        out = self.corrupt(k, y)
        return None if self.dropped(k) else out

    def delayed(self, k: int, item):
        """
        Push ``(k, item)`` (item None = nothing sent).

        Return the list of ``(k', item')`` due at sample ``k`` (those sent ``latency_samples``
        earlier).
        """
        if item is not None:
            self._queue.append((k, item))
            if self.latency_samples:
                self.counts['delayed'] += 1
        due = []
        while self._queue and self._queue[0][0] + self.latency_samples <= k:
            due.append(self._queue.popleft())
        return due


__all__ = [
    'SafetyError',
    'PhysicalBounds',
    'check_quaternion',
    'check_measurement',
    'check_reference',
    'state_bound',
    'StampPolicy',
    'StampMonitor',
    'SafetyConfig',
    'COUNTERS',
    'TorqueClamp',
    'SafeController',
    'FaultConfig',
    'FaultModel',
]
