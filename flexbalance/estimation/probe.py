"""
The identification probe of :mod:`.modal_probe`: its settings and its multisine signal.

The probe torque is a sum of cosines (Schroeder phases, low crest factor) on every
``line_spacing``-th bin of the N-point analysis window at the decimated rate, over
``band_hz``: one period is N R raw samples, so every analysis window holds whole periods.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
import functools
import math

import numpy as np


class TrackerError(ValueError):
    """Invalid probe-tracker settings or input."""


@dataclass(frozen=True)
class ProbeSettings:
    """
    Settings of :class:`ModalProbeTracker` (validated on construction).

    Attributes
    ----------
    probe_rms : float
        RMS of the probe torque, N·m (0: no probe, nothing is identified).
    band_hz : tuple of float
        Band of the probe lines and of the modal search, Hz.
    line_spacing : int
        Probe lines on every ``line_spacing``-th bin of the N-point window (≥ 2 with Hann).
    low_lines : tuple of float
        ``(f, g)``: lines below f Hz have g times the amplitude of the others (the first mode
        answers several times more strongly than the third).
    decimation, fft_size, hop : int
        R (raw samples per decimated sample), N (window, decimated samples; the probe
        period is N R raw samples), H (decimated samples between frames).
    averaging : float
        α, weight of a new frame once the running mean has reached 1/α frames.
    settle_s : float
        Probe start-up transient, s: no window starting earlier is analysed.
    min_frames : int
        Frames averaged before any fit.
    persist : int
        Successive frames a mode must pass (agreeing within 2 sigma_confident) to become
        confident.
    damping : float
        Modal damping ratio of the pole grid (the structure's, nominal).
    max_deviation : float
        A mode is searched within ±max_deviation of its initial frequency (relative).
    min_separation : float
        Relative distance between the poles of the pursuit and between assigned modes.
    candidates : int
        Poles found by the pursuit (≥ the number of modes; the assignment picks among them).
    grid_step, refine_span, refine_step : float
        Relative step of the search grid, half-width and step of the refinement grid.
    detection : float
        ΔJ (χ²) a confident mode's pole explains.
    sigma_confident : float
        Largest relative 1-σ frequency uncertainty of a confident mode.
    max_rate : float
        Slew-rate limit of the published estimates, relative change per second.
    change_threshold : float
        A frame whose residual ``|A − G U|²`` (the open-loop part of a: the disturbance
        response, whatever the controller) at its 4 worst lines exceeds this multiple of the
        level seen so far is left out of the average (a transient, until a frame is below
        half the threshold); more than N/H such frames in a row, the last still half as loud
        as the first (not a decaying ringing), are a plant change: the average restarts (the
        estimates are held, no mode is confident until measured again).

    """

    probe_rms: float = 4.0
    band_hz: tuple = (6.0, 21.5)
    line_spacing: int = 2
    low_lines: tuple = (11.0, 0.5)
    decimation: int = 20
    fft_size: int = 256
    hop: int = 64
    averaging: float = 0.1
    settle_s: float = 2.5
    min_frames: int = 6
    persist: int = 3
    damping: float = 0.015
    max_deviation: float = 0.35
    min_separation: float = 0.04
    candidates: int = 4
    grid_step: float = 0.005
    refine_span: float = 0.03
    refine_step: float = 0.002
    detection: float = 25.0
    sigma_confident: float = 0.006
    max_rate: float = 0.3
    change_threshold: float = 12.0

    def __post_init__(self):
        ints = ('line_spacing', 'decimation', 'fft_size', 'hop', 'min_frames', 'persist')
        for name in ints + ('candidates',):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise TrackerError(f'{name}: expected a positive integer, got {v!r}')
            object.__setattr__(self, name, int(v))
        for name in ('band_hz', 'low_lines'):
            v = tuple(float(b) for b in getattr(self, name))
            if len(v) != 2 or not all(map(math.isfinite, v)) or v[1] < 0:
                raise TrackerError(f'{name}: expected two finite numbers ≥ 0, got {v}')
            object.__setattr__(self, name, v)
        for f in fields(self):
            v = getattr(self, f.name)
            if f.type == 'float':
                if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
                    raise TrackerError(f'{f.name}: expected a number, got {v!r}')
                if not (math.isfinite(v) and v >= 0):
                    raise TrackerError(f'{f.name}: must be a finite number ≥ 0, got {v!r}')
                object.__setattr__(self, f.name, float(v))
        n = self.fft_size
        for ok, name, rule in [
            (n >= 16 and not n & (n - 1), 'fft_size', 'a power of two ≥ 16'),
            (self.hop <= self.fft_size, 'hop', f'≤ fft_size = {self.fft_size}'),
            (self.line_spacing >= 2, 'line_spacing', '≥ 2 (Hann-window lines must not touch)'),
            (0 < self.band_hz[0] < self.band_hz[1], 'band_hz', '(low, high) with 0 < low < high'),
            (0.0 < self.averaging <= 1.0, 'averaging', 'in (0, 1]'),
            (0.0 < self.damping < 0.5, 'damping', 'in (0, 0.5)'),
        ] + [
            (getattr(self, n) > 0, n, '> 0')
            for n in ('grid_step', 'refine_span', 'refine_step', 'sigma_confident', 'max_rate')
        ]:
            if not ok:
                raise TrackerError(f'{name}: must be {rule}, got {getattr(self, name)!r}')


def probe_lines(settings: ProbeSettings, dt: float) -> np.ndarray:
    """Bin indices (of the N-point window at the decimated rate) carrying a probe line."""
    s = settings
    bin_hz = 1.0 / (s.fft_size * s.decimation * dt)
    k = np.arange(1, s.fft_size // 2)
    keep = (k * bin_hz >= s.band_hz[0]) & (k * bin_hz <= s.band_hz[1]) & (k % s.line_spacing == 0)
    return k[keep]


@functools.lru_cache(maxsize=16)  # a design per tuner candidate rebuilds the same table
def probe_table(settings: ProbeSettings, dt: float) -> np.ndarray:
    """
    One period (N R raw samples) of the multisine probe, N·m, RMS ``probe_rms`` (read-only).

    Lines at :func:`probe_lines` (``low_lines`` scales the low ones), Schroeder phases
    ``−π k(k+1)/K`` (low crest factor).
    """
    s = settings
    n_raw = s.fft_size * s.decimation
    lines = probe_lines(s, dt)
    K = len(lines)
    if K == 0:
        raise TrackerError(f'band_hz: {s.band_hz} Hz holds no probe line')
    t = np.arange(n_raw)
    phases = -math.pi * np.arange(K) * (np.arange(K) + 1) / K
    f_split, g_low = s.low_lines
    gains = np.where(lines / (s.fft_size * s.decimation * dt) < f_split, g_low, 1.0)
    p = np.cos(2 * math.pi * np.outer(t, lines) / n_raw + phases) @ gains
    table = s.probe_rms * p / math.sqrt(np.sum(gains**2) / 2.0)
    table.setflags(write=False)  # shared by every caller (memoised)
    return table
