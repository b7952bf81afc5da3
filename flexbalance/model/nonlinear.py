"""
The continuous nonlinear plant equations of SPEC §1, written out term by term.

This is the reference the sampled simulator (:mod:`.plant`) and the linear model
(:mod:`.linear`) are tested against, and the right-hand side that general-purpose ODE
solvers integrate in the benchmarks.  State order ``[τ, φ, φ̇, x_s1..x_s6]``.
"""

from __future__ import annotations

import numpy as np

from .parameters import PlantParameters
from .structure import structure


class ContinuousPlant:
    """
    ``ẋ = f(x, u, d)`` and the ideal IMU outputs ``y = h(x, u, d)``.

    Parameters
    ----------
    params : PlantParameters

    """

    def __init__(self, params: PlantParameters):
        self.params = params
        self.spine = structure(params)
        self.I0 = params.inertia_joint
        self.mgl = params.gravity_torque_gain

    def phi_ddot(self, x, d):
        """Angular acceleration of the rigid pendulum, rad/s²: (m g l sin φ + τ + d) / I_0."""
        return (self.mgl * np.sin(x[1]) + x[0] + d) / self.I0

    def derivatives(self, x, u, d=0.0) -> np.ndarray:
        """``ẋ`` for request ``u`` (saturated here) and disturbance ``d``, N·m."""
        p = self.params
        x = np.asarray(x, dtype=float)
        if x.shape != (9,):
            raise ValueError(f'x: expected shape (9,), got {x.shape}')
        u_sat = np.clip(u, -p.torque_max, p.torque_max)
        dx = np.empty(9)
        dx[0] = (u_sat - x[0]) / p.actuator_time_constant
        dx[1] = x[2]
        dx[2] = self.phi_ddot(x, d)
        dx[3:] = self.spine.A @ x[3:] + self.spine.b * x[1]
        return dx

    def outputs(self, x, u=0.0, d=0.0) -> np.ndarray:
        """Ideal ``(φ_m, φ̇_m, a_m)``: ``y_s``, ``ẏ_s`` and ``l·ÿ_s`` of the spine output."""
        s, length = self.spine, self.params.length
        x = np.asarray(x, dtype=float)
        xs, phi, dphi = x[3:], x[1], x[2]
        dxs = s.A @ xs + s.b * phi
        ddxs = s.A @ dxs + s.b * dphi
        y_s = s.c @ xs + s.d * phi
        dy_s = s.c @ dxs + s.d * dphi
        ddy_s = s.c @ ddxs + s.d * self.phi_ddot(x, d)
        return np.array([y_s, dy_s, length * ddy_s])
