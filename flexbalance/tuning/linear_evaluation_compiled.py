"""
The fast evaluation's two inner loops, compiled (numba, cached on disk).

* :func:`modal_sum`: ``G(z) = Σ_i r_i / (z − λ_i) + d`` for every plant and frequency, the
  sum behind every frequency response of
  :class:`~flexbalance.tuning.linear_evaluation.Modal`, without the (plants × frequencies ×
  poles) temporaries of the array form;
* :func:`clipped_steps`: the sample-by-sample part of
  :func:`~flexbalance.tuning.linear_evaluation.saturated_run` (the loop while the command is
  clipped).

Both fall back to the same arithmetic in numpy/Python where numba is not installed. numba
loads on the first call, not at import (a command that never evaluates a candidate does not
pay for LLVM).
"""

from __future__ import annotations

import functools
import importlib.util

import numpy as np

# clipped_steps' outcomes: the run may continue linearly from k, it ended at n, or it rode
# the limit longer than the stepping budget allows
CALM = 0
ENDED = 1
OVER_BUDGET = 2


def _modal_sum_loop(residues, lam, z, feedthrough, out):
    """``out[v, f] = Σ_n residues[v, n] / (z[v, f] − lam[v, n]) + feedthrough[v]``."""
    V, F = z.shape
    N = lam.shape[1]
    for v in range(V):
        for f in range(F):
            acc = 0j
            for n in range(N):
                acc += residues[v, n] / (z[v, f] - lam[v, n])
            out[v, f] = acc + feedthrough[v]


def _input_terms(B0, D_u, D0, w, bw):
    """Write ``B_0 w`` into ``bw``; return ``(D_u·w, D_0·w)``."""
    for i in range(bw.shape[0]):
        acc = 0.0
        for j in range(3):
            acc += B0[i, j] * w[j]
        bw[i] = acc
    dw = 0.0
    yw = 0.0
    for j in range(3):
        dw += D_u[j] * w[j]
        yw += D0[j] * w[j]
    return dw, yw


def _clipped_steps_loop(M, b_s, B0, D_u, D0, change_k, change_w, z, k, n, torque_max, quiet,
                        budget, phi, u_out):
    """
    Step ``z⁺ = A_0 z + b_s clip(u) + B_0 w`` from sample ``k`` (see :func:`clipped_steps`).

    Returns ``(k, steps taken, outcome)``; ``z``, ``phi`` and ``u_out`` are written in place.
    """
    N = z.shape[0]
    last_change = change_k[-1]
    out = np.empty(M.shape[0])
    w = np.zeros(3)
    for i in range(change_k.shape[0]):
        if change_k[i] <= k:
            w[:] = change_w[i]
    bw = np.zeros(N)
    dw, yw = _input_terms(B0, D_u, D0, w, bw)
    calm = 0
    steps = 0
    while k < n:
        steps += 1
        if steps > budget:
            return k, steps, OVER_BUDGET
        for i in range(change_k.shape[0]):
            if change_k[i] == k:
                w[:] = change_w[i]
                dw, yw = _input_terms(B0, D_u, D0, w, bw)
        for r in range(M.shape[0]):
            acc = 0.0
            for c in range(N):
                acc += M[r, c] * z[c]
            out[r] = acc
        u = out[N] + dw
        u_clip = min(max(u, -torque_max), torque_max)
        calm = calm + 1 if u_clip == u else 0
        phi[k] = out[N + 1] + yw
        u_out[k] = u_clip
        for i in range(N):
            z[i] = out[i] + b_s[i] * u_clip + bw[i]
        k += 1
        if k > last_change and calm >= quiet and k < n:
            return k, steps, CALM
    return k, steps, ENDED


@functools.lru_cache(maxsize=None)
def _compiled():
    """Return the compiled loops, or the Python ones where numba is not installed."""
    if importlib.util.find_spec('numba') is None:
        return _modal_sum_loop, _clipped_steps_loop
    import numba

    def compile_(function):
        try:
            return numba.njit(cache=True, nogil=True, error_model='numpy')(function)
        except RuntimeError:  # no writable cache location
            return numba.njit(nogil=True, error_model='numpy')(function)

    global _input_terms
    # the stepping loop calls it: numba resolves it (compiled) when it compiles the loop
    _input_terms = compile_(_input_terms)
    return compile_(_modal_sum_loop), compile_(_clipped_steps_loop)


def modal_sum(residues, lam, z, feedthrough) -> np.ndarray:
    """
    Return ``Σ_i r_i / (z − λ_i) + d`` of shape (V, F).

    Parameters
    ----------
    residues, lam : complex arrays (V, N)
        Residues and poles of each plant's response.
    z : complex array (V, F)
        The points of the unit circle (``exp(jωT)``) per plant.
    feedthrough : array (V,)
        The direct term ``d`` per plant.

    """
    out = np.empty(z.shape, dtype=complex)
    _compiled()[0](np.ascontiguousarray(residues, dtype=complex),
                   np.ascontiguousarray(lam, dtype=complex),
                   np.ascontiguousarray(z, dtype=complex),
                   np.ascontiguousarray(feedthrough, dtype=complex), out)
    return out


def clipped_steps(sat, phi_row, changes, z, k, n, torque_max, quiet, budget, phi, u_out):
    """
    Step one clipped loop sample by sample from sample ``k`` while it needs stepping.

    Parameters
    ----------
    sat : tuple
        :func:`~flexbalance.tuning.linear_evaluation.saturating_loop`'s
        ``(A_0, b_s, K, B_0, D_u)``.
    phi_row : (array (N,), array (3,))
        The closed loop's φ_m row: ``C[0]`` on the state and ``D[0]`` on ``w``.
    changes : list of (k, w)
        Where the input ``w = [φ_des, φ̇_des, d]`` changes (sorted by ``k``).
    z : array (N,)
        The state at sample ``k`` (advanced in place).
    k, n : int
        First sample to step and the run's length.
    torque_max : float
        The clip, N·m.
    quiet : int
        Unclipped samples after the last input change after which stepping stops.
    budget : int
        Samples that may be stepped at most.
    phi, u_out : arrays (n,)
        φ_m and the clipped command, written from ``k`` on.

    Returns
    -------
    (k, steps, outcome)
        The next sample, the samples stepped, and :data:`CALM`, :data:`ENDED` or
        :data:`OVER_BUDGET`.

    """
    A0, b_s, K, B0, D_u = sat
    c_phi, d_phi = phi_row
    M = np.ascontiguousarray(np.vstack([A0, K, c_phi]), dtype=float)
    change_k = np.array([c[0] for c in changes], dtype=np.int64)
    change_w = np.array([c[1] for c in changes], dtype=float).reshape(-1, 3)
    return _compiled()[1](M, np.ascontiguousarray(b_s, dtype=float),
                          np.ascontiguousarray(B0, dtype=float),
                          np.ascontiguousarray(D_u, dtype=float),
                          np.ascontiguousarray(d_phi, dtype=float), change_k, change_w, z,
                          int(k), int(n), float(torque_max), int(quiet), int(budget), phi,
                          u_out)


__all__ = ['CALM', 'ENDED', 'OVER_BUDGET', 'clipped_steps', 'modal_sum']
