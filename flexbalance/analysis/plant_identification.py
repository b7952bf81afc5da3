"""
The plant's physical parameters from a closed-loop recording (docs/IDENTIFY.md).

The pendulum is open-loop unstable and the controller that balanced it is unknown, so the
model is estimated from closed-loop data:

1. **Frequency responses** from the commanded torque ``u`` to each IMU signal
   ``(φ_m, φ̇_m, a_m)``.  With the excitation ``r`` (known, uncorrelated with the noise), the
   responses ``T_yr`` and ``T_ur`` are estimated by the local polynomial method (LPM): in a
   window of ``2n+1`` DFT bins of the whole record around each bin, ``Y = T(k) R + transient``
   with both ``T`` and the transient (leakage of a non-periodic record) polynomials in the bin
   offset; the residual gives the noise covariance of every bin.  Then ``G = T_yr / T_ur`` (the
   indirect, joint input-output method: unbiased by noise fed back through the loop) with its
   variance from the LPM covariance by linearisation.  Without ``r`` the same LPM runs from
   ``u`` directly (the direct method, biased where the noise fed back dominates ``u``).
2. **Weighted nonlinear least squares** of the physical parameters on those responses:
   the discrete (ZOH, one sample from ``u[k]`` to ``y[k+1]``) response of the linear model
   (:func:`flexbalance.model.linear_model`, actuator lag included), residuals weighted by the
   inverse variance of each bin (a maximum-likelihood estimator for Gaussian FRF errors),
   started from the prior's rigid-body part and resonances picked from the measured structure
   response.  CI95 from the Jacobian; parameters the data do not determine are fixed at the
   prior and named.
3. **Noise variances** of the IMU from the high band of the measured spectra, where the loop
   no longer moves the signals; the prior's quantisation share ``Δ²/12`` is removed.
4. **Time-domain maximum likelihood** (:func:`refine_time_domain`, the default), from step 2: the
   output error ``y − G_θ u`` of the recorded command ``u``, whitened by each signal's noise,
   the model run in modal coordinates (the unstable mode backward from its end value) and
   the modes' boundary values projected out.  The noise is white and the controller causal,
   so this is the closed-loop maximum-likelihood estimate without a model of the controller.
   Step 2's estimate is kept when the refinement fails or does not lower the output error.

Refusals (:class:`IdentificationRefused`) name what is wrong with the recording and what to
record instead: too short, a fall, saturated, too little excitation.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
import time
from typing import Optional

import numpy as np
from scipy.ndimage import uniform_filter1d
from scipy.optimize import least_squares
from scipy.signal import find_peaks, lfilter, welch

from ..model.linear import linear_model, zoh
from ..model.parameters import ImuParameters, ParameterError, PlantParameters
from ..model.structure import element_transfer_function

MODE_FIELDS = (
    'resonance_freqs_hz',
    'resonance_damping',
    'antiresonance_freqs_hz',
    'antiresonance_damping',
)
SCALAR_FIELDS = ('length', 'mass', 'inertia_cog', 'actuator_time_constant')
#: Every entry a fit may free, in the fits' order: (field, mode index) or (field, None).
ENTRIES = tuple((name, i) for name in MODE_FIELDS for i in range(3)) + tuple(
    (name, None) for name in SCALAR_FIELDS)
#: Fields of config/plant.yaml never taken from the data.
ALWAYS_FIXED = ('gravity', 'torque_max', 'imu.quantisation')
SIGNALS = ('phi_m', 'dphi_m', 'a_m')
ESTIMATORS = ('time_domain', 'frequency_domain')
PICK_SMOOTH_HZ = 0.2  # moving average of the dB response before peak picking, Hz
EXCITED_LEVEL = 0.01  # a bin is excited when its smoothed power reaches this share of the top
TD_DIFF_STEP = 1e-6  # relative step of the time-domain fit's finite-difference Jacobian


class IdentificationRefused(ValueError):
    """The recording cannot give a trustworthy model; the message says why and what to record."""


@dataclass(frozen=True)
class IdentifySettings:
    """
    How the plant is identified.

    Attributes
    ----------
    band_hz : (float, float)
        Frequencies fitted, Hz (clipped to the excitation's band when it is known).
    lpm_half_width : int
        Bins on each side of the LPM window (``2n+1`` bins of ``1/T_record`` Hz).
    lpm_degree : int
        Degree of the LPM polynomials in the bin offset.
    coherence_min : float
        A bin counts as coherent for a signal when its LPM coherence reaches this.
    coherent_fraction_min : float
        Refuse when fewer bins of the band than this fraction are coherent (u and an IMU signal).
    min_duration_s : float
        Refuse shorter recordings (of the excitation, when it is known), s.
    saturated_fraction_max : float
        Refuse when more samples than this fraction have ``|u| ≥ T_max``.
    fall_angle_rad : float
        ``|φ_m|`` beyond this is a fall, rad.
    noise_band_hz : (float, float)
        Band of the noise-variance estimate, as fractions of the sample rate.
    relative_ci_max : float
        A fitted parameter whose CI95 half-width exceeds this fraction of its value is not
        identifiable from the data: it is fixed at the prior and the rest refitted.
    estimator : str
        ``'time_domain'``: the frequency-domain fit refined by time-domain maximum likelihood
        (:func:`refine_time_domain`); ``'frequency_domain'``: the frequency-domain fit alone.
    segment_s : float or None
        Segment length of the time-domain fit, s (each segment's boundary states are solved
        anew); None: the whole record is one segment, which keeps all of the slow rigid-body
        information.

    """

    band_hz: tuple = (0.3, 30.0)
    lpm_half_width: int = 6
    lpm_degree: int = 2
    coherence_min: float = 0.5
    coherent_fraction_min: float = 0.3
    min_duration_s: float = 20.0
    saturated_fraction_max: float = 0.002
    fall_angle_rad: float = 1.0
    noise_band_hz: tuple = (0.2, 0.45)
    relative_ci_max: float = 1.0
    estimator: str = 'time_domain'
    segment_s: Optional[float] = None

    def __post_init__(self):
        if self.estimator not in ESTIMATORS:
            raise ValueError(f'unknown estimator {self.estimator!r}: one of '
                             f'{", ".join(ESTIMATORS)}')
        if self.segment_s is not None and not self.segment_s > 0:
            raise ValueError(f'segment_s must be positive, got {self.segment_s!r}')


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


@dataclass
class IdentificationResult:
    """What :func:`identify_plant` found; see :meth:`as_dict` for ``identify.json``."""

    plant: PlantParameters
    parameters: dict
    fixed: list
    fit: dict
    responses: FrequencyResponses
    model_response: np.ndarray
    time_fit: dict
    warnings: list = field(default_factory=list)
    wall_time_s: float = 0.0
    frequency_domain_plant: Optional[PlantParameters] = None  # the refinement's start

    def as_dict(self) -> dict:
        """Plain-Python content of ``identify.json``."""
        return {
            'parameters': self.parameters,
            'fixed': self.fixed,
            'fit': self.fit,
            'warnings': self.warnings,
            'wall_time_s': self.wall_time_s,
        }


# ---- checks ---------------------------------------------------------------------------------
def check_recording(y, u, dt, torque_max, settings: IdentifySettings, what='the recording'):
    """
    Refuse a recording that cannot identify the plant (:class:`IdentificationRefused`).

    Parameters
    ----------
    y : ndarray, shape (N, 3)
        Measured ``(φ_m, φ̇_m, a_m)``.
    u : ndarray, shape (N,)
        Commanded torque, N·m.
    dt : float
        Sample period, s.
    torque_max : float
        Actuator limit, N·m.
    settings : IdentifySettings
        The limits (duration, fall angle, saturated fraction).
    what : str
        Names the span checked in the messages.

    """
    n = len(u)
    duration = n * dt
    if duration < settings.min_duration_s:
        raise IdentificationRefused(
            f'too short: {what} lasts {duration:.1f} s, at least {settings.min_duration_s:g} s '
            f'are needed; record 60 s of excitation (excitation.duration_s: 60)'
        )
    bad = ~np.all(np.isfinite(y), axis=1) | (np.abs(y[:, 0]) > settings.fall_angle_rad)
    if np.any(bad):
        k = int(np.argmax(bad))
        raise IdentificationRefused(
            f'a fall: |φ_m| passed {math.degrees(settings.fall_angle_rad):.0f}° (or the IMU '
            f'is not finite) at t = {k * dt:.3f} s of {what}; record a run the controller '
            f'balances throughout (lower excitation.rms_nm, or a more robust scheme)'
        )
    saturated = float(np.mean(np.abs(u) >= torque_max * (1.0 - 1e-9)))
    if saturated > settings.saturated_fraction_max:
        raise IdentificationRefused(
            f'saturated: the command is at ±T_max = {torque_max:g} N·m in '
            f'{100 * saturated:.2f} % of {what} (at most '
            f'{100 * settings.saturated_fraction_max:.2f} %); the plant is not linear there — '
            f'record with a smaller excitation.rms_nm or a gentler scheme'
        )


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


# ---- nonparametric frequency responses --------------------------------------------------------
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


def frequency_responses(y, u, dt, excitation, band_hz, settings: IdentifySettings):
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
    variance = _residual_variance(G, cov) / np.abs(T[:, 3:4]) ** 2
    return FrequencyResponses(f, G, variance, coh[:, :3], input_coherence, method, T, cov, n)


def _residual_variance(G, cov):
    """Variance of ``T_y − G T_u`` per bin and signal, for responses ``G`` (F, 3)."""
    return (
        np.real(np.diagonal(cov[:, :3, :3], axis1=1, axis2=2))
        + np.abs(G) ** 2 * cov[:, 3:4, 3].real
        - 2.0 * np.real(np.conj(G) * cov[:, :3, 3])
    )


# ---- the parametric model ---------------------------------------------------------------------
def model_response(params: PlantParameters, frequency_hz, dt) -> np.ndarray:
    """
    Discrete response from the commanded torque to ``(φ_m, φ̇_m, a_m)`` (ZOH, sample ``dt``).

    ``y[k+1]`` is the first sample ``u[k]`` moves; as the offline loop and the nodes apply it.

    Returns
    -------
    ndarray, shape (F, 3), complex

    """
    lm = linear_model(params)
    Ad, Bd = zoh(lm.A, lm.B[:, :1], dt)
    lam, V = np.linalg.eig(Ad)
    cv = lm.C @ V
    vb = np.linalg.solve(V, Bd[:, 0])
    z = np.exp(2j * np.pi * np.asarray(frequency_hz) * dt)
    return (cv[None, :, :] * (vb / (z[:, None] - lam[None, :]))[:, None, :]).sum(axis=2)


def _names(free):
    return [f'{name}[{i}]' if name in MODE_FIELDS else name for name, i in free]


def _plant_from(x, free, base: PlantParameters) -> PlantParameters:
    """Parameters with the free entries ``exp(x)`` times the base value; modes paired in order."""
    values = {name: list(getattr(base, name)) for name in MODE_FIELDS}
    scalars = {name: getattr(base, name) for name in SCALAR_FIELDS}
    for xi, (name, i) in zip(x, free):
        if name in MODE_FIELDS:
            values[name][i] = getattr(base, name)[i] * math.exp(xi)
        else:
            scalars[name] = getattr(base, name) * math.exp(xi)
    return base.replace(**ordered_modes(values), **scalars)


def ordered_modes(values) -> dict:
    """
    Pair resonances with anti-resonances as PlantParameters' validation requires.

    A product of sections does not say which zero pair belongs to which pole pair: sorting both
    by frequency gives each resonance ``i`` the anti-resonance ``i`` above it whenever any
    valid pairing exists.
    """
    p = np.argsort(values['resonance_freqs_hz'])
    z = np.argsort(values['antiresonance_freqs_hz'])
    return {
        'resonance_freqs_hz': tuple(np.asarray(values['resonance_freqs_hz'])[p]),
        'resonance_damping': tuple(np.asarray(values['resonance_damping'])[p]),
        'antiresonance_freqs_hz': tuple(np.asarray(values['antiresonance_freqs_hz'])[z]),
        'antiresonance_damping': tuple(np.asarray(values['antiresonance_damping'])[z]),
    }


def structure_response(params: PlantParameters, frequency_hz) -> np.ndarray:
    """Continuous spine response ``G_s(jω)`` of ``params`` (the product of its sections)."""
    s = 2j * np.pi * np.asarray(frequency_hz)
    out = np.ones(len(s), dtype=complex)
    for wp, dp, wz, dz in zip(params.resonance_omegas, params.resonance_damping,
                              params.antiresonance_omegas, params.antiresonance_damping):
        out *= element_transfer_function(s, wp, dp, wz, dz)
    return out


def picked_modes(responses: FrequencyResponses, prior: PlantParameters, dt):
    """
    Resonances and anti-resonances picked from the measured structure response, or None.

    The measured ``a_m`` response (the signal of best signal-to-noise ratio in the structure's
    band) divided by the prior's rigid part is the spine response; its three most prominent
    peaks and dips (if they pair validly) start the fit.
    """
    f = responses.frequency_hz
    rigid = model_response(prior, f, dt)[:, 2] / structure_response(prior, f)
    mag = 20 * np.log10(np.abs(responses.response[:, 2] / rigid) + 1e-300)
    lo, hi = 0.5 * min(prior.resonance_freqs_hz), 1.5 * max(prior.antiresonance_freqs_hz)
    band = (f >= lo) & (f <= hi)
    if band.sum() < 20:
        return None
    fb = f[band]
    smooth = uniform_filter1d(mag[band], max(3, int(round(PICK_SMOOTH_HZ / (f[1] - f[0])))))
    out = []
    for sign in (1.0, -1.0):
        idx, props = find_peaks(sign * smooth, prominence=1.0)
        if len(idx) < 3:
            return None
        best = idx[np.argsort(props['prominences'])[-3:]]
        out.append(np.sort(fb[best]))
    peaks, dips = out
    if not np.all(peaks < dips) or not np.all(dips[:-1] < peaks[1:]):
        return None
    return peaks, dips


def fit_plant(responses: FrequencyResponses, prior: PlantParameters, dt, fixed_names=(),
              start: Optional[PlantParameters] = None):
    """
    Weighted least squares of the physical parameters on the measured responses.

    Parameters
    ----------
    responses : FrequencyResponses
        The measured responses and their joint LPM covariance.
    prior : PlantParameters
        Values of the fixed parameters, and the scale of the free ones.
    dt : float
        Sample period, s.
    fixed_names : iterable of str
        Entries (``'mass'``, ``'resonance_damping[1]'``) kept at the prior.
    start : PlantParameters, optional
        Starting point (default: the prior).

    Returns
    -------
    plant : PlantParameters
    ci95 : dict
        Entry name → CI95 half-width (same unit as the value).
    info : dict
        ``cost``, ``dof``, ``jacobian_condition``, ``jacobian_rank``, singular values.

    """
    start = start or prior
    free = [e for e, nm in zip(ENTRIES, _names(ENTRIES)) if nm not in set(fixed_names)]
    f = responses.frequency_hz
    Ty, Tu = responses.joint[:, :3], responses.joint[:, 3:4]
    cov = responses.joint_covariance
    use = np.isfinite(responses.response) & (responses.variance > 0)

    def residuals(x):
        # sample maximum likelihood: the error T_y − G T_u weighted by its variance at the
        # model's G (weights from the data's own G would favour bins whose noise deepens a dip)
        try:
            plant = _plant_from(x, free, start)
        except ParameterError:
            return np.full(2 * int(use.sum()), 1e6)
        G = model_response(plant, f, dt)
        var = _residual_variance(G, cov)
        e = ((Ty - G * Tu) / np.sqrt(np.clip(var, 1e-300, None)))[use]
        return np.concatenate([e.real, e.imag])

    sol = least_squares(residuals, np.zeros(len(free)), method='lm', x_scale=1.0)
    plant = _plant_from(sol.x, free, start)
    J = sol.jac
    dof = max(1, len(sol.fun) - len(free))
    s2 = float(np.sum(sol.fun**2) / dof)
    sv = np.linalg.svd(J, compute_uv=False)
    rank = int(np.sum(sv > sv[0] * 1e-10)) if len(sv) else 0
    # neighbouring LPM estimates share their window's data: the covariance counts only one bin
    # per window (independent estimates), else the CI would claim the data several times over
    window = 2 * responses.lpm_half_width + 1
    own = np.broadcast_to((np.arange(len(f)) % window == 0)[:, None], use.shape)[use]
    rows = np.concatenate([own, own])
    try:
        cov = np.linalg.inv(J[rows].T @ J[rows]) * s2
        rel = 1.96 * np.sqrt(np.clip(np.diag(cov), 0, None))
    except np.linalg.LinAlgError:
        rel = np.full(len(free), np.inf)
    # x is a log-ratio: the CI of value·exp(x) is value·1.96·σ_x to first order; the x of
    # each entry is relative to its starting value, whichever slot it was sorted into
    ci = {}
    for nm, (name, i), r in zip(_names(free), free, rel):
        ci[nm] = float(r)
    info = {
        'cost': float(np.sum(sol.fun**2)),
        'dof': dof,
        'residual_variance_ratio': s2,
        'jacobian_condition': float(sv[0] / sv[-1]) if len(sv) and sv[-1] > 0 else math.inf,
        'jacobian_rank': rank,
        'n_free': len(free),
        'singular_values': sv.tolist(),
        'free': _names(free),
    }
    return plant, ci, info


def _value(plant, name):
    if '[' in name:
        base, i = name[:-1].split('[')
        return getattr(plant, base)[int(i)]
    return getattr(plant, name)


def noise_variances(y, dt, prior: PlantParameters, band=(0.2, 0.45)):
    """
    White-noise variances of the IMU signals from the median PSD in ``band`` (× sample rate).

    The prior's quantisation share ``Δ²/12`` is removed (the plant file's ``noise_variance``
    is the noise before quantisation).
    """
    f, pxx = welch(y, fs=1.0 / dt, nperseg=min(len(y), 1024), axis=0)
    inband = (f >= band[0] / dt) & (f <= band[1] / dt)
    total = np.median(pxx[inband], axis=0) / (2.0 * dt)
    return np.clip(total - prior.imu.quantisation_variance, 0.0, None)


def time_domain_fit(plant, y, u, dt, band_hz):
    """
    VAF of the model's ``G·u`` against each measured signal, both band-passed to ``band_hz``.

    In closed loop ``y − G u`` is the sensor noise alone, whatever the controller, so the
    comparison needs no simulation of the (unstable) open-loop plant.
    """
    n = len(u)
    f = np.fft.rfftfreq(n, dt)
    inband = (f >= band_hz[0]) & (f <= band_hz[1])
    U = np.fft.rfft(u - np.mean(u))
    Y = np.fft.rfft(y - y.mean(axis=0), axis=0)
    G = np.zeros((len(f), 3), dtype=complex)
    G[inband] = model_response(plant, f[inband], dt)
    Yb = np.where(inband[:, None], Y, 0.0)
    pred = np.fft.irfft(G * U[:, None], n, axis=0)
    meas = np.fft.irfft(Yb, n, axis=0)
    edge = min(n // 10, int(round(2.0 / dt)))  # the circular convolution's wrap at the ends
    core = slice(edge, n - edge)
    vaf = 100.0 * (1.0 - np.var(meas[core] - pred[core], axis=0) / np.var(meas[core], axis=0))
    return {'vaf_pct': dict(zip(SIGNALS, vaf.tolist())), 'measured': meas, 'predicted': pred}


# ---- time-domain maximum likelihood ---------------------------------------------------------
def modal_responses(plant: PlantParameters, dt, length):
    """
    Return the discrete model's modes, each to be run in the direction in which it decays.

    The open-loop plant is unstable: simulated forward, its rigid-body mode would grow over a
    record by ``e^(p T)``.  In modal coordinates every stable mode runs forward from its value
    at the segment's start, every unstable one backward from its value at the segment's end, so
    every free response and every forced response stays bounded however long the segment.

    Parameters
    ----------
    plant : PlantParameters
        The model.
    dt : float
        Sample period, s.
    length : int
        Samples per segment.

    Returns
    -------
    lam : ndarray, shape (n,) complex
        Eigenvalues of ``A_d``.
    gain : ndarray, shape (n,) complex
        Input gain of each mode.
    output : ndarray, shape (3, n) complex
        Output map of the modes.
    free : ndarray, shape (length, 3, n) complex
        Outputs moved by each mode's boundary value (start when stable, end when unstable).

    """
    lm = linear_model(plant)
    Ad, Bd = zoh(lm.A, lm.B[:, :1], dt)
    lam, V = np.linalg.eig(Ad)
    output = lm.C @ V
    gain = np.linalg.solve(V, Bd[:, 0])
    k = np.arange(length)[:, None]
    unstable = np.abs(lam) > 1.0
    # an unstable mode's value at sample k from its value at the segment's end (sample length)
    exponent = np.where(unstable[None, :], k - length, k)
    free = output[None, :, :] * np.exp(exponent * np.log(lam)[None, :])[:, None, :]
    return lam, gain, output, free


def forced_modal_response(lam, gain, output, u):
    """
    Return the outputs moved by ``u`` (S, L) from zero stable modes and zero unstable ends.

    A stable mode obeys ``ξ[k+1] = λ ξ[k] + β u[k]`` from ``ξ[0] = 0``; an unstable one the
    same recursion solved backward, ``ξ[k] = (ξ[k+1] − β u[k]) / λ`` from ``ξ[L] = 0``.

    Returns
    -------
    ndarray, shape (S, L, 3)

    """
    out = np.zeros(u.shape + (3,))
    for lam_i, beta, c in zip(lam, gain, output.T):
        if abs(lam_i) > 1.0:
            mode = lfilter([-beta / lam_i], [1.0, -1.0 / lam_i], u[:, ::-1], axis=1)[:, ::-1]
        else:
            mode = lfilter([0.0, beta], [1.0, -lam_i], u, axis=1)
        out += np.real(mode[:, :, None] * c[None, None, :])
    return out


class SegmentedOutputError:
    """
    Whitened output error of the model on segments, their boundary states projected out.

    On each segment the model's response to the recorded command is simulated in modal
    coordinates (:func:`modal_responses`: stable modes forward from the segment's start,
    unstable ones backward from its end, so nothing grows), and the modes' boundary values,
    which enter linearly through the free response ``O`` (the same for every segment), are
    solved by linear least squares at each parameter value: the residual is the part of the
    whitened error orthogonal to the columns of ``O`` (variable projection).

    Parameters
    ----------
    y : ndarray, shape (N, 3)
        Measured ``(φ_m, φ̇_m, a_m)``.
    u : ndarray, shape (N,)
        Commanded torque, N·m; ``u[k]`` first moves ``y[k+1]``.
    dt : float
        Sample period, s.
    sigma : array_like, shape (3,)
        Standard deviation of each signal's white measurement noise (quantisation included).
    segment_samples : int or None
        Samples per segment ``L`` (the record's tail short of a whole segment is left out);
        None: the whole record is one segment.

    """

    def __init__(self, y, u, dt, sigma, segment_samples=None):
        """Cut the record into segments."""
        self.dt = dt
        self.length = len(u) if segment_samples is None else int(segment_samples)
        self.segments = len(u) // self.length
        if self.segments < 1:
            raise ValueError(f'the record ({len(u)} samples) is shorter than one segment')
        n = self.segments * self.length
        self.weight = 1.0 / np.asarray(sigma, dtype=float)
        self.y = np.asarray(y, dtype=float)[:n].reshape(self.segments, self.length, 3)
        self.u = np.asarray(u, dtype=float)[:n].reshape(self.segments, self.length)

    @property
    def size(self) -> int:
        """Length of the residual vector."""
        return self.segments * self.length * 3

    def __call__(self, plant: PlantParameters) -> np.ndarray:
        """Return the projected whitened residuals, shape ``(S·L·3,)``."""
        lam, gain, output, free = modal_responses(plant, self.dt, self.length)
        forced = forced_modal_response(lam, gain, output, self.u)
        error = ((self.y - forced) * self.weight).reshape(self.segments, -1)
        # real boundary values: a real mode's response, and the real and imaginary parts of
        # one mode of each complex pair, span them
        upper = lam.imag > 1e-12 * np.abs(lam)
        real = np.abs(lam.imag) <= 1e-12 * np.abs(lam)
        free = (free * self.weight[None, :, None]).reshape(self.length * 3, -1)
        basis = np.concatenate([free[:, real | upper].real, free[:, upper].imag], axis=1)
        basis /= np.linalg.norm(basis, axis=0)
        # modes of distinct frequencies are nearly orthogonal over a segment: the Gram matrix
        # of the normalised columns is well conditioned
        coefficients = (error @ basis) @ np.linalg.pinv(basis.T @ basis, rcond=1e-12)
        return (error - coefficients @ basis.T).ravel()


def refine_time_domain(y, u, dt, start: PlantParameters, free_names, sigma,
                       segment_samples):
    """
    Maximum-likelihood refinement of the free parameters on the time-domain output error.

    The IMU noise is white measurement noise and the controller causal (``u[k]`` does not
    depend on the noise of ``y[k+1]``), so the likelihood of the outputs given the recorded
    command does not involve the controller: the whitened output error of
    :class:`SegmentedOutputError`, minimised from ``start`` over ``free_names``, is the
    closed-loop maximum-likelihood estimate.

    Parameters
    ----------
    y, u, dt, sigma, segment_samples
        As :class:`SegmentedOutputError`.
    start : PlantParameters
        Starting point (the frequency-domain estimate).
    free_names : list of str
        Entries fitted (``'mass'``, ``'resonance_damping[1]'``); the rest stay at ``start``.

    Returns
    -------
    plant : PlantParameters
    ci95 : dict
        Entry name → relative CI95 half-width.
    info : dict
        ``cost`` at start and end, ``residual_variance_ratio``, Jacobian condition and rank.

    """
    free = [e for e, nm in zip(ENTRIES, _names(ENTRIES)) if nm in set(free_names)]
    output_error = SegmentedOutputError(y, u, dt, sigma, segment_samples)
    size = output_error.size

    def residuals(x):
        try:
            plant = _plant_from(x, free, start)
        except ParameterError:
            return np.full(size, 1e6)
        return output_error(plant)

    initial = residuals(np.zeros(len(free)))
    sol = least_squares(residuals, np.zeros(len(free)), method='lm', x_scale=1.0,
                        diff_step=TD_DIFF_STEP)
    plant = _plant_from(sol.x, free, start)
    J = sol.jac
    # the projection removes the model's states per segment from the degrees of freedom
    states = linear_model(plant).A.shape[0]
    dof = max(1, size - output_error.segments * states - len(free))
    s2 = float(np.sum(sol.fun**2) / dof)
    sv = np.linalg.svd(J, compute_uv=False)
    try:
        rel = 1.96 * np.sqrt(np.clip(np.diag(np.linalg.inv(J.T @ J)) * s2, 0, None))
    except np.linalg.LinAlgError:
        rel = np.full(len(free), np.inf)
    info = {
        'start_cost': float(np.sum(initial**2)),
        'cost': float(np.sum(sol.fun**2)),
        'dof': dof,
        'residual_variance_ratio': s2,
        'jacobian_condition': float(sv[0] / sv[-1]) if len(sv) and sv[-1] > 0 else math.inf,
        'jacobian_rank': int(np.sum(sv > sv[0] * 1e-10)) if len(sv) else 0,
        'n_free': len(free),
        'free': _names(free),
        'evaluations': int(sol.nfev),
    }
    return plant, dict(zip(_names(free), map(float, rel))), info


# ---- the whole identification ---------------------------------------------------------------
def identify_plant(y, u, dt, prior: PlantParameters, excitation=None,
                   settings: IdentifySettings = IdentifySettings(), excitation_band_hz=None):
    """
    Identify the plant from a closed-loop recording (module docstring).

    Parameters
    ----------
    y : array_like, shape (N, 3)
        Measured ``(φ_m, φ̇_m, a_m)`` at the sample instants.
    u : array_like, shape (N,)
        Total commanded torque answering each sample (excitation included), N·m.
    dt : float
        Sample period, s.
    prior : PlantParameters
        Start of the fit and source of the fixed fields.
    excitation : array_like, shape (N,), optional
        The excitation torque added to the command at each sample; the record is cut to its
        span.  Without it the direct method is used.
    settings : IdentifySettings
        LPM window, band, refusal limits.
    excitation_band_hz : (float, float), optional
        The excited band (narrows the fitted band); by default found from ``excitation``.

    Returns
    -------
    IdentificationResult

    Raises
    ------
    IdentificationRefused
        Too short, a fall, saturated, too little excitation.

    """
    started = time.perf_counter()
    y = np.asarray(y, dtype=float)
    u = np.asarray(u, dtype=float)
    warnings = []
    check_recording(y, u, dt, prior.torque_max, settings)
    if excitation is not None:
        excitation = np.asarray(excitation, dtype=float)
        active = np.nonzero(np.abs(excitation) > 0)[0]
        if not len(active):
            raise IdentificationRefused(
                'too little excitation: the excitation topic is zero throughout; record with '
                'excitation.enabled: true (excitation.rms_nm: 3)'
            )
        span = slice(active[0], active[-1] + 1)
        y, u, excitation = y[span], u[span], excitation[span]
        check_recording(y, u, dt, prior.torque_max, settings, 'the excitation')
    else:
        warnings.append(
            'no excitation topic: the direct method (u measured) is used; it is biased where '
            'noise fed back through the controller dominates u — record the excitation topic'
        )
    band = tuple(settings.band_hz)
    if excitation is not None and excitation_band_hz is None:
        excitation_band_hz = excited_band(excitation, dt)
    if excitation_band_hz is not None:
        # an LPM window reaching past the excited band has nothing to fit: stay inside it
        inset = (settings.lpm_half_width + 1) / (len(u) * dt)
        band = (max(band[0], excitation_band_hz[0] + inset),
                min(band[1], excitation_band_hz[1] - inset))
    prior = prior.replace(sample_period=dt)
    responses = frequency_responses(y, u, dt, excitation, band, settings)
    coherent = (responses.input_coherence >= settings.coherence_min) & np.any(
        responses.coherence >= settings.coherence_min, axis=1
    )
    fraction = float(np.mean(coherent)) if len(coherent) else 0.0
    if fraction < settings.coherent_fraction_min:
        raise IdentificationRefused(
            f'too little excitation: only {100 * fraction:.0f} % of the band '
            f'{band[0]:g}–{band[1]:g} Hz is coherent (γ² ≥ {settings.coherence_min:g}; '
            f'{100 * settings.coherent_fraction_min:.0f} % needed); record 60 s with the '
            f'excitation on (excitation.enabled: true, rms_nm: 3, multisine '
            f'{band[0]:g}–{band[1]:g} Hz)'
        )
    start = prior
    picked = picked_modes(responses, prior, dt)
    if picked is not None:
        start = prior.replace(resonance_freqs_hz=tuple(picked[0]),
                              antiresonance_freqs_hz=tuple(picked[1]))
    else:
        warnings.append('resonances not found in the measured response: the fit starts at '
                        "the prior's")
    fixed = []
    for _ in range(4):
        plant, ci, info = fit_plant(responses, prior, dt, fixed, start)
        worst = max(ci, key=ci.get)
        if ci[worst] <= settings.relative_ci_max:
            break
        fixed.append(worst)
        start = plant
    else:
        warnings.append('several parameters are poorly determined: see fixed and the CI95s')
    noise = noise_variances(y, dt, prior, settings.noise_band_hz)
    imu = ImuParameters(tuple(noise), prior.imu.quantisation, prior.imu.ideal)
    frequency_domain_plant = plant.replace(imu=imu)
    estimator, refinement = 'frequency_domain', None
    if settings.estimator == 'time_domain':
        sigma = np.sqrt(np.clip(noise + prior.imu.quantisation_variance, 1e-30, None))
        try:
            refined, refined_ci, refinement = refine_time_domain(
                y, u, dt, plant, info['free'], sigma,
                None if settings.segment_s is None else int(round(settings.segment_s / dt)))
        except (ValueError, np.linalg.LinAlgError) as exc:
            warnings.append(f'time-domain refinement failed ({exc}): the frequency-domain '
                            f'estimate is kept')
        else:
            if np.isfinite(refinement['cost']) and refinement['cost'] <= refinement['start_cost']:
                plant, ci, estimator = refined, refined_ci, 'time_domain_ml'
            else:
                warnings.append('time-domain refinement did not lower the output error: the '
                                'frequency-domain estimate is kept')
    plant = plant.replace(imu=imu)
    parameters = {}
    for name in MODE_FIELDS:
        parameters[name] = {'value': list(getattr(plant, name)), 'ci95': []}
    for name in SCALAR_FIELDS:
        parameters[name] = {'value': getattr(plant, name), 'ci95': None}
    for nm, r in ci.items():
        v = _value(plant, nm)
        if '[' in nm:
            base = nm.split('[')[0]
            parameters[base].setdefault('_ci', {})[nm] = r * v
        else:
            parameters[nm]['ci95'] = r * v
    for name in MODE_FIELDS:
        extra = parameters[name].pop('_ci', {})
        parameters[name]['ci95'] = [extra.get(f'{name}[{i}]') for i in range(3)]
    parameters['imu.noise_variance'] = {'value': noise.tolist(), 'ci95': None}
    model = model_response(plant, responses.frequency_hz, dt)
    tf = time_domain_fit(plant, y, u, dt, band)
    coherent_band = {}
    for i, name in enumerate(SIGNALS):
        ok = responses.coherence[:, i] >= settings.coherence_min
        fs = responses.frequency_hz[ok]
        coherent_band[name] = {
            'band_hz': [float(fs.min()), float(fs.max())] if len(fs) else None,
            'coherent_fraction': float(np.mean(ok)),
        }
    fit = {
        'method': responses.method,
        'estimator': estimator,
        'time_domain': None if refinement is None else {
            k: refinement[k]
            for k in ('start_cost', 'cost', 'residual_variance_ratio', 'jacobian_condition',
                      'evaluations')
        } | {'segment_s': settings.segment_s},
        'band_hz': list(band),
        'excitation_band_hz': None if excitation_band_hz is None else list(excitation_band_hz),
        'coherent_fraction': fraction,
        'vaf_pct': tf['vaf_pct'],
        'coherent_band': coherent_band,
        'jacobian': {
            k: info[k]
            for k in ('jacobian_condition', 'jacobian_rank', 'n_free', 'residual_variance_ratio')
        },
        'free': info['free'],
        'duration_s': len(u) * dt,
        'sample_period_s': dt,
    }
    return IdentificationResult(
        plant=plant,
        parameters=parameters,
        fixed=list(ALWAYS_FIXED) + fixed,
        fit=fit,
        responses=responses,
        model_response=model,
        time_fit=tf,
        warnings=warnings,
        wall_time_s=time.perf_counter() - started,
        frequency_domain_plant=frequency_domain_plant,
    )
