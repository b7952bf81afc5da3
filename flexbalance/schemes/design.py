"""
Design tools for the model-based schemes (SPEC §2.11).

Everything here is plain numpy/scipy on arrays, so a user can redo or check a scheme's design
by hand:

* :func:`linear_model`, :func:`linear_statespace` — the 9-state model of SPEC §1.4/§1.5 (the
  latter as a python-control ``StateSpace``, continuous or ZOH-discretised), re-exported.
* :func:`hautus_controllable`, :func:`hautus_observable` — PBH rank test at every eigenvalue.
* :func:`place_poles` — pole placement (scipy's YT algorithm) that refuses repeated poles.
* :func:`dlqr` — discrete LQR gain from the discrete algebraic Riccati equation (DARE).
* :func:`kalman_gains` — steady-state Kalman filter, update *and* predictor gains.
* :func:`static_feedforward` — the steady state ``(M_x, M_u)`` that puts an output at 1.

Closed-loop measures and the design search run simulations and live higher up:
:func:`flexbalance.analysis.closed_loop.closed_loop_eigenvalues`,
:func:`flexbalance.analysis.measures.step_impulse_measures`, :mod:`flexbalance.tuning`.

Conventions: the discrete system is ``x⁺ = A x + B u``, ``y = C x``; a state-feedback gain
``K`` acts as ``u = −K x``; the Kalman filter's process noise enters as ``x⁺ = A x + B u + w``
with ``cov(w) = Q`` per sample and the measurement noise has ``cov(v) = R``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.signal

from ..errors import DesignError
from ..model.linear import linear_model, linear_statespace, LinearModel, zoh

__all__ = [
    'DesignError',
    'linear_model',
    'linear_statespace',
    'LinearModel',
    'zoh',
    'hautus_controllable',
    'hautus_observable',
    'stabilisable',
    'detectable',
    'DARE_RESIDUAL_BOUND',
    'GAIN_BOUND',
    'place_poles',
    'dlqr',
    'LqrDesign',
    'kalman_gains',
    'KalmanDesign',
    'static_feedforward',
]


def _as_matrix(name, a, rows=None, cols=None):
    a = np.atleast_2d(np.asarray(a, dtype=float))
    if (
        a.ndim != 2
        or (rows is not None and a.shape[0] != rows)
        or (cols is not None and a.shape[1] != cols)
    ):
        raise ValueError(f'{name}: expected shape ({rows}, {cols}), got {a.shape}')
    if not np.all(np.isfinite(a)):
        raise ValueError(f'{name}: must be finite')
    return a


def _square(name, A):
    A = _as_matrix(name, A)
    if A.shape[0] != A.shape[1]:
        raise ValueError(f'{name}: must be square, got {A.shape}')
    return A


def _input_pair(A, B):
    """Return ``(A, B)`` as float matrices: ``A`` square (n, n), ``B`` with n rows."""
    A = _square('A', A)
    n = A.shape[0]
    return A, _as_matrix('B', np.asarray(B, dtype=float).reshape(n, -1), rows=n)


def _output_pair(A, C):
    """Return ``(A, C)`` as float matrices: ``A`` square (n, n), ``C`` with n columns."""
    A = _square('A', A)
    n = A.shape[0]
    return A, _as_matrix('C', np.asarray(C, dtype=float).reshape(-1, n), cols=n)


def _dare_weights(what, Q, R, n, m, q_name, r_name):
    """Return a DARE's weights ``Q`` (n×n, positive semi-definite), ``R`` (m×m, definite)."""
    Q = _as_matrix('Q', Q, n, n)
    R = _as_matrix('R', R, m, m)
    if np.min(np.linalg.eigvalsh(0.5 * (R + R.T))) <= 0:
        raise DesignError(f'{what}: {r_name} must be positive definite')
    if np.min(np.linalg.eigvalsh(0.5 * (Q + Q.T))) < -1e-12 * max(1.0, np.abs(Q).max()):
        raise DesignError(f'{what}: {q_name} must be positive semi-definite')
    return Q, R


def _solve_dare(what, A, B, Q, R):
    """Return the stabilising solution P of the control DARE (DesignError if none)."""
    try:
        return scipy.linalg.solve_discrete_are(A, B, Q, R)
    except (ValueError, np.linalg.LinAlgError) as exc:
        raise DesignError(f'{what}: the Riccati solver returned no solution ({exc})') from None


# ---- Hautus (PBH) tests ------------------------------------------------------------------------
def _equilibrate(M, iterations=30):
    """
    Ruiz row/column equilibration: scale rows and columns to unit max-norm.

    Diagonal scalings on both sides do not change the rank, but make the SVD's relative threshold
    meaningful for badly scaled models (structure states in canonical form are ~ω⁻² smaller).
    """
    M = np.array(M, dtype=complex)
    for _ in range(iterations):
        r = np.sqrt(np.max(np.abs(M), axis=1))
        c = np.sqrt(np.max(np.abs(M), axis=0))
        r[r == 0] = 1.0
        c[c == 0] = 1.0
        M = M / r[:, None] / c[None, :]
        if np.abs(r - 1.0).max() < 1e-3 and np.abs(c - 1.0).max() < 1e-3:
            break  # converged: further sweeps change the scales by < 0.1 %
    return M


def _memoised(cache: dict, key, compute):
    # a design repeats the same plant-only work for every gain it is given (tuner)
    hit = cache.get(key)
    if hit is None:
        if len(cache) > 128:
            cache.clear()
        hit = cache[key] = compute()
    return hit


_PBH_CACHE: dict = {}
_EIGENVALUE_CACHE: dict = {}


def _eigenvalues(A):
    """Return the eigenvalues of ``A`` (memoised; do not modify)."""
    return _memoised(_EIGENVALUE_CACHE, (A.shape, A.tobytes()), lambda: np.linalg.eigvals(A))


def _pbh(A, M, stack, rtol):
    key = (A.shape, M.shape, A.tobytes(), M.tobytes(), stack, rtol)
    failing = _memoised(
        _PBH_CACHE, key, lambda: _pbh_failing_at(A, M, stack, rtol, _eigenvalues(A))
    )
    return failing.size == 0, failing.copy()


def _pbh_test(A, M, stack, rtol, region=None):
    """
    Return ``(passes, failing eigenvalues)`` of the PBH test of a pair.

    ``(A, B)`` stacked side by side (``stack='h'``) or ``(A, C)`` one above the other
    (``'v'``); at every eigenvalue of ``A``, or in ``region`` only (see :func:`_modes_failing`).
    """
    A, M = _input_pair(A, M) if stack == 'h' else _output_pair(A, M)
    if region is None:
        return _pbh(A, M, stack, rtol)
    failing = _modes_failing(A, M, stack, region, rtol)
    return failing.size == 0, failing


def _pbh_failing_at(A, M, stack, rtol, eigenvalues):
    """Return those of ``eigenvalues`` (of ``A``) at which the PBH rank test fails."""
    n = A.shape[0]
    failing = []
    for lam in eigenvalues:
        lhs = lam * np.eye(n) - A
        test = np.hstack([lhs, M]) if stack == 'h' else np.vstack([lhs, M])
        s = np.linalg.svd(_equilibrate(test), compute_uv=False)
        if s[n - 1] <= rtol * s[0]:
            failing.append(lam)
    return np.array(failing, dtype=complex)


def hautus_controllable(A, B, rtol=1e-12):
    """
    PBH controllability test: ``rank [λI − A, B] = n`` at every eigenvalue λ of ``A``.

    Parameters
    ----------
    A, B : (n, n), (n, m) arrays
        The system's state and input matrices (the module's conventions).
    rtol : float
        The rank is deficient when, after row/column equilibration of ``[λI − A, B]``, its
        n-th singular value is ≤ ``rtol`` × the largest.  An exactly uncontrollable mode gives
        ~10⁻¹⁵; the weakest genuinely controllable mode of the LOLA model (a structural mode
        seen from u through actuator, pendulum and spine) gives 1.4·10⁻¹⁰, hence 10⁻¹².

    Returns
    -------
    controllable : bool
    failing : ndarray of complex
        The eigenvalues (uncontrollable modes) at which the rank drops; empty if controllable.

    Notes
    -----
    The test is the same for continuous and discrete systems (it concerns the modes of ``A``).

    """
    return _pbh_test(A, B, 'h', rtol)


def hautus_observable(A, C, rtol=1e-12):
    """
    PBH observability test: ``rank [λI − A; C] = n`` at every eigenvalue λ of ``A``.

    Returns ``(observable, failing_eigenvalues)`` as :func:`hautus_controllable`.
    """
    return _pbh_test(A, C, 'v', rtol)


# Stated validity bounds of a Riccati design: a candidate whose relative DARE residual is above
# DARE_RESIDUAL_BOUND is not a solution, and gains above GAIN_BOUND (any entry) are numerically
# meaningless for this plant, whatever a solver returned.
DARE_RESIDUAL_BOUND = 1e-9
GAIN_BOUND = 1e12
# |λ| within this of 1 counts as on the unit circle (marginal).
UNIT_CIRCLE_TOLERANCE = 1e-9


def _modes_failing(A, M, stack, region, rtol):
    """
    Return the eigenvalues of ``A`` in ``region`` at which the PBH rank test fails.

    ``region`` is ``'unstable'`` (|λ| ≥ 1 − tol) or ``'circle'`` (||λ| − 1| ≤ tol).
    """
    # the test only at the region's eigenvalues: M changes with every weight a tuner tries, so
    # a memo of the whole test rarely hits, and the plant has one or two modes there, not n
    eigenvalues = _eigenvalues(A)
    radius = np.abs(eigenvalues)
    if region == 'unstable':
        keep = radius >= 1.0 - UNIT_CIRCLE_TOLERANCE
    else:
        keep = np.abs(radius - 1.0) <= UNIT_CIRCLE_TOLERANCE
    return _pbh_failing_at(A, M, stack, rtol, eigenvalues[keep])


def stabilisable(A, B, rtol=1e-12):
    """
    Discrete stabilisability: every mode with ``|λ| ≥ 1`` passes the PBH test of ``(A, B)``.

    Returns ``(stabilisable, failing_eigenvalues)``; ``rtol`` as :func:`hautus_controllable`.
    """
    return _pbh_test(A, B, 'h', rtol, 'unstable')


def detectable(A, C, rtol=1e-12):
    """
    Discrete detectability: every mode with ``|λ| ≥ 1`` passes the PBH test of ``(A, C)``.

    Returns ``(detectable, failing_eigenvalues)``; ``rtol`` as :func:`hautus_observable`.
    """
    return _pbh_test(A, C, 'v', rtol, 'unstable')


# what a DARE without a stabilising solution lacks: the pair's test, then Q's, per stack
_DARE_FAILURES = {
    'h': (
        '(A, B) is not stabilisable: unstable mode(s) {}',
        'Q hides the marginal mode(s) {} on the unit circle',
    ),
    'v': (
        '(A, C) is not detectable: unstable mode(s) {} unmeasured',
        'Q does not excite the marginal mode(s) {}',
    ),
}


def _check_dare_solvable(what, A, M, Q, stack):
    """
    Raise :class:`DesignError` unless the DARE has a stabilising solution.

    Decided from the model, not the solver.  Control (``stack='h'``, ``M = B``): ``(A, B)``
    stabilisable and no mode on the unit circle unobservable in Q (ker Q = ker Q^½); the
    filter, its dual (``'v'``, ``M = C``): ``(A, C)`` detectable and no marginal mode that Q
    does not excite.
    """
    pair_failure, weight_failure = _DARE_FAILURES[stack]
    ok, bad = _pbh_test(A, M, stack, 1e-12, 'unstable')
    if not ok:
        raise DesignError(f'{what}: ' + pair_failure.format(bad))
    dual = 'v' if stack == 'h' else 'h'
    hidden = _modes_failing(A, 0.5 * (Q + Q.T), dual, 'circle', 1e-12)
    if hidden.size:
        raise DesignError(f'{what}: ' + weight_failure.format(hidden))


def _check_riccati_design(what, residual, gains, eigenvalues, loop):
    """Raise :class:`DesignError` naming the first stated property the design fails."""
    if not np.all(np.isfinite(gains)) or np.max(np.abs(gains)) > GAIN_BOUND:
        raise DesignError(
            f'{what}: the {loop} gains are not finite or exceed {GAIN_BOUND:.0e} '
            f'(max |gain| {np.max(np.abs(gains)):.3g})'
        )
    if not residual <= DARE_RESIDUAL_BOUND:
        raise DesignError(
            f'{what}: the Riccati solution is not one (relative residual {residual:.3g} above '
            f'{DARE_RESIDUAL_BOUND:.0e})'
        )
    radius = float(np.max(np.abs(eigenvalues)))
    if not radius < 1.0:
        raise DesignError(f'{what}: the {loop} is not stable (spectral radius {radius:.6g} ≥ 1)')


# ---- pole placement ----------------------------------------------------------------------------
def place_poles(A, B, poles, what='poles', min_separation=1e-6):
    """
    State-feedback gain ``K`` with ``eig(A − B K) = poles`` (scipy's YT algorithm).

    Parameters
    ----------
    A, B : (n, n), (n, m) arrays
        The system's state and input matrices (the module's conventions).
    poles : sequence of n complex
        Desired eigenvalues (complex ones in conjugate pairs).
    what : str
        Name used in error messages (e.g. the parameter the poles come from).
    min_separation : float
        Poles closer than ``min_separation`` × max(1, |p|) count as repeated.

    Returns
    -------
    K : (m, n) array

    Raises
    ------
    DesignError
        Repeated poles (scipy's YT algorithm cannot place them: multiplicity above rank B),
        the wrong number of poles, an uncontrollable pair, or a result whose eigenvalues miss
        the requested ones.

    """
    A, B = _input_pair(A, B)
    n = A.shape[0]
    poles = np.asarray(poles, dtype=complex).ravel()
    if poles.size != n:
        raise DesignError(f'{what}: need {n} poles, got {poles.size}')
    if not np.all(np.isfinite(poles)):
        raise DesignError(f'{what}: poles must be finite, got {poles}')
    for i in range(n):
        for j in range(i + 1, n):
            if abs(poles[i] - poles[j]) <= min_separation * max(1.0, abs(poles[i])):
                raise DesignError(
                    f'{what}: repeated pole {poles[i]:.6g} — pole placement (YT algorithm) cannot '
                    f'place a pole more often than the number of inputs; make the poles distinct'
                )
    ok, bad = hautus_controllable(A, B)
    if not ok:
        raise DesignError(
            f'{what}: the pair is not controllable (uncontrollable modes {bad}); '
            f'its poles cannot be placed'
        )
    try:
        result = scipy.signal.place_poles(A, B, poles)
    except (ValueError, np.linalg.LinAlgError) as exc:
        raise DesignError(f'{what}: pole placement failed: {exc}') from None
    K = np.asarray(result.gain_matrix, dtype=float)
    got = np.sort_complex(np.linalg.eigvals(A - B @ K))
    want = np.sort_complex(poles)
    if not np.allclose(got, want, rtol=1e-6, atol=1e-9 * max(1.0, np.max(np.abs(want)))):
        raise DesignError(f'{what}: placed poles {got} differ from the requested {want}')
    return K


# ---- LQR ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class LqrDesign:
    """
    Discrete LQR design.

    Gain ``K`` (u = −K x), Riccati solution ``P``, relative residual of the DARE ``‖AᵀPA − P −
    AᵀPB(R + BᵀPB)⁻¹BᵀPA + Q‖_F / max(1, ‖P‖_F)`` and the closed-loop eigenvalues of ``A − B K``.
    """

    K: np.ndarray
    P: np.ndarray
    residual: float
    closed_loop_eigenvalues: np.ndarray


def dare_residual(A, B, Q, R, P):
    """Relative residual of the control DARE for a candidate ``P`` (see :class:`LqrDesign`)."""
    S = R + B.T @ P @ B
    res = A.T @ P @ A - P - A.T @ P @ B @ np.linalg.solve(S, B.T @ P @ A) + Q
    return float(np.linalg.norm(res) / max(1.0, np.linalg.norm(P)))


def dlqr(A, B, Q, R, what='lqr'):
    """
    Infinite-horizon discrete LQR: minimise ``Σ xᵀQx + uᵀRu`` for ``x⁺ = A x + B u``.

    Parameters
    ----------
    A, B : (n, n), (n, m) arrays
        The system's state and input matrices (the module's conventions).
    Q : (n, n) array
        State weight, symmetric ≥ 0.
    R : (m, m) array
        Input weight, symmetric > 0.
    what : str
        Name used in error messages.

    Returns
    -------
    LqrDesign
        ``K = (R + BᵀPB)⁻¹ BᵀPA``; raises :class:`DesignError` if the DARE has no stabilising
        solution (e.g. an unstable mode that is uncontrollable or unobservable in Q).

    """
    A, B = _input_pair(A, B)
    n = A.shape[0]
    m = B.shape[1]
    Q, R = _dare_weights(what, Q, R, n, m, 'Q', 'R')
    _check_dare_solvable(what, A, B, Q, 'h')
    P = _solve_dare(what, A, B, Q, R)
    K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    eig = np.linalg.eigvals(A - B @ K)
    residual = dare_residual(A, B, Q, R, P)
    _check_riccati_design(what, residual, K, eig, 'LQR closed loop')
    return LqrDesign(K, P, residual, eig)


# ---- Kalman filter -----------------------------------------------------------------------------
@dataclass(frozen=True)
class KalmanDesign:
    """
    Steady-state Kalman filter for ``x⁺ = A x + B u + w``, ``y = C x + v``.

    Attributes
    ----------
    L_update : (n, p)
        Measurement-update gain ``P Cᵀ (C P Cᵀ + R)⁻¹``:
        ``x̂[k|k] = x̂[k|k−1] + L_update (y[k] − C x̂[k|k−1])`` (uses the current measurement).
    L_predictor : (n, p)
        Predictor gain ``A P Cᵀ (C P Cᵀ + R)⁻¹ = A L_update`` (what python-control's ``dlqe``
        returns): ``x̂[k+1|k] = A x̂[k|k−1] + B u + L_predictor (y[k] − C x̂[k|k−1])``.
    P_prior : (n, n)
        A-priori error covariance ``cov(x − x̂[k|k−1])``, the DARE solution.
    P_posterior : (n, n)
        A-posteriori error covariance ``(I − L_update C) P_prior``.
    residual : float
        Relative residual of the filter DARE.
    estimator_eigenvalues : ndarray
        Eigenvalues of ``A (I − L_update C)`` (= ``A − L_predictor C``), inside the unit circle.

    """

    L_update: np.ndarray
    L_predictor: np.ndarray
    P_prior: np.ndarray
    P_posterior: np.ndarray
    residual: float
    estimator_eigenvalues: np.ndarray


def kalman_gains(A, C, Q, R, what='kalman'):
    """
    Steady-state Kalman filter gains in both conventions (see :class:`KalmanDesign`).

    Parameters
    ----------
    A, C : (n, n), (p, n) arrays
        The discrete system's state and output matrices (the module's conventions).
    Q : (n, n) array
        Process-noise covariance per sample, symmetric ≥ 0.
    R : (p, p) array
        Measurement-noise covariance, symmetric > 0.
    what : str
        Name used in error messages.

    Raises
    ------
    DesignError
        ``R`` not positive definite, or no stabilising DARE solution (an unstable mode that
        is unobservable from ``C`` or not excited by ``Q``), or an unstable estimator.

    """
    A, C = _output_pair(A, C)
    n = A.shape[0]
    p = C.shape[0]
    Q, R = _dare_weights(
        what, Q, R, n, p, 'the process-noise covariance Q', 'the measurement-noise covariance R'
    )
    _check_dare_solvable(what, A, C, Q, 'v')
    P = _solve_dare(what, A.T, C.T, Q, R)  # the control DARE of the dual system (Aᵀ, Cᵀ)
    P = 0.5 * (P + P.T)
    S = C @ P @ C.T + R
    L_update = np.linalg.solve(S, C @ P).T  # P Cᵀ S⁻¹ (S, P symmetric)
    L_predictor = A @ L_update
    P_post = (np.eye(n) - L_update @ C) @ P
    P_post = 0.5 * (P_post + P_post.T)
    eig = np.linalg.eigvals(A - L_predictor @ C)
    residual = dare_residual(A.T, C.T, Q, R, P)
    _check_riccati_design(what, residual, L_update, eig, 'Kalman estimator')
    return KalmanDesign(L_update, L_predictor, P, P_post, residual, eig)


# ---- static feedforward ------------------------------------------------------------------------
def static_feedforward(A, b, c, discrete=True):
    """
    Steady state ``(M_x, M_u)`` with output ``c x = 1``.

    ``x = M_x r, u = M_u r`` hold the output at the reference ``r``.

    Parameters
    ----------
    A : (n, n) array
        State matrix.
    b : (n,) array
        Input vector.
    c : (n,) array
        The output row to be held (e.g. φ_m).
    discrete : bool
        ``True`` (default): equilibrium of ``x⁺ = A x + b u``, i.e. solve
        ``[[A − I, b], [c, 0]] [M_x; M_u] = [0; 1]``.  ``False``: equilibrium of
        ``ẋ = A x + b u``, ``[[A, b], [c, 0]]`` (SPEC §2.8's form).

    Notes
    -----
    Our schemes use the discrete form with the ZOH model they run on.  For a ZOH model both
    give the same steady state: ``A_d − I = A_c·∫₀ᵀ e^{A_c s} ds`` and
    ``b_d = ∫₀ᵀ e^{A_c s} ds·b_c``,
    so ``(A_d − I) x + b_d u = (∫₀ᵀ e^{A_c s} ds)(A_c x + b_c u)`` and the integral is invertible
    for the sample periods used (no eigenvalue of ``A_c T`` is a non-zero multiple of 2πj).
    Using the discrete form avoids keeping the continuous model next to the discrete one.

    """
    A = _square('A', A)
    n = A.shape[0]
    b = np.asarray(b, dtype=float).reshape(n)
    c = np.asarray(c, dtype=float).reshape(n)
    M = np.zeros((n + 1, n + 1))
    M[:n, :n] = A - np.eye(n) if discrete else A
    M[:n, n] = b
    M[n, :n] = c
    rhs = np.zeros(n + 1)
    rhs[n] = 1.0
    if np.linalg.cond(M) > 1e14:
        raise DesignError(
            'static_feedforward: the steady-state equations are singular (the '
            'system has a zero at z = 1 / s = 0 from u to the output)'
        )
    sol = np.linalg.solve(M, rhs)
    return sol[:n], float(sol[n])
