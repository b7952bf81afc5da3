"""
Steady-state Kalman filter + PD+ (SPEC §2.7).

Difference equations (core state ``x̂⁻ = x̂[k|k−1]``, 9 states of SPEC §1.4, ZOH model)::

    x̂[k|k]   = x̂⁻[k] + L (y[k] − C x̂⁻[k])         L = P Cᵀ (C P Cᵀ + R_K)⁻¹ (update form)
    u[k]     = K_P (φ_des − φ̂) + K_D (φ̇_des − φ̂̇) − m g l sin(φ̂)     (φ̂, φ̂̇ from x̂[k|k])
    x̂⁻[k+1] = A_d x̂[k|k] + b_u clip(u[k] + b[k], ±T_max)

``P`` solves the filter DARE for ``Q_K = diag(process_noise)``, ``R_K = diag(measurement_noise)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .base import ControllerCore
from .fields import derivative_gain, proportional_gain
from .kalman import (
    DEFAULT_PROCESS_NOISE,
    design_kalman_filter,
    kalman_feedback_core,
    KalmanFilterParameters,
)
from .shipped import ShippedTunedScheme

PHI, DPHI = 1, 2  # indices of φ and φ̇ in the 9-state model

#: Q_K of the tuned preset: the unknown disturbance torque enters where τ does, so τ gets a
#: large process noise; the canonical-form structure states are ~ω⁻² ≈ 10⁻⁴ of φ, for which
#: 10⁻¹² is not "small" — it lets the filter explain φ̇_m by the structure instead of φ̇.
TUNED_PROCESS_NOISE = (100.0, 1e-4, 1e-3) + (1e-20,) * 6


@dataclass(frozen=True)
class KalmanPdParameters(KalmanFilterParameters):
    k_p: float = proportional_gain(5000.0, 'the estimated rigid angle')
    k_d: float = derivative_gain(800.0, 'the estimated rigid rate')


class KalmanPd(ShippedTunedScheme):
    """Steady-state Kalman filter (update form) with PD+ on the estimated rigid angle and rate."""

    name = 'kalman_pd'
    description = (
        'steady-state Kalman filter (9-state model) + PD+ on the estimated angle and rate'
    )
    Parameters = KalmanPdParameters
    # on the tuner's ±20 % box (its result is the default, docs/TUNING.md): the hand-tuned
    # 'tuned' is unstable on part of the box
    presets = {
        # PD gains lost in the source: found by the grid search documented in
        # docs/schemes_model_based.md (minimise the worst normalised SPEC §4 measure)
        # Q_K changed from SPEC §2.8 (τ: 1e-12 → 100 (N·m)², structure: 1e-12 → 1e-20): with the
        # SPEC's Q_K no PD gains meet the φ_i,max requirement (best found: preset "spec_noise")
        'tuned': {'k_p': 5000.0, 'k_d': 800.0, 'process_noise': TUNED_PROCESS_NOISE},
        # best PD gains of the grid with the SPEC's Q_K: misses φ_i,max (1.68°)
        'spec_noise': {'k_p': 7000.0, 'k_d': 1000.0, 'process_noise': DEFAULT_PROCESS_NOISE},
    }

    def design(self, params: KalmanPdParameters) -> ControllerCore:
        kf = design_kalman_filter(self.plant, params)
        n = kf.A_d.shape[0]
        F_x = np.zeros(n)
        F_x[PHI], F_x[DPHI] = -params.k_p, -params.k_d
        g_x = np.zeros(n)
        g_x[PHI] = 1.0
        return kalman_feedback_core(kf, F_x, [params.k_p, params.k_d], g_x, gravity=True)
