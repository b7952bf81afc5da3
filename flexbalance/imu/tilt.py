"""
Tilt of the IMU from its gyro and the gravity direction its accelerometer sees (pure).

For an IMU that publishes no orientation (REP 145: ``orientation_covariance[0] = −1``, the
``imu/data_raw`` of most drivers) the controller still needs ``φ_m``.  This complementary
filter with gyro-bias estimation fuses, in the balance plane,

* ``ω`` — the gyro rate about the plane's axis (``φ̇_m``), rad/s;
* ``f_t`` — the specific force along the tangential axis of the IMU
  (:mod:`flexbalance.imu.frames`), m/s², gravity included (``f_u``, along the torso, is
  taken for the interface but not needed: the lever-arm model uses only ``f_t``).

Model: the IMU sits a distance ``l`` from the joint and is turned by ``φ_m``, so (SPEC §1.5,
:func:`flexbalance.imu.frames.encode`)

    f_t = l φ̈_m − g sin φ_m            f_u = g cos φ_m − l φ̇_m²

The tangential specific force gives ``−f_t/g = sin φ_m − (l/g) φ̈_m``: at the structural
resonances the tangential acceleration term is ~10³ times the angle (and up to half a g), so it
must be compensated, not merely filtered, and before any nonlinearity — an ``atan2`` of the raw
force would bend the vibration into a bias.  With ``θ_g = −f_t/g + (φ̂ − sin φ̂)`` (the
sine's curvature taken at the last estimate, a correction of φ³/6 ≈ 1 µrad at 2°),
``θ_g = φ_m − (l/g) φ̈_m`` and the filter (``k = 1/τ``, ``k_i = k/τ_b``)::

    dφ̂/dt = ω − b̂ + k e        db̂/dt = −k_i e        e = θ_g + (l/g) ω̇ − φ̂

has ``φ̂ = H_g θ_g + H_ω ω`` with ``H_g = (k s + k_i)/(s² + k s + k_i)`` and
``H_ω = s (1 + (l/g)(k s + k_i))/(s² + k s + k_i)``, and for ideal signals
``H_g (1 − (l/g) s²) + H_ω s = 1``: **φ̂ = φ_m exactly, with no lag, for any τ** (complementary).
What the estimate does differ by (docs/NODES.md, "Tilt estimate"):

* gyro bias ``b``: no steady-state error (``H_ω(0) = 0``), it decays with ``τ_b``; without bias
  estimation (``τ_b = 0``) the error is ``τ b``;
* accelerometer bias ``b_a`` along t: ``−b_a / g`` (not observable from these signals);
* lever-arm error ``δl``: ``(δl/g) Ω k |φ|`` at a frequency Ω ≫ k (the vibration leaks in);
* gyro white noise passes with the gain ``k l / g``, accelerometer noise low-passed by ``H_g``;
* ``g`` is the configured one (a 1 % error in g scales ``−f_t/g`` by 1 %: a 1 % tilt error).

Discretisation (states ``x = [φ̂, b̂]``, ``A = [[−k, −1], [k_i, 0]]``, ``b_θ = [k, −k_i]ᵀ``,
``b_ω = [1, 0]ᵀ``): the trapezoid rule with ``h = T/2``, so the gyro integral is exact to
``(ΩT)²/12`` in the balance band, and the lever-arm term ``(l/g) ω̇`` by the Tustin derivative
pre-warped at ``ω_w`` (exact there: put it among the structural resonances, where the
cancellation matters)::

    (I − hA) x_k = (I + hA) x_{k−1} + h b_θ (θ_k + θ_{k−1}) + ρ (l/g) b_θ (ω_k − ω_{k−1})
                   + h b_ω (ω_k + ω_{k−1}),          ρ = (ω_w T/2) / tan(ω_w T/2)

(``h (ω̇_k + ω̇_{k−1})`` of the trapezoid is ``ρ (ω_k − ω_{k−1})`` for the pre-warped derivative,
so no derivative is ever formed).  One call of :meth:`TiltEstimator.update` is one sample
period; over a gap the caller holds the last sample for each missed period, as the schemes do.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Optional

import numpy as np

from ..units import check_fields, param


class TiltError(ValueError):
    """An invalid tilt-estimator setting (the message names it)."""


@dataclass(frozen=True)
class TiltSettings:
    """Time constants of the tilt estimator (ROS parameters ``tilt.*``)."""

    time_constant: float = param(
        1.0, 's', 'crossover time constant tau: the accelerometer below 1/tau rad/s, the '
        'integrated gyro above', 0.01, 100.0
    )
    bias_time_constant: float = param(
        10.0, 's', 'time constant of the gyro-bias estimate; 0 = no bias estimation', 0.0, 1.0e4
    )

    def __post_init__(self):
        check_fields(self, TiltError, 'tilt.')
        if 0 < self.bias_time_constant <= self.time_constant:
            raise TiltError(
                f'tilt.bias_time_constant: must exceed tilt.time_constant = '
                f'{self.time_constant} s (or be 0), got {self.bias_time_constant}'
            )


def gravity_angle(f_t: float, gravity: float, near: float = 0.0) -> float:
    """
    Return ``θ_g = −f_t/g + (φ − sin φ)`` at ``φ = near`` (rad).

    For ideal signals ``θ_g = φ_m − (l/g) φ̈_m`` (the sine's curvature taken at ``near``).
    """
    return -f_t / gravity + (near - math.sin(near))


class TiltEstimator:
    """
    Complementary filter with gyro-bias estimate (module docstring), one plane, float maths.

    After :meth:`reset` the crossover gain starts at ``1/τ_0`` (``STARTUP_TIME_CONSTANT``) and
    falls as ``1/(τ_0 + t)`` to ``1/τ``, without bias estimation: the first estimate averages
    the gravity direction over the time since the start instead of trusting one sample.

    Parameters
    ----------
    settings : TiltSettings
    sample_period : float
        ``T`` (s), one :meth:`update` per period.
    length : float
        ``l`` (m), joint → IMU.
    gravity : float
        ``g`` (m/s²).
    prewarp : float, optional
        ``ω_w`` (rad/s) of the Tustin discretisation, below π/T; None: plain Tustin.

    """

    STARTUP_TIME_CONSTANT = 0.05  # s

    def __init__(
        self,
        settings: TiltSettings,
        sample_period: float,
        length: float,
        gravity: float,
        prewarp: Optional[float] = None,
    ):
        checked = (('sample_period', sample_period), ('length', length), ('gravity', gravity))
        for name, v in checked:
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise TiltError(f'{name}: expected a positive finite number, got {v!r}')
        self.settings = settings
        self.dt = float(sample_period)
        self.length, self.gravity = float(length), float(gravity)
        h = 0.5 * self.dt
        if prewarp is None:
            rho = 1.0
        else:
            if not (0.0 < prewarp < math.pi / self.dt):
                raise TiltError(
                    f'prewarp: must be in (0, π/T = {math.pi / self.dt:.6g}) rad/s, got {prewarp}'
                )
            rho = 0.5 * prewarp * self.dt / math.tan(0.5 * prewarp * self.dt)
        self._h, self._rho = h, rho
        self._gains = self._design(1.0 / settings.time_constant, with_bias=True)
        self.angle = math.nan
        self.bias = 0.0
        self._prev = (0.0, 0.0)
        self.initialised = False
        self._since_reset = 0

    def _design(self, k: float, with_bias: bool):
        """
        Discrete gains ``(M, n_θ, n_Δ, n_ω)`` for the crossover gain ``k`` (1/s), as tuples.

        ``(I − hA)⁻¹ = [[1, −h], [h k_i, 1 + h k]] / D`` with ``D = 1 + h k + h² k_i``, in
        closed form: the start-up designs one gain per sample.
        """
        tb = self.settings.bias_time_constant
        ki = k / tb if (with_bias and tb > 0) else 0.0
        h = self._h
        d = 1.0 + h * k + h * h * ki

        def solve(v0, v1):  # (I − hA)⁻¹ v
            return ((v0 - h * v1) / d, (h * ki * v0 + (1.0 + h * k) * v1) / d)

        c = self._rho * self.length / self.gravity
        (m00, m10), (m01, m11) = solve(1.0 - h * k, h * ki), solve(-h, 1.0)  # columns of I + hA
        return (
            (m00, m01, m10, m11),  # (I − hA)⁻¹ (I + hA), row-major
            solve(h * k, -h * ki),
            solve(c * k, -c * ki),
            solve(h, 0.0),
        )

    def reset(self, rate: float, f_t: float, f_u: float, bias: Optional[float] = None) -> float:
        """
        Start from the gravity direction of this sample (the IMU taken as not accelerating).

        ``bias`` (rad/s): the gyro-bias estimate to start from; None keeps the current one.
        Return the angle estimate (rad).
        """
        if bias is not None:
            self.bias = float(bias)
        theta = math.asin(max(-1.0, min(1.0, -f_t / self.gravity)))  # at rest: sin φ = −f_t/g
        theta = gravity_angle(f_t, self.gravity, theta)
        self._prev = (theta, rate)
        self.angle = theta
        self.initialised = True
        self._since_reset = 0
        return theta

    def _advance(self, theta_sum, delta, rate_sum):
        n = self._since_reset = self._since_reset + 1
        tau, tau0 = self.settings.time_constant, self.STARTUP_TIME_CONSTANT
        if n * self.dt + tau0 < tau:
            # start-up: the crossover gain falls as 1/(τ0 + t) towards 1/τ (a running mean of the
            # gravity direction, so one noisy first sample does not linger for τ); no bias yet
            m, nt, nd, nr = self._design(1.0 / (tau0 + n * self.dt), with_bias=False)
        else:
            m, nt, nd, nr = self._gains
        phi, b = self.angle, self.bias
        self.angle = m[0] * phi + m[1] * b + nt[0] * theta_sum + nd[0] * delta + nr[0] * rate_sum
        self.bias = m[2] * phi + m[3] * b + nt[1] * theta_sum + nd[1] * delta + nr[1] * rate_sum

    def update(self, rate: float, f_t: float, f_u: float) -> float:
        """Advance one sample period with this sample; return ``φ̂`` (rad)."""
        if not self.initialised:
            return self.reset(rate, f_t, f_u)
        theta = gravity_angle(f_t, self.gravity, self.angle)
        prev_theta, prev_rate = self._prev
        self._advance(theta + prev_theta, rate - prev_rate, rate + prev_rate)
        self._prev = (theta, rate)
        return self.angle

    def hold(self):
        """Advance one period over a missed sample, the last sample's signals held."""
        if self.initialised:
            theta, rate = self._prev
            self._advance(2.0 * theta, 0.0, 2.0 * rate)

    def frequency_response(self, omega) -> tuple:
        """``(H_g, H_ω)`` of the discrete filter at ``omega`` (rad/s), complex arrays."""
        omega = np.atleast_1d(np.asarray(omega, dtype=float))
        m, nt, nd, nr = (np.array(v) for v in self._gains)
        M = m.reshape(2, 2)
        out_g, out_w = [], []
        for w in omega:
            z = np.exp(1j * w * self.dt)
            lhs = z * np.eye(2) - M  # x (z − M) = n_θ (z + 1) θ + (n_Δ (z − 1) + n_ω (z + 1)) ω
            out_g.append(np.linalg.solve(lhs, nt * (z + 1.0))[0])
            out_w.append(np.linalg.solve(lhs, nd * (z - 1.0) + nr * (z + 1.0))[0])
        return np.array(out_g), np.array(out_w)


class TiltEstimatingScheme:
    """
    A scheme fed the estimated instead of the measured IMU angle (offline comparison).

    From the measured ``(φ_m, φ̇_m, a_m)`` it rebuilds what the accelerometer reads,
    ``f_t = a_m − g sin φ_m`` and ``f_u = g cos φ_m − l φ̇_m²`` (the noise of ``a_m`` is the
    accelerometer's; the measured angle's noise adds ``g σ_φ``, 2 % of it), and runs ``scheme``
    on ``(φ̂, φ̇_m, f_t + g sin φ̂)`` — the signals the controller node decodes from an IMU
    without orientation.  One plant only (no variant batch).
    """

    def __init__(self, scheme, estimator: TiltEstimator):
        self.scheme = scheme
        self.estimator = estimator
        self.name = f'{getattr(scheme, "name", "?")}+tilt_estimate'

    def _signals(self, measurement):
        phi, rate, acc = (float(v) for v in np.asarray(measurement, dtype=float).reshape(3))
        g, arm = self.estimator.gravity, self.estimator.length
        return rate, acc - g * math.sin(phi), g * math.cos(phi) - arm * rate * rate

    def _input(self, rate, f_t):
        phi = self.estimator.angle
        return np.array([phi, rate, f_t + self.estimator.gravity * math.sin(phi)])

    @property
    def last_command(self):
        return self.scheme.last_command

    def reset(self, measurement, last_command=0.0, reference=(0.0, 0.0)):
        rate, f_t, f_u = self._signals(measurement)
        self.estimator.reset(rate, f_t, f_u, bias=0.0)
        self.scheme.reset(self._input(rate, f_t), last_command, reference)
        return self

    def step(self, measurement, reference=(0.0, 0.0)):
        rate, f_t, f_u = self._signals(measurement)
        self.estimator.update(rate, f_t, f_u)
        return self.scheme.step(self._input(rate, f_t), reference)


__all__ = [
    'TiltError',
    'TiltSettings',
    'TiltEstimator',
    'TiltEstimatingScheme',
    'gravity_angle',
]
