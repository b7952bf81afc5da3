"""
Online spectral tracking of the structural resonance frequencies, at the sample rate.

Signal path (per raw sample ``s[k]`` at ``T_s``, e.g. the raw IMU ``a_m`` before any notch)::

    boxcar decimation    w[j] = (1/R) Σ_{i<R} s[jR + i]                 rate f_d = 1/(R T_s)
    high-pass            h = HP₄(w)   4th-order Butterworth at f_hp (Tustin, pre-warped), so
                                      pendulum motion (< 5 Hz) stays out of the lowest bins
                                      (applied per block of H decimated samples)
    every H decimated samples (one frame):
        P_frame(f_b) = |FFT(hann · h[last N])|²                 N-point periodogram
        P̄ ← (1 − a) P̄ + a P_frame,  a = max(1/k, a_min)        running mean over the first
                                      k frames, then exponential (a_min = α unless the caller
                                      lowers ``averaging_floor``)
        floor = median P̄ over [f_min, f_max]
    candidate peaks: bins that dominate ±3 bins of P̄ inside [f_min, f_max] (the 2 × modes
    strongest), refined between bins by Gaussian interpolation (exact for the Hann kernel's
    log-parabolic main lobe)
        f̂ = (b* + δ) f_d / N,  δ = ½ (ln P̄₋ − ln P̄₊)/(ln P̄₋ − 2 ln P̄₀ + ln P̄₊)
        prominence = 10 log10(P̄(b*) / max(floor, median P̄ 4..8 bins either side)) dB
                     (sharpness: a broad hump — e.g. a mode the loop already damps — is not
                     a lightly damped mode)
        confidence = clip((prominence − c_lo)/(c_hi − c_lo), 0, 1)
    matching (:func:`matching_search`): every order-keeping assignment of candidates to modes
    (each peak within ``search_ratio`` of the mode's estimate, ±``max_deviation`` of its
    initial frequency, and the first two modes kept apart by their nominal spacing; the
    frequencies the modes hold afterwards ≥ ``min_separation`` apart) is scored by the summed
    confidence (the first mode's double) minus CONSISTENCY_WEIGHT × the spread of the
    log-shifts (the modes of one structure move together); ties go to the lower mode, then to
    the more prominent peaks
        target_i ← f̂_i if confidence_i ≥ accept_confidence_i (½ by default), else held
    at every decimated sample the published estimate slews towards the target with
        |Δf_i| ≤ max_rate · f_i · R T_s                         (relative slew-rate limit)

Why a spectral tracker (and not an adaptive notch / RLS): the closed-loop resonances are
narrowband *noise-driven* peaks a few dB to 20 dB over a broadband floor; a periodogram
average gives a confidence figure (peak over floor) for free, resolves three close modes with
one transform, and its cost is bounded and schedulable.  The two known failures of
flight-controller dynamic notches are designed out: rigid-body motion never reaches the search
windows (high-pass plus the interior-maximum rule: a slope falling out of the pendulum band
has its maximum at the window edge and is rejected), and each mode is searched only near its
own estimate, between its neighbours, on the raw (un-notched) signal, so it cannot jump to
another peak.

Per-sample cost is bounded: a raw sample costs one addition, a decimated sample one store (and
a slew step while an estimate moves); each block of H decimated samples starts the frame
analysis, split into stages (:meth:`ResonanceTracker.work` runs at most one per call: high-pass
of the block | FFT and average | peak bins | refinement | matching (≤ 16 complete matchings per
stage) and adoption), so no sample carries more than one of them.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np
from scipy.ndimage import maximum_filter1d
from scipy.signal import sosfilt

from .matching import CONSISTENCY_WEIGHT, FIRST_MODE_WEIGHT, matching_search  # noqa: F401
from .staged import StagedWork


class TrackerError(ValueError):
    """Invalid tracker settings or input."""


@dataclass(frozen=True)
class TrackerSettings:
    """
    Settings of :class:`ResonanceTracker` (all validated on construction).

    Attributes
    ----------
    decimation : int
        R, raw samples per decimated sample (boxcar).  f_d = 1/(R T_s) must exceed 2 f_max.
    fft_size : int
        N, periodogram length in decimated samples (power of two); bin width f_d/N Hz.
    hop : int
        H, decimated samples between frames (≤ N).
    averaging : float
        α in (0, 1], weight of a new frame in the exponential average.
    highpass_hz : float
        Corner of the 4th-order Butterworth high-pass, Hz (the pendulum band lies below).
    min_frequency_hz, max_frequency_hz : float
        Band searched for resonances and used for the noise floor, Hz.
    search_ratio : float
        Half-width of a mode's search window relative to its current estimate.
    max_deviation : float
        A mode's estimate stays within ±max_deviation of its initial frequency (relative).
    confidence_low_db, confidence_high_db : float
        Prominence (peak over floor, dB) mapped to confidence 0 and 1.
    max_rate : float
        Slew-rate limit of the published estimates, relative change per second.
    min_frames : int
        Frames averaged before any estimate is trusted (a single periodogram's χ² scatter
        puts noise bins 10 dB over the median).
    min_separation : float
        After a frame, consecutive modes' frequencies (matched peaks, or estimates where no
        peak matched) keep at least this relative margin, in order.
    transient_ratio : float
        A frame whose band power exceeds this multiple of the average is a transient (impulse,
        step) and is skipped, unless frames stay this loud for a whole window (a new level).

    """

    decimation: int = 20
    fft_size: int = 256
    hop: int = 64
    averaging: float = 0.2
    min_frames: int = 4
    highpass_hz: float = 5.0
    min_frequency_hz: float = 5.5
    max_frequency_hz: float = 23.0
    search_ratio: float = 0.35
    max_deviation: float = 0.35
    confidence_low_db: float = 6.0
    confidence_high_db: float = 12.0
    max_rate: float = 0.3
    transient_ratio: float = 30.0
    min_separation: float = 0.05

    def __post_init__(self):
        for name in ('decimation', 'fft_size', 'hop', 'min_frames'):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise TrackerError(f'{name}: expected a positive integer, got {v!r}')
            object.__setattr__(self, name, int(v))
        if self.fft_size < 16 or self.fft_size & (self.fft_size - 1):
            raise TrackerError(f'fft_size: expected a power of two ≥ 16, got {self.fft_size}')
        if self.hop > self.fft_size:
            raise TrackerError(f'hop: must be ≤ fft_size = {self.fft_size}, got {self.hop}')
        for name in (
            'averaging',
            'highpass_hz',
            'min_frequency_hz',
            'max_frequency_hz',
            'search_ratio',
            'max_deviation',
            'confidence_low_db',
            'confidence_high_db',
            'max_rate',
            'transient_ratio',
            'min_separation',
        ):
            v = getattr(self, name)
            if (
                isinstance(v, bool)
                or not isinstance(v, (int, float, np.integer, np.floating))
                or not math.isfinite(v)
            ):
                raise TrackerError(f'{name}: expected a finite number, got {v!r}')
            object.__setattr__(self, name, float(v))
        if not 0.0 < self.averaging <= 1.0:
            raise TrackerError(f'averaging: must be in (0, 1], got {self.averaging}')
        if not 0.0 <= self.min_separation < 0.5:
            raise TrackerError(f'min_separation: must be in [0, 0.5), got {self.min_separation}')
        for name in (
            'highpass_hz',
            'min_frequency_hz',
            'search_ratio',
            'max_deviation',
            'max_rate',
        ):
            if getattr(self, name) <= 0.0:
                raise TrackerError(f'{name}: must be > 0, got {getattr(self, name)}')
        if not self.min_frequency_hz < self.max_frequency_hz:
            raise TrackerError('max_frequency_hz: must exceed min_frequency_hz')
        if not self.confidence_low_db < self.confidence_high_db:
            raise TrackerError('confidence_high_db: must exceed confidence_low_db')
        if self.transient_ratio <= 1.0:
            raise TrackerError(f'transient_ratio: must be > 1, got {self.transient_ratio}')


def _highpass_biquad(f_c, q, fs):
    """
    Tustin (pre-warped at f_c) 2nd-order high-pass s²/(s² + (ω/q) s + ω²).

    Normalised difference-equation coefficients (b0, b1, b2, a1, a2).
    """
    w = 2 * math.pi * f_c
    c = w / math.tan(w / (2 * fs))
    a0 = c * c + c * w / q + w * w
    b0 = c * c / a0
    return (b0, -2 * b0, b0, 2 * (w * w - c * c) / a0, (c * c - c * w / q + w * w) / a0)


class ResonanceTracker(StagedWork):
    """
    Tracks the frequencies (Hz) of ``len(initial_hz)`` structural resonances online.

    Parameters
    ----------
    initial_hz : sequence of float, increasing
        Initial (nominal) resonance frequencies, Hz; also the centre of each mode's allowed
        range (± ``max_deviation``).
    dt : float
        Raw sample period T_s, s.
    settings : TrackerSettings, optional

    Notes
    -----
    Call :meth:`push` (or :meth:`update`) once per raw sample and :meth:`work` when time allows
    (once per sample while :meth:`push` returns True); see the module docstring for the method.

    """

    MATCHING_LEAVES_PER_STAGE = 16  # complete matchings scored per work() call

    def __init__(self, initial_hz, dt: float, settings: TrackerSettings | None = None):
        self.settings = s = settings or TrackerSettings()
        f0 = np.asarray(initial_hz, dtype=float).reshape(-1)
        if (
            f0.size == 0
            or not np.all(np.isfinite(f0))
            or np.any(f0 <= 0)
            or np.any(np.diff(f0) <= 0)
        ):
            raise TrackerError(
                f'initial_hz: expected increasing positive frequencies, got {initial_hz!r}'
            )
        if not (dt > 0 and math.isfinite(dt)):
            raise TrackerError(f'dt: must be a positive number of seconds, got {dt!r}')
        self.dt = float(dt)
        self.fs_decimated = 1.0 / (s.decimation * dt)
        if s.max_frequency_hz >= 0.5 * self.fs_decimated:
            raise TrackerError(
                f'max_frequency_hz: {s.max_frequency_hz} Hz is not below the decimated Nyquist '
                f'frequency {0.5 * self.fs_decimated} Hz (decimation {s.decimation})'
            )
        if s.highpass_hz >= 0.5 * self.fs_decimated:
            raise TrackerError('highpass_hz: must be below the decimated Nyquist frequency')
        lo, hi = f0 * (1 - s.max_deviation), f0 * (1 + s.max_deviation)
        if np.any(lo < s.min_frequency_hz) or np.any(hi > s.max_frequency_hz):
            raise TrackerError(
                f'initial_hz: ±{s.max_deviation:.0%} around {f0.tolist()} Hz leaves the search '
                f'band [{s.min_frequency_hz}, {s.max_frequency_hz}] Hz'
            )
        self.initial_hz = f0
        # spacing rule between the first two modes only (the first is hidden by its damping
        # filter while locked, and its neighbour's peak is then the nearest one); modes 2 and 3
        # are only 14 % apart, too close for the rule to allow their ±20 % moves
        self._spacing = [float(f0[1] / f0[0])] + [math.inf] * (len(f0) - 2) if len(f0) > 1 else []
        self._lo_hz, self._hi_hz = lo, hi
        self.bin_hz = self.fs_decimated / s.fft_size
        f_bins = np.arange(s.fft_size // 2 + 1) * self.bin_hz
        self._band = np.nonzero((f_bins >= s.min_frequency_hz) & (f_bins <= s.max_frequency_hz))[0]
        self._band_slice = slice(int(self._band[0]), int(self._band[-1]) + 1)
        n = np.arange(s.fft_size)
        self._window = 0.5 - 0.5 * np.cos(2 * math.pi * n / s.fft_size)  # periodic Hann
        # 4th-order Butterworth = two biquads with Q = 1/(2 cos(π/8)), 1/(2 cos(3π/8))
        self._hp = [
            _highpass_biquad(s.highpass_hz, 1 / (2 * math.cos(math.pi / 8)), self.fs_decimated),
            _highpass_biquad(
                s.highpass_hz, 1 / (2 * math.cos(3 * math.pi / 8)), self.fs_decimated
            ),
        ]
        self._sos = np.array([[b0, b1, b2, 1.0, a1, a2] for b0, b1, b2, a1, a2 in self._hp])
        self._block_index = np.arange(s.hop)
        self._decimation = s.decimation
        self._peak_radius = 3
        self._max_step = s.max_rate * s.decimation * dt  # relative change per decimated sample
        self.reset()

    # ---- state -----------------------------------------------------------------------------
    def reset(self, frequencies_hz=None):
        """Forget the spectrum; estimates restart at ``frequencies_hz`` (default: initial)."""
        s = self.settings
        f = self.initial_hz if frequencies_hz is None else np.asarray(frequencies_hz, dtype=float)
        if f.shape != self.initial_hz.shape:
            raise TrackerError(
                f'frequencies_hz: expected shape {self.initial_hz.shape}, got {f.shape}'
            )
        self.frequencies_hz = np.clip(f, self._lo_hz, self._hi_hz).astype(
            float
        )  # published, slewed
        self.revision = getattr(self, 'revision', 0) + 1
        self.target_hz = self.frequencies_hz.copy()  # last confident measurement (held)
        self.measured_hz = np.full(f.shape, math.nan)  # last peak found (confident or not)
        self.prominence_db = np.full(f.shape, math.nan)
        self.confidence = np.zeros(f.shape)
        self.frames = 0
        self.transients_skipped = 0
        # per mode: a peak this confident becomes the target (inf: the caller decides)
        self.accept_confidence = np.full(f.shape, 0.5)
        self.averaging_floor = s.averaging
        self._acc = 0.0
        self._count = 0
        self._hp_zi = np.zeros((len(self._sos), 2))
        self._pending = np.zeros(s.hop)  # decimated samples not yet high-passed
        self._n_pending = 0
        self._slewing = bool(np.any(self.target_hz != self.frequencies_hz))
        # doubled ring: every sample is written at pos and pos + N, so the last N samples in
        # time order are the contiguous view ring[pos:pos + N] (no concatenation per frame)
        self._ring = np.zeros(2 * s.fft_size)
        self._ring_pos = 0
        self._filled = 0
        self._average = None
        self._loud_frames = 0
        self._job = None
        self._candidates = []

    # ---- per sample ------------------------------------------------------------------------
    def update(self, sample: float):
        """
        Take one raw sample (float).  Non-finite samples are ignored (state kept).

        Per raw sample one addition; per decimated sample one store (and the slew while an
        estimate moves); the high-pass runs on each block of ``hop`` decimated samples as the
        first stage of the frame analysis (one sosfilt call instead of per-sample Python).
        """
        self.push(sample)

    def push(self, sample: float) -> bool:
        """
        Take one raw sample (as :meth:`update`); return :attr:`pending`.

        The per-sample entry point of a caller that runs the analysis stages itself: call
        :meth:`work` (one bounded stage) while it returns True.
        """
        if math.isfinite(sample):
            self._acc += sample
            self._count += 1
            if self._count >= self._decimation:
                self._decimated()
        return self._job is not None

    @property
    def pending(self) -> bool:
        """Return True while a frame analysis waits for :meth:`work`."""
        return self._job is not None

    def _decimated(self):
        """Store a complete decimated sample (``_acc``/``_count``)."""
        k = self._n_pending
        self._pending[k] = self._acc / self._count
        self._acc = 0.0
        self._count = 0
        self._n_pending = k = k + 1
        if k == len(self._pending):
            self._n_pending = 0
            if self._job is not None:  # previous analysis unfinished (work() not called)
                self._job = None
            self._job = self._frame_job()
        if self._slewing:
            self._slew()

    def set_target(self, mode: int, frequency_hz: float):
        """Set a mode's target (Hz, clipped to its allowed range); the estimate slews to it."""
        self.target_hz[mode] = min(max(float(frequency_hz), self._lo_hz[mode]), self._hi_hz[mode])
        self._slewing = True

    def _filter_block(self):
        """High-pass the block of decimated samples (stage 0 of a frame) into the ring."""
        y, self._hp_zi = sosfilt(self._sos, self._pending, zi=self._hp_zi)
        n = self.settings.fft_size
        p, h = self._ring_pos, len(y)
        if p + h <= n:  # always when hop divides N (the default)
            self._ring[p: p + h] = y
            self._ring[p + n: p + n + h] = y
        else:
            idx = (p + self._block_index) % n
            self._ring[idx] = y
            self._ring[idx + n] = y
        self._ring_pos = (p + h) % n
        self._filled = min(self._filled + len(y), n)

    def forget_spectrum(self, restart_window: bool = True):
        """
        Drop the averaged spectrum (e.g. after the loop around the structure changed).

        The estimates are kept and held until ``min_frames`` new frames are averaged. With
        ``restart_window`` the sample window restarts too (no frame mixes old samples).
        """
        self._average = None
        self._job = None
        self.frames = 0
        self._loud_frames = 0
        if restart_window:
            # the next frame holds only samples taken from now on (the pending ones still
            # advance the high-pass, so it stays continuous)
            if self._n_pending:
                _, self._hp_zi = sosfilt(
                    self._sos, self._pending[: self._n_pending], zi=self._hp_zi
                )
            self._n_pending = 0
            self._filled = 0

    def process(self, samples):
        """
        Feed a whole record (1-D array) sample by sample, running all work.

        Returns the published estimates (Hz) after every decimated sample, shape (M, modes).
        """
        x = np.asarray(samples, dtype=float).reshape(-1)
        out = []
        R = self.settings.decimation
        for k, v in enumerate(x):
            self.update(float(v))
            self.work()
            if (k + 1) % R == 0:
                out.append(self.frequencies_hz.copy())
        return np.array(out).reshape(-1, len(self.initial_hz))

    # ---- internals -------------------------------------------------------------------------
    def _slew(self):
        # plain floats: cheaper than numpy ufuncs for three modes (runs every R-th sample);
        # ``revision`` counts changes of the published estimates (callers poll it cheaply)
        t = self.target_hz.tolist()
        f = self.frequencies_hz.tolist()
        if t == f:
            self._slewing = False
            return
        ms = self._max_step
        for i, (fi, ti) in enumerate(zip(f, t)):
            d = ti - fi
            step = ms * fi
            f[i] = fi + (step if d > step else -step if d < -step else d)
        self.frequencies_hz[:] = f
        self.revision += 1

    def _frame_job(self):
        """
        Analyse one frame, as a generator.

        Each ``next()`` (one :meth:`work` call, i.e. one sample) runs one bounded stage — FFT and
        average | floor, peak search and refinement | matching, ≤ MATCHING_LEAVES_PER_STAGE
        complete matchings per stage, then adoption. Few, bounded stages: a stage's cost is mostly
        numpy's per-call overhead whatever its size, so fewer stages keep the share of loaded
        samples (and the p99) low while the worst sample stays far below the period (stage costs:
        docs/ADAPTIVE_NOTCH.md).
        """
        s = self.settings
        self._filter_block()
        if self._filled < s.fft_size:
            return  # window not full yet
        yield
        p = self._ring_pos
        # one rfft of N points in one stage: at N = 256 numpy's call overhead dominates, so
        # splitting it gains nothing (benchmarks/bench_estimator.py)
        spec = np.fft.rfft(self._ring[p: p + s.fft_size] * self._window)
        power = spec.real**2 + spec.imag**2
        band_power = float(power[self._band_slice].sum())
        avg = self._average
        if avg is None:
            self._average = power
        else:
            ref = float(avg[self._band_slice].sum())
            if band_power > s.transient_ratio * ref and self._loud_frames < s.fft_size // s.hop:
                self._loud_frames += 1  # an impulse or step: do not let it into P̄
                self.transients_skipped += 1
                return
            self._loud_frames = 0
            # running mean over the first frames after a restart, then exponential; the floor
            # ``averaging_floor`` (≤ α) lets a caller average longer (equal weights)
            a = max(1.0 / (self.frames + 1), self.averaging_floor)
            avg *= 1.0 - a
            avg += a * power
        self.frames += 1
        yield
        peaks_idx, floor = self._peak_bins()
        yield
        self._candidates = self._refine(peaks_idx, floor)
        yield
        peaks = sorted(c for c in self._candidates if c[1] >= s.confidence_low_db)
        accept, ready = self.accept_confidence, self.frames >= s.min_frames
        choice = yield from matching_search(
            peaks,
            self.frequencies_hz,
            self._lo_hz,
            self._hi_hz,
            s,
            self.MATCHING_LEAVES_PER_STAGE,
            held=self.target_hz,
            adopts=lambda i, c: ready and c >= accept[i],
            spacing=self._spacing,
        )
        self._adopt(choice, peaks)

    def _peak_bins(self):
        """
        Bins (absolute indices) of local maxima of P̄ that dominate ±3 bins inside the band.

        The 2 × modes strongest, and the noise floor (band median).
        """
        seg = self._average[self._band_slice]
        n = len(seg)
        h = n // 2
        part = np.partition(seg, (h - 1, h)) if n > 1 else seg
        floor = float(part[h]) if n % 2 else 0.5 * float(part[h - 1] + part[h])
        r = self._peak_radius
        if not floor > 0 or n <= 2 * r:
            return [], floor
        # a candidate dominates ±r bins (the Hann main lobe is ±2 bins), so the random shoulders
        # on the skirt of a strong peak and a slope at the band edge are not peaks
        ok = maximum_filter1d(seg, 2 * r + 1) == seg
        idx = np.flatnonzero(ok[r: n - r]) + r
        if len(idx) > 2 * len(self.initial_hz):  # bounded matching cost
            idx = idx[np.argsort(seg[idx])[::-1][: 2 * len(self.initial_hz)]]
        return (idx + self._band_slice.start).tolist(), floor

    def _refine(self, bins, floor):
        """
        [(f̂ Hz, prominence dB)] for the peak bins.

        Gaussian sub-bin interpolation and the sharpness reference (median of P̄ 4–8 bins either
        side, at least the floor). Plain floats: cheaper than numpy for ≤ 2 × modes peaks.
        """
        if not bins:
            return []
        avg = self._average
        last = len(avg) - 1
        out = []
        for kk in bins:
            lo, hi = max(kk - 8, 0), min(kk + 9, last + 1)
            vals = avg[lo:hi].tolist()
            c0 = kk - lo
            a, b, c = (math.log(v) for v in vals[c0 - 1: c0 + 2])
            denom = a - 2 * b + c
            delta = 0.5 * (a - c) / denom if denom < 0 else 0.0
            # sharpness: the peak over its surroundings 4–8 bins away (a lightly damped mode is
            # window-limited to ±2 bins; a broad hump — e.g. a mode the loop already damps — is
            # not)
            ring = sorted(vals[max(c0 - 8, 0): max(c0 - 3, 0)] + vals[c0 + 4: c0 + 9])
            h = len(ring) // 2
            ref = (ring[h] if len(ring) % 2 else 0.5 * (ring[h - 1] + ring[h])) if ring else floor
            out.append(((kk + delta) * self.bin_hz, 10 * math.log10(vals[c0] / max(ref, floor))))
        return out

    def _adopt(self, choice, peaks):
        s = self.settings
        for i, j in enumerate(choice):
            if j is None:
                self.measured_hz[i] = math.nan
                self.prominence_db[i] = math.nan
                self.confidence[i] = 0.0
                continue
            fp, prom = peaks[j]
            self.measured_hz[i] = fp
            self.prominence_db[i] = prom
            self.confidence[i] = self._conf(prom)
            if self.confidence[i] >= self.accept_confidence[i] and self.frames >= s.min_frames:
                self.set_target(i, fp)

    def _conf(self, prominence_db):
        s = self.settings
        c = (prominence_db - s.confidence_low_db) / (s.confidence_high_db - s.confidence_low_db)
        return min(max(c, 0.0), 1.0)

    def diagnostics(self) -> dict:
        """Return the estimates, last measured peaks (Hz), prominence (dB), confidence (0..1)."""
        return {
            'frequencies_hz': self.frequencies_hz.tolist(),
            'target_hz': self.target_hz.tolist(),
            'measured_hz': self.measured_hz.tolist(),
            'prominence_db': self.prominence_db.tolist(),
            'confidence': self.confidence.tolist(),
            'frames': self.frames,
            'transients_skipped': self.transients_skipped,
        }
