"""
Reduced-order (Luenberger) observer + PD+ (SPEC §2.6).

Design model (4 states, no actuator, the command taken as the joint torque): the linearised
rigid pendulum and only the first structural resonance as a low-pass driven by φ::

    φ̈   = (m g l φ + u) / I_0
    ÿ_s = ω² (φ − y_s) − 2 D ω ẏ_s          (ω, D: natural frequency and damping of resonance 1,
                                             times model_frequency_scale, model_damping_scale)

``y = (y_s, ẏ_s) = (φ_m, φ̇_m)`` is measured (taken as exact); ``w = (φ, φ̇)`` is hidden.  Only
the ẏ_s equation carries information on w (``ÿ_s + ω² y_s + 2Dω ẏ_s = ω² φ``), so the observer
gain is one column ``k`` (2,) on ẏ_s.  With ``z = ŵ − k ẏ_s`` (no differentiated measurement)::

    ż = F z + G y + H u,   F = A_ww − k c,   c = [ω², 0]
    G = F k e₂ᵀ − k [−ω², −2Dω],   H = [0, 1/I_0]ᵀ,   ŵ = z + k ẏ_s

``eig(F) = p_o = observer_pole_factor · min Re eig([[0, 1], [−K_P/I_0, −K_D/I_0]]) ·
[1 + observer_pole_split, 1 − observer_pole_split]`` (SPEC: 5 and 5 %).

Discretised by ZOH of the observer's continuous dynamics with y and the command held over the
sample (``z[k+1] = e^{F T} z[k] + Γ_G y[k] + Γ_H u_out[k]``): exact for the held command, maps
each observer pole to ``e^{p T}`` so the discrete observer is stable for any sample period.

Difference equations::

    ŵ[k]   = z[k] + k φ̇_m[k]                        (φ̂, φ̂̇)
    u[k]   = K_P (φ_des − φ̂) + K_D (φ̇_des − φ̂̇) − m g l sin(φ̂)
    z[k+1] = Φ z[k] + Γ_G [φ_m, φ̇_m]ᵀ + Γ_H clip(u[k] + b[k], ±T_max)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .base import ControllerCore, SchemeParameters
from .design import DesignError, hautus_observable, place_poles
from .fields import derivative_gain, proportional_gain
from .kalman import estimate_feedback_core
from .shipped import ShippedTunedScheme
from ..model.linear import zoh
from ..units import param


def _model_scale(quantity: str, maximum: float, tune_bounds):
    """Return a field scaling resonance 1's ``quantity`` in the design model (1 = the plant's)."""
    return param(
        1.0,
        '1',
        f"{quantity} of resonance 1 in the observer design model, relative to the plant's",
        minimum=0.0,
        maximum=maximum,
        exclusive_minimum=True,
        tunable=True,
        tune_bounds=tune_bounds,
        tune_scale='log',
    )


@dataclass(frozen=True)
class RooPdParameters(SchemeParameters):
    k_p: float = proportional_gain(8000.0, 'the estimated rigid angle')
    k_d: float = derivative_gain(1400.0, 'the estimated rigid rate')
    observer_pole_factor: float = param(
        5.0,
        '1',
        'observer poles = factor × the real part of the fastest PD+ regulator pole',
        minimum=0.0,
        maximum=100.0,
        exclusive_minimum=True,
        tunable=True,
        tune_bounds=(1.5, 20.0),
        tune_scale='log',
    )
    observer_pole_split: float = param(
        0.05,
        '1',
        'relative split of the two observer poles (±); 0 gives a repeated pole, '
        'which pole placement refuses',
        minimum=0.0,
        maximum=0.9,
        tunable=True,
        tune_bounds=(0.02, 0.5),
    )
    # The design model may be detuned from the plant, a knob for the tuner (1 = SPEC).
    model_frequency_scale: float = _model_scale('natural frequency ω', 10.0, (0.5, 4.0))
    model_damping_scale: float = _model_scale('damping ratio D', 100.0, (0.2, 30.0))


def observer_poles(k_p, k_d, inertia, factor, split):
    """SPEC §2.6's observer poles ``factor·min Re p_r·[1+split, 1−split]`` (1/s)."""
    p_r = np.linalg.eigvals(np.array([[0.0, 1.0], [-k_p / inertia, -k_d / inertia]]))
    fastest = float(np.min(p_r.real))
    return factor * fastest * np.array([1.0 + split, 1.0 - split]), p_r


class RooPd(ShippedTunedScheme):
    """Reduced-order Luenberger observer of (φ, φ̇) on a 4-state model, PD+ on the estimates."""

    name = 'roo_pd'
    description = (
        'reduced-order observer (rigid pendulum + first resonance) + PD+ on the estimates'
    )
    Parameters = RooPdParameters
    # on the tuner's ±20 % box (its result is the default, docs/TUNING.md): 'tuned' keeps a
    # disk margin below the goal on part of the box
    presets = {
        # PD gains lost in the source: found by the grid search documented in
        # docs/schemes_model_based.md (minimise the worst normalised SPEC §4 measure)
        'tuned': {
            'k_p': 8000.0,
            'k_d': 1400.0,
            'observer_pole_factor': 5.0,
            'observer_pole_split': 0.05,
        },
    }

    def design(self, params: RooPdParameters) -> ControllerCore:
        p = self.plant
        I0, mgl = p.inertia_joint, p.gravity_torque_gain
        omega = float(p.resonance_omegas[0]) * params.model_frequency_scale
        damping = float(p.resonance_damping[0]) * params.model_damping_scale
        poles, p_r = observer_poles(
            params.k_p, params.k_d, I0, params.observer_pole_factor, params.observer_pole_split
        )
        if not np.all(poles < 0):
            raise DesignError(
                f'k_d: the PD+ regulator poles {p_r} have no negative real part, so the observer '
                f'poles {poles} would not be stable; use k_d > 0'
            )
        A_ww = np.array([[0.0, 1.0], [mgl / I0, 0.0]])
        c = np.array([[omega**2, 0.0]])
        ok, bad = hautus_observable(A_ww, c)
        if not ok:
            raise DesignError(
                f'plant: (φ, φ̇) is not observable through the first resonance (modes {bad})'
            )
        k = place_poles(A_ww.T, c.T, poles, what='observer_pole_split').T[:, 0]  # (2,)
        F = A_ww - np.outer(k, c[0])
        A_yy_row2 = np.array([-(omega**2), -2.0 * damping * omega])
        G = F @ np.outer(k, [0.0, 1.0]) - np.outer(k, A_yy_row2)
        H = np.array([0.0, 1.0 / I0])
        Phi, Gamma = zoh(F, np.column_stack([G, H]), self.dt)
        B_y = np.column_stack([Gamma[:, :2], np.zeros(2)])  # a_m is not used
        W_y = np.zeros((2, 3))
        W_y[:, 1] = k
        return estimate_feedback_core(
            Phi,
            B_y,
            Gamma[:, 2],
            np.eye(2),
            W_y,
            [-params.k_p, -params.k_d],
            [params.k_p, params.k_d],
            [1.0, 0.0],
            gravity=True,
        )
