"""
The compiled sample loop of the offline simulator (numba, cached on disk).

The same arithmetic as the reference path — :class:`~flexbalance.model.plant.FlexiblePendulum`,
:class:`~flexbalance.model.imu.ImuErrorModel` and the engine of
:class:`~flexbalance.schemes.base.Scheme` — in one compiled loop over samples and variants.
The noise is drawn beforehand by the IMU model's own generator calls and passed in, so a seed
gives the same trajectory on both paths (to rounding).

Every variant ``v`` runs its own plant and its own scheme row: the scheme arrays carry a leading
scheme axis ``S`` and ``scheme_of[v]`` picks the row, so one call runs plant variants under one
scheme (``S = 1``) or parameter candidates side by side (``S = V``).  Controllers of different
order are padded to the largest: a padded state has zero rows and columns, so it stays zero.

State layouts (see the plant's and the scheme engine's docstrings)::

    out[v]   = [x (9), C x (3)]                        plant state and linear outputs
    z[v]     = [p (n), φ_m, φ̇_m, a_m, φ_des, φ̇_des, u_prev]   scheme work vector
    w[v]     = z[v] · M[s] = [p⁺ (n), u_lin, g]

The loop stops at the first sample whose command is not finite and reports it; nothing of that
sample is applied (the reference engine keeps the scheme's state then, too).
"""

from __future__ import annotations

import numpy as np

try:
    import numba
except ImportError:  # pragma: no cover - numba is an install requirement
    numba = None

# quantisation as the IMU model computes it: y/Δ for one plant, y·(1/Δ) for a batch
QUANTISE_BY_DIVISION = 0
QUANTISE_BY_INVERSE = 1
# how the scheme's product z·M is formed, as the engine forms it: one BLAS matrix-vector
# product per variant (one plant), one matrix-matrix product for a batch under one scheme, or
# a plain loop over padded candidates
PRODUCT_PER_ROW = 0
PRODUCT_BATCH = 1
PRODUCT_PADDED = 2


def _compile(function):
    """Compile ``function`` with numba, cached on disk where a cache directory is writable."""
    try:
        return numba.njit(cache=True, nogil=True)(function)
    except RuntimeError:  # no writable cache location (numba raises when it finds none)
        return numba.njit(nogil=True)(function)


def measure(k, out, d, plant_gains, imu, noise, ideal, quant_mode, y_ideal, y):
    """
    Write the ideal and measured IMU outputs of every variant at sample ``k``.

    Parameters
    ----------
    k : int
        The sample.
    out : ndarray, shape (V, 12)
        Plant state and linear outputs ``[x, C x]`` at sample ``k``.
    d : ndarray, shape (N, V)
        Disturbance torque, N·m.
    plant_gains : ndarray, shape (V, 5)
        ``[m g l (N·m), T_max (N·m), feedthrough of d into a_m (m/s² per N·m),
        c of the mid-sample angle (rad per N·m), h/2 (s)]``.
    imu : ndarray, shape (3, 3)
        Rows ``[Δ, 1/Δ, quantised (0/1)]`` per signal.
    noise : ndarray, shape (N, V, 3)
        The noise (rad, rad/s, m/s²); unused, and may be empty, for the ideal sensor.
    ideal : bool
        No noise, no quantisation.
    quant_mode : int
        QUANTISE_BY_DIVISION or QUANTISE_BY_INVERSE.
    y_ideal, y : ndarray, shape (N, V, 3)
        The ideal and the measured outputs; row ``k`` is written.

    """
    for v in range(out.shape[0]):
        phi = out[v, 1]
        mgl = plant_gains[v, 0]
        y_ideal[k, v, 0] = out[v, 9]
        y_ideal[k, v, 1] = out[v, 10]
        y_ideal[k, v, 2] = out[v, 11] + plant_gains[v, 2] * (d[k, v] + mgl * (np.sin(phi) - phi))
        for j in range(3):
            s = y_ideal[k, v, j]
            if not ideal:
                s += noise[k, v, j]
                if imu[2, j] != 0.0:
                    if quant_mode == QUANTISE_BY_INVERSE:
                        s = np.rint(s * imu[1, j]) * imu[0, j]
                    else:
                        s = np.rint(s / imu[0, j]) * imu[0, j]
            y[k, v, j] = s


def _scheme_products(z, M, w, products):
    """``w = z·M`` per variant; BLAS where the engine uses it, so the sums are the same bits."""
    if products == PRODUCT_BATCH:
        np.dot(z, M[0], w)
    elif products == PRODUCT_PER_ROW:
        for v in range(z.shape[0]):
            np.dot(z[v], M[0], w[v])
    else:
        for v in range(z.shape[0]):
            for c in range(w.shape[1]):
                w[v, c] = 0.0
            for r in range(z.shape[1]):
                zr = z[v, r]
                for c in range(w.shape[1]):
                    w[v, c] += zr * M[v, r, c]


def _scheme_commands(k, z, M, scheme_of, scheme_gains, offset, n, y, reference, w, u, products):
    """Fill the work vectors with sample ``k``'s inputs; ``w = z·M``, ``u``; False: not finite."""
    finite = True
    for v in range(z.shape[0]):
        for j in range(3):
            z[v, n + j] = y[k, v, j]
        z[v, n + 3] = reference[k, 0]
        z[v, n + 4] = reference[k, 1]
    _scheme_products(z, M, w, products)
    for v in range(z.shape[0]):
        s = scheme_of[v]
        command = w[v, n]
        if scheme_gains[s, 0] != 0.0:  # gravity compensation
            command = command - scheme_gains[s, 1] * np.sin(w[v, n + 1])
        command = command + offset[v]
        u[v] = command
        if not np.isfinite(command):
            finite = False
    return finite


def _plant_step(k, out, work, prop, plant_gains, u, d):
    """Advance every variant one sample (ZOH; the plant module's mid-sample quadrature)."""
    n_x = work.shape[1] - 2
    for v in range(out.shape[0]):
        mgl = plant_gains[v, 0]
        tmax = plant_gains[v, 1]
        u_sat = min(max(u[v], -tmax), tmax)
        tau, phi, dphi = out[v, 0], out[v, 1], out[v, 2]
        phi_mid = phi + plant_gains[v, 4] * dphi + plant_gains[v, 3] * (
            tau + d[k, v] + mgl * np.sin(phi)
        )
        for i in range(n_x):
            work[v, i] = out[v, i]
        work[v, n_x] = u_sat
        work[v, n_x + 1] = d[k, v] + mgl * (np.sin(phi_mid) - phi_mid)
        np.dot(work[v], prop[v], out[v])  # BLAS, as the plant model: the same bits


def run_samples(k0, k1, plant, scheme, signals, records, ideal, quant_mode):
    """
    Advance samples ``k0 … k1 − 1``; return the first one not run (a non-finite one, or k1).

    Parameters
    ----------
    k0, k1 : int
        The samples to run.
    plant : tuple
        ``(out (V, 12), work (V, 11), prop (V, 11, 12), plant_gains (V, 5), imu (3, 3))``,
        see :func:`measure`; ``out`` is advanced in place.
    scheme : tuple
        ``(z (V, n + 6), M (S, n + 6, n + 2), scheme_of (V,), scheme_gains (S, 4),
        offset (V,), n, products)``; the gains ``[gravity on, m g l (N·m), T_max (N·m),
        offset decay per sample]``; ``z`` and ``offset`` (N·m) are advanced in place.
    signals : tuple
        ``(reference (N, 2), disturbance (N, V), noise (N, V, 3))``.
    records : tuple
        ``(state (N, V, 9), y_ideal (N, V, 3), y (N, V, 3), u (N, V))``, written.
    ideal : bool
        No noise, no quantisation.
    quant_mode : int
        See :func:`measure`.

    """
    out, work, prop, plant_gains, imu = plant
    z, M, scheme_of, scheme_gains, offset, n, products = scheme
    reference, disturbance, noise = signals
    x_rec, yi_rec, y_rec, u_rec = records
    V = out.shape[0]
    w = np.empty((V, M.shape[2]))
    u = np.empty(V)
    for k in range(k0, k1):
        measure(k, out, disturbance, plant_gains, imu, noise, ideal, quant_mode, yi_rec, y_rec)
        if not _scheme_commands(k, z, M, scheme_of, scheme_gains, offset, n, y_rec, reference,
                                w, u, products):
            return k
        for v in range(V):
            s = scheme_of[v]
            tmax = scheme_gains[s, 2]
            u[v] = min(max(u[v], -tmax), tmax)
            for i in range(n):
                z[v, i] = w[v, i]
            z[v, n + 5] = u[v]
            offset[v] *= scheme_gains[s, 3]
            u_rec[k, v] = u[v]
            for i in range(x_rec.shape[2]):
                x_rec[k, v, i] = out[v, i]
        _plant_step(k, out, work, prop, plant_gains, u, disturbance)
    return k1


if numba is not None:
    measure = _compile(measure)
    _scheme_products = _compile(_scheme_products)
    _scheme_commands = _compile(_scheme_commands)
    _plant_step = _compile(_plant_step)
    run_samples = _compile(run_samples)
