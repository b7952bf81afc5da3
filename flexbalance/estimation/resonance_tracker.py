"""Online spectral tracking of the structural resonance frequencies, at the sample rate.

Signal path (per raw sample ``s[k]`` at ``T_s``, e.g. the raw IMU ``a_m`` before any notch)::

    boxcar decimation    w[j] = (1/R) Σ_{i<R} s[jR + i]                 rate f_d = 1/(R T_s)
    high-pass            h = HP₄(w)   4th-order Butterworth at f_hp (Tustin, pre-warped), so
                                      pendulum motion (< 5 Hz) stays out of the lowest bins
    every H decimated samples (one frame):
        P_frame(f_b) = |FFT(hann · h[last N])|²                 N-point periodogram
        P̄ ← (1 − α) P̄ + α P_frame                              exponential Welch average
        floor = median P̄ over [f_min, f_max]
    candidate peaks: bins that dominate ±3 bins of P̄ inside [f_min, f_max] (the 2 × modes
    strongest), refined between bins by Gaussian interpolation (exact for the Hann kernel's
    log-parabolic main lobe)
        f̂ = (b* + δ) f_d / N,  δ = ½ (ln P̄₋ − ln P̄₊)/(ln P̄₋ − 2 ln P̄₀ + ln P̄₊)
        prominence = 10 log10(P̄(b*) / max(floor, median P̄ 4..8 bins either side)) dB
                     (sharpness: a broad hump — e.g. a mode the loop already damps — is not
                     a lightly damped mode)
        confidence = clip((prominence − c_lo)/(c_hi − c_lo), 0, 1)
    matching: every order-keeping assignment of candidates to modes (each peak within
    ``search_ratio`` of the mode's estimate and ±``max_deviation`` of its initial frequency,
    consecutive results ≥ ``min_separation`` apart) is scored by the summed confidence minus
    CONSISTENCY_WEIGHT × the spread of the log-shifts (the modes of one structure move
    together); ties go to the lower mode, then to the more prominent peaks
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

Per-sample cost is bounded: a sample costs one addition; every R-th sample the two high-pass
biquads; the frame analysis is split into stages (:meth:`ResonanceTracker.work` runs at most
one stage per call) so no sample carries the FFT and the peak search together.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np


class TrackerError(ValueError):
    """Invalid tracker settings or input."""


@dataclass(frozen=True)
class TrackerSettings:
    """Settings of :class:`ResonanceTracker` (all validated on construction).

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
    hop: int = 32
    averaging: float = 0.1
    min_frames: int = 8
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
        for name in ("decimation", "fft_size", "hop", "min_frames"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise TrackerError(f"{name}: expected a positive integer, got {v!r}")
            object.__setattr__(self, name, int(v))
        if self.fft_size < 16 or self.fft_size & (self.fft_size - 1):
            raise TrackerError(f"fft_size: expected a power of two ≥ 16, got {self.fft_size}")
        if self.hop > self.fft_size:
            raise TrackerError(f"hop: must be ≤ fft_size = {self.fft_size}, got {self.hop}")
        for name in ("averaging", "highpass_hz", "min_frequency_hz", "max_frequency_hz",
                     "search_ratio", "max_deviation", "confidence_low_db", "confidence_high_db",
                     "max_rate", "transient_ratio", "min_separation"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) \
                    or not math.isfinite(v):
                raise TrackerError(f"{name}: expected a finite number, got {v!r}")
            object.__setattr__(self, name, float(v))
        if not 0.0 < self.averaging <= 1.0:
            raise TrackerError(f"averaging: must be in (0, 1], got {self.averaging}")
        if not 0.0 <= self.min_separation < 0.5:
            raise TrackerError(f"min_separation: must be in [0, 0.5), got {self.min_separation}")
        for name in ("highpass_hz", "min_frequency_hz", "search_ratio", "max_deviation",
                     "max_rate"):
            if getattr(self, name) <= 0.0:
                raise TrackerError(f"{name}: must be > 0, got {getattr(self, name)}")
        if not self.min_frequency_hz < self.max_frequency_hz:
            raise TrackerError("max_frequency_hz: must exceed min_frequency_hz")
        if not self.confidence_low_db < self.confidence_high_db:
            raise TrackerError("confidence_high_db: must exceed confidence_low_db")
        if self.transient_ratio <= 1.0:
            raise TrackerError(f"transient_ratio: must be > 1, got {self.transient_ratio}")


def _highpass_biquad(f_c, q, fs):
    """Tustin (pre-warped at f_c) 2nd-order high-pass s²/(s² + (ω/q) s + ω²), normalised
    difference-equation coefficients (b0, b1, b2, a1, a2)."""
    w = 2 * math.pi * f_c
    c = w / math.tan(w / (2 * fs))
    a0 = c * c + c * w / q + w * w
    b0 = c * c / a0
    return (b0, -2 * b0, b0, 2 * (w * w - c * c) / a0, (c * c - c * w / q + w * w) / a0)


CONSISTENCY_WEIGHT = 3.0


class ResonanceTracker:
    """Tracks the frequencies (Hz) of ``len(initial_hz)`` structural resonances online.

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
    Call :meth:`update` once per raw sample and :meth:`work` once per sample when time
    allows (the controller calls it every sample); see the module docstring for the method.
    """

    def __init__(self, initial_hz, dt: float, settings: TrackerSettings | None = None):
        self.settings = s = settings or TrackerSettings()
        f0 = np.asarray(initial_hz, dtype=float).reshape(-1)
        if f0.size == 0 or not np.all(np.isfinite(f0)) or np.any(f0 <= 0) \
                or np.any(np.diff(f0) <= 0):
            raise TrackerError(f"initial_hz: expected increasing positive frequencies, got {initial_hz!r}")
        if not (dt > 0 and math.isfinite(dt)):
            raise TrackerError(f"dt: must be a positive number of seconds, got {dt!r}")
        self.dt = float(dt)
        self.fs_decimated = 1.0 / (s.decimation * dt)
        if s.max_frequency_hz >= 0.5 * self.fs_decimated:
            raise TrackerError(
                f"max_frequency_hz: {s.max_frequency_hz} Hz is not below the decimated Nyquist "
                f"frequency {0.5 * self.fs_decimated} Hz (decimation {s.decimation})")
        if s.highpass_hz >= 0.5 * self.fs_decimated:
            raise TrackerError("highpass_hz: must be below the decimated Nyquist frequency")
        lo, hi = f0 * (1 - s.max_deviation), f0 * (1 + s.max_deviation)
        if np.any(lo < s.min_frequency_hz) or np.any(hi > s.max_frequency_hz):
            raise TrackerError(
                f"initial_hz: ±{s.max_deviation:.0%} around {f0.tolist()} Hz leaves the search band "
                f"[{s.min_frequency_hz}, {s.max_frequency_hz}] Hz")
        self.initial_hz = f0
        self._lo_hz, self._hi_hz = lo, hi
        self.bin_hz = self.fs_decimated / s.fft_size
        f_bins = np.arange(s.fft_size // 2 + 1) * self.bin_hz
        self._band = np.nonzero((f_bins >= s.min_frequency_hz) & (f_bins <= s.max_frequency_hz))[0]
        self._band_slice = slice(int(self._band[0]), int(self._band[-1]) + 1)
        n = np.arange(s.fft_size)
        self._window = 0.5 - 0.5 * np.cos(2 * math.pi * n / s.fft_size)   # periodic Hann
        # 4th-order Butterworth = two biquads with Q = 1/(2 cos(π/8)), 1/(2 cos(3π/8))
        self._hp = [_highpass_biquad(s.highpass_hz, 1 / (2 * math.cos(math.pi / 8)), self.fs_decimated),
                    _highpass_biquad(s.highpass_hz, 1 / (2 * math.cos(3 * math.pi / 8)), self.fs_decimated)]
        self._peak_radius = 3
        self._max_step = s.max_rate * s.decimation * dt      # relative change per decimated sample
        self.reset()

    # ---- state -----------------------------------------------------------------------------
    def reset(self, frequencies_hz=None):
        """Forget the spectrum; estimates restart at ``frequencies_hz`` (default: initial)."""
        s = self.settings
        f = self.initial_hz if frequencies_hz is None else np.asarray(frequencies_hz, dtype=float)
        if f.shape != self.initial_hz.shape:
            raise TrackerError(f"frequencies_hz: expected shape {self.initial_hz.shape}, got {f.shape}")
        self.frequencies_hz = np.clip(f, self._lo_hz, self._hi_hz).astype(float)  # published, slewed
        self.target_hz = self.frequencies_hz.copy()     # last confident measurement (held)
        self.measured_hz = np.full(f.shape, math.nan)   # last peak found (confident or not)
        self.prominence_db = np.full(f.shape, math.nan)
        self.confidence = np.zeros(f.shape)
        self.frames = 0
        self.transients_skipped = 0
        # per mode: a peak this confident becomes the target (inf: the caller decides)
        self.accept_confidence = np.full(f.shape, 0.5)
        self._acc = 0.0
        self._count = 0
        self._hp_state = [[0.0, 0.0], [0.0, 0.0]]
        self._ring = np.zeros(s.fft_size)
        self._ring_pos = 0
        self._filled = 0
        self._since_frame = 0
        self._average = None
        self._loud_frames = 0
        self._job = None
        self._candidates = []

    # ---- per sample ------------------------------------------------------------------------
    def update(self, sample: float):
        """Take one raw sample (float).  Non-finite samples are ignored (state kept)."""
        if not math.isfinite(sample):
            return
        self._acc += sample
        self._count += 1
        if self._count < self.settings.decimation:
            return
        w = self._acc / self._count
        self._acc = 0.0
        self._count = 0
        for (b0, b1, b2, a1, a2), st in zip(self._hp, self._hp_state):   # transposed DF II
            y = b0 * w + st[0]
            st[0] = b1 * w - a1 * y + st[1]
            st[1] = b2 * w - a2 * y
            w = y
        ring = self._ring
        ring[self._ring_pos] = w
        self._ring_pos = (self._ring_pos + 1) % len(ring)
        self._filled = min(self._filled + 1, len(ring))
        self._since_frame += 1
        if self._filled == len(ring) and self._since_frame >= self.settings.hop and self._job is None:
            self._since_frame = 0
            self._job = self._frame_job()
        self._slew()

    def forget_spectrum(self):
        """Drop the averaged spectrum (e.g. after the loop around the structure changed);
        the estimates are kept and held until ``min_frames`` new frames are averaged."""
        self._average = None
        self._job = None
        self.frames = 0
        self._loud_frames = 0

    def work(self) -> bool:
        """Run one stage of pending frame analysis; True if a stage ran."""
        job = self._job
        if job is None:
            return False
        try:
            next(job)
        except StopIteration:
            self._job = None
        return True

    def process(self, samples):
        """Feed a whole record (1-D array) sample by sample, running all work; returns the
        published estimates (Hz) after every decimated sample, shape (M, modes)."""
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
        f = self.frequencies_hz
        step = self._max_step * f
        f += np.clip(self.target_hz - f, -step, step)

    def _frame_job(self):
        s = self.settings
        p = self._ring_pos
        frame = np.concatenate((self._ring[p:], self._ring[:p]))
        spec = np.fft.rfft(frame * self._window)
        power = spec.real ** 2 + spec.imag ** 2
        yield
        band_power = float(power[self._band_slice].sum())
        avg = self._average
        if avg is None:
            self._average = power
        else:
            ref = float(avg[self._band_slice].sum())
            if band_power > s.transient_ratio * ref and self._loud_frames < s.fft_size // s.hop:
                self._loud_frames += 1          # an impulse or step: do not let it into P̄
                self.transients_skipped += 1
                return
            self._loud_frames = 0
            avg *= (1.0 - s.averaging)
            avg += s.averaging * power
        self.frames += 1
        floor = float(np.median(self._average[self._band_slice]))
        yield
        self._candidates = self._find_peaks(floor)
        yield
        yield from self._assign(self._candidates)

    def _find_peaks(self, floor):
        """Local maxima of P̄ that dominate ±3 bins inside the band: [(f̂ Hz, prominence dB)],
        the 2 × modes strongest."""
        seg = self._average[self._band_slice]
        if not floor > 0:
            return []
        r = self._peak_radius
        n = len(seg)
        if n <= 2 * r:
            return []
        # a candidate dominates ±r bins (the Hann main lobe is ±2 bins), so the random shoulders
        # on the skirt of a strong peak and a slope at the band edge are not peaks
        core = seg[r:n - r]
        ok = np.ones(len(core), dtype=bool)
        for sh in range(1, r + 1):
            ok &= core >= seg[r - sh:n - r - sh]
            ok &= core >= seg[r + sh:n - r + sh]
        idx = np.nonzero(ok)[0] + r
        if len(idx) == 0:
            return []
        idx = idx[np.argsort(seg[idx])[::-1][:2 * len(self.initial_hz)]]   # bounded matching cost
        out = []
        b0 = self._band_slice.start
        avg = self._average
        for k in idx.tolist():
            a, b, c = (math.log(v) for v in seg[k - 1:k + 2])
            denom = a - 2 * b + c
            delta = 0.5 * (a - c) / denom if denom < 0 else 0.0
            kk = b0 + k
            # sharpness: the peak over its surroundings 4–8 bins away (a lightly damped mode is
            # window-limited to ±2 bins; a broad hump — e.g. a mode the loop already damps — is not)
            ring = sorted(avg[max(kk - 8, 0):max(kk - 3, 0)].tolist() + avg[kk + 4:kk + 9].tolist())
            h = len(ring) // 2
            ref = (ring[h] if len(ring) % 2 else 0.5 * (ring[h - 1] + ring[h])) if ring else floor
            out.append(((kk + delta) * self.bin_hz, 10 * math.log10(seg[k] / max(ref, floor))))
        return out

    def _assign(self, candidates):
        """Match peaks to modes in frequency order (each mode at most one peak, order kept),
        each within ``search_ratio`` of the mode's current estimate and inside its allowed
        range and clear of the neighbouring estimates (ranking: see the code comment)."""
        s = self.settings
        m = len(self.initial_hz)
        peaks = sorted(c for c in candidates if c[1] >= s.confidence_low_db)
        f = self.frequencies_hz
        # score[i][j]: usable (conf, −dist) of peak j for mode i, or None
        score = []
        for i in range(m):
            row = []
            for fp, prom in peaks:
                # inside the mode's allowed range and near its estimate
                ok = (abs(math.log(fp / f[i])) <= s.search_ratio
                      and self._lo_hz[i] <= fp <= self._hi_hz[i])
                row.append((self._conf(prom), -abs(math.log(fp / f[i]))) if ok else None)
            score.append(row)
        sep = 1.0 + s.min_separation
        best = [None, [None] * m]
        P = len(peaks)

        def consider(assigned):
            pairs = [(score[i][j], i, j) for i, j in enumerate(assigned) if j is not None]
            # the resulting frequencies (peaks, or estimates for unmatched modes) keep the mode
            # order with a margin: two modes never share or swap a peak
            new_f = [peaks[j][0] if j is not None else f[i] for i, j in enumerate(assigned)]
            for i in range(m - 1):
                if new_f[i + 1] < new_f[i] * sep:
                    return
            total = 0.0
            for sc, _, _ in pairs:
                total += sc[0]
            if len(pairs) > 1 and total > 0:
                shifts = [math.log(peaks[j][0] / f[i]) for _, i, j in pairs]
                mean = sum(sc[0] * x for (sc, _, _), x in zip(pairs, shifts)) / total
                total -= CONSISTENCY_WEIGHT * sum(abs(x - mean) for x in shifts)
            # ties (one peak admissible for two modes, or an old and a new peak both confident
            # after a change) go to the lower mode, whose residue is the larger, then to the
            # more prominent peaks (a new peak grows while the averaged old one fades), then to
            # the smaller distance
            key = (round(total, 9), -sum(i * sc[0] for sc, i, _ in pairs),
                   sum(peaks[j][1] for _, _, j in pairs), sum(sc[1] for sc, _, _ in pairs))
            if best[0] is None or key > best[0]:
                best[0], best[1] = key, list(assigned)

        def extend(i, start, assigned):
            if i == m:
                consider(assigned)
                return
            extend(i + 1, start, assigned + [None])
            for j in range(start, P):
                if score[i][j] is not None:
                    extend(i + 1, j + 1, assigned + [j])

        # all order-keeping matchings (3 modes, ≤ 4 peaks), scored by the summed confidence
        # minus a penalty on inconsistent shifts: the modes of one structure move together,
        # so matched log-shifts log(f_peak/f_est) far from their confidence-weighted mean cost
        # CONSISTENCY_WEIGHT per unit; one stage per choice for the first mode
        extend(1, 0, [None])
        yield
        for j in range(P):
            if score[0][j] is not None:
                extend(1, j + 1, [j])
                yield
        choice = best[1]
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
                self.target_hz[i] = min(max(fp, self._lo_hz[i]), self._hi_hz[i])

    def _conf(self, prominence_db):
        s = self.settings
        c = (prominence_db - s.confidence_low_db) / (s.confidence_high_db - s.confidence_low_db)
        return min(max(c, 0.0), 1.0)

    def diagnostics(self) -> dict:
        """Published estimates, last measured peaks (Hz), prominence (dB), confidence (0..1)."""
        return {"frequencies_hz": self.frequencies_hz.tolist(),
                "target_hz": self.target_hz.tolist(),
                "measured_hz": self.measured_hz.tolist(),
                "prominence_db": self.prominence_db.tolist(),
                "confidence": self.confidence.tolist(),
                "frames": self.frames, "transients_skipped": self.transients_skipped}
