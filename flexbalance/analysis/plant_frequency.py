"""
Nonparametric frequency responses of the plant from a closed-loop recording (docs/IDENTIFY.md).

The local polynomial method (LPM) on the DFT of the whole record: the responses from the
excitation (indirect, joint input-output method) or from the command (direct method) to the
IMU signals, with their noise covariance per bin; and the IMU's white-noise variances from the
high band of the measured spectra.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import uniform_filter1d
from scipy.signal import welch

EXCITED_LEVEL = 0.01  # a bin is excited when its smoothed power reaches this share of the top


@dataclass
class FrequencyResponses:
    """LPM estimates from ``u`` to the three IMU signals on the fit band."""

    frequency_hz: np.ndarray
    response: np.ndarray  # (F, 3) complex
    variance: np.ndarray  # (F, 3) of the complex estimate
    coherence: np.ndarray  # (F, 3)
    input_coherence: np.ndarray  # (F,) of u against r (ones for the direct method)
    method: str
    joint: np.ndarray  # (F, 4) complex: T_yr of the three signals and T_ur (1: direct)
    joint_covariance: np.ndarray  # (F, 4, 4) complex, E[dT dT^H]
    lpm_half_width: int  # bins on each side of an estimate's window


def excited_band(excitation, dt):
    """
    Return the band (Hz) where the excitation's smoothed power spectrum is excited, or None.

    Outside it the excitation is numerically zero: a response estimated there would be noise
    divided by round-off.
    """
    power = np.abs(np.fft.rfft(excitation)) ** 2
    f = np.fft.rfftfreq(len(excitation), dt)
    smooth = uniform_filter1d(power, max(1, len(power) // 2000))
    on = np.nonzero(smooth >= EXCITED_LEVEL * smooth[1:].max())[0]
    on = on[on > 0]
    return (float(f[on[0]]), float(f[on[-1]])) if len(on) else None


def local_polynomial(x, outputs, dt, band_hz, half_width=6, degree=2):
    """
    Local polynomial estimate of the responses from ``x`` to each of ``outputs``.

    Parameters
    ----------
    x : ndarray, shape (N,)
        Input (excitation) samples.
    outputs : ndarray, shape (N, m)
        Output samples.
    dt : float
        Sample period, s.
    band_hz : (float, float)
        Bins estimated, Hz.
    half_width, degree : int
        LPM window ``2·half_width+1`` bins and polynomial degree.

    Returns
    -------
    freqs : ndarray (F,)
    response : ndarray (F, m) complex
    covariance : ndarray (F, m, m) complex, of the estimate
    coherence : ndarray (F, m)

    """
    x = np.asarray(x, dtype=float) - np.mean(x)
    outputs = np.asarray(outputs, dtype=float)
    outputs = outputs - outputs.mean(axis=0)
    N = len(x)
    X = np.fft.rfft(x)
    Y = np.fft.rfft(outputs, axis=0)
    freqs_all = np.fft.rfftfreq(N, dt)
    n = int(half_width)
    p = int(degree) + 1
    dof = 2 * n + 1 - 2 * p
    if dof < 1:
        raise ValueError(f'local_polynomial: {2 * n + 1} bins cannot fit degree {degree}')
    k_all = np.arange(len(freqs_all))
    keep = (freqs_all >= band_hz[0]) & (freqs_all <= band_hz[1])
    keep &= (k_all >= n + 1) & (k_all < len(freqs_all) - n)
    ks = k_all[keep]
    offsets = np.arange(-n, n + 1)
    idx = ks[:, None] + offsets[None, :]  # (F, 2n+1)
    powers = (offsets / n)[None, :, None] ** np.arange(p)[None, None, :]  # (1, 2n+1, p)
    Xw = X[idx]
    K = np.concatenate([Xw[:, :, None] * powers, np.broadcast_to(powers, Xw.shape + (p,))], 2)
    scale = np.sqrt(np.mean(np.abs(Xw) ** 2, axis=1))  # keeps K^H K well scaled
    K[:, :, :p] /= scale[:, None, None]
    Yw = Y[idx]  # (F, 2n+1, m)
    KH = np.conj(np.swapaxes(K, 1, 2))
    gram_inv = np.linalg.inv(KH @ K)
    theta = gram_inv @ (KH @ Yw)
    resid = Yw - K @ theta
    cv = np.conj(np.swapaxes(resid, 1, 2)) @ resid / dof  # (F, m, m): E[v v^H] conj layout
    cv = np.swapaxes(cv, 1, 2)  # cv[f, i, j] = Σ e_i conj(e_j) / dof
    s = gram_inv[:, 0, 0].real / scale**2
    response = theta[:, 0, :] / scale[:, None]
    covariance = s[:, None, None] * cv
    px = np.mean(np.abs(Xw) ** 2, axis=1)
    signal = np.abs(response) ** 2 * px[:, None]
    noise = np.real(np.diagonal(cv, axis1=1, axis2=2))
    coherence = signal / (signal + noise)
    return freqs_all[ks], response, covariance, coherence


def frequency_responses(y, u, dt, excitation, band_hz, settings):
    """
    Estimate the responses from ``u`` to ``y`` (indirect with ``excitation``, else direct).

    Returns
    -------
    FrequencyResponses

    """
    n = settings.lpm_half_width
    if excitation is not None:
        f, T, cov, coh = local_polynomial(
            excitation, np.column_stack([y, u]), dt, band_hz, n, settings.lpm_degree
        )
        method, input_coherence = 'indirect', coh[:, 3]
    else:
        f, Ty, cov_y, coh = local_polynomial(u, y, dt, band_hz, n, settings.lpm_degree)
        T = np.column_stack([Ty, np.ones(len(f))])
        cov = np.zeros((len(f), 4, 4), dtype=complex)
        cov[:, :3, :3] = cov_y
        method, input_coherence = 'direct', np.ones(len(f))
    # the covariance estimate of one bin has few degrees of freedom: average it over the
    # LPM window, so that the weights do not follow the noise of the estimates themselves
    cov = uniform_filter1d(cov.real, 2 * n + 1, axis=0) + 1j * uniform_filter1d(
        cov.imag, 2 * n + 1, axis=0
    )
    G = T[:, :3] / T[:, 3:4]
    variance = residual_variance(G, cov) / np.abs(T[:, 3:4]) ** 2
    return FrequencyResponses(f, G, variance, coh[:, :3], input_coherence, method, T, cov, n)


def residual_variance(G, cov):
    """Variance of ``T_y − G T_u`` per bin and signal, for responses ``G`` (F, 3)."""
    return (
        np.real(np.diagonal(cov[:, :3, :3], axis1=1, axis2=2))
        + np.abs(G) ** 2 * cov[:, 3:4, 3].real
        - 2.0 * np.real(np.conj(G) * cov[:, :3, 3])
    )


def noise_variances(y, dt, prior, band=(0.2, 0.45)):
    """
    White-noise variances of the IMU signals from the median PSD in ``band`` (× sample rate).

    The prior's quantisation share ``Δ²/12`` is removed (the plant file's ``noise_variance``
    is the noise before quantisation).
    """
    f, pxx = welch(y, fs=1.0 / dt, nperseg=min(len(y), 1024), axis=0)
    inband = (f >= band[0] / dt) & (f <= band[1] / dt)
    total = np.median(pxx[inband], axis=0) / (2.0 * dt)
    return np.clip(total - prior.imu.quantisation_variance, 0.0, None)


def advanced(responses: FrequencyResponses, samples: int, dt) -> FrequencyResponses:
    """
    Return the responses of the IMU signals advanced by ``samples`` sample periods.

    An IMU that reports ``d`` samples late measures ``z^(−d)·G``: multiplying its responses by
    ``z^d`` (and their covariances alike) gives the responses of the plant without the delay.
    """
    z = np.exp(2j * np.pi * responses.frequency_hz * dt * samples)
    shift = np.ones((len(z), 4), dtype=complex)
    shift[:, :3] = z[:, None]
    joint = responses.joint * shift
    cov = responses.joint_covariance * shift[:, :, None] * np.conj(shift)[:, None, :]
    return FrequencyResponses(
        responses.frequency_hz, responses.response * z[:, None], responses.variance,
        responses.coherence, responses.input_coherence, responses.method, joint, cov,
        responses.lpm_half_width)
