"""
Confidence intervals of the identified parameters, and the parameter table of identify.json.

The recorded robot is never exactly the model: unmodelled modes, a sensor delay, friction make
the residuals coloured and move the estimate.  The intervals of the time-domain estimate are
therefore a *sandwich* covariance, ``H⁻¹ S H⁻¹`` with ``H = JᵀJ`` and ``S`` the covariance of
the residuals' scores summed over blocks of the record (which keeps their correlation within a
block; it is ``σ² H`` when the residuals are white), combined with the disagreement of the two
estimators that weight the data differently, the frequency-domain fit and the time-domain
refinement from it (a model error moves them apart; noise alone does not, beyond the sandwich).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.signal import welch

from .plant_model_fit import MEASURED_CHANNELS, MODE_FIELDS, SCALAR_FIELDS

Z95 = 1.96  # two-sided 95 % quantile of the normal distribution
BLOCK_S = 1.0  # length of the blocks over which the residuals' scores are summed, s
#: interval_method of identify.json, by estimator
INTERVAL_METHODS = {
    'time_domain_ml': 'sandwich covariance of the time-domain fit (residual scores summed over '
                      f'{BLOCK_S:g} s blocks) combined in quadrature with the frequency-domain '
                      'vs time-domain estimate disagreement',
    'frequency_domain': 'Jacobian of the frequency-domain fit, residual variance scaled, one '
                        'LPM estimate per window',
}
#: half-width of the interval reported beside a field the data do not determine: the range a
#: prior can claim, as a ratio to its value (frequencies ±20 %, dampings ×/÷ 3, the rest ±50 %)
PRIOR_RATIO = {'resonance_freqs_hz': 1.2, 'antiresonance_freqs_hz': 1.2,
               'resonance_damping': 3.0, 'antiresonance_damping': 3.0}
PRIOR_RATIO_OTHER = 1.5
#: The rigid body's slow motion: where joint friction, which the model has no term for, acts
SLOW_BAND_HZ = (0.1, 1.0)
SLOW_SEGMENT_S = 8.192  # Welch segments of the residuals' spectrum, s (0.12 Hz resolution)
#: The residuals' power in the slow band beyond this multiple of their white level is no noise
COLOURED_RATIO_MAX = 1.6
#: Fields the slow motion determines: what a force the model lacks there moves
SLOW_FIELDS = ('length', 'mass', 'inertia_cog', 'actuator_time_constant')


def coloured_slow_band(residuals, dt, noise_band) -> dict:
    """
    Return ``{signal: ratio}`` of the signals whose residuals are not white in the slow band.

    The whitened output error of a right model is white noise of unit variance at every
    frequency.  A force the model has no term for (Coulomb friction acts as a large viscous
    damping at the balancing's small rates) leaves the slow band's residuals coloured: their
    power there, as a ratio to their level in ``noise_band`` (fractions of the sample rate,
    where the loop does not move the signals), beyond :data:`COLOURED_RATIO_MAX`.
    """
    r = np.asarray(residuals, dtype=float).reshape(-1, 3)
    fs = 1.0 / dt
    f, p = welch(r, fs=fs, nperseg=min(len(r), int(round(SLOW_SEGMENT_S * fs))), axis=0)
    high = (f >= noise_band[0] * fs) & (f <= noise_band[1] * fs)
    slow = (f >= SLOW_BAND_HZ[0]) & (f <= SLOW_BAND_HZ[1])
    if not high.any() or not slow.any():
        return {}
    ratio = p[slow].mean(axis=0) / np.median(p[high], axis=0)
    return {name: float(v) for name, v in zip(MEASURED_CHANNELS, ratio) if v > COLOURED_RATIO_MAX}


def sandwich_ci95(jacobian, residuals, rows_per_block: int) -> np.ndarray:
    """
    Relative CI95 half-widths of the fit's log-ratio parameters from a block sandwich.

    Parameters
    ----------
    jacobian : ndarray, shape (R, P)
        Jacobian of the whitened residuals.
    residuals : ndarray, shape (R,)
        The residuals at the estimate, in time order (rows of one sample adjacent).
    rows_per_block : int
        Residual rows per block (samples per block × signals).

    Returns
    -------
    ndarray, shape (P,)
        ``1.96 σ`` of each log-ratio (a relative half-width); inf where singular.

    """
    J = np.asarray(jacobian, dtype=float)
    r = np.asarray(residuals, dtype=float)
    blocks = max(1, len(r) // int(rows_per_block))
    rows = blocks * int(rows_per_block)
    scores = (J[:rows] * r[:rows, None]).reshape(blocks, -1, J.shape[1]).sum(axis=1)
    middle = scores.T @ scores
    try:
        bread = np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        return np.full(J.shape[1], math.inf)
    cov = bread @ middle @ bread
    return Z95 * np.sqrt(np.clip(np.diag(cov), 0.0, None))


def _prior_interval(name, value):
    ratio = PRIOR_RATIO.get(name, PRIOR_RATIO_OTHER)
    return [value / ratio, value * ratio]


def parameter_table(plant, relative_ci: dict, not_identified, prior) -> dict:
    """
    Return identify.json's ``parameters``: per field ``value``, ``ci95``, ``identified``.

    ``ci95`` is the half-width in the value's unit (a list per mode); an entry not identified
    has ``identified: false``, ``ci95: null`` and a ``prior_interval`` ``[low, high]`` around
    the prior's value (lists per mode, null where identified).
    """
    missing = set(not_identified)
    table = {}
    for name in MODE_FIELDS + SCALAR_FIELDS:
        per_mode = name in MODE_FIELDS
        values = list(getattr(plant, name)) if per_mode else [getattr(plant, name)]
        priors = list(getattr(prior, name)) if per_mode else [getattr(prior, name)]
        keys = [f'{name}[{i}]' for i in range(3)] if per_mode else [name]
        ci, ok, wide = [], [], []
        for key, v, p in zip(keys, values, priors):
            r = relative_ci.get(key)
            known = key not in missing and r is not None and math.isfinite(r)
            ci.append(float(r * v) if known else None)
            ok.append(bool(known))
            wide.append(None if known else _prior_interval(name, p))
        if not per_mode:
            values, ci, ok, wide = values[0], ci[0], ok[0], wide[0]
        table[name] = {'value': values, 'ci95': ci, 'identified': ok}
        if not all(np.atleast_1d(ok)):
            table[name]['prior_interval'] = wide
    return table


def not_identified_entries(table) -> list:
    """Return the entry names (``'mass'``, ``'resonance_damping[2]'``) not identified."""
    out = []
    for name, row in table.items():
        flags = row.get('identified')
        if isinstance(flags, list):
            out += [f'{name}[{i}]' for i, ok in enumerate(flags) if not ok]
        elif flags is False:
            out.append(name)
    return out
