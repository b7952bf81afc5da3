"""
The safety layer's checks and configuration (pure): bounds, state bound, clamp, counters.

:class:`PhysicalBounds` holds the limits of the decoded IMU signals and of the reference;
the ``check_*`` functions return the reason to reject a value (or None); :func:`state_bound`
is the ℓ1 bound on a scheme's state that :class:`flexbalance.safety.supervisor.SafeController` uses
to
detect a diverged state (derivation in :mod:`flexbalance.safety.supervisor`); :class:`TorqueClamp`
is the
final clamp of every command; :class:`CommandDeadman` is the actuator side's deadman (the torque
a command may hold for at most ``command_timeout``).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
import math
from typing import Optional

import numpy as np

from .stamps import StampPolicy
from ..errors import SafetyError
from ..imu.decoder import REFUSALS
from ..units import param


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
        """Return the bounds ``|v_j|`` of the inputs ``[φ_m, φ̇_m, a_m, φ_des, φ̇_des]``, (5,)."""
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
    phi, dphi, acc = y
    phi, dphi, acc = float(phi), float(dphi), float(acc)
    if (
        abs(phi) <= bounds.max_angle
        and abs(dphi) <= bounds.max_rate
        and abs(acc) <= bounds.max_acceleration
    ):
        return None  # the common case in three comparisons (NaN and ±inf fail them too)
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
        The bound per state.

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


# ---- configuration and counters of the supervised controller --------------------------------
@dataclass(frozen=True)
class SafetyConfig:
    """
    Everything :class:`SafeController` needs besides the schemes.

    ``gap_fill_max``: missed samples (stamp gap − 1) filled by stepping the scheme with the
    held measurement; a larger gap restarts the scheme bumplessly instead (0 = never fill).
    ``min_rate_fraction``: below this fraction of the nominal IMU rate the stream is "slow"
    (diagnostics WARN; ``low_rate_action`` 'fallback' also runs the fallback scheme meanwhile).
    ``rate_window``: samples of the stamp-interval average.  ``rate_hysteresis``: a slow
    stream counts as recovered only above ``min_rate_fraction · (1 + rate_hysteresis)`` (at
    most the nominal rate), so a rate near the threshold does not flap.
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
        'warn',
        '',
        "on a low IMU rate: 'warn' only, or run the 'fallback' scheme until it recovers"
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
    rate_hysteresis: float = param(
        0.2, '', 'a slow IMU stream counts as recovered above min_rate_fraction * (1 + this)',
        0.0, 1.0,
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
        if not (math.isfinite(self.rate_hysteresis) and 0.0 <= self.rate_hysteresis <= 1.0):
            raise SafetyError(
                f'rate_hysteresis: expected a number in [0, 1], got {self.rate_hysteresis!r}'
            )

    @property
    def recover_rate_fraction(self) -> float:
        """Fraction of the nominal rate above which a slow stream counts as recovered."""
        return min(1.0, self.min_rate_fraction * (1.0 + self.rate_hysteresis))


COUNTERS = (
    'samples',
    'rejected_samples',
    'rejected_nonfinite',
    'rejected_quaternion',
    'rejected_bounds',
    'rejected_frame',
    'rejected_undecodable',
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
    'repeated_stamps',
    'refused_samples',
    'refused_rate',
    'refused_interleaved',
) + REFUSALS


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


COMMAND_TIMEOUT_ACTIONS = ('zero', 'hold')
COMMAND_TIMEOUT = 0.02  # s: the actuator's default deadman, a few samples of a 1 kHz loop


class CommandDeadman:
    """
    The actuator side's deadman: which torque to apply, given the latest command and its age.

    ::

        applied(t) = u_c          while t − t_c ≤ timeout   (u_c the latest command, at t_c)
                   = 0 | u_c      after it ('zero' | 'hold'), until the next command comes
                   = 0 | u_c      while a conflict is set (several command publishers)
                   = 0            before the first command

    Times are integers in ns on the actuator's own clock (steady time on a robot, simulated
    time in a lockstep simulation).  A command that comes during a conflict is ignored: with
    two publishers on the topic neither can be trusted.

    Parameters
    ----------
    timeout : float
        s, > 0: the longest a command is applied without a newer one.
    action : {'zero', 'hold'}
        What the actuator applies once the latest command is older than ``timeout``.

    Attributes
    ----------
    command : float
        N·m, the latest command accepted.
    applied_torque : float
        N·m, what the last :meth:`applied` returned.
    timeouts : int
        How often the latest command aged beyond ``timeout``.
    timed_out : bool
        Whether it is older than ``timeout`` now (as of the last :meth:`applied`).
    age_at_timeout : float
        s, the latest command's age when the timeout action was last taken (nan before).
    conflict : str
        Why commands are not trusted now, or ''.
    ignored : int
        Commands that came during a conflict.

    """

    def __init__(self, timeout: float = COMMAND_TIMEOUT, action: str = 'zero'):
        if isinstance(timeout, bool) or not (
            isinstance(timeout, (int, float)) and math.isfinite(timeout) and timeout > 0
        ):
            raise SafetyError(f'command_timeout: expected a positive number of s, got {timeout!r}')
        if action not in COMMAND_TIMEOUT_ACTIONS:
            raise SafetyError(
                f'command_timeout_action: expected one of {COMMAND_TIMEOUT_ACTIONS}, got '
                f'{action!r}'
            )
        self.timeout = float(timeout)
        self.action = action
        self._timeout_ns = int(round(timeout * 1e9))
        self.command = 0.0
        self.applied_torque = 0.0
        self._at_ns = None
        self.timeouts = 0
        self.timed_out = False
        self.age_at_timeout = math.nan
        self.conflict = ''
        self.ignored = 0

    def receive(self, u: float, now_ns: int) -> bool:
        """Take command ``u`` (N·m, finite) received at ``now_ns``; return whether it was."""
        if self.conflict:
            self.ignored += 1
            return False
        self.command = u
        self._at_ns = now_ns
        self.timed_out = False
        return True

    def applied(self, now_ns: int) -> float:
        """Return the torque (N·m) to apply at ``now_ns`` (kept as :attr:`applied_torque`)."""
        self.applied_torque = u = self._applied(now_ns)
        return u

    def _applied(self, now_ns):
        if self._at_ns is None:
            return 0.0  # nothing commanded yet
        if self.conflict:
            return self._timeout_torque()
        if now_ns - self._at_ns <= self._timeout_ns:
            return self.command
        if not self.timed_out:
            self.timed_out = True
            self.timeouts += 1
            self.age_at_timeout = (now_ns - self._at_ns) * 1e-9
        return self._timeout_torque()

    def _timeout_torque(self) -> float:
        return 0.0 if self.action == 'zero' else self.command

    def age(self, now_ns: int) -> float:
        """Return the latest command's age at ``now_ns`` (s; inf before the first one)."""
        return math.inf if self._at_ns is None else (now_ns - self._at_ns) * 1e-9

    def set_conflict(self, why: str) -> None:
        """Distrust every command (``why`` non-empty) or trust them again (``''``)."""
        self.conflict = why


__all__ = [
    'SafetyError',
    'PhysicalBounds',
    'check_quaternion',
    'check_measurement',
    'check_reference',
    'state_bound',
    'SafetyConfig',
    'COMMAND_TIMEOUT',
    'COMMAND_TIMEOUT_ACTIONS',
    'CommandDeadman',
    'COUNTERS',
    'TorqueClamp',
]
