"""
Design tools for the model-based schemes (SPEC §2, "Design tools").

Everything here is plain numpy/scipy on arrays, so a user can redo or check a scheme's design
by hand:

* :func:`linear_model`, :func:`linear_statespace` — the 9-state model of SPEC §1.4/§1.5 (the
  latter as a python-control ``StateSpace``, continuous or ZOH-discretised), re-exported.
* :func:`hautus_controllable`, :func:`hautus_observable` — PBH rank test at every eigenvalue.
* :func:`place_poles` — pole placement (scipy's YT algorithm) that refuses repeated poles.
* :func:`dlqr` — discrete LQR gain from the discrete algebraic Riccati equation (DARE).
* :func:`kalman_gains` — steady-state Kalman filter, update *and* predictor gains.
* :func:`static_feedforward` — the steady state ``(M_x, M_u)`` that puts an output at 1.
* :func:`closed_loop_eigenvalues` — eigenvalues of any scheme's loop on the linear plant.
* :func:`bandwidth`, :func:`requirement_measures` — the SPEC §4 measures used for tuning.

Conventions: the discrete system is ``x⁺ = A x + B u``, ``y = C x``; a state-feedback gain
``K`` acts as ``u = −K x``; the Kalman filter's process noise enters as ``x⁺ = A x + B u + w``
with ``cov(w) = Q`` per sample and the measurement noise has ``cov(v) = R``.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np
import scipy.linalg
import scipy.signal

from .model.linear import linear_model, linear_statespace, LinearModel, zoh  # noqa: F401 (re-export)
from .schemes.base import SchemeParameterError

__all__ = [
    'DesignError',
    'linear_model',
    'linear_statespace',
    'LinearModel',
    'zoh',
    'hautus_controllable',
    'hautus_observable',
    'place_poles',
    'dlqr',
    'LqrDesign',
    'kalman_gains',
    'KalmanDesign',
    'static_feedforward',
    'closed_loop_eigenvalues',
    'bandwidth',
    'requirement_measures',
    'REQUIREMENTS',
]


class DesignError(SchemeParameterError):
    """
    A design step failed (uncontrollable/unobservable pair, poles that cannot be placed,
    Riccati equation without a stabilising solution).  A :class:`SchemeParameterError`, hence
    a ``ValueError``; the message names the offending quantity.
    """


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
    return M


def _pbh(A, M, stack, rtol):
    # memoised: a design repeats the same plant-only tests for every gain it is given (tuner)
    key = (A.shape, M.shape, A.tobytes(), M.tobytes(), stack, rtol)
    hit = _PBH_CACHE.get(key)
    if hit is None:
        hit = _pbh_uncached(A, M, stack, rtol)
        if len(_PBH_CACHE) > 128:
            _PBH_CACHE.clear()
        _PBH_CACHE[key] = hit
    return hit[0], hit[1].copy()


_PBH_CACHE: dict = {}


def _pbh_uncached(A, M, stack, rtol):
    n = A.shape[0]
    failing = []
    for lam in np.linalg.eigvals(A):
        lhs = lam * np.eye(n) - A
        test = np.hstack([lhs, M]) if stack == 'h' else np.vstack([lhs, M])
        s = np.linalg.svd(_equilibrate(test), compute_uv=False)
        if s[n - 1] <= rtol * s[0]:
            failing.append(lam)
    return len(failing) == 0, np.array(failing, dtype=complex)


def hautus_controllable(A, B, rtol=1e-12):
    """
    PBH controllability test: ``rank [λI − A, B] = n`` at every eigenvalue λ of ``A``.

    Parameters
    ----------
    A : (n, n) array
    B : (n, m) array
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
    A = _square('A', A)
    B = _as_matrix('B', np.asarray(B, dtype=float).reshape(A.shape[0], -1), rows=A.shape[0])
    return _pbh(A, B, 'h', rtol)


def hautus_observable(A, C, rtol=1e-12):
    """
    PBH observability test: ``rank [λI − A; C] = n`` at every eigenvalue λ of ``A``.

    Returns ``(observable, failing_eigenvalues)`` as :func:`hautus_controllable`.
    """
    A = _square('A', A)
    C = _as_matrix('C', np.asarray(C, dtype=float).reshape(-1, A.shape[0]), cols=A.shape[0])
    return _pbh(A, C, 'v', rtol)


# ---- pole placement ----------------------------------------------------------------------------
def place_poles(A, B, poles, what='poles', min_separation=1e-6):
    """
    State-feedback gain ``K`` with ``eig(A − B K) = poles`` (scipy's YT algorithm).

    Parameters
    ----------
    A : (n, n) array
    B : (n, m) array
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
    A = _square('A', A)
    n = A.shape[0]
    B = _as_matrix('B', np.asarray(B, dtype=float).reshape(n, -1), rows=n)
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
    A : (n, n), B : (n, m), Q : (n, n) symmetric ≥ 0, R : (m, m) symmetric > 0
    what : str
        Name used in error messages.

    Returns
    -------
    LqrDesign
        ``K = (R + BᵀPB)⁻¹ BᵀPA``; raises :class:`DesignError` if the DARE has no stabilising
        solution (e.g. an unstable mode that is uncontrollable or unobservable in Q).
    """
    A = _square('A', A)
    n = A.shape[0]
    B = _as_matrix('B', np.asarray(B, dtype=float).reshape(n, -1), rows=n)
    m = B.shape[1]
    Q = _as_matrix('Q', Q, n, n)
    R = _as_matrix('R', R, m, m)
    if np.min(np.linalg.eigvalsh(0.5 * (R + R.T))) <= 0:
        raise DesignError(f'{what}: R must be positive definite')
    if np.min(np.linalg.eigvalsh(0.5 * (Q + Q.T))) < -1e-12 * max(1.0, np.abs(Q).max()):
        raise DesignError(f'{what}: Q must be positive semi-definite')
    try:
        P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    except (ValueError, np.linalg.LinAlgError) as exc:
        raise DesignError(
            f'{what}: the Riccati equation has no stabilising solution ({exc})'
        ) from None
    K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    eig = np.linalg.eigvals(A - B @ K)
    if not np.all(np.isfinite(K)) or np.max(np.abs(eig)) >= 1.0:
        raise DesignError(
            f'{what}: the LQR closed loop is not stable (spectral radius '
            f'{np.max(np.abs(eig)):.6g})'
        )
    return LqrDesign(K, P, dare_residual(A, B, Q, R, P), eig)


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
    A : (n, n) discrete state matrix
    C : (p, n) output matrix
    Q : (n, n) process-noise covariance per sample, symmetric ≥ 0
    R : (p, p) measurement-noise covariance, symmetric > 0
    what : str
        Name used in error messages.

    Raises
    ------
    DesignError
        ``R`` not positive definite, or no stabilising DARE solution (an unstable mode that
        is unobservable from ``C`` or not excited by ``Q``), or an unstable estimator.
    """
    A = _square('A', A)
    n = A.shape[0]
    C = _as_matrix('C', np.asarray(C, dtype=float).reshape(-1, n), cols=n)
    p = C.shape[0]
    Q = _as_matrix('Q', Q, n, n)
    R = _as_matrix('R', R, p, p)
    if np.min(np.linalg.eigvalsh(0.5 * (R + R.T))) <= 0:
        raise DesignError(f'{what}: the measurement-noise covariance R must be positive definite')
    if np.min(np.linalg.eigvalsh(0.5 * (Q + Q.T))) < -1e-12 * max(1.0, np.abs(Q).max()):
        raise DesignError(f'{what}: the process-noise covariance Q must be positive semi-definite')
    try:
        # the filter DARE is the control DARE of the dual system (Aᵀ, Cᵀ)
        P = scipy.linalg.solve_discrete_are(A.T, C.T, Q, R)
    except (ValueError, np.linalg.LinAlgError) as exc:
        raise DesignError(
            f'{what}: the Riccati equation has no stabilising solution ({exc})'
        ) from None
    P = 0.5 * (P + P.T)
    S = C @ P @ C.T + R
    L_update = np.linalg.solve(S, C @ P).T  # P Cᵀ S⁻¹ (S, P symmetric)
    L_predictor = A @ L_update
    P_post = (np.eye(n) - L_update @ C) @ P
    P_post = 0.5 * (P_post + P_post.T)
    eig = np.linalg.eigvals(A - L_predictor @ C)
    if not (np.all(np.isfinite(L_update)) and np.max(np.abs(eig)) < 1.0):
        raise DesignError(
            f'{what}: the Kalman estimator is not stable (spectral radius '
            f'{np.max(np.abs(eig)):.6g}); check observability and Q, R'
        )
    residual = dare_residual(A.T, C.T, Q, R, P)
    return KalmanDesign(L_update, L_predictor, P, P_post, residual, eig)


# ---- static feedforward ------------------------------------------------------------------------
def static_feedforward(A, b, c, discrete=True):
    """
    Steady state ``(M_x, M_u)`` with output ``c x = 1``.

    ``x = M_x r, u = M_u r`` hold the output at the reference ``r``.

    Parameters
    ----------
    A : (n, n), b : (n,), c : (n,)
        State matrix, input vector and the output row to be held (e.g. φ_m).
    discrete : bool
        ``True`` (default): equilibrium of ``x⁺ = A x + b u``, i.e. solve
        ``[[A − I, b], [c, 0]] [M_x; M_u] = [0; 1]``.  ``False``: equilibrium of
        ``ẋ = A x + b u``, ``[[A, b], [c, 0]]`` (SPEC §2.8's form).

    Notes
    -----
    Our schemes use the discrete form with the ZOH model they run on.  For a ZOH model both
    give the same steady state: ``A_d − I = A_c·∫₀ᵀ e^{A_c s} ds`` and ``b_d = ∫₀ᵀ e^{A_c s} ds·b_c``,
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


# ---- analysis helpers --------------------------------------------------------------------------
def closed_loop_eigenvalues(scheme, plant=None):
    """
    Eigenvalues of the discrete closed loop of ``scheme`` with the ZOH linear ``plant``
    (default: the scheme's nominal plant); see :func:`flexbalance.analysis.closed_loop`.
    """
    from .analysis.closed_loop import closed_loop

    return closed_loop(scheme, plant).eigenvalues


def bandwidth(loop, omega=None):
    """
    First angular frequency (rad/s) where ``|G_r|`` (φ_des → φ_m) falls 3 dB below its static
    value, interpolated linearly in log-frequency and dB; ``inf`` if it never does in ``omega``.
    """
    if omega is None:
        omega = np.logspace(-1, math.log10(0.99 * math.pi / loop.dt), 4000)
    mag = 20 * np.log10(np.abs(loop.frequency_response(omega, 'phi_des', 'phi_m')))
    dc = 20 * np.log10(abs(loop.dc_gain('phi_des', 'phi_m')))
    below = np.nonzero(mag < dc - 3.0)[0]
    if len(below) == 0:
        return math.inf
    i = below[0]
    if i == 0:
        return float(omega[0])
    lw = np.log(omega[i - 1: i + 1])
    m = mag[i - 1: i + 1] - (dc - 3.0)
    return float(np.exp(lw[0] - m[0] * (lw[1] - lw[0]) / (m[1] - m[0])))


#: SPEC §4 requirements: (measure, limit, sense) — "max" means the measure must stay below.
REQUIREMENTS = {
    'settling_time_s': (1.0, 'max'),
    'overshoot_pct': (20.0, 'max'),
    'impulse_max_deg': (1.5, 'max'),
    'impulse_min_deg': (-0.3, 'min'),
    'bandwidth_hz': (1.34, 'min'),
}

RESONANCE_PEAK_BAND = 0.10  # ±10 % around each resonance for the |G_d| peak


def requirement_measures(scheme, plant=None, resonances=True):
    """
    The SPEC §4 measures of ``scheme`` on ``plant`` (default: its nominal plant).

    Time-domain measures from the nonlinear simulation with ideal sensor on the default step
    and impulse scenarios (IMU angle ``y_ideal[:, 0]``); bandwidth and resonance peaks from the
    analytic linear closed loop.

    Returns
    -------
    dict
        ``settling_time_s``, ``overshoot_pct``, ``impulse_max_deg``, ``impulse_min_deg``,
        ``bandwidth_hz``, ``spectral_radius``, ``meets`` (bool: all five requirements) and
        ``margin`` (the largest normalised requirement ratio; < 1 means all met, the tuning
        cost), and if ``resonances`` also ``gd_peaks_db`` (3 values, dB re 1 rad/(N·m)).
    """
    from .analysis.closed_loop import closed_loop
    from .analysis.time_domain import impulse_metrics, step_metrics
    from .simulation.scenarios import impulse_scenario, step_scenario
    from .simulation.simulator import simulate

    plant = plant or scheme.plant
    loop = closed_loop(scheme, plant)
    out = {'spectral_radius': loop.spectral_radius}
    if not loop.is_stable:
        out.update(
            settling_time_s=math.inf,
            overshoot_pct=math.inf,
            impulse_max_deg=math.inf,
            impulse_min_deg=-math.inf,
            bandwidth_hz=0.0,
            meets=False,
            margin=math.inf,
        )
        return out
    sc = step_scenario(dt=plant.sample_period)
    r = simulate(plant, scheme, sc, ideal_sensor=True)
    phi = r.y_ideal[:, 0]
    if not np.all(np.isfinite(phi)) or np.max(np.abs(phi)) > 1.0:
        sm = None
    else:
        sm = step_metrics(r.t, phi, sc.event_time, 0.0, sc.amplitude)
    im_sc = impulse_scenario(dt=plant.sample_period)
    ri = simulate(plant, scheme, im_sc, ideal_sensor=True)
    phi_i = ri.y_ideal[:, 0]
    fallen = sm is None or not np.all(np.isfinite(phi_i)) or np.max(np.abs(phi_i)) > 1.0
    if fallen:
        out.update(
            settling_time_s=math.inf,
            overshoot_pct=math.inf,
            impulse_max_deg=math.inf,
            impulse_min_deg=-math.inf,
            bandwidth_hz=0.0,
            meets=False,
            margin=math.inf,
        )
        return out
    im = impulse_metrics(ri.t, phi_i, ri.u, im_sc.event_time, plant.torque_max)
    out.update(
        settling_time_s=sm.settling_time_s,
        overshoot_pct=sm.overshoot_pct,
        impulse_max_deg=im.impulse_max_deg,
        impulse_min_deg=im.impulse_min_deg,
        bandwidth_hz=bandwidth(loop) / (2 * math.pi),
    )
    ratios = []
    for key, (limit, sense) in REQUIREMENTS.items():
        value = out[key]
        ratios.append(
            value / limit
            if sense == 'max'
            else limit / value
            if key == 'bandwidth_hz'
            else value / limit
        )  # impulse_min: both negative, ratio > 1 violates
    out['margin'] = float(max(ratios))
    out['meets'] = bool(out['margin'] < 1.0)
    if resonances:
        peaks = []
        for w_r in plant.resonance_omegas:
            w = np.linspace((1 - RESONANCE_PEAK_BAND) * w_r, (1 + RESONANCE_PEAK_BAND) * w_r, 401)
            peaks.append(
                float(20 * np.log10(np.max(np.abs(loop.frequency_response(w, 'd', 'phi_m')))))
            )
        out['gd_peaks_db'] = peaks
    return out


def grid_search(scheme_factory, grid, plant=None):
    """
    Evaluate :func:`requirement_measures` on every point of a parameter grid.

    Parameters
    ----------
    scheme_factory : callable
        ``scheme_factory(**point) -> Scheme``; points whose design fails are skipped.
    grid : mapping name -> sequence
        The full Cartesian product is evaluated.

    Returns
    -------
    list of (point dict, measures dict), sorted by the tuning cost ``margin`` (the largest
    normalised SPEC §4 measure; < 1 meets every requirement).
    """
    import itertools

    names = list(grid)
    results = []
    for values in itertools.product(*(grid[n] for n in names)):
        point = dict(zip(names, values))
        try:
            scheme = scheme_factory(**point)
        except SchemeParameterError:
            continue
        results.append((point, requirement_measures(scheme, plant, resonances=False)))
    results.sort(key=lambda pm: pm[1]['margin'])
    return results
