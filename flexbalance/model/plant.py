"""The nonlinear flexible pendulum (SPEC §1), simulated one sample at a time.

One object simulates one parameter set or many at once (vectorised along a leading axis), so
robustness studies run all plant variants in one loop.

Integration between samples: the plant is ``ẋ = A x + B_u sat(u) + B_d (d + n(φ))`` with the
linear model's ``A, B`` and the nonlinear gravity remainder ``n(φ) = m g l (sin φ − φ)``.  The
request ``u`` and the disturbance ``d`` are held over the sample, so their contribution is
integrated exactly (ZOH matrices).  ``n`` is a small remainder (≈ m g l φ³/6, below 10⁻⁴ of the
gravity torque at 2°); it is evaluated at the predicted mid-sample angle, a second-order
quadrature.  The tests check this against an adaptive ODE solver at tight tolerance.
"""

from __future__ import annotations

from typing import Sequence, Union

import numpy as np

from .imu import ImuErrorModel
from .linear import N_STATES, linear_model, zoh
from .parameters import PlantParameters

ParamsLike = Union[PlantParameters, Sequence[PlantParameters]]


class FlexiblePendulum:
    """Nonlinear flexible inverted pendulum with saturating lagged actuator and IMU.

    Parameters
    ----------
    params : PlantParameters or sequence of PlantParameters
        One parameter set (arrays without a variant axis) or several (leading axis of length
        ``n_variants`` on every state, output and input).  All must share one sample period.
    seed : int or None
        Seed of the IMU noise.

    Attributes
    ----------
    x : ndarray, shape (9,) or (n_variants, 9)
        State ``[τ, φ, φ̇, x_s1..x_s6]``.
    """

    def __init__(self, params: ParamsLike, seed=None):
        self.batched = not isinstance(params, PlantParameters)
        plist = list(params) if self.batched else [params]
        if not plist:
            raise ValueError("params: need at least one parameter set")
        dts = {p.sample_period for p in plist}
        if len(dts) != 1:
            raise ValueError(f"params: all variants must share one sample_period, got {sorted(dts)}")
        self.params_list = plist
        self.params = plist[0]
        self.dt = dts.pop()
        V = len(plist)
        self.n_variants = V

        Ad = np.empty((V, N_STATES, N_STATES))
        Bu = np.empty((V, N_STATES))
        Bd = np.empty((V, N_STATES))
        C = np.empty((V, 3, N_STATES))
        Dd = np.empty((V, 3))
        for i, p in enumerate(plist):
            lm = linear_model(p)
            A_d, B_d = zoh(lm.A, lm.B, self.dt)
            Ad[i], Bu[i], Bd[i] = A_d, B_d[:, 0], B_d[:, 1]
            C[i], Dd[i] = lm.C, lm.D[:, 1]
        self._mgl = np.array([p.gravity_torque_gain for p in plist])
        self._I0 = np.array([p.inertia_joint for p in plist])
        self._tmax = np.array([p.torque_max for p in plist])
        if not self.batched:
            Ad, Bu, Bd, C, Dd = Ad[0], Bu[0], Bd[0], C[0], Dd[0]
            self._mgl, self._I0, self._tmax = float(self._mgl[0]), float(self._I0[0]), float(self._tmax[0])
        self.Ad, self.Bu, self.Bd, self.C, self.Dd = Ad, Bu, Bd, C, Dd
        self._AdT = np.swapaxes(Ad, -1, -2).copy()
        self._CT = np.swapaxes(C, -1, -2).copy()
        self.imu = ImuErrorModel(self.params.imu, seed=seed, n_variants=V if self.batched else None)
        self.x = np.zeros((V, N_STATES)) if self.batched else np.zeros(N_STATES)

    # ---- state ----------------------------------------------------------------------------
    def reset(self, tilt=0.0, rate=0.0, torque=0.0, state=None):
        """Start from rest at angle ``tilt`` (rad), with the structure at its static deflection
        (``x_s = −A_s⁻¹ b_s φ``, i.e. not vibrating), or from an explicit ``state``."""
        if state is not None:
            x = np.array(state, dtype=float)
            if x.shape != self.x.shape:
                raise ValueError(f"state: expected shape {self.x.shape}, got {x.shape}")
            self.x = x
            return self.x
        x = np.zeros_like(self.x)
        x[..., 0] = torque
        x[..., 1] = tilt
        x[..., 2] = rate
        for i, p in enumerate(self.params_list):
            lm = linear_model(p)
            As, bs = lm.A[3:, 3:], lm.A[3:, 1]
            xs = -np.linalg.solve(As, bs) * (tilt[i] if np.ndim(tilt) else tilt)
            if self.batched:
                x[i, 3:] = xs
            else:
                x[3:] = xs
        self.x = x
        return self.x

    # ---- outputs --------------------------------------------------------------------------
    def _nonlinear_torque(self, phi):
        return self._mgl * (np.sin(phi) - phi)

    def ideal_outputs(self, d=0.0) -> np.ndarray:
        """Ideal IMU outputs ``(φ_m, φ̇_m, a_m)`` at the current state with disturbance ``d``.

        ``a_m`` is nonlinear: it uses ``φ̈ = (τ + d + m g l sin φ)/I_0``.
        """
        x = self.x
        y = x @ self._CT if not self.batched else np.einsum("vj,vjk->vk", x, self._CT)
        return y + self.Dd * (d + self._nonlinear_torque(x[..., 1]))[..., None] if self.batched \
            else y + self.Dd * (d + self._nonlinear_torque(x[1]))

    def measure(self, d=0.0):
        """Ideal and measured (noisy, quantised) IMU outputs: ``(y_ideal, y_measured)``."""
        y = self.ideal_outputs(d)
        return y, self.imu.measure(y)

    # ---- dynamics -------------------------------------------------------------------------
    def saturate(self, u):
        """The actuator's saturation ``clip(u, −T_max, T_max)``."""
        return np.clip(u, -self._tmax, self._tmax)

    def step(self, u, d=0.0):
        """Advance one sample with request ``u`` and disturbance ``d`` (N·m) held over it.

        Returns the new state.
        """
        x = self.x
        h = self.dt
        u_sat = np.clip(u, -self._tmax, self._tmax)
        tau, phi, dphi = x[..., 0], x[..., 1], x[..., 2]
        ddphi = (tau + d + self._mgl * np.sin(phi)) / self._I0
        phi_mid = phi + 0.5 * h * dphi + 0.125 * h * h * ddphi
        w = d + self._mgl * (np.sin(phi_mid) - phi_mid)
        if self.batched:
            x_new = np.einsum("vj,vjk->vk", x, self._AdT)
            x_new += self.Bu * u_sat[..., None] if np.ndim(u_sat) else self.Bu * u_sat
            x_new += self.Bd * np.asarray(w)[..., None]
        else:
            x_new = x @ self._AdT + self.Bu * u_sat + self.Bd * w
        self.x = x_new
        return x_new
