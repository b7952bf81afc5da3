"""
The compiled sample loop of the offline simulator (numba, cached on disk).

The same arithmetic as the reference path — :class:`~flexbalance.model.plant.FlexiblePendulum`,
:class:`~flexbalance.model.imu.ImuErrorModel` and the engine of
:class:`~flexbalance.schemes.base.Scheme` — in one compiled loop over samples and variants.
The noise is drawn beforehand by the IMU model's own generator calls and passed in, and the
products ``x·P`` and ``z·M`` form each sum from the first row upwards in plain loops, as numpy's
own loop does on the reference's matrices (laid out by
:func:`~flexbalance.model.linear.row_order_matrix`, so numpy does not hand them to BLAS): a seed
gives the same trajectory on both paths to the bit, which a quantised IMU needs.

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

:func:`run_hooked` is the same loop for a scheme with the engine's hooks (one scheme object per
variant, each with its own work matrix): it runs the hook's per-sample arithmetic and stops
after a sample whose remaining part is the scheme's Python.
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


def _compile(function):
    """Compile ``function`` with numba, cached on disk where a cache directory is writable."""
    try:
        return numba.njit(cache=True, nogil=True)(function)
    except RuntimeError:  # no writable cache location (numba raises when it finds none)
        return numba.njit(nogil=True)(function)


def measure(k, out, d, plant_gains, imu, noise, ideal, quant_mode, y_ideal, y, sin_phi):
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
    sin_phi : ndarray, shape (V,)
        Written: ``sin φ`` of the state, which the plant's step at sample ``k`` reuses.

    """
    for v in range(out.shape[0]):
        phi = out[v, 1]
        sin_phi[v] = np.sin(phi)
        mgl = plant_gains[v, 0]
        y_ideal[k, v, 0] = out[v, 9]
        y_ideal[k, v, 1] = out[v, 10]
        y_ideal[k, v, 2] = out[v, 11] + plant_gains[v, 2] * (d[k, v] + mgl * (sin_phi[v] - phi))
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


def _scheme_products(z, M, scheme_of, w):
    """``w = z·M`` per variant, each sum from row 0 upwards as the engine's product forms it."""
    for v in range(z.shape[0]):
        m = M[scheme_of[v]]
        for c in range(w.shape[1]):
            w[v, c] = 0.0
        for r in range(z.shape[1]):  # row outer: the columns' sums advance side by side
            zr = z[v, r]
            for c in range(w.shape[1]):
                w[v, c] += zr * m[r, c]


def _scheme_commands(k, z, M, scheme_of, scheme_gains, offset, n, y, reference, w, u):
    """Fill the work vectors with sample ``k``'s inputs; ``w = z·M``, ``u``; False: not finite."""
    finite = True
    for v in range(z.shape[0]):
        for j in range(3):
            z[v, n + j] = y[k, v, j]
        z[v, n + 3] = reference[k, 0]
        z[v, n + 4] = reference[k, 1]
    _scheme_products(z, M, scheme_of, w)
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


def _plant_step(k, out, work, prop, plant_gains, u, d, sin_phi):
    """Advance every variant one sample (ZOH; the plant module's mid-sample quadrature)."""
    n_x = work.shape[1] - 2
    for v in range(out.shape[0]):
        mgl = plant_gains[v, 0]
        tmax = plant_gains[v, 1]
        u_sat = min(max(u[v], -tmax), tmax)
        tau, phi, dphi = out[v, 0], out[v, 1], out[v, 2]
        phi_mid = phi + plant_gains[v, 4] * dphi + plant_gains[v, 3] * (
            tau + d[k, v] + mgl * sin_phi[v]
        )
        for i in range(n_x):
            work[v, i] = out[v, i]
        work[v, n_x] = u_sat
        work[v, n_x + 1] = d[k, v] + mgl * (np.sin(phi_mid) - phi_mid)
        for c in range(out.shape[1]):
            total = 0.0
            for i in range(n_x + 2):  # each sum from i = 0 upwards, as numpy's loop does
                total += work[v, i] * prop[v, i, c]
            out[v, c] = total


def _apply_command(k, v, n, tmax, z, w, u, u_rec, x_rec, out):
    """Clamp variant ``v``'s command to ±``tmax``, advance its work vector, record sample k."""
    u[v] = min(max(u[v], -tmax), tmax)
    for i in range(n):
        z[v, i] = w[v, i]
    z[v, n + 5] = u[v]
    u_rec[k, v] = u[v]
    for i in range(x_rec.shape[2]):
        x_rec[k, v, i] = out[v, i]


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
        offset (V,), n)``; the gains ``[gravity on, m g l (N·m), T_max (N·m),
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
    z, M, scheme_of, scheme_gains, offset, n = scheme
    reference, disturbance, noise = signals
    x_rec, yi_rec, y_rec, u_rec = records
    V = out.shape[0]
    w = np.empty((V, M.shape[2]))
    u = np.empty(V)
    sin_phi = np.empty(V)
    for k in range(k0, k1):
        measure(k, out, disturbance, plant_gains, imu, noise, ideal, quant_mode, yi_rec, y_rec,
                sin_phi)
        if not _scheme_commands(k, z, M, scheme_of, scheme_gains, offset, n, y_rec, reference,
                                w, u):
            return k
        for v in range(V):
            s = scheme_of[v]
            _apply_command(k, v, n, scheme_gains[s, 2], z, w, u, u_rec, x_rec, out)
            offset[v] *= scheme_gains[s, 3]
        _plant_step(k, out, work, prop, plant_gains, u, disturbance, sin_phi)
    return k1


# the hooked scheme's per-variant values (compiled.py fills them from the scheme's and its
# tracker's compiled forms): floats ``hf`` and integers ``hi``
HF_AUX, HF_EXCITATION, HF_FRACTION, HF_TARGET, HF_GAIN_STEP, HF_GAIN = 0, 1, 2, 3, 4, 5
HF_SIGN, HF_ACC_A, HF_ACC_U, HF_MAX_STEP = 6, 7, 8, 9
N_HF = 10
HI_SAMPLES, HI_SEEN, HI_COUNTER, HI_RAMPING, HI_JOB, HI_K, HI_COUNT = 0, 1, 2, 3, 4, 5, 6
HI_POS, HI_N_DEC, HI_SLEWING, HI_REVISION, HI_PENDING, HI_DECIMATION = 7, 8, 9, 10, 11, 12
HI_FFT, HI_HOP, HI_SETTLE, HI_TABLE = 13, 14, 15, 16
N_HI = 17
# what a variant's sample leaves to the scheme's Python (its analysis and retuning)
TAIL_NONE, TAIL_RUN, TAIL_FRAME = 0, 1, 2
# why run_hooked stopped
STOP_END, STOP_TAIL, STOP_NOT_FINITE = 0, 1, 2


def _hooked_commands(k, z, M, dims, sg, hf, y, reference, w, u):
    """Fill the work vectors, ``w = z·M`` (each variant's own matrix), ``u``; False: not finite."""
    finite = True
    for v in range(z.shape[0]):
        n = dims[v]
        rows, cols = n + 6, n + 3
        zv = z[v, :rows]
        for j in range(3):
            zv[n + j] = y[k, v, j]
        zv[n + 3] = reference[k, 0]
        zv[n + 4] = reference[k, 1]
        wv = w[v, :cols]
        m = M[v, :rows * cols].reshape((rows, cols))
        for c in range(cols):
            wv[c] = 0.0
        for r in range(rows):  # each sum in row order, as the engine's z @ M
            zr = zv[r]
            for c in range(cols):
                wv[c] += zr * m[r, c]
        command = wv[n]
        if sg[v, 0] != 0.0:
            command = command - sg[v, 1] * np.sin(wv[n + 1])
        command = command + sg[v, 4]
        command = command + (hf[v, HF_AUX] * wv[n + 2] + hf[v, HF_EXCITATION])
        u[v] = command
        if not np.isfinite(command):
            finite = False
    return finite


def _slew(hi, freqs, v, max_step):
    """Slew the published estimates towards their targets, one decimated sample (the tracker's)."""
    same = True
    for i in range(freqs.shape[2]):
        if freqs[v, 0, i] != freqs[v, 1, i]:
            same = False
    if same:
        hi[v, HI_SLEWING] = 0
        return
    for i in range(freqs.shape[2]):
        fi, ti = freqs[v, 0, i], freqs[v, 1, i]
        step = max_step * fi
        freqs[v, 0, i] = fi + min(max(ti - fi, -step), step)
    hi[v, HI_REVISION] += 1


def _push(v, a, u, hf, hi, tables, rings, freqs):
    """Push one raw sample as the tracker does; return True when a frame's analysis is due."""
    if not (np.isfinite(a) and np.isfinite(u)):
        a = u = 0.0
    hf[v, HF_ACC_A] += a
    hf[v, HF_ACC_U] += u
    hi[v, HI_COUNT] += 1
    k = hi[v, HI_K] + 1
    if k == hi[v, HI_TABLE]:
        k = 0
    hi[v, HI_K] = k
    hf[v, HF_EXCITATION] = tables[v, k]
    if hi[v, HI_COUNT] != hi[v, HI_DECIMATION]:
        return False
    r, n, p = hi[v, HI_DECIMATION], hi[v, HI_FFT], hi[v, HI_POS]
    va, vu = hf[v, HF_ACC_A] / r, hf[v, HF_ACC_U] / r
    rings[v, 0, p] = va
    rings[v, 0, p + n] = va
    rings[v, 1, p] = vu
    rings[v, 1, p + n] = vu
    hi[v, HI_POS] = (p + 1) % n
    hf[v, HF_ACC_A] = 0.0
    hf[v, HF_ACC_U] = 0.0
    hi[v, HI_COUNT] = 0
    hi[v, HI_N_DEC] += 1
    n_dec = hi[v, HI_N_DEC]
    due = n_dec % hi[v, HI_HOP] == 0 and n_dec - n >= hi[v, HI_SETTLE]
    if due:
        hi[v, HI_PENDING] = 1
    if hi[v, HI_SLEWING] != 0:
        _slew(hi, freqs, v, hf[v, HF_MAX_STEP])
    return due


def _after_step(v, a, u, hf, hi, tables, rings, freqs):
    """
    Run the scheme's per-sample hook; return what is left to its Python (TAIL_*).

    Its counter and its gain ramp run here; a frame's analysis, a staged retune and the retune
    check are the scheme's own (Python), and a variant needing them stops the loop.
    """
    hi[v, HI_SAMPLES] += 1
    due = _push(v, a, u, hf, hi, tables, rings, freqs)
    moved = hi[v, HI_REVISION] != hi[v, HI_SEEN]
    if hi[v, HI_PENDING] != 0 or hi[v, HI_JOB] != 0 or (moved and hi[v, HI_COUNTER] <= 1):
        return TAIL_FRAME if due else TAIL_RUN
    if moved:
        hi[v, HI_COUNTER] -= 1
    if hi[v, HI_RAMPING] != 0:
        f, target, step = hf[v, HF_FRACTION], hf[v, HF_TARGET], hf[v, HF_GAIN_STEP]
        f = min(f + step, target) if target > f else max(f - step, target)
        hf[v, HF_FRACTION] = f
        hf[v, HF_AUX] = f * hf[v, HF_GAIN]
        hi[v, HI_RAMPING] = 1 if f != target else 0
    return TAIL_NONE


def run_hooked(k0, k1, plant, scheme, hooks, signals, records, ideal, quant_mode, tail):
    """
    Advance samples ``k0 …`` of a scheme with the engine's hooks (one scheme object per variant).

    Returns ``(k, why)``: the first sample not run and STOP_END, STOP_TAIL (``tail[v]`` says
    which variants' Python is due after sample ``k − 1``, every other part of that sample
    done) or STOP_NOT_FINITE (sample ``k``'s command is not finite; nothing of it applied).

    Parameters
    ----------
    k0, k1 : int
        The samples to run.
    plant, signals, records, ideal, quant_mode :
        As :func:`run_samples`.
    scheme : tuple
        ``(z (V, L), M (V, L·C), dims (V,), sg (V, 5))``: each variant's work vector, its
        work matrix flattened, its order ``n`` and ``[gravity on, m g l (N·m), T_max (N·m),
        offset decay per sample, offset (N·m)]``; ``z`` and the offset advance in place.
    hooks : tuple
        ``(hf (V, N_HF), hi (V, N_HI), tables (V, T), rings (V, 2, 2 N), freqs (V, 2, m))``:
        the hook's and its tracker's state (HF_*, HI_*), the probe tables, the decimated
        rings of ``a`` and ``u``, the published and the target estimates (Hz).
    tail : ndarray of int64, shape (V,)
        Written: TAIL_* per variant.

    """
    out, work, prop, plant_gains, imu = plant
    z, M, dims, sg = scheme
    hf, hi, tables, rings, freqs = hooks
    reference, disturbance, noise = signals
    x_rec, yi_rec, y_rec, u_rec = records
    V = out.shape[0]
    w = np.empty((V, z.shape[1]))
    u = np.empty(V)
    sin_phi = np.empty(V)
    for k in range(k0, k1):
        measure(k, out, disturbance, plant_gains, imu, noise, ideal, quant_mode, yi_rec, y_rec,
                sin_phi)
        if not _hooked_commands(k, z, M, dims, sg, hf, y_rec, reference, w, u):
            return k, STOP_NOT_FINITE
        stop = False
        for v in range(V):
            _apply_command(k, v, dims[v], sg[v, 2], z, w, u, u_rec, x_rec, out)
            sg[v, 4] *= sg[v, 3]
            tail[v] = _after_step(v, hf[v, HF_SIGN] * y_rec[k, v, 2], u[v], hf, hi, tables,
                                  rings, freqs)
            stop = stop or tail[v] != TAIL_NONE
        _plant_step(k, out, work, prop, plant_gains, u, disturbance, sin_phi)
        if stop:
            return k + 1, STOP_TAIL
    return k1, STOP_END


if numba is not None:
    measure = _compile(measure)
    _scheme_products = _compile(_scheme_products)
    _scheme_commands = _compile(_scheme_commands)
    _plant_step = _compile(_plant_step)
    _apply_command = _compile(_apply_command)
    run_samples = _compile(run_samples)
    _hooked_commands = _compile(_hooked_commands)
    _slew = _compile(_slew)
    _push = _compile(_push)
    _after_step = _compile(_after_step)
    run_hooked = _compile(run_hooked)
