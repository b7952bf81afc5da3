"""
Excitation signals for identification and the walking-like scenario (SPEC §3).

All signals are sampled at ``dt`` and returned as :class:`flexbalance.simulation.Scenario`
objects (reference ``(φ_des, φ̇_des)`` in rad, rad/s and disturbance torque ``d`` in N·m), so
the offline simulator, a ROS test harness or a real robot's experiment can replay them.

Logarithmic chirp with a shaped amplitude::

    f(t) = f_0 · (f_1/f_0)^(t/T)                           instantaneous frequency, Hz
    θ(t) = 2π f_0 T / ln(f_1/f_0) · ((f_1/f_0)^(t/T) − 1)  phase, rad
    s(t) = A(f(t)) · w(t) · sin θ(t)
    A(f) = A_0 · min(max((f/f_corner)^p, gain_min), gain_max)     amplitude profile

``w`` is a short raised-cosine fade at the end so the signal returns to zero without a jump
(the sine starts at zero by construction).  Defaults (reasons in docs/ANALYSIS.md):

* disturbance: ``p = +2`` — flat 2 N·m below 2 Hz, rising with f² to 120 N·m: the response to
  a torque falls with about 40 dB/decade, and without the rise the vibration at the upper
  resonances would stay below the IMU's 0.01° quantisation;
* reference: ``p = −2`` — flat 0.5° below 1 Hz, falling with 1/f² to 0.05°: large at low
  frequency, where the model-based schemes let the angle wander by ~0.01° (noise-driven), but
  small near and above the bandwidth, where following the reference takes
  ``I_0 ω² φ_des`` of torque (0.5° at 3 Hz would need 185 N·m > T_max).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
import math

import numpy as np
from scipy.signal import butter, sosfilt

from ..simulation.scenarios import Scenario
from ..units import check_fields, param


@dataclass(frozen=True)
class SweepSettings:
    """Settings of one logarithmic chirp experiment (SPEC §3: 0.1 → 30 Hz)."""

    f_start_hz: float = param(0.1, 'Hz', 'start of the chirp band', 0.0, exclusive_minimum=True)
    f_stop_hz: float = param(30.0, 'Hz', 'end of the chirp band', 0.0, exclusive_minimum=True)
    duration_s: float = param(
        40.0, 's', 'duration of the chirp itself', 0.0, exclusive_minimum=True
    )
    amplitude: float = param(
        1.0, 'rad or N·m', 'amplitude A_0 at corner_hz (rad for the reference, N·m for the '
        'disturbance)'
    )
    corner_hz: float = param(
        2.0, 'Hz', 'corner of the amplitude profile', 0.0, exclusive_minimum=True
    )
    # +2 compensates the 1/ω² of a torque-to-angle path; −2 keeps the inertial torque of a
    # followed reference flat
    exponent: float = param(2.0, '1', 'slope of the profile, A ∝ f^exponent between the limits')
    gain_min: float = param(
        1.0, '1', 'lower limit of the profile, A(f) ≥ gain_min·A_0', 0.0, exclusive_minimum=True
    )
    gain_max: float = param(
        1.0, '1', 'upper limit of the profile, A(f) ≤ gain_max·A_0', 0.0, exclusive_minimum=True
    )
    lead_s: float = param(0.5, 's', 'quiet time before the chirp starts', 0.0)
    # the tail records the response ringing out, so the last frequencies are identified too
    tail_s: float = param(2.0, 's', 'quiet time after the chirp ends', 0.0)
    fade_s: float = param(0.2, 's', 'raised-cosine fade at the end of the chirp', 0.0)

    def __post_init__(self):
        check_fields(self, ValueError)
        if self.f_stop_hz <= self.f_start_hz:
            raise ValueError(
                f'f_stop_hz: must exceed f_start_hz = {self.f_start_hz}, got {self.f_stop_hz}'
            )
        if self.gain_max < self.gain_min:
            raise ValueError(
                f'gain_max: must be ≥ gain_min = {self.gain_min}, got {self.gain_max}'
            )
        if self.fade_s > self.duration_s:
            raise ValueError(
                f'fade_s: must not exceed duration_s = {self.duration_s}, got {self.fade_s}'
            )

    @property
    def total_s(self) -> float:
        return self.lead_s + self.duration_s + self.tail_s

    def amplitude_at(self, f_hz):
        """Return the amplitude profile ``A(f)`` (units of ``amplitude``) at ``f_hz``."""
        f = np.asarray(f_hz, dtype=float)
        with np.errstate(divide='ignore'):
            shape = (f / self.corner_hz) ** self.exponent
        return self.amplitude * np.clip(shape, self.gain_min, self.gain_max)

    def replace(self, **changes) -> 'SweepSettings':
        return dataclasses.replace(self, **changes)


def log_chirp(dt: float, settings: SweepSettings):
    """
    Return a sampled logarithmic chirp with the amplitude profile of ``settings``.

    Parameters
    ----------
    dt : float
        Sample period, s.
    settings : SweepSettings
        Band, duration and amplitude profile of the sweep.

    Returns
    -------
    t : ndarray, shape (N,)
        Sample times, s (``N = round(total_s/dt)``).
    signal : ndarray, shape (N,)
        The chirp (0 during the lead and the tail).
    frequency : ndarray, shape (N,)
        Instantaneous frequency, Hz (NaN outside the chirp).

    """
    if not (dt > 0 and math.isfinite(dt)):
        raise ValueError(f'dt: must be a positive number of seconds, got {dt!r}')
    s = settings
    n = int(round(s.total_s / dt))
    t = np.arange(n) * dt
    tc = t - s.lead_s
    inside = (tc >= 0.0) & (tc < s.duration_s)
    ratio = s.f_stop_hz / s.f_start_hz
    log_ratio = math.log(ratio)
    tau = np.where(inside, tc, 0.0)
    freq = s.f_start_hz * np.exp(log_ratio * tau / s.duration_s)
    phase = (
        2.0
        * math.pi
        * s.f_start_hz
        * s.duration_s
        / log_ratio
        * (np.exp(log_ratio * tau / s.duration_s) - 1.0)
    )
    fade = np.ones(n)
    if s.fade_s > 0:
        left = s.duration_s - tc  # time to the end of the chirp
        in_fade = inside & (left < s.fade_s)
        fade[in_fade] = 0.5 * (1.0 - np.cos(math.pi * left[in_fade] / s.fade_s))
    signal = np.where(inside, s.amplitude_at(freq) * fade * np.sin(phase), 0.0)
    return t, signal, np.where(inside, freq, np.nan)


# Defaults chosen for LOLA's closed loops (reasons in docs/ANALYSIS.md):
#   reference: 0.5° flat up to 1 Hz, falling with 1/f² to 0.05° (from 3.2 Hz on)
#   disturbance: 2 N·m flat up to 2 Hz, rising with f² to 120 N·m (from 15.5 Hz on)
#   both 40 s long (0.1 → 30 Hz), 0.5 s quiet lead, 2 s tail
REFERENCE_SWEEP = SweepSettings(
    amplitude=math.radians(0.5),
    corner_hz=1.0,
    exponent=-2.0,
    gain_min=0.1,
    gain_max=1.0,
    duration_s=40.0,
)
DISTURBANCE_SWEEP = SweepSettings(
    amplitude=2.0, corner_hz=2.0, exponent=2.0, gain_min=1.0, gain_max=60.0, duration_s=40.0
)


def reference_sweep_scenario(dt=0.001, settings: SweepSettings = REFERENCE_SWEEP) -> Scenario:
    """Chirp on ``φ_des`` (rad); ``φ̇_des = 0`` (setpoint only, SPEC §3/§4)."""
    t, sig, _ = log_chirp(dt, settings)
    ref = np.zeros((len(t), 2))
    ref[:, 0] = sig
    return Scenario(
        'reference_sweep', dt, ref, np.zeros(len(t)), settings.lead_s, settings.amplitude
    )


def disturbance_sweep_scenario(dt=0.001, settings: SweepSettings = DISTURBANCE_SWEEP) -> Scenario:
    """Chirp on the disturbance torque ``d`` (N·m); the reference stays 0."""
    t, sig, _ = log_chirp(dt, settings)
    return Scenario(
        'disturbance_sweep', dt, np.zeros((len(t), 2)), sig, settings.lead_s, settings.amplitude
    )


@dataclass(frozen=True)
class WalkingSettings:
    """
    A walking-like frontal-plane load on the upper body (our definition, SPEC §3).

    While walking, the upper body of a biped is rocked sideways once per stride (two steps)
    as the weight shifts between the feet, and every heel strike sends a short torque pulse,
    alternating in sign between the left and the right foot, through the legs.  On top, the
    contact forces are irregular: band-limited white noise.

        d(t) = A_sway sin(π f_step t)                          weight shift, one per stride
             + (−1)^j A_strike  for t − t_j ∈ [0, w_strike)    heel strike j at t_j = j/f_step
             + n(t)                                            white noise, low-passed at f_noise

    The reference stays upright (``φ_des = 0``) unless ``reference_sway_deg`` is non-zero,
    then ``φ_des = reference_sway_deg · sin(π f_step t)`` (a deliberate lean with the stride;
    ``φ̇_des`` stays 0 as in every scenario: setpoint only).

    """

    step_frequency_hz: float = param(
        1.25, 'Hz', 'steps per second (LOLA: about 0.8 s per step)', 0.0, exclusive_minimum=True
    )
    sway_torque_nm: float = param(20.0, 'N·m', 'amplitude of the weight shift A_sway', 0.0)
    strike_torque_nm: float = param(40.0, 'N·m', 'heel-strike pulse torque A_strike', 0.0)
    strike_width_s: float = param(
        0.04, 's', 'heel-strike pulse width w_strike', 0.0, exclusive_minimum=True
    )
    noise_rms_nm: float = param(5.0, 'N·m', 'RMS of the broadband part n(t)', 0.0)
    noise_cutoff_hz: float = param(
        30.0, 'Hz', 'bandwidth f_noise of n(t)', 0.0, exclusive_minimum=True
    )
    reference_sway_deg: float = param(
        0.0, 'deg', 'lean of phi_des with the stride, reference_sway_deg · sin(π f_step t)'
    )
    start_s: float = param(0.5, 's', 'quiet time before walking starts', 0.0)
    duration_s: float = param(12.0, 's', 'duration of the walking', 0.0, exclusive_minimum=True)
    settle_s: float = param(
        2.0, 's', 'time after the start excluded from the RMSE (the initial transient)', 0.0
    )

    def __post_init__(self):
        check_fields(self, ValueError)
        if self.settle_s >= self.duration_s:
            raise ValueError(f'settle_s: must be shorter than duration_s = {self.duration_s}')


def walking_scenario(dt=0.001, settings: WalkingSettings = WalkingSettings(), seed=0) -> Scenario:
    """
    Return the walking-like scenario of :class:`WalkingSettings` (deterministic for a seed).

    ``event_time`` of the result is the first sample included in the RMSE
    (``start_s + settle_s``).
    """
    s = settings
    n = int(round((s.start_s + s.duration_s) / dt))
    t = np.arange(n) * dt
    tw = t - s.start_s
    walking = tw >= 0
    d = np.zeros(n)
    d += np.where(walking, s.sway_torque_nm * np.sin(math.pi * s.step_frequency_hz * tw), 0.0)
    step_index = np.floor(tw * s.step_frequency_hz + 1e-9)
    since_strike = tw - step_index / s.step_frequency_hz
    strike = walking & (since_strike < s.strike_width_s - 1e-12)
    d += np.where(strike, s.strike_torque_nm * np.where(step_index % 2 == 0, 1.0, -1.0), 0.0)
    if s.noise_rms_nm > 0:
        rng = np.random.default_rng(seed)
        white = rng.standard_normal(n)
        nyquist = 0.5 / dt
        if s.noise_cutoff_hz < nyquist:
            sos = butter(4, s.noise_cutoff_hz / nyquist, output='sos')
            white = sosfilt(sos, white)
        white = white[walking]
        if white.size > 1 and np.std(white) > 0:
            d[walking] += s.noise_rms_nm * white / np.sqrt(np.mean(white**2))
    ref = np.zeros((n, 2))
    if s.reference_sway_deg:
        w = math.pi * s.step_frequency_hz
        ref[:, 0] = np.where(walking, math.radians(s.reference_sway_deg) * np.sin(w * tw), 0.0)
    return Scenario('walking', dt, ref, d, s.start_s + s.settle_s, s.sway_torque_nm)
