"""
The identification experiment's excitation: a bounded torque added to any scheme's command.

The controller node (parameters ``excitation.*``) and the offline simulator use the same
:class:`ExcitationSettings` and :func:`excitation_signal`: the whole signal is computed once,
before the run, so a sample costs one array lookup.  The excitation is added to the scheme's
command *before* the final clamp ``±T_max``; its bounds (:func:`check_excitation`) keep it a
small fraction of ``T_max`` so that the balance controller keeps authority.

Signals
-------
``multisine``
    Random-phase multisine over every frequency line ``k / duration_s`` in the band (each line
    excited, so a local-polynomial frequency response estimate sees excitation in every bin);
    the phases come from ``seed``; its amplitude is flat.
``chirp``
    Logarithmic sweep from ``f_min_hz`` to ``f_max_hz`` over ``duration_s``.

Both start and end with a raised-cosine ramp of :data:`RAMP_S` so the torque has no jump.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np
from scipy.signal import chirp

from ..errors import ParameterError
from ..units import param

WAVEFORMS = ('multisine', 'chirp')
RMS_MAX_FRACTION = 0.1  # excitation RMS at most this fraction of T_max
PEAK_MAX_FRACTION = 0.4  # and its peak at most this fraction: the controller keeps the rest
F_MAX_NYQUIST_FRACTION = 0.4  # highest excited frequency, as a fraction of the sample rate
RAMP_S = 0.5  # raised-cosine fade in and out, s


@dataclass(frozen=True)
class ExcitationSettings:
    """The identification excitation (parameters ``excitation.*`` of the controller node)."""

    enabled: bool = param(False, '', 'add the excitation torque to the command')
    signal: str = param('multisine', '', f'excitation signal; one of {", ".join(WAVEFORMS)}')
    f_min_hz: float = param(0.3, 'Hz', 'lowest excited frequency', 0.01, 500.0)
    f_max_hz: float = param(20.0, 'Hz', 'highest excited frequency', 0.01, 500.0)
    rms_nm: float = param(3.0, 'N·m', 'RMS of the excitation torque', 0.0, 1000.0)
    duration_s: float = param(60.0, 's', 'length of the excitation', 1.0, 3600.0)
    start_s: float = param(
        1.0, 's', 'delay from the first IMU sample to the start of the excitation', 0.0, 3600.0
    )
    seed: int = param(0, '', 'seed of the multisine phases', 0, 2**31 - 1)

    def __post_init__(self):
        if self.signal not in WAVEFORMS:
            raise ParameterError(
                f'excitation.signal: expected one of {WAVEFORMS}, got {self.signal!r}'
            )
        for name in ('f_min_hz', 'f_max_hz', 'rms_nm', 'duration_s', 'start_s'):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ParameterError(
                    f'excitation.{name}: must be a finite number ≥ 0, got {value!r}'
                )
        if not 0 < self.f_min_hz < self.f_max_hz:
            raise ParameterError(
                f'excitation: need 0 < f_min_hz < f_max_hz, got {self.f_min_hz} and '
                f'{self.f_max_hz} Hz'
            )
        if self.duration_s < 4 * RAMP_S:
            raise ParameterError(
                f'excitation.duration_s: at least {4 * RAMP_S} s, got {self.duration_s}'
            )


def check_excitation(settings: ExcitationSettings, torque_max: float, sample_period: float):
    """
    Refuse an excitation outside the safe bounds; the message says which bound and why.

    Parameters
    ----------
    settings : ExcitationSettings
        The excitation asked for.
    torque_max : float
        Actuator limit T_max, N·m.
    sample_period : float
        Controller sample period, s.

    Raises
    ------
    ParameterError
        RMS above ``RMS_MAX_FRACTION·T_max``, band above ``F_MAX_NYQUIST_FRACTION`` of the
        sample rate or below the frequency resolution ``1/duration_s``, or a generated peak
        above ``PEAK_MAX_FRACTION·T_max``.

    """
    rms_max = RMS_MAX_FRACTION * torque_max
    if settings.rms_nm > rms_max:
        raise ParameterError(
            f'excitation.rms_nm: {settings.rms_nm} N·m exceeds the safe bound '
            f'{RMS_MAX_FRACTION:g}·T_max = {rms_max:g} N·m (the balance controller must keep '
            f'most of the actuator)'
        )
    f_limit = F_MAX_NYQUIST_FRACTION / sample_period
    if settings.f_max_hz > f_limit:
        raise ParameterError(
            f'excitation.f_max_hz: {settings.f_max_hz} Hz is above '
            f'{F_MAX_NYQUIST_FRACTION:g}·sample rate = {f_limit:g} Hz'
        )
    if settings.f_min_hz < 2.0 / settings.duration_s:
        raise ParameterError(
            f'excitation.f_min_hz: {settings.f_min_hz} Hz is below two frequency lines of a '
            f'{settings.duration_s} s excitation ({2.0 / settings.duration_s:g} Hz): lengthen '
            f'duration_s or raise f_min_hz'
        )
    if settings.enabled:
        peak = float(np.max(np.abs(excitation_signal(settings, sample_period))))
        if peak > PEAK_MAX_FRACTION * torque_max:
            raise ParameterError(
                f'excitation: its peak {peak:.3g} N·m exceeds {PEAK_MAX_FRACTION:g}·T_max = '
                f'{PEAK_MAX_FRACTION * torque_max:g} N·m; lower rms_nm'
            )


def excitation_signal(settings: ExcitationSettings, sample_period: float) -> np.ndarray:
    """
    Return the excitation torque at each sample of its duration, N·m.

    Parameters
    ----------
    settings : ExcitationSettings
        Signal, band, RMS, duration, seed.
    sample_period : float
        Sample period, s.

    Returns
    -------
    ndarray, shape (round(duration_s / sample_period),)
        The torque; its RMS over the whole duration is ``rms_nm``.

    """
    n = int(round(settings.duration_s / sample_period))
    t = np.arange(n) * sample_period
    if settings.signal == 'multisine':
        freqs = np.fft.rfftfreq(n, sample_period)
        lines = (freqs >= settings.f_min_hz) & (freqs <= settings.f_max_hz)
        rng = np.random.default_rng(settings.seed)
        spectrum = np.zeros(len(freqs), dtype=complex)
        spectrum[lines] = np.exp(2j * np.pi * rng.random(int(lines.sum())))
        signal = np.fft.irfft(spectrum, n)
    else:
        signal = chirp(
            t, settings.f_min_hz, t[-1], settings.f_max_hz, method='logarithmic', phi=-90.0
        )
    ramp = np.ones(n)
    m = min(n // 4, int(round(RAMP_S / sample_period)))
    if m > 0:
        edge = 0.5 - 0.5 * np.cos(np.pi * np.arange(m) / m)
        ramp[:m] = edge
        ramp[n - m:] = edge[::-1]
    signal = signal * ramp
    rms = float(np.sqrt(np.mean(signal**2)))
    return signal * (settings.rms_nm / rms) if rms > 0 else signal


class Excitation:
    """
    The excitation torque by sample index, zero before ``start_s`` and after its end.

    Parameters
    ----------
    settings : ExcitationSettings
    torque_max : float
        Actuator limit T_max, N·m (for the bounds check).
    sample_period : float
        Sample period, s.

    """

    def __init__(self, settings: ExcitationSettings, torque_max: float, sample_period: float):
        check_excitation(settings, torque_max, sample_period)
        self.settings = settings
        self.start = int(round(settings.start_s / sample_period))
        self.signal = (
            excitation_signal(settings, sample_period).tolist() if settings.enabled else []
        )

    def at(self, k: int) -> float:
        """Return the excitation torque of sample ``k`` (counted from the first), N·m."""
        i = k - self.start
        return self.signal[i] if 0 <= i < len(self.signal) else 0.0

    @property
    def n_samples(self) -> int:
        """Return the number of samples from the first one to the end of the excitation."""
        return self.start + len(self.signal)


class ExcitedScheme:
    """
    A scheme with the excitation added to its command before the final clamp ``±T_max``.

    The offline counterpart of the controller node's excitation: ``last_excitation`` is what
    the node publishes on ``excitation``.
    """

    def __init__(self, scheme, excitation: Excitation, torque_max: float):
        self.scheme = scheme
        self.excitation = excitation
        self.torque_max = float(torque_max)
        self.name = getattr(scheme, 'name', type(scheme).__name__)
        self.k = 0
        self.last_excitation = 0.0
        self.last_command = 0.0

    def reset(self, measurement, last_command, reference):
        """Reset the wrapped scheme and restart the excitation at sample 0."""
        self.scheme.reset(measurement, last_command, reference)
        self.k = 0

    def step(self, measurement, reference) -> float:
        """Return the clamped scheme command plus the excitation of this sample, N·m."""
        e = self.excitation.at(self.k)
        self.k += 1
        self.last_excitation = e
        u = float(self.scheme.step(measurement, reference)) + e
        self.last_command = min(max(u, -self.torque_max), self.torque_max)
        return self.last_command
