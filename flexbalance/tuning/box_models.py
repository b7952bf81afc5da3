"""
The linear models and measures of many plants of the joint box at once.

:func:`box_models` gives what :func:`~flexbalance.model.linear.linear_model` and
:func:`~flexbalance.analysis.frequency_response.resonance_bands` give for each
:func:`~flexbalance.tuning.joint.scaled_plant` of a nominal plant, without making the
validated parameter sets: the same arithmetic, operation by operation, on arrays with a leading
plant axis (so the same numbers, to the bit).  The few vector products of the structure stay
per plant, as the reference computes them (a stacked product may sum in another order).

A plant the factors take outside the physical range (the box checks its scale, but a nominal
plant near a limit can still leave it) raises the parameter set's own error, as the reference
path does (:func:`_check_physical`).  The reference squares scalars
with ``**`` (the C library's ``pow``, which is not always the correctly rounded ``x·x`` of an
array's ``**``), so :func:`_squared` does too.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import expm

from .linear_evaluation import disk_margins, FastSettings, Modal, resonance_peaks
from ..analysis.closed_loop import assemble
from ..analysis.frequency_response import resonance_bands
from ..model.linear import linear_model
from ..model.parameters import natural_frequency, PlantParameters

PEAK_MEASURES = ('resonance_peak_1_db', 'resonance_peak_2_db', 'resonance_peak_3_db')
_BATCH = 256  # plants per vectorised evaluation (bounds the memory of the (V, F, N) arrays)


def _squared(values):
    """``v ** 2`` of each entry as a Python float squares it (see the module docstring)."""
    values = np.asarray(values, dtype=float)
    return np.array([v ** 2 for v in values.ravel().tolist()]).reshape(values.shape)


def _scaled_groups(nominal: PlantParameters, k):
    """Return the scaled fields per plant as :func:`scaled_plant` sets them, ``(V, ...)``."""
    freqs = np.asarray(nominal.resonance_freqs_hz, dtype=float)[None, :] * k[:, 0:1]
    anti = np.asarray(nominal.antiresonance_freqs_hz, dtype=float)[None, :] * k[:, 0:1]
    freqs[:, 0] = freqs[:, 0] * k[:, 1]
    anti[:, 0] = anti[:, 0] * k[:, 1]
    damping = np.asarray(nominal.resonance_damping, dtype=float)[None, :] * k[:, 2:3]
    anti_damping = np.asarray(nominal.antiresonance_damping, dtype=float)[None, :] * k[:, 2:3]
    fields = {
        'resonance_freqs_hz': freqs,
        'antiresonance_freqs_hz': anti,
        'resonance_damping': damping,
        'antiresonance_damping': anti_damping,
        'length': nominal.length * k[:, 3],
        'inertia_cog': nominal.inertia_cog * k[:, 4],
        'mass': nominal.mass * k[:, 5],
        'actuator_time_constant': nominal.actuator_time_constant * k[:, 6],
    }
    _check_physical(nominal, fields)
    return {
        'omega_p': natural_frequency(freqs, damping),
        'omega_z': natural_frequency(anti, anti_damping),
        'damping_p': damping,
        'damping_z': anti_damping,
        'length': fields['length'],
        'inertia_cog': fields['inertia_cog'],
        'mass': fields['mass'],
        'actuator': fields['actuator_time_constant'],
    }


def _check_physical(nominal: PlantParameters, fields):
    """
    Raise the parameter set's own error for the first plant outside the physical range.

    A cheap test over all plants (positive values, dampings below 1, each resonance below its
    anti-resonance below the Nyquist frequency) flags the candidates; the validated parameter
    set of a flagged plant raises :class:`~flexbalance.errors.ParameterError` as the reference
    path would.
    """
    def all_of(condition):
        return np.all(condition.reshape(len(condition), -1), axis=1)

    ok = np.ones(len(fields['length']), dtype=bool)
    for value in fields.values():
        ok &= all_of(np.isfinite(value) & (value > 0.0))
    for key in ('resonance_damping', 'antiresonance_damping'):
        ok &= all_of(fields[key] < 1.0)
    anti = fields['antiresonance_freqs_hz']
    ok &= all_of(fields['resonance_freqs_hz'] < anti) & all_of(anti < 0.5 / nominal.sample_period)
    for v in np.nonzero(~ok)[0]:
        nominal.replace(**{key: tuple(value[v].tolist()) if value.ndim > 1 else float(value[v])
                           for key, value in fields.items()})


def _structures(g):
    """Return the chained spine per plant, as :func:`~flexbalance.model.structure.structure`."""
    wp, wz, dp, dz = g['omega_p'], g['omega_z'], g['damping_p'], g['damping_z']
    V = wp.shape[0]
    A = np.zeros((V, 6, 6))
    b = np.zeros((V, 6))
    c = np.zeros((V, 6))
    d = np.ones(V)
    for i in range(3):
        wp2 = _squared(wp[:, i])
        r = wp2 / _squared(wz[:, i])
        j = 2 * i
        # the element's controllable canonical form, driven by the output of those before it
        A[:, j, j + 1] = 1.0
        A[:, j + 1, j] = -wp2
        A[:, j + 1, j + 1] = -2.0 * dp[:, i] * wp[:, i]
        A[:, j + 1, :j] = c[:, :j]
        b[:, j + 1] = d
        c[:, :j] = r[:, None] * c[:, :j]
        c[:, j] = wp2 * (1.0 - r)
        c[:, j + 1] = 2.0 * (wp2 / wz[:, i]) * (dz[:, i] - dp[:, i] * wp[:, i] / wz[:, i])
        d = r * d
    return A, b, c, d


def box_models(nominal: PlantParameters, factors):
    """
    Continuous models and resonance bands of the plants at ``factors``.

    Parameters
    ----------
    nominal : PlantParameters
        The box's nominal plant.
    factors : array (V, 7)
        Group factors per plant, in the order of :data:`~flexbalance.tuning.joint.GROUPS`.

    Returns
    -------
    A, B, C, D : arrays (V, 9, 9), (V, 9, 2), (V, 3, 9), (V, 3, 2)
        As :func:`~flexbalance.model.linear.linear_model` of each scaled plant.
    bands : array (V, 3, 2)
        As :func:`~flexbalance.analysis.frequency_response.resonance_bands`, Hz.

    """
    k = np.asarray(factors, dtype=float)
    g = _scaled_groups(nominal, k)
    sA, sb, sc, sd = _structures(g)
    V = len(k)
    length = g['length']
    I0 = g['inertia_cog'] + g['mass'] * _squared(length)
    mgl = g['mass'] * nominal.gravity * length
    T = g['actuator']
    A = np.zeros((V, 9, 9))
    A[:, 0, 0] = -1.0 / T
    A[:, 1, 2] = 1.0
    A[:, 2, 0] = 1.0 / I0
    A[:, 2, 1] = mgl / I0
    A[:, 3:, 1] = sb
    A[:, 3:, 3:] = sA
    B = np.zeros((V, 9, 2))
    B[:, 0, 0] = 1.0 / T
    B[:, 2, 1] = 1.0 / I0
    C = np.zeros((V, 3, 9))
    C[:, 0, 1] = sd
    C[:, 0, 3:] = sc
    C[:, 1, 2] = sd
    for v in range(V):
        c, sAv, b = sc[v], sA[v], sb[v]
        cA = c @ sAv
        C[v, 1, 1] = c @ b
        C[v, 1, 3:] = cA
        C[v, 2, 1] = length[v] * (c @ sAv @ b)
        C[v, 2, 2] = length[v] * (c @ b)
        C[v, 2, 3:] = length[v] * (c @ sAv @ sAv)
    C[:, 2, 0] = length * sd / I0
    C[:, 2, 1] += sd * mgl * length / I0
    D = np.zeros((V, 3, 2))
    D[:, 2, 1] = length * sd / I0
    return A, B, C, D, _bands(g['omega_p'], g['omega_z'])


def _bands(omega_p, omega_z):
    """Resonance bands per plant, as :func:`resonance_bands` (Hz): ``(V, 3, 2)``."""
    fp = omega_p / (2 * np.pi)
    fz = omega_z / (2 * np.pi)
    lo = 0.9 * fp
    lo[:, 1:] = np.maximum(lo[:, 1:], fz[:, :-1])
    hi = np.minimum(1.1 * fp, fz)
    return np.stack([lo, hi], axis=-1)


def discrete_models(A, B, C, D, dt):
    """
    ZOH models ``(A_d, b_u, b_d, C, d_y)`` of stacked continuous models, one matrix exponential.

    ``A, B, C, D`` have a leading plant axis (as :func:`box_models` returns them); the result is
    :func:`~flexbalance.analysis.closed_loop.discrete_plant`'s per plant (Van Loan).
    """
    n, k = A.shape[-1], B.shape[-1]
    M = np.zeros((len(A), n + k, n + k))
    M[:, :n, :n] = A * dt
    M[:, :n, n:] = B * dt
    E = expm(M)
    return E[:, :n, :n], E[:, :n, n], E[:, :n, n + 1], C, np.ascontiguousarray(D[:, :, 1])


def discrete_plants(plants):
    """
    ZOH models of many plants at once: ``(A_d, b_u, b_d, C, d_y)`` with a leading plant axis.

    As :func:`~flexbalance.analysis.closed_loop.discrete_plant` per plant, with one stacked
    matrix exponential (Van Loan) for all of them.
    """
    dts = {p.sample_period for p in plants}
    if len(dts) != 1:
        raise ValueError(f'plants: all need the same sample period, got {sorted(dts)}')
    models = [linear_model(p) for p in plants]
    return discrete_models(*(np.stack([getattr(m, k) for m in models]) for k in 'ABCD'),
                           dts.pop())


def box_measures(controller, plants, settings: FastSettings = FastSettings(), peaks=True):
    """
    Spectral radius, disk margin and ``|G_d|`` peaks of one linear controller on many plants.

    Parameters
    ----------
    controller : tuple
        :meth:`Scheme.linear_form` of the scheme (designed for the nominal plant).
    plants : sequence of PlantParameters
        The plants, all with the same sample period.
    settings : FastSettings
        Grid resolution of the peaks and of the disk margin.
    peaks : bool
        Also the peaks (else NaN: the search's merit needs only ρ and α).

    Returns
    -------
    dict measure → ndarray (len(plants),); NaN (peaks, margin) where the loop is unstable.

    """
    def chunk_models(start):
        chunk = list(plants[start:start + _BATCH])
        return discrete_plants(chunk), np.array([resonance_bands(p) for p in chunk])

    return _chunked_measures(controller, len(plants), chunk_models, plants[0].sample_period,
                             settings, peaks)


def factor_measures(controller, nominal: PlantParameters, factors,
                    settings: FastSettings = FastSettings(), peaks=True):
    """:func:`box_measures` of the plants ``scaled_plant(nominal, k)`` for ``k`` in ``factors``."""
    factors = np.atleast_2d(np.asarray(factors, dtype=float))
    dt = nominal.sample_period

    def chunk_models(start):
        A, B, C, D, bands = box_models(nominal, factors[start:start + _BATCH])
        return discrete_models(A, B, C, D, dt), bands

    return _chunked_measures(controller, len(factors), chunk_models, dt, settings, peaks)


def _chunked_measures(controller, n, chunk_models, dt, settings, peaks):
    """Return the measures of :func:`box_measures` of ``n`` plants, :data:`_BATCH` at a time."""
    names = ('spectral_radius', 'disk_margin') + PEAK_MEASURES
    parts = []
    for start in range(0, n, _BATCH):
        matrices, bands = chunk_models(start)
        A, B, C, D = assemble(matrices, controller)
        b_w = np.zeros(A.shape[:2])
        b_w[:, :9] = matrices[1]  # added to u at the plant input
        modal = Modal(A, B, C, D, dt, b_w, bands[:, 0].mean(axis=1))
        V = len(A)
        out = {k: np.full(V, math.nan) for k in names}
        out['spectral_radius'] = modal.spectral_radius
        stable = modal.stable
        if np.any(stable):
            # the modal sums of the unstable loops are finite but meaningless: masked below
            alpha, _, _ = disk_margins(modal, bands, settings.margin_grid)
            out['disk_margin'] = np.where(stable, alpha, math.nan)
            if peaks:
                peaks_db, _ = resonance_peaks(modal, bands, settings.peak_grid,
                                              settings.peak_refinements)
                for i, key in enumerate(PEAK_MEASURES):
                    out[key] = np.where(stable, peaks_db[:, i], math.nan)
        parts.append(out)
    return {k: np.concatenate([p[k] for p in parts]) for k in names}


__all__ = ['PEAK_MEASURES', 'box_measures', 'box_models', 'discrete_models', 'discrete_plants',
           'factor_measures']
