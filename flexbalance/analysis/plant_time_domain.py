"""
Time-domain maximum likelihood of the plant's parameters on the whole record (docs/IDENTIFY.md).

The output error ``y − G_θ u`` of the recorded command, whitened by each signal's noise; the
open-loop model runs in modal coordinates (every unstable mode backward from its end value), and
the modes' boundary values are projected out at every θ (variable projection).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import least_squares
from scipy.signal import lfilter

from .plant_model_fit import _names, _plant_from, ENTRIES
from ..model.linear import linear_model, zoh
from ..model.parameters import ParameterError, PlantParameters

TD_DIFF_STEP = 1e-6  # relative step of the time-domain fit's finite-difference Jacobian
OFFSET_COLUMNS = 3  # a constant offset per IMU signal, projected out with the boundary values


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
        # a constant offset per signal (a sensor bias, an IMU tilted on its mount) is no
        # response of the plant: projected out with the boundary values
        offsets = np.kron(np.ones((self.length, 1)), np.diag(self.weight))
        basis = np.concatenate([free[:, real | upper].real, free[:, upper].imag, offsets], axis=1)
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
    states = linear_model(plant).A.shape[0] + OFFSET_COLUMNS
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
        'x': sol.x,  # log-ratios to the start
        'jacobian_matrix': J,
        'residuals': sol.fun,
    }
    return plant, dict(zip(_names(free), map(float, rel))), info
