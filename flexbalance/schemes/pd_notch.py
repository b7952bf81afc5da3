"""
PD+ with notch filters (SPEC §2.4) and PD+ with notch filters and DAF (SPEC §2.5).

The measured angle and rate pass each through the same cascade of three notches

    G_N(s) = Π_i (s² + 2 g_min D_N,i ω_N,i s + ω_N,i²) / (s² + 2 D_N,i ω_N,i s + ω_N,i²)

(each discretised by Tustin pre-warped at its own ω_N,i, so the discrete zeros sit exactly at
ω_N,i; 6 states per cascade, 12 in all).  With ``φ_f``, ``φ̇_f`` the filtered signals::

    u[k] = K_D (φ̇_des − φ̇_f[k]) + K_P (φ_des − φ_f[k]) − K_A a_m[k] − m g l sin(φ_f[k])
    φ_f[k] = C_N x_φ[k] + D_N φ_m[k],    x_φ[k+1] = A_N x_φ[k] + B_N φ_m[k]
    φ̇_f[k] = C_N x_ω[k] + D_N φ̇_m[k],   x_ω[k+1] = A_N x_ω[k] + B_N φ̇_m[k]

``K_A = 0`` for ``pd_notch``; ``pd_notch_daf`` feeds back the *unfiltered* ``a_m``.

Gravity compensation uses the filtered angle φ_f: the term m g l sin(φ) is a stiffness
(m g l ≈ 538 N·m/rad, a fifth of K_P) and on the raw angle it would put the resonances into u
past the notches.  The notch cascade has unit DC gain, so the static compensation is the same.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .base import ControllerCore, SchemeParameterError, SchemeParameters
from .fields import (
    acceleration_gain, damping_ratios, derivative_gain, filter_frequencies, proportional_gain,
)
from .filters import cascade, check_filter_frequencies, notch_section
from .pd_daf import acceleration_sign_param, check_acceleration_sign
from .shipped import ShippedTunedScheme
from ..units import param

NOTCH_OMEGA = (61.58, 86.71, 98.65)  # rad/s, SPEC §2.4 (= the structural resonances)
NOTCH_DAMPING = (0.15, 0.8, 0.8)
TUNED_NOTCH_DAMPING = (0.1, 0.15, 0.15)  # narrower: less phase lag below the resonances


def notch_preset(damping: tuple) -> dict:
    """Return the notch part of a preset: notches of ``damping`` at the resonances, full depth."""
    return {'notch_omega': NOTCH_OMEGA, 'notch_damping': damping, 'notch_depth': 0.0}


@dataclass(frozen=True)
class PdNotchParameters(SchemeParameters):
    k_p: float = proportional_gain(2500.0, 'the filtered angle error')
    k_d: float = derivative_gain(550.0, 'the filtered rate error')
    notch_omega: tuple = filter_frequencies(
        NOTCH_OMEGA, 'notch frequencies ω_N (< π/T_s)', (40.0, 130.0)
    )
    notch_damping: tuple = damping_ratios(
        NOTCH_DAMPING, 'notch damping ratios D_N (width)', (0.03, 1.0)
    )
    notch_depth: float = param(
        0.0,
        '1',
        'g_min: gain of each notch at its frequency, 0 ≤ g_min < 1 (0 = infinite depth)',
        minimum=0.0,
        maximum=1.0,
        tunable=True,
        tune_bounds=(0.0, 0.8),
    )

    def check(self):
        if not self.notch_depth < 1.0:
            raise SchemeParameterError(
                f'notch_depth: must be in [0, 1) (1 would be no notch), got {self.notch_depth}'
            )


@dataclass(frozen=True)
class PdNotchDafParameters(PdNotchParameters):
    k_p: float = proportional_gain(2800.0, 'the filtered angle error')
    k_d: float = derivative_gain(600.0, 'the filtered rate error')
    k_a: float = acceleration_gain(20.0, 'the unfiltered a_m')
    acceleration_sign: float = acceleration_sign_param()

    def check(self):
        super().check()
        check_acceleration_sign(self.acceleration_sign)


def notch_cascade(params: PdNotchParameters, dt: float):
    """Return the discrete cascade of the three notches (6 states)."""
    check_filter_frequencies('notch_omega', params.notch_omega, dt)
    return cascade(
        [
            notch_section(w, d, params.notch_depth, dt)
            for w, d in zip(params.notch_omega, params.notch_damping)
        ]
    )


def notch_core(params: PdNotchParameters, k_a: float, dt: float) -> ControllerCore:
    """Core of PD+ on notch-filtered (φ_m, φ̇_m), minus K_A times the raw a_m."""
    N = notch_cascade(params, dt)
    n = N.n_states
    Z = np.zeros((n, n))
    A = np.block([[N.A, Z], [Z, N.A]])  # states [x_φ, x_ω]
    B = np.zeros((2 * n, 5))
    B[:n, 0] = N.B
    B[n:, 1] = N.B
    k_p, k_d = params.k_p, params.k_d
    C = np.concatenate([-k_p * N.C, -k_d * N.C])
    D = np.array([-k_p * N.D, -k_d * N.D, -k_a, k_p, k_d])  # k_a here already carries the sign
    C_g = np.concatenate([N.C, np.zeros(n)])  # gravity compensation on φ_f
    D_g = np.array([N.D, 0.0, 0.0, 0.0, 0.0])
    return ControllerCore(A, B, C, D, C_g, D_g, np.zeros(2 * n))


class PdNotch(ShippedTunedScheme):
    """PD+ on the notch-filtered IMU angle and rate."""

    name = 'pd_notch'
    description = 'PD+ with notch filters on angle and rate'
    Parameters = PdNotchParameters
    # on the tuner's ±20 % box (its result is the default, docs/TUNING.md): 'tuned' keeps no
    # unstable plant in the box either, but its parametric margin is below the goal
    presets = {
        'source': {
            'k_p': 2500.0,
            'k_d': 550.0,
            **notch_preset(NOTCH_DAMPING),
        },
        # narrower notches (less phase lag below the resonances) and stiffer PD: meets SPEC §4
        # in our model (docs/schemes_filters.md, "tuned notch presets")
        'tuned': {
            'k_p': 3000.0,
            'k_d': 600.0,
            **notch_preset(TUNED_NOTCH_DAMPING),
        },
    }

    def design(self, params: PdNotchParameters) -> ControllerCore:
        return notch_core(params, 0.0, self.dt)


class PdNotchDaf(ShippedTunedScheme):
    """PD+ on the notch-filtered IMU angle and rate, minus K_A times the unfiltered a_m."""

    name = 'pd_notch_daf'
    description = 'PD+ with notch filters and direct acceleration feedback'
    Parameters = PdNotchDafParameters
    # on the tuner's ±20 % box (its result is the default, docs/TUNING.md): 'tuned' keeps no
    # unstable plant in the box either, but its parametric margin is below the goal
    presets = {
        'source': {
            'k_p': 2800.0,
            'k_d': 600.0,
            'k_a': 20.0,
            **notch_preset(NOTCH_DAMPING),
        },
        'tuned': {
            'k_p': 4000.0,
            'k_d': 750.0,
            'k_a': 5.0,
            'acceleration_sign': -1.0,
            **notch_preset(TUNED_NOTCH_DAMPING),
        },
    }

    def design(self, params: PdNotchDafParameters) -> ControllerCore:
        return notch_core(params, params.acceleration_sign * params.k_a, self.dt)
