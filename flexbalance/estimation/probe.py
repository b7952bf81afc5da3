"""
The identification probe of :mod:`.modal_probe`: its settings and its multisine signal.

The probe torque is a sum of cosines (Schroeder phases, low crest factor) on every
``line_spacing``-th bin of the N-point analysis window at the decimated rate, over
``band_hz``: one period is N R raw samples, so every analysis window holds whole periods.
"""

from __future__ import annotations

from dataclasses import dataclass
import functools
import math

import numpy as np

from ..units import check_fields, param


class TrackerError(ValueError):
    """Invalid probe-tracker settings or input."""


_COUNT = {'minimum': 1}  # a whole number of samples, frames, lines or poles


@dataclass(frozen=True)
class ProbeSettings:
    """Settings of :class:`ModalProbeTracker` (validated on construction)."""

    probe_rms: float = param(
        4.0, 'N·m', 'RMS of the probe torque (0: no probe, nothing is identified)', 0.0
    )
    band_hz: tuple = param(
        (6.0, 21.5), 'Hz', 'band (low, high) of the probe lines and of the modal search', 0.0
    )
    line_spacing: int = param(
        2, '', 'probe lines on every line_spacing-th bin of the N-point window (Hann-window '
        'lines must not touch)', 2
    )
    # the first mode answers several times more strongly than the third
    low_lines: tuple = param(
        (11.0, 0.5), 'Hz, 1', '(f, g): lines below f have g times the amplitude of the others',
        0.0,
    )
    decimation: int = param(20, '', 'R, raw samples per decimated sample', **_COUNT)
    fft_size: int = param(
        256, '', 'N, the analysis window in decimated samples (the probe period is N R raw '
        'samples); a power of two ≥ 16', **_COUNT
    )
    hop: int = param(64, '', 'H, decimated samples between frames (≤ fft_size)', **_COUNT)
    averaging: float = param(
        0.1, '1', 'α, weight of a new frame once the running mean has reached 1/α frames',
        0.0, 1.0, exclusive_minimum=True,
    )
    settle_s: float = param(
        2.5, 's', 'probe start-up transient: no window starting earlier is analysed', 0.0
    )
    min_frames: int = param(6, '', 'frames averaged before any fit', **_COUNT)
    persist: int = param(
        3, '', 'successive frames a mode must pass (agreeing within 2 sigma_confident) to '
        'become confident', **_COUNT
    )
    damping: float = param(
        0.015, '1', "modal damping ratio of the pole grid (the structure's, nominal)", 0.0, 0.5,
        exclusive_minimum=True, exclusive_maximum=True,
    )
    max_deviation: float = param(
        0.35, '1', 'a mode is searched within ±max_deviation of its initial frequency', 0.0
    )
    min_separation: float = param(
        0.04, '1', 'relative distance between the poles of the pursuit and between assigned '
        'modes', 0.0
    )
    candidates: int = param(
        4, '', 'poles found by the pursuit (≥ the number of modes; the assignment picks among '
        'them)', **_COUNT
    )
    grid_step: float = param(
        0.005, '1', 'relative step of the search grid', 0.0, exclusive_minimum=True
    )
    refine_span: float = param(
        0.03, '1', 'relative half-width of the refinement grid', 0.0, exclusive_minimum=True
    )
    refine_step: float = param(
        0.002, '1', 'relative step of the refinement grid', 0.0, exclusive_minimum=True
    )
    detection: float = param(25.0, '1', "ΔJ (χ²) a confident mode's pole explains", 0.0)
    sigma_confident: float = param(
        0.006, '1', 'largest relative 1-σ frequency uncertainty of a confident mode', 0.0,
        exclusive_minimum=True,
    )
    max_rate: float = param(
        0.3, '1/s', 'slew-rate limit of the published estimates, relative change per second',
        0.0, exclusive_minimum=True,
    )
    # the residual |A − G U|² is the open-loop part of a (the disturbance response, whatever
    # the controller); a frame above the threshold is a transient until a frame is below half
    # of it; more than N/H such frames in a row, the last still half as loud as the first (not
    # a decaying ringing), are a plant change: the average restarts (the estimates are held,
    # no mode is confident until measured again)
    change_threshold: float = param(
        12.0, '1', 'a frame whose residual at its 4 worst lines exceeds this multiple of the '
        'level seen so far is left out of the average', 0.0
    )

    def __post_init__(self):
        check_fields(self, TrackerError)
        n = self.fft_size
        for ok, name, rule in [
            (n >= 16 and not n & (n - 1), 'fft_size', 'a power of two ≥ 16'),
            (self.hop <= self.fft_size, 'hop', f'≤ fft_size = {self.fft_size}'),
            (0 < self.band_hz[0] < self.band_hz[1], 'band_hz', '(low, high) with 0 < low < high'),
        ]:
            if not ok:
                raise TrackerError(f'{name}: must be {rule}, got {getattr(self, name)!r}')


def probe_param(name: str, minimum: float, maximum: float):
    """
    Return a ``param()`` field carrying the probe setting ``name`` in another dataclass.

    Its default, unit and description are :class:`ProbeSettings`'s; ``minimum`` and
    ``maximum`` the range that dataclass allows (a scheme's, narrower than the tracker's).
    """
    f = ProbeSettings.__dataclass_fields__[name]
    return param(f.default, f.metadata['unit'], f.metadata['description'], minimum, maximum)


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
