"""
PD+ — PD control with gravity compensation, the controller LOLA used (SPEC §2.1).

Difference equation (no internal state)::

    u[k] = K_D (φ̇_des − φ̇_m) + K_P (φ_des − φ_m) − m g l sin(φ_m)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .base import ControllerCore, Scheme, SchemeParameters
from .fields import derivative_gain, proportional_gain


@dataclass(frozen=True)
class PdPlusParameters(SchemeParameters):
    k_p: float = proportional_gain(1250.0, 'the IMU angle error')
    k_d: float = derivative_gain(260.0, 'the IMU rate error')


def pd_core(k_p: float, k_d: float, acceleration_feedback: float = 0.0) -> ControllerCore:
    """Return the stateless PD+ core, raw measurement (DAF: ``acceleration_feedback`` = −s K_A)."""
    D = np.array([-k_p, -k_d, acceleration_feedback, k_p, k_d])
    D_g = np.array([1.0, 0.0, 0.0, 0.0, 0.0])
    empty = np.zeros(0)
    return ControllerCore(np.zeros((0, 0)), np.zeros((0, 5)), empty, D, empty, D_g, empty)


class PdPlus(Scheme):
    """PD+ with gravity compensation on the measured IMU angle and rate."""

    name = 'pd_plus'
    description = "PD with gravity compensation (LOLA's controller)"
    Parameters = PdPlusParameters
    presets = {
        'nominal': {},  # LOLA's previous tuning: the field defaults
        'aggressive': {'k_p': 2200.0, 'k_d': 390.0},  # defines the requirements of SPEC §4
    }
    default_preset = 'nominal'

    def design(self, params: PdPlusParameters) -> ControllerCore:
        return pd_core(params.k_p, params.k_d)
