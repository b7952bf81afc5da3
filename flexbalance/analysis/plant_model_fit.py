"""
The parametric model of the plant and its weighted least-squares fit on measured responses.

The model is the discrete (ZOH) response of :func:`flexbalance.model.linear_model` from the
command ``u[k]`` to ``y[k+1]``; its free entries are log-ratios to a base plant (so every fit
is scaled alike); the fit is the sample maximum-likelihood estimate on the LPM responses.
"""

from __future__ import annotations

import itertools
import math
from typing import Optional

import numpy as np
from scipy.ndimage import uniform_filter1d
from scipy.optimize import least_squares
from scipy.signal import find_peaks

from .plant_frequency import FrequencyResponses, residual_variance
from ..model.linear import linear_model, zoh
from ..model.parameters import ParameterError, PlantParameters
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
MEASURED_CHANNELS = ('phi_m', 'dphi_m', 'a_m')
PICK_SMOOTH_HZ = 0.2  # moving average of the dB response before peak picking, Hz
PICK_CANDIDATES = 6  # most prominent peaks (and dips) among which three pairs are chosen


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
    band) divided by the prior's rigid part is the spine response.  Of its most prominent
    peaks and dips, the three of each that interlace as a spine's do (each resonance below its
    anti-resonance, below the next resonance) with the largest total prominence start the fit:
    a peak the loop or the noise adds (the direct method's, where the controller's noise
    dominates ``u``) is passed over when it cannot pair.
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
    found = []
    for sign in (1.0, -1.0):
        idx, props = find_peaks(sign * smooth, prominence=1.0)
        strongest = np.argsort(props['prominences'])[::-1][:PICK_CANDIDATES]
        found.append((fb[idx[strongest]], props['prominences'][strongest]))
    (peaks, peak_weight), (dips, dip_weight) = found
    best, best_weight = None, -math.inf
    for p in itertools.combinations(range(len(peaks)), 3):
        for z in itertools.combinations(range(len(dips)), 3):
            pf, zf = np.sort(peaks[list(p)]), np.sort(dips[list(z)])
            weight = peak_weight[list(p)].sum() + dip_weight[list(z)].sum()
            if np.all(pf < zf) and np.all(zf[:-1] < pf[1:]) and weight > best_weight:
                best, best_weight = (pf, zf), weight
    return best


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
        var = residual_variance(G, cov)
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
        'jacobian_matrix': J,
    }
    return plant, ci, info


def _value(plant, name):
    if '[' in name:
        base, i = name[:-1].split('[')
        return getattr(plant, base)[int(i)]
    return getattr(plant, name)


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
    vaf_pct = dict(zip(MEASURED_CHANNELS, vaf.tolist()))
    return {'vaf_pct': vaf_pct, 'measured': meas, 'predicted': pred}
