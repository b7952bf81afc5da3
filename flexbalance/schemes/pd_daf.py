"""
PD+ with direct acceleration feedback (DAF) — SPEC §2.2.

Difference equation (no internal state)::

    u[k] = K_D (φ̇_des − φ̇_m) + K_P (φ_des − φ_m) − K_A a_m − m g l sin(φ_m)

Sign convention: ``a_m`` is the tangential IMU acceleration ``l·ÿ_s``, positive in the
direction of positive φ (see :mod:`flexbalance.model.linear`), so ``− K_A a_m`` with
``K_A > 0`` opposes the measured acceleration (a virtual inertia ``K_A·l`` at low frequency).
"""

from __future__ import annotations

from dataclasses import dataclass

from .base import ControllerCore, SchemeParameterError, SchemeParameters
from .fields import acceleration_gain, derivative_gain, proportional_gain
from .pd_plus import pd_core
from .shipped import ShippedTunedScheme
from ..units import param


def acceleration_sign_param():
    """Return the ``acceleration_sign`` field shared by the schemes that feed back ``a_m``."""
    return param(
        1.0,
        '1',
        'sign s of the acceleration fed back (the scheme uses s·a_m): +1 = a_m '
        'as the model defines it (positive along φ), −1 = the opposite axis convention',
        minimum=-1.0,
        maximum=1.0,
    )


def check_acceleration_sign(value: float):
    if value not in (-1.0, 1.0):
        raise SchemeParameterError(f'acceleration_sign: must be +1 or −1, got {value}')


@dataclass(frozen=True)
class PdDafParameters(SchemeParameters):
    k_p: float = proportional_gain(2400.0, 'the IMU angle error')
    k_d: float = derivative_gain(400.0, 'the IMU rate error')
    k_a: float = acceleration_gain(5.0, 'the IMU acceleration a_m')
    acceleration_sign: float = acceleration_sign_param()

    def check(self):
        check_acceleration_sign(self.acceleration_sign)


class PdDaf(ShippedTunedScheme):
    """PD+ with direct (negative) feedback of the measured IMU acceleration."""

    name = 'pd_daf'
    description = 'PD+ with direct acceleration feedback (− K_A a_m)'
    Parameters = PdDafParameters
    # on the tuner's ±20 % box (its result is the default, docs/TUNING.md): 'tuned' has an
    # unstable plant in the box; the robust one pays with φ_i,max above the SPEC §4 limit
    presets = {
        'source': {'k_p': 2400.0, 'k_d': 400.0, 'k_a': 5.0},  # SPEC §2.2 (misses §4 here)
        # Nelder–Mead on the mean |G_d| peak with the §4 requirements as penalties
        # (docs/schemes_filters.md); needs the flipped acceleration sign, see there
        'tuned': {'k_p': 2800.0, 'k_d': 620.0, 'k_a': 9.0, 'acceleration_sign': -1.0},
    }

    def design(self, params: PdDafParameters) -> ControllerCore:
        # stateless PD+ − K_A s a_m on the raw measurement (gravity compensation on φ_m)
        return pd_core(params.k_p, params.k_d, -params.acceleration_sign * params.k_a)
