"""
Frequency-response estimates (H1) and frequency-domain measures (SPEC §4).

H1 estimator, as MATLAB's ``tfestimate``: with Welch-averaged spectra (Hann window, 75 %
overlap and zero padding by default, see :class:`IdentificationSettings`)

    Ĝ(f) = S_xy(f) / S_xx(f)                 S_xy = E[conj(X) Y]  (scipy.signal.csd)
    γ²(f) = |S_xy|² / (S_xx S_yy)            magnitude-squared coherence, 0..1

H1 is unbiased by noise on the output ``y`` (measurement noise and quantisation of the IMU,
and noise fed back through the loop, are uncorrelated with the excitation ``x``) and is the
closed-loop response from the *external* input ``x`` — φ_des or d — to ``y``, which is exactly
``G_r`` or ``G_d``.  Bins with coherence below a threshold are marked invalid (too little
excitation relative to the noise there, typically at anti-resonances and at the top of the band).

Measures:

* bandwidth ``ω_c``: the first frequency where ``|G_r|`` is 3 dB below its static value;
  between frequency bins, ``20 log10 |G|`` is interpolated linearly over ``log f``.
* resonance peaks: the largest ``|G_d|`` (dB) in a band around each structural resonance
  i (:func:`resonance_bands`), refined between bins by a parabola through the dB values of the
  largest bin and its neighbours.

The analytic counterparts (:func:`analytic_bandwidth`, :func:`analytic_peaks`) use the
linearised closed loop (:func:`flexbalance.analysis.closed_loop`).
"""

from __future__ import annotations

from dataclasses import dataclass
import math
import warnings

import numpy as np
from scipy.linalg import matrix_balance, schur
from scipy.ndimage import minimum_filter1d
from scipy.optimize import brentq
from scipy.signal import csd, get_window, welch
try:  # scipy ≥ 1.12; where csd is built on it, welch_spectra reproduces csd's bits
    from scipy.signal import ShortTimeFFT
except ImportError:  # an older scipy (Ubuntu's): its welch and csd
    ShortTimeFFT = None

from .closed_loop import CL_OUTPUTS
from ..units import check_fields, param

THREE_DB = 10.0 ** (-3.0 / 20.0)  # |G| ratio of "3 dB below"


@dataclass(frozen=True)
class IdentificationSettings:
    """Welch settings of the H1 estimator."""

    segment_s: float = param(
        20.48,
        's',
        'Welch segment length (resolution 1/segment_s Hz); it must resolve the lightly damped '
        'resonances, whose half-power width is about 2 D f',
        0.0,
        exclusive_minimum=True,
    )
    # 75 % with the Hann window makes the sum of w(t) w(t+τ) over segments independent of t;
    # with 50 % (MATLAB's default) a chirp frequency whose response rings out on a window's
    # slope is biased
    overlap: float = param(
        0.75, '1', 'fraction of overlap between segments', 0.0, 1.0, exclusive_maximum=True
    )
    coherence_min: float = param(
        0.8, '1', 'bins with coherence γ² below this are marked invalid', 0.0, 1.0
    )
    pad: bool = param(True, '', 'zero-pad the record by a segment at each end (tfestimate)')

    def __post_init__(self):
        check_fields(self, ValueError)


@dataclass(frozen=True)
class FrequencyResponseEstimate:
    """
    An identified frequency response.

    Attributes
    ----------
    frequency_hz : ndarray, shape (F,)
    response : ndarray, shape (F,) or (F, V), complex
        ``Ĝ`` in units of output/input (rad/rad or rad/(N·m)).
    coherence : ndarray, same shape as ``response``
    valid : ndarray of bool, same shape
        Inside the excited band, and the bin and both its neighbours have
        ``coherence ≥ coherence_min``.

    """

    frequency_hz: np.ndarray
    response: np.ndarray
    coherence: np.ndarray
    valid: np.ndarray

    @property
    def magnitude_db(self) -> np.ndarray:
        with np.errstate(divide='ignore'):
            return 20.0 * np.log10(np.abs(self.response))

    def variant(self, i: int) -> 'FrequencyResponseEstimate':
        """Return the estimate of batch member ``i`` (for a batched estimate of shape (F, V))."""
        if self.response.ndim != 2:
            raise ValueError('variant: this estimate has no variant axis')
        return FrequencyResponseEstimate(
            self.frequency_hz, self.response[:, i], self.coherence[:, i], self.valid[:, i]
        )


def tfestimate(
    x, y, dt, settings: IdentificationSettings = IdentificationSettings(), band_hz=None
):
    """
    H1 estimate of the response from ``x`` to ``y`` with Welch averaging.

    With ``settings.pad`` both records are zero-padded by one segment at each end, so every
    sample is covered by equally many segments and nothing at the end is dropped.  This is
    exact for a system at rest before the record (zero input before it is what happened) and
    close for one that has rung out at the end (the sweeps have a quiet lead and tail).
    Give ``x`` and ``y`` as deviations from the operating point (subtract the resting
    output first), else the step into the padding leaks into the lowest bins.

    Parameters
    ----------
    x : array_like, shape (N,)
        Input (excitation) samples.
    y : array_like, shape (N,) or (N, V)
        Output samples; a second axis identifies V systems driven by the same ``x``.
    dt : float
        Sample period, s.
    settings : IdentificationSettings
        Segment length, overlap, window and padding.
    band_hz : (float, float), optional
        The excited band; bins outside are marked invalid.

    Returns
    -------
    FrequencyResponseEstimate

    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    if x.ndim != 1:
        raise ValueError(f'x: expected shape (N,), got {x.shape}')
    if y.shape[:1] != x.shape or y.ndim > 2:
        raise ValueError(f'y: expected shape ({len(x)},) or ({len(x)}, V), got {y.shape}')
    if not (dt > 0 and math.isfinite(dt)):
        raise ValueError(f'dt: must be a positive number of seconds, got {dt!r}')
    fs = 1.0 / dt
    nperseg = int(round(settings.segment_s / dt))
    if nperseg < 8:
        raise ValueError(
            f'segment_s: {settings.segment_s} s gives only {nperseg} samples per segment'
        )
    noverlap = min(nperseg - 1, int(round(settings.overlap * nperseg)))
    if settings.pad:
        x, y = _pad_by_segment(x, y, nperseg, noverlap)
    f, pxx, pyy, pxy = welch_spectra(x, y, fs, nperseg, noverlap)
    if y.ndim == 2:
        pxx = pxx[:, None]
    with np.errstate(divide='ignore', invalid='ignore'):
        h = pxy / pxx
        coh = np.abs(pxy) ** 2 / (pxx * pyy)
    coh = np.nan_to_num(np.clip(coh.real, 0.0, 1.0))
    # A chirp excites each frequency in only a few segments, so single-bin coherence
    # estimates scatter upwards where the response is buried in noise; a bin counts as valid
    # only if it and both neighbours reach the threshold.
    coh_local = minimum_filter1d(coh, size=3, axis=0, mode='nearest')
    valid = np.isfinite(h) & (coh_local >= settings.coherence_min) & (pxx > 0)
    if band_hz is not None:
        lo, hi = band_hz
        inband = (f >= lo) & (f <= hi)
        valid &= inband if y.ndim == 1 else inband[:, None]
    return FrequencyResponseEstimate(f, h, coh, valid)


def welch_spectra(x, y, fs, nperseg, noverlap):
    """
    Welch spectra ``(f, S_xx, S_yy, S_xy)``, each signal's short-time transform taken once.

    The same numbers, to the bit, as ``welch(x)``, ``welch(y)`` and ``csd(x, y)`` of scipy
    (``axis=0``, periodic Hann window, ``detrend='constant'``, density scaling; ``x`` is
    broadcast over the columns of ``y``): the operations of scipy's ``csd`` in its order —
    the short-time transform of :class:`scipy.signal.ShortTimeFFT` with csd's slice range and
    offset, the squared magnitude (``welch``) or ``Y conj(X)`` per segment, the one-sided
    doubling, the mean over segments — but ``x``'s and ``y``'s transforms are not repeated.

    Parameters
    ----------
    x : ndarray, shape (N,)
        Input samples.
    y : ndarray, shape (N,) or (N, V)
        Output samples.
    fs : float
        Sampling frequency, Hz.
    nperseg, noverlap : int
        Segment length and overlap, samples.

    Returns
    -------
    f : ndarray, shape (F,)
        Frequencies, Hz.
    pxx : ndarray, shape (F,)
        ``S_xx``, (unit of x)²/Hz.
    pyy : ndarray, shape (F,) or (F, V)
        ``S_yy``, (unit of y)²/Hz.
    pxy : ndarray, shape of ``pyy``, complex
        ``S_xy = E[conj(X) Y]``, (unit of x)(unit of y)/Hz.

    """
    n = len(x)
    if n == 0:
        raise ValueError('x: the record is empty')
    if n < nperseg:  # as scipy's csd does
        warnings.warn(f'nperseg = {nperseg} is greater than the record ({n} samples), using '
                      f'nperseg = {n}', stacklevel=3)
        nperseg = n
    if noverlap >= nperseg:
        raise ValueError(f'noverlap = {noverlap} must be less than nperseg = {nperseg}')
    if ShortTimeFFT is None:  # an older scipy
        return _scipy_spectra(x, y, fs, nperseg, noverlap)
    sft = ShortTimeFFT(get_window('hann', nperseg), nperseg - noverlap, fs, mfft=nperseg,
                       scale_to='psd', phase_shift=None)
    slices = {'p0': 0, 'p1': (n - noverlap) // sft.hop, 'k_offset': nperseg // 2, 'axis': 0}
    sx = sft.stft_detrend(x, 'constant', **slices)  # (F, segments)
    sy = sft.stft_detrend(y, 'constant', **slices)  # (F, segments) or (F, V, segments)
    pxx = _segment_mean(sx.real**2 + sx.imag**2, nperseg).real
    pyy = _segment_mean(sy.real**2 + sy.imag**2, nperseg).real
    pxy = _segment_mean(sy * (sx if y.ndim == 1 else sx[:, None, :]).conj(), nperseg)
    return sft.f, pxx, pyy, pxy


def _scipy_spectra(x, y, fs, nperseg, noverlap):
    """Return :func:`welch_spectra`'s spectra from scipy's ``welch`` and ``csd`` themselves."""
    kw = {'fs': fs, 'window': 'hann', 'nperseg': nperseg, 'noverlap': noverlap, 'axis': 0}
    f, pxx = welch(x, **kw)
    _, pyy = welch(y, **kw)
    _, pxy = csd(x if y.ndim == 1 else x[:, None], y, **kw)
    return f, pxx, pyy, pxy


def _segment_mean(per_segment, nfft):
    """
    Mean over the last axis (segments) of one-sided per-segment spectra, as scipy's csd.

    Every bin but 0 and (even ``nfft``) the Nyquist bin doubled first; complex result.
    """
    per_segment = np.moveaxis(per_segment, 0, -1)
    per_segment[..., 1:-1 if nfft % 2 == 0 else None] *= 2
    per_segment = np.moveaxis(per_segment, -1, 0)
    if per_segment.shape[-1] > 1:
        return per_segment.mean(axis=-1).astype(complex)
    return np.reshape(per_segment, per_segment.shape[:-1]).astype(complex)


def _pad_by_segment(x, y, nperseg, noverlap):
    """
    Return ``x`` and ``y`` zero-padded by a segment on each side.

    Padded up to a whole number of hops: every sample is then covered by the same number of
    overlapping segments, and scipy's Welch does not drop the end of the record.  Consistent
    for records that start at rest and end rung out (the sweeps have a quiet lead and tail).
    """
    hop = nperseg - noverlap
    n_total = len(x) + 2 * nperseg
    n_total += (-(n_total - nperseg)) % hop
    before = nperseg
    after = n_total - len(x) - before
    x = np.concatenate([np.zeros(before), x, np.zeros(after)])
    y = np.pad(y, ((before, after),) + ((0, 0),) * (y.ndim - 1))
    return x, y


# ---- measures on sampled responses ------------------------------------------------------------
def _first_below(f, magnitude, level, refine):
    """
    Return the first frequency of the grid ``f`` where ``magnitude`` falls below ``level``.

    NaN if it does not, ``f[0]`` if it starts below, else ``refine(k)``: the crossing between
    ``f[k − 1]`` and ``f[k]``.
    """
    below = np.nonzero(magnitude < level)[0]
    if len(below) == 0:
        return math.nan
    k = below[0]
    if k == 0:
        return float(f[0])
    return refine(k)


def first_crossing_below(f_hz, magnitude, level):
    """
    First frequency where ``magnitude`` falls below ``level``.

    Between the last bin at or above and the first bin below, ``20 log10 magnitude`` is
    interpolated linearly over ``log f``.  Returns NaN if it never falls below.

    Parameters
    ----------
    f_hz : ndarray, shape (F,), increasing, > 0
        Frequencies, Hz.
    magnitude : ndarray, shape (F,), ≥ 0
        Magnitudes at ``f_hz``.
    level : float
        The level (same unit as ``magnitude``).

    """
    f = np.asarray(f_hz, dtype=float)
    m = np.asarray(magnitude, dtype=float)
    if f.shape != m.shape or f.ndim != 1:
        raise ValueError(
            f'f_hz and magnitude: expected equal 1-D shapes, got {f.shape}, {m.shape}'
        )

    def interpolated(k):  # linear in dB over log f
        f0, f1 = math.log(f[k - 1]), math.log(f[k])
        d0 = 20 * math.log10(m[k - 1]) - 20 * math.log10(level)
        d1 = 20 * math.log10(max(m[k], 1e-300)) - 20 * math.log10(level)
        frac = d0 / (d0 - d1) if d0 != d1 else 0.0
        return float(math.exp(f0 + frac * (f1 - f0)))

    return _first_below(f, m, level, interpolated)


def identified_static_gain(estimate: FrequencyResponseEstimate, f_max_hz=0.3) -> float:
    """
    Return static value ``|G(0)|`` of an identified response.

    Extrapolated from the lowest excited frequencies.

    ``|G|`` is even in ``f``, so near zero ``|G(f)| ≈ a + b f²``; ``a`` is fitted by least
    squares to the valid bins up to ``f_max_hz`` (the median would be biased by the rise of a
    closed loop's resonant peak: +1.7 % for PD+ nominal at 0.12 Hz).  With a single valid bin
    its magnitude is returned; NaN if none is valid.
    """
    f = estimate.frequency_hz
    sel = estimate.valid & (f <= f_max_hz) & (f > 0)
    n = int(np.count_nonzero(sel))
    if n == 0:
        return math.nan
    mag = np.abs(estimate.response[sel])
    if n == 1:
        return float(mag[0])
    design = np.column_stack([np.ones(n), f[sel] ** 2])
    coef, *_ = np.linalg.lstsq(design, mag, rcond=None)
    return float(coef[0])


def identified_bandwidth(estimate: FrequencyResponseEstimate, static=None, f_static_max_hz=0.3):
    """
    ``ω_c`` (Hz) of an identified ``G_r``.

    First valid bin falling 3 dB below the static value (:func:`identified_static_gain` unless
    ``static`` is given), interpolated.

    Only valid bins are used; returns NaN if the response never falls below in them.
    """
    if static is None:
        static = identified_static_gain(estimate, f_static_max_hz)
    if not math.isfinite(static) or static <= 0:
        return math.nan
    sel = estimate.valid & (estimate.frequency_hz > 0)
    return first_crossing_below(
        estimate.frequency_hz[sel], np.abs(estimate.response[sel]), THREE_DB * static
    )


def resonance_bands(params):
    """
    Search band (Hz) around each structural resonance of ``params``.

    Band i is ``[max(0.9 f_p,i, f_z,i−1), min(1.1 f_p,i, f_z,i)]`` with the *natural*
    resonance and anti-resonance frequencies: the anti-resonances are zeros of ``G_d`` (the
    IMU sees ``G_s φ``), so a peak belonging to resonance i lies between them.

    Returns
    -------
    list of (float, float)

    """
    fp = np.asarray(params.resonance_omegas) / (2 * math.pi)
    fz = np.asarray(params.antiresonance_omegas) / (2 * math.pi)
    bands = []
    for i in range(len(fp)):
        lo = 0.9 * fp[i] if i == 0 else max(0.9 * fp[i], fz[i - 1])
        hi = min(1.1 * fp[i], fz[i])
        bands.append((float(lo), float(hi)))
    return bands


@dataclass(frozen=True)
class Peak:
    """
    A resonance peak.

    Frequency (Hz), magnitude (dB), coherence at the peak bin (NaN for analytic peaks) and whether
    the identified bins there were valid.
    """

    frequency_hz: float
    magnitude_db: float
    coherence: float = math.nan
    valid: bool = True


def identified_peak(estimate: FrequencyResponseEstimate, band_hz) -> Peak:
    """
    Largest ``|Ĝ|`` in ``band_hz`` with a parabolic (dB over bin index) refinement.

    The bins used need not be valid; the returned ``valid`` says whether the peak bin was.
    """
    f = estimate.frequency_hz
    lo, hi = band_hz
    idx = np.nonzero((f >= lo) & (f <= hi))[0]
    if len(idx) == 0:
        raise ValueError(f'band_hz: no frequency bin in [{lo}, {hi}] Hz; use longer segments')
    mag_db = estimate.magnitude_db
    k = idx[np.argmax(mag_db[idx])]
    f_peak, m_peak = float(f[k]), float(mag_db[k])
    if 0 < k < len(f) - 1 and lo <= f[k - 1] and f[k + 1] <= hi:
        a, b, c = mag_db[k - 1], mag_db[k], mag_db[k + 1]
        denom = a - 2 * b + c
        if denom < 0:  # a true local maximum
            shift = 0.5 * (a - c) / denom
            m_peak = float(b - 0.25 * (a - c) * shift)
            f_peak = float(f[k] + shift * (f[1] - f[0]))
    return Peak(f_peak, m_peak, float(estimate.coherence[k]), bool(estimate.valid[k]))


def identified_peaks(estimate: FrequencyResponseEstimate, params, skip_unresolved=False):
    """
    Return ``[(band_hz, Peak)]``: :func:`identified_peak` in each of :func:`resonance_bands`.

    A band without a frequency bin (a record too short to resolve it) raises ValueError, or is
    left out with ``skip_unresolved``.
    """
    peaks = []
    for band in resonance_bands(params):
        try:
            peaks.append((band, identified_peak(estimate, band)))
        except ValueError:
            if not skip_unresolved:
                raise
    return peaks


# ---- analytic responses of the linearised closed loop ----------------------------------------
def closed_loop_response(cl, f_hz, input='d', output='phi_m', reference_rate=False):  # noqa: A002
    """
    Frequency response of a :class:`~flexbalance.analysis.ClosedLoop`.

    Vectorised over frequency (same result as ``cl.frequency_response``, tested).

    Uses the complex Schur form of the balanced ``A``, ``S⁻¹ A S = Q T Qᴴ`` (``S`` diagonal,
    ``Q`` unitary, so also a nearly defective ``A`` is fine):
    ``C (zI − A)⁻¹ b = (C S Q) (zI − T)⁻¹ (Qᴴ S⁻¹ b)``; the triangular system is solved by
    back substitution for all frequencies at once.

    Parameters
    ----------
    cl : ClosedLoop
        The closed loop.
    f_hz : array_like, shape (F,)
        Frequencies, Hz.
    input : {"d", "phi_des"}
        Disturbance torque (G_d) or reference angle (G_r).
    output : {"phi_m", "dphi_m", "a_m", "u"}
        Output signal.
    reference_rate : bool
        For ``input="phi_des"``: also feed ``φ̇_des = jω φ_des``.

    Returns
    -------
    ndarray, shape (F,), complex

    """
    f = np.atleast_1d(np.asarray(f_hz, dtype=float))
    if f.ndim != 1:
        raise ValueError(f'f_hz: expected a 1-D array of frequencies, got shape {f.shape}')
    if output not in CL_OUTPUTS:
        raise ValueError(f'output: expected one of {CL_OUTPUTS}, got {output!r}')
    if input not in ('d', 'phi_des'):
        raise ValueError(f"input: expected 'd' or 'phi_des', got {input!r}")
    o = CL_OUTPUTS.index(output)
    w = 2 * math.pi * f
    z = np.exp(1j * w * cl.dt)
    T, Q, scale = _schur(cl)
    n = T.shape[0]
    to_schur = Q.conj().T / scale[None, :]  # Qᴴ S⁻¹
    if input == 'd':
        b = np.broadcast_to(to_schur @ cl.B[:, 2], (len(f), n))
        d = np.full(len(f), cl.D[o, 2], dtype=complex)
    else:
        rate = 1j * w if reference_rate else np.zeros(len(f))
        b = (to_schur @ cl.B[:, 0])[None, :] + rate[:, None] * (to_schur @ cl.B[:, 1])[None, :]
        d = cl.D[o, 0] + rate * cl.D[o, 1]
    # back substitution of (zI − T) x = b, all frequencies at once
    x = np.zeros((len(f), n), dtype=complex)
    for i in range(n - 1, -1, -1):
        acc = b[:, i] + x[:, i + 1:] @ T[i, i + 1:]
        x[:, i] = acc / (z - T[i, i])
    return x @ ((cl.C[o] * scale) @ Q) + d


_SCHUR_CACHE: dict = {}


def _schur(cl):
    """
    ``(T, Q, s)`` with ``S⁻¹ A S = Q T Qᴴ``.

    Diagonal balancing ``S = diag(s)`` (powers of two, exact) first — the closed loops mix entries
    from 10⁻²⁵ to 10⁷, and a unitary transform of the unbalanced matrix loses digits (a 6 % error
    seen next to a resonance) — then the complex Schur form. Cached per ClosedLoop object (frozen).
    """
    hit = _SCHUR_CACHE.get(id(cl))
    if hit is not None and hit[0] is cl:
        return hit[1]
    balanced, (scale, perm) = matrix_balance(cl.A, permute=False, separate=True)
    T, Q = schur(balanced, output='complex')
    result = (T, Q, scale)
    if len(_SCHUR_CACHE) > 256:
        _SCHUR_CACHE.clear()
    _SCHUR_CACHE[id(cl)] = (cl, result)
    return result


def analytic_bandwidth(cl, f_max_hz=50.0, n_grid=4000) -> float:
    """
    ``ω_c`` (Hz) of the analytic ``G_r`` (``φ̇_des = 0``).

    The first frequency where ``|G_r|`` falls 3 dB below ``|G_r(0)|``, found on a log grid from
    0.001 Hz and refined by root finding. NaN if it does not fall below up to ``f_max_hz``.
    """
    static = abs(closed_loop_response(cl, [0.0], 'phi_des')[0])
    if not static > 0:
        return math.nan
    level = THREE_DB * static
    f = np.geomspace(1e-3, f_max_hz, n_grid)
    mag = np.abs(closed_loop_response(cl, f, 'phi_des'))

    def root(k):
        g = lambda x: abs(closed_loop_response(cl, [x], 'phi_des')[0]) - level  # noqa: E731
        return float(brentq(g, f[k - 1], f[k], xtol=1e-9, rtol=1e-10))

    return _first_below(f, mag, level, root)


def analytic_peaks(cl, bands, n_grid=250, refinements=3):
    """
    Return the largest ``|G_d|`` (dB) of the analytic closed loop in each band.

    A grid of ``n_grid`` points (spacing ≈ 0.01 Hz in the default bands, below the width of
    even a nearly undamped peak), then ``refinements`` times a 41-point grid over the two
    intervals around the best point so far (each step shrinks the spacing 20-fold: after 3,
    ≈ 10⁻⁶ Hz, far below what changes the magnitude at the 10⁻³ dB level).

    Returns
    -------
    list of Peak

    """
    peaks = []
    for lo, hi in bands:
        f = np.linspace(lo, hi, n_grid)
        for _ in range(refinements + 1):
            m = np.abs(closed_loop_response(cl, f, 'd'))
            k = int(np.argmax(m))
            best_f, best_m = float(f[k]), float(m[k])
            a, b = f[max(k - 1, 0)], f[min(k + 1, len(f) - 1)]
            f = np.linspace(a, b, 41)
        peaks.append(Peak(best_f, 20 * math.log10(best_m)))
    return peaks


def low_coherence_bands(estimate: FrequencyResponseEstimate, band_hz, merge_gap_bins=3):
    """
    Return the frequency ranges (Hz) inside ``band_hz`` whose bins are not valid.

    A bin is not valid where the coherence is below the threshold; the ranges come as
    ``[[f_first, f_last], ...]``.

    Runs of invalid bins separated by at most ``merge_gap_bins`` valid bins are merged (a
    scatter of single valid bins inside a poorly excited range does not make it usable).
    """
    f = estimate.frequency_hz
    lo, hi = band_hz
    sel = np.nonzero((f >= lo) & (f <= hi))[0]
    runs = []
    for k in sel:
        if estimate.valid[k]:
            continue
        if runs and k - runs[-1][1] <= merge_gap_bins + 1:
            runs[-1][1] = k
        else:
            runs.append([k, k])
    return [[float(f[a]), float(f[b])] for a, b in runs]
