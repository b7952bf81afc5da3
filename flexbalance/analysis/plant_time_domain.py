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
#: Levenberg–Marquardt iterations of the refinement at most (from a fit that is near, a few do)
TD_MAX_ITERATIONS = 25
OFFSET_COLUMNS = 3  # a constant offset per IMU signal, projected out with the boundary values


def discrete_modes(plant: PlantParameters, dt):
    """
    Return ``(lam, gain, output)``: eigenvalues, input gains and output map of ``A_d``.

    Parameters
    ----------
    plant : PlantParameters
        The model.
    dt : float
        Sample period, s.

    """
    lm = linear_model(plant)
    Ad, Bd = zoh(lm.A, lm.B[:, :1], dt)
    lam, V = np.linalg.eig(Ad)
    return lam, np.linalg.solve(V, Bd[:, 0]), lm.C @ V


POWER_BLOCK = 256  # samples whose powers λ^i are taken directly; the rest are products


def _mode_powers(lam, length):
    """``λ^k`` of a stable mode and ``λ^(k−L)`` of an unstable one, shape ``(L, n)``."""
    # λ^(jB + i + offset) = λ^i · λ^(jB + offset): B + L/B complex exponentials instead of L
    log_lam = np.log(lam)[None, :]
    offset = np.where(np.abs(lam) > 1.0, -length, 0)[None, :]
    within = np.exp(np.arange(POWER_BLOCK)[:, None] * log_lam)
    starts = np.arange(0, length, POWER_BLOCK)[:, None]
    blocks = np.exp((starts + offset) * log_lam)
    return (blocks[:, None, :] * within[None, :, :]).reshape(-1, len(lam))[:length]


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
    lam, gain, output = discrete_modes(plant, dt)
    free = output[None, :, :] * _mode_powers(lam, length)[:, None, :]
    return lam, gain, output, free


def forced_modal_response(lam, gain, output, u):
    """
    Return the outputs moved by ``u`` (S, L) from zero stable modes and zero unstable ends.

    A stable mode obeys ``ξ[k+1] = λ ξ[k] + β u[k]`` from ``ξ[0] = 0``; an unstable one the
    same recursion solved backward, ``ξ[k] = (ξ[k+1] − β u[k]) / λ`` from ``ξ[L] = 0``.  The
    outputs add the real part of each mode given (a complex pair's two modes are its upper
    one with its output doubled).

    Returns
    -------
    ndarray, shape (S, L, 3)

    """
    modes = np.empty(u.shape + (len(lam),), dtype=complex)
    for i, (lam_i, beta) in enumerate(zip(lam, gain)):
        if lam_i.imag == 0 and beta.imag == 0:  # a real mode: real arithmetic, half the work
            lam_i, beta = lam_i.real, beta.real
        if abs(lam_i) > 1.0:
            modes[:, :, i] = lfilter([-beta / lam_i], [1.0, -1.0 / lam_i], u[:, ::-1],
                                     axis=1)[:, ::-1]
        else:
            modes[:, :, i] = lfilter([0.0, beta], [1.0, -lam_i], u, axis=1)
    return modes.real @ output.real.T - modes.imag @ output.imag.T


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
        lam, gain, output = discrete_modes(plant, self.dt)
        # the modes of a real model: the real ones, and the upper one of each complex pair,
        # whose real and imaginary parts span the pair's real responses
        upper = lam.imag > 1e-12 * np.abs(lam)
        kept = upper | (np.abs(lam.imag) <= 1e-12 * np.abs(lam))
        doubled = output[:, kept] * np.where(upper[kept], 2.0, 1.0)
        forced = forced_modal_response(lam[kept], gain[kept], doubled, self.u)
        error = (self.y - forced) * self.weight
        powers, mode_of, shape = self._basis(lam[kept], output[:, kept], upper[kept])
        gram = _real_gram(powers, mode_of, shape)
        # normalised columns: modes of distinct frequencies are nearly orthogonal over a
        # segment, so the Gram matrix of the normalised columns is well conditioned
        scale = 1.0 / np.sqrt(np.diag(gram))
        normalised = np.linalg.pinv(gram * np.outer(scale, scale), rcond=1e-12)
        # each column's inner product with the error: Re Σ_s V_sc Σ_k e_ks P_k,μ(c)
        transposed = error.transpose(0, 2, 1)
        moments = (transposed @ powers.real + 1j * (transposed @ powers.imag))[:, :, mode_of]
        products = np.real(np.einsum('stc,tc->sc', moments, shape))
        coefficients = (products * scale) @ normalised * scale
        # the fitted boundary response Re(P Z), Z gathering each power's columns
        gathered = np.zeros((len(coefficients), powers.shape[1], 3), dtype=complex)
        np.add.at(gathered, (slice(None), mode_of), coefficients[:, :, None] * shape.T[None])
        fitted = powers.real @ gathered.real - powers.imag @ gathered.imag
        return (error - fitted).ravel()

    def _basis(self, lam, output, upper):
        """
        Return the projection's columns ``Re(P[:, μ(c)] ⊗ V[:, c])`` as ``(P, μ, V)``.

        The whitened outputs moved by the modes' real boundary values — the real part of each
        mode's response, the imaginary part of each complex pair's upper one — and a constant
        offset per signal (a sensor bias, an IMU tilted on its mount, is no response of the
        plant: projected out with the boundary values), the offsets on a power of ones.
        """
        modes = len(lam)
        powers = np.concatenate([_mode_powers(lam, self.length),
                                 np.ones((self.length, 1))], axis=1)
        weighted = output * self.weight[:, None]
        pairs = np.nonzero(upper)[0]
        mode_of = np.concatenate([np.arange(modes), pairs, np.full(3, modes)])
        shape = np.concatenate([weighted, -1j * weighted[:, pairs],
                                np.diag(self.weight).astype(complex)], axis=1)
        return powers, mode_of, shape


def _real_gram(powers, mode_of, shape):
    """
    Gram matrix of the columns ``Re(P[:, μ(c)] ⊗ V[:, c])`` without forming them.

    ``Re a Re b = ½ Re(a b + a b̄)``, summed over samples and signals.
    """
    plain = (powers.T @ powers)[np.ix_(mode_of, mode_of)]
    conjugate = (powers.T @ powers.conj())[np.ix_(mode_of, mode_of)]
    return 0.5 * np.real(plain * (shape.T @ shape) + conjugate * (shape.T @ shape.conj()))


def refine_time_domain(y, u, dt, start: PlantParameters, free_names, sigma,
                       segment_samples, max_iterations=TD_MAX_ITERATIONS):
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
    max_iterations : int
        Levenberg–Marquardt iterations at most (``info['converged']`` says whether it did).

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
    # the Jacobian by differences: each iteration costs one evaluation per free entry
    sol = least_squares(residuals, np.zeros(len(free)), method='lm', x_scale=1.0,
                        diff_step=TD_DIFF_STEP, max_nfev=max_iterations * (len(free) + 1))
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
        'converged': bool(sol.status > 0),
        'x': sol.x,  # log-ratios to the start
        'jacobian_matrix': J,
        'residuals': sol.fun,
    }
    return plant, dict(zip(_names(free), map(float, rel))), info
