"""
Shared estimator code of the model-based schemes (SPEC §2.6–2.8).

* :class:`KalmanFilterParameters` — the filter's noise covariances (parameters of both Kalman
  schemes).
* :func:`design_kalman_filter` — steady-state Kalman filter on the ZOH 9-state model.
* :func:`estimate_feedback_core` — the engine matrices of "observer + feedback on the estimate".

Kalman filter in update form (current measurement), with ``x̂⁻ = x̂[k|k−1]`` the core state::

    x̂[k|k]   = (I − L C) x̂⁻[k] + L y[k]                     L = P Cᵀ (C P Cᵀ + R_K)⁻¹
    u[k]     = control law on x̂[k|k] and the reference
    x̂⁻[k+1] = A_d x̂[k|k] + b_u u_out[k]                     u_out: the clipped command sent

so, in the engine's terms (see :mod:`.base`): ``A = A_d (I − L C)``, ``B_y = A_d L``,
``E = b_u``.  The disturbance ``d`` is unknown to the filter (its feedthrough to ``a_m`` is
ignored); ``Q_K`` covers it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .base import ControllerCore, N_INPUTS, SchemeParameters
from .design import DesignError, hautus_controllable, hautus_observable, kalman_gains
from ..model.linear import linear_model, zoh
from ..model.parameters import PlantParameters
from ..units import param

#: SPEC §2.8 defaults, state order [τ, φ, φ̇, x_s1..x_s6] and output order [φ_m, φ̇_m, a_m].
DEFAULT_PROCESS_NOISE = (1e-12, 1e-4, 1e-3) + (1e-12,) * 6
DEFAULT_MEASUREMENT_NOISE = (5.7245e-9, 1.3231e-6, 1.6849e-3)


@dataclass(frozen=True)
class KalmanFilterParameters(SchemeParameters):
    """Noise covariances of the steady-state Kalman filter (per sample, discrete)."""

    process_noise: tuple = param(
        DEFAULT_PROCESS_NOISE,
        'SI² per sample',
        'diagonal of the Kalman process-noise covariance Q_K in the state order '
        '[tau (N·m)², phi rad², dphi (rad/s)², xs1..xs6]',
        minimum=0.0,
        maximum=1e8,
        tunable=True,
        tune_bounds=(1e-12, 1e4),
        tune_scale='log',
        tune_elements=(0, 1, 2),
    )
    measurement_noise: tuple = param(
        DEFAULT_MEASUREMENT_NOISE,
        'SI²',
        'diagonal of the Kalman measurement-noise covariance R_K for '
        '[phi_m rad², dphi_m (rad/s)², a_m (m/s²)²]; must be > 0 (the DARE needs R_K > 0)',
        minimum=0.0,
        maximum=1e8,
        exclusive_minimum=True,
    )


@dataclass(frozen=True)
class KalmanFilter:
    """
    A designed steady-state Kalman filter on the ZOH 9-state model.

    ``A_d (9, 9)``, ``b_u (9,)``, ``C (3, 9)``: the model; ``L (9, 3)``: update gain;
    ``design``: the full :class:`~flexbalance.schemes.design.KalmanDesign` (covariances, predictor
    gain).
    """

    A_d: np.ndarray
    b_u: np.ndarray
    C: np.ndarray
    L: np.ndarray
    design: object


def discrete_model(plant: PlantParameters):
    """``(A_d, b_u, C)`` of the ZOH-discretised 9-state model at the plant's sample period."""
    lm = linear_model(plant)
    A_d, B_d = zoh(lm.A, lm.B, plant.sample_period)
    return A_d, B_d[:, 0].copy(), lm.C.copy()


def design_kalman_filter(plant: PlantParameters, params: KalmanFilterParameters) -> KalmanFilter:
    """
    Steady-state Kalman filter for ``plant`` with ``Q_K = diag(process_noise)``.

    ``R_K = diag(measurement_noise)``.

    Raises
    ------
    DesignError
        The model is not controllable from u / not observable from the IMU (Hautus), or the
        filter DARE has no stabilising solution (message names ``process_noise`` /
        ``measurement_noise``).

    """
    A_d, b_u, C = discrete_model(plant)
    ok, bad = hautus_controllable(A_d, b_u)
    if not ok:
        raise DesignError(f'plant: the design model is not controllable from u (modes {bad})')
    ok, bad = hautus_observable(A_d, C)
    if not ok:
        raise DesignError(f'plant: the design model is not observable from the IMU (modes {bad})')
    kd = kalman_gains(
        A_d,
        C,
        np.diag(params.process_noise),
        np.diag(params.measurement_noise),
        what='process_noise/measurement_noise',
    )
    return KalmanFilter(A_d, b_u, C, kd.L_update, kd)


def estimate_feedback_core(A, B_y, E, W_x, W_y, F_w, F_r, g_w=None, *, gravity) -> ControllerCore:
    """
    Return the engine matrices of an observer with a linear law on its estimate.

    Observer (core state ``x``, measurement ``y = v[:3]``, command sent ``u_out``)::

        x⁺ = A x + B_y y + E u_out          estimate  ŵ = W_x x + W_y y
        u  = F_w ŵ + F_r r − m g l sin(g_w ŵ)    (r = [φ_des, φ̇_des]; sin term if ``gravity``)

    Parameters
    ----------
    A : (n, n) array
        Observer state matrix.
    B_y : (n, 3) array
        Observer input matrix of the measurement ``(φ_m, φ̇_m, a_m)``.
    E : (n,) array
        Observer input vector of the command sent.
    W_x : (q, n) array
        Estimate from the observer state.
    W_y : (q, 3) array
        Estimate from the measurement (feedthrough).
    F_w : (q,) array
        Feedback gains on the estimate (N·m per estimate unit).
    F_r : (2,) array
        Feedforward gains on ``[φ_des, φ̇_des]``.
    g_w : (q,) array, optional
        Row selecting the angle of the gravity compensation from ``ŵ``.
    gravity : bool
        Whether the law includes the gravity compensation ``− m g l sin(g_w ŵ)``.

    """
    A = np.asarray(A, dtype=float)
    n = A.shape[0]
    W_x = np.asarray(W_x, dtype=float).reshape(-1, n)
    q = W_x.shape[0]
    W_y = np.asarray(W_y, dtype=float).reshape(q, 3)
    F_w = np.asarray(F_w, dtype=float).reshape(q)
    B = np.zeros((n, N_INPUTS))
    B[:, :3] = np.asarray(B_y, dtype=float).reshape(n, 3)
    C = F_w @ W_x
    D = np.concatenate([F_w @ W_y, np.asarray(F_r, dtype=float).reshape(2)])
    if gravity:
        g_w = np.asarray(g_w, dtype=float).reshape(q)
        C_g = g_w @ W_x
        D_g = np.concatenate([g_w @ W_y, np.zeros(2)])
    else:
        C_g = np.zeros(n)
        D_g = np.zeros(N_INPUTS)
    return ControllerCore(
        A, B, C, D, C_g, D_g, np.asarray(E, dtype=float).reshape(n), gravity_compensation=gravity
    )


def kalman_feedback_core(kf: KalmanFilter, F_x, F_r, g_x=None, *, gravity) -> ControllerCore:
    """
    Return the engine matrices of the update-form Kalman filter with a state-feedback law.

    The law is ``u = F_x x̂[k|k] + F_r r (− m g l sin(g_x x̂[k|k]))`` (see the module
    docstring).
    """
    n = kf.A_d.shape[0]
    post_x = np.eye(n) - kf.L @ kf.C  # x̂[k|k] = post_x x̂⁻ + L y
    return estimate_feedback_core(
        kf.A_d @ post_x, kf.A_d @ kf.L, kf.b_u, post_x, kf.L, F_x, F_r, g_x, gravity=gravity
    )
