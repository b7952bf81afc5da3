"""
PD+ with resonant controllers on the acceleration — SPEC §2.3.

A parallel bank of second-order low-passes, one per structural resonance, driven by the IMU
acceleration ``a_m`` (m/s²) and added to PD+::

    G_R(s) = Σ_i −g_i ω_f,i² / (s² + 2 D_f,i ω_f,i s + ω_f,i²)       (N·m per m/s²)

    u[k] = K_D (φ̇_des − φ̇_m) + K_P (φ_des − φ_m) − m g l sin(φ_m) + r[k]
    r[k] = C_R x[k] + D_R a_m[k],      x[k+1] = A_R x[k] + B_R a_m[k]

with ``(A_R, B_R, C_R, D_R)`` the parallel connection of the three sections, each discretised by
Tustin pre-warped at its own ω_f,i (see :mod:`flexbalance.schemes.filters`); 6 states.

Why it damps: at ω_f,i the section is ``−g_i/(2 j D_f,i)``, i.e. ``u = j g_i a_m/(2 D_f,i)``;
with ``a_m ≈ −ω² l φ_m`` near the resonance this is ``u ≈ −j ω (g_i ω l / 2D_f,i) φ_m``, a
rate feedback (damping) of gain ``g_i ω_f,i l / (2 D_f,i)`` concentrated around ω_f,i.
Below the resonances the bank is a DAF with ``K_A = Σ g_i``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .base import ControllerCore, SchemeParameters
from .fields import damping_ratios, derivative_gain, filter_frequencies, proportional_gain
from .filters import check_filter_frequencies, lowpass_section, parallel, scaled
from .pd_daf import acceleration_sign_param, check_acceleration_sign
from .shipped import ShippedTunedScheme
from ..units import param

RESONANCES = (61.58, 86.71, 98.65)  # rad/s, SPEC §2.3 (= the structural resonances)
# the bank of both presets: g_i lost in the source, designed here (docs/schemes_filters.md)
DESIGNED_BANK = {
    'resonant_omega': RESONANCES,
    'resonant_damping': (0.1, 0.2, 0.8),
    'resonant_gain': (0.01, 0.0, 1.51),
    'acceleration_sign': -1.0,
}


@dataclass(frozen=True)
class PdResonantParameters(SchemeParameters):
    k_p: float = proportional_gain(2200.0, 'the IMU angle error')
    k_d: float = derivative_gain(390.0, 'the IMU rate error')
    resonant_omega: tuple = filter_frequencies(
        RESONANCES, 'natural frequencies ω_f of the resonant filters (< π/T_s)'
    )
    resonant_damping: tuple = damping_ratios(
        (0.1, 0.2, 0.8), 'damping ratios D_f of the resonant filters', (0.02, 2.0)
    )
    resonant_gain: tuple = param(
        (0.0, 0.0, 0.0),
        'N·m·s²/m',
        'gains g_i of the resonant filters (static gain −g_i from a_m to u)',
        minimum=0.0,
        maximum=1.0e3,
        tunable=True,
        tune_bounds=(0.0, 20.0),
    )
    acceleration_sign: float = acceleration_sign_param()

    def check(self):
        check_acceleration_sign(self.acceleration_sign)


def resonant_bank(params: PdResonantParameters, dt: float):
    """Return the discrete parallel bank Σ −g_i ω_i²/(s² + 2 D_i ω_i s + ω_i²) (6 states)."""
    check_filter_frequencies('resonant_omega', params.resonant_omega, dt)
    return parallel(
        [
            scaled(lowpass_section(w, d, dt), -g)
            for w, d, g in zip(
                params.resonant_omega, params.resonant_damping, params.resonant_gain
            )
        ]
    )


class PdResonant(ShippedTunedScheme):
    """PD+ plus a parallel bank of resonant (2nd-order low-pass) filters on ``a_m``."""

    name = 'pd_resonant'
    description = 'PD+ with resonant controllers on the acceleration'
    Parameters = PdResonantParameters
    # on the tuner's ±20 % box (its result is the default, docs/TUNING.md): 'tuned' has an
    # unstable plant in the box
    presets = {
        'source': {
            'k_p': 2200.0,
            'k_d': 390.0,
            **DESIGNED_BANK,
        },
        'tuned': {
            'k_p': 2090.0,
            'k_d': 404.0,
            **DESIGNED_BANK,
        },
    }

    def design(self, params: PdResonantParameters) -> ControllerCore:
        bank = resonant_bank(params, self.dt)
        n = bank.n_states
        B = np.zeros((n, 5))
        sign = params.acceleration_sign
        B[:, 2] = sign * bank.B  # driven by s·a_m
        D = np.array([-params.k_p, -params.k_d, sign * bank.D, params.k_p, params.k_d])
        D_g = np.array([1.0, 0.0, 0.0, 0.0, 0.0])  # gravity compensation on raw φ_m (as PD+)
        return ControllerCore(bank.A, B, bank.C, D, np.zeros(n), D_g, np.zeros(n))
