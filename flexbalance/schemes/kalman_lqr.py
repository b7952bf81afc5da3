"""
Steady-state Kalman filter + discrete LQR with static feedforward (SPEC §2.8).

Difference equations (core state ``x̂⁻ = x̂[k|k−1]``, 9 states of SPEC §1.4, ZOH model)::

    x̂[k|k]   = x̂⁻[k] + L (y[k] − C x̂⁻[k])                  (update form, as kalman_pd)
    u[k]     = M_u φ_des − K (x̂[k|k] − M_x φ_des)            (no gravity compensation)
    x̂⁻[k+1] = A_d x̂[k|k] + b_u clip(u[k] + b[k], ±T_max)

``K`` minimises ``Σ xᵀ Cᵀ Q̃ C x + R u²`` for the ZOH model (discrete DARE),
``Q̃ = diag(output_weight)``, ``R = control_weight``.  ``(M_x, M_u)`` is the discrete
equilibrium with ``φ_m = 1``: ``[[A_d − I, b_u], [c_φm, 0]] [M_x; M_u] = [0; 1]``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .base import ControllerCore
from .design import DesignError, detectable, dlqr, static_feedforward
from .kalman import design_kalman_filter, kalman_feedback_core, KalmanFilterParameters
from .shipped import ShippedTunedScheme
from ..units import param


@dataclass(frozen=True)
class KalmanLqrParameters(KalmanFilterParameters):
    output_weight: tuple = param(
        (1.8e7, 0.0, 0.0),
        '1/rad², s²/rad², s⁴/m²',
        'diagonal of the LQR output weight Q̃ on [phi_m, dphi_m, a_m] (state cost Q = Cᵀ Q̃ C)',
        minimum=0.0,
        maximum=1e15,
        tunable=True,
        tune_bounds=(1e1, 1e12),
        tune_scale='log',
        tune_elements=(0, 1),
    )
    control_weight: float = param(
        1.0, '1/(N·m)²', 'LQR weight R on the torque request', minimum=0.0, maximum=1e6,
        exclusive_minimum=True,
    )


class KalmanLqr(ShippedTunedScheme):
    """Steady-state Kalman filter with LQR state feedback and static reference feedforward."""

    name = 'kalman_lqr'
    description = 'steady-state Kalman filter (9-state model) + discrete LQR, static feedforward'
    Parameters = KalmanLqrParameters
    # on the tuner's ±20 % box (its result is the default, docs/TUNING.md): the hand-tuned
    # 'tuned' is unstable on part of the box
    presets = {
        # SPEC §2.8 as given: misses ω_c and φ_i,max in our model (kept, see the docs)
        'source': {'output_weight': (1.8e7, 0.0, 0.0), 'control_weight': 1.0},
        # output weight scanned in factors of 2 (docs/schemes_model_based.md); 64 × source
        'tuned': {'output_weight': (1.152e9, 0.0, 0.0), 'control_weight': 1.0},
    }

    def design(self, params: KalmanLqrParameters) -> ControllerCore:
        kf = design_kalman_filter(self.plant, params)
        Q_out = np.diag(params.output_weight)
        # the cost must see every unstable mode, otherwise LQR leaves it to the minimum-energy
        # solution (the rigid pendulum would be stabilised "for free" and not weighted)
        # (the rows of C with a non-zero weight span what √Q̃ C sees: same test, cacheable)
        weighted = kf.C[np.asarray(params.output_weight) > 0]
        ok, bad = detectable(kf.A_d, weighted)
        if not ok:
            raise DesignError(
                f'output_weight: the LQR cost hides the unstable/marginal mode(s) {bad} '
                f'(not detectable); weight phi_m'
            )
        lqr = dlqr(
            kf.A_d,
            kf.b_u[:, None],
            kf.C.T @ Q_out @ kf.C,
            np.array([[params.control_weight]]),
            what='output_weight/control_weight',
        )
        K = lqr.K[0]
        M_x, M_u = static_feedforward(kf.A_d, kf.b_u, kf.C[0], discrete=True)
        # u = −K x̂ + (M_u + K M_x) φ_des
        return kalman_feedback_core(kf, -K, [M_u + K @ M_x, 0.0], gravity=False)
