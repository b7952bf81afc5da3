"""
The nonlinear flexible pendulum (SPEC §1), simulated one sample at a time.

One object simulates one parameter set or many at once (vectorised along a leading axis), so
robustness studies run all plant variants in one loop.

Integration between samples: the plant is ``ẋ = A x + b_u sat(u) + b_d (d + n(φ))`` with the
linear model's ``A, B`` and the nonlinear gravity remainder ``n(φ) = m g l (sin φ − φ)``.  The
request ``u`` and the disturbance ``d`` are held over the sample, so their contribution is
integrated exactly (ZOH matrices ``A_d, b_u, b_d``).  ``n`` is a small remainder
(≈ m g l φ³/6, below 10⁻⁴ of the gravity torque at 2°); it is evaluated at the predicted
mid-sample angle, a second-order quadrature.  The tests check this against an adaptive ODE
solver at tight tolerance.

Per sample, one matrix product advances the state *and* gives the next IMU outputs:
``[x⁺, C x⁺] = [x, u_sat, w] · [[A_dᵀ, (C A_d)ᵀ], [b_uᵀ, (C b_u)ᵀ], [b_dᵀ, (C b_d)ᵀ]]``.
"""

from __future__ import annotations

import math
from typing import Sequence, Union

import numpy as np

from .imu import ImuErrorModel
from .linear import linear_model, N_STATES, one_blas_thread, row_order_matrix, zoh
from .parameters import PlantParameters

ParamsLike = Union[PlantParameters, Sequence[PlantParameters]]


def _sampled_models(plist, dt):
    """
    Return the variants' sampled models, a leading variant axis on each.

    ``(A_d, b_u, b_d, C, D_d, static, propagator)``: the ZOH matrices, the outputs, the
    structure states at rest per rad of φ (``−A_s⁻¹ b_s``) and the augmented propagator
    (V, 11, 12) of the module docstring.
    """
    V = len(plist)
    Ad = np.empty((V, N_STATES, N_STATES))
    Bu = np.empty((V, N_STATES))
    Bd = np.empty((V, N_STATES))
    C = np.empty((V, 3, N_STATES))
    Dd = np.empty((V, 3))
    static = np.empty((V, N_STATES - 3))
    for i, p in enumerate(plist):
        lm = linear_model(p)
        A_d, B_d = zoh(lm.A, lm.B, dt)
        Ad[i], Bu[i], Bd[i] = A_d, B_d[:, 0], B_d[:, 1]
        C[i], Dd[i] = lm.C, lm.D[:, 1]
        static[i] = -np.linalg.solve(lm.A[3:, 3:], lm.A[3:, 1])
    prop = np.zeros((V, N_STATES + 2, N_STATES + 3))
    prop[:, :N_STATES, :N_STATES] = np.swapaxes(Ad, 1, 2)
    prop[:, :N_STATES, N_STATES:] = np.swapaxes(C @ Ad, 1, 2)
    prop[:, N_STATES, :N_STATES] = Bu
    prop[:, N_STATES, N_STATES:] = np.einsum('vij,vj->vi', C, Bu)
    prop[:, N_STATES + 1, :N_STATES] = Bd
    prop[:, N_STATES + 1, N_STATES:] = np.einsum('vij,vj->vi', C, Bd)
    return Ad, Bu, Bd, C, Dd, static, prop


class FlexiblePendulum:
    """
    Nonlinear flexible inverted pendulum with saturating lagged actuator and IMU.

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
        State ``[τ, φ, φ̇, x_s1..x_s6]`` (read-only view; use :meth:`reset` to set it).

    """

    def __init__(self, params: ParamsLike, seed=None):
        self.batched = not isinstance(params, PlantParameters)
        plist = list(params) if self.batched else [params]
        if not plist:
            raise ValueError('params: need at least one parameter set')
        dts = {p.sample_period for p in plist}
        if len(dts) != 1:
            raise ValueError(
                f'params: all variants must share one sample_period, got {sorted(dts)}'
            )
        self.params_list = plist
        self.params = plist[0]
        self.dt = dts.pop()
        V = len(plist)
        self.n_variants = V

        with one_blas_thread():
            Ad, Bu, Bd, C, Dd, self._static, prop = _sampled_models(plist, self.dt)
        self._mgl = np.array([p.gravity_torque_gain for p in plist])
        self._I0 = np.array([p.inertia_joint for p in plist])
        self._tmax = np.array([p.torque_max for p in plist])
        self._dd_a = Dd[:, 2].copy()  # only a_m has a feedthrough from the disturbance
        if np.any(Dd[:, :2]):
            raise AssertionError('linear model: only a_m may have a feedthrough from d')
        if not self.batched:
            Ad, Bu, Bd, C, Dd, prop = Ad[0], Bu[0], Bd[0], C[0], Dd[0], prop[0]
            self._mgl, self._I0 = float(self._mgl[0]), float(self._I0[0])
            self._tmax, self._dd_a = float(self._tmax[0]), float(self._dd_a[0])
        self.Ad, self.Bu, self.Bd, self.C, self.Dd = Ad, Bu, Bd, C, Dd
        self._prop = row_order_matrix(prop)  # the compiled loop's order of the sums
        # mid-sample angle φ_mid = φ + h/2 φ̇ + c (τ + d + m g l sin φ), c = h²/(8 I_0)
        self._mid_c = 0.125 * self.dt**2 / self._I0
        self.imu = ImuErrorModel(
            self.params.imu, seed=seed, n_variants=V if self.batched else None
        )
        shape = (V, N_STATES + 2) if self.batched else (N_STATES + 2,)
        self._work = np.zeros(shape)  # [x, u_sat, w]
        self._out = np.zeros(shape[:-1] + (N_STATES + 3,))  # [x, C x]
        self.reset()

    # ---- state ----------------------------------------------------------------------------
    @property
    def x(self) -> np.ndarray:
        return self._out[..., :N_STATES]

    def reset(self, tilt=0.0, rate=0.0, torque=0.0, state=None):
        """
        Start from rest at angle ``tilt`` (rad).

        With the structure at its static deflection (``x_s = −A_s⁻¹ b_s φ``, i.e. not vibrating),
        or from an explicit ``state``.
        """
        shape = self._out.shape[:-1] + (N_STATES,)
        if state is not None:
            x = np.array(state, dtype=float)
            if x.shape != shape:
                raise ValueError(f'state: expected shape {shape}, got {x.shape}')
        else:
            x = np.zeros(shape)
            x[..., 0] = torque
            x[..., 1] = tilt
            x[..., 2] = rate
            tilts = np.broadcast_to(np.asarray(tilt, dtype=float), (self.n_variants,))
            x[..., 3:] = (self._static * tilts[:, None]).reshape(x[..., 3:].shape)
        cx = np.einsum('...ij,...j->...i', self.C, x)
        self._out = np.concatenate([x, cx], axis=-1)
        return self.x

    def loop_arrays(self):
        """
        Return the per-variant arrays of a compiled sample loop (leading variant axis).

        ``(out (V, 12), propagator (V, 11, 12), gains (V, 5))``: ``out = [x, C x]`` (a copy),
        the augmented propagator of the module docstring, and the gains
        ``[m g l, T_max, feedthrough of d into a_m, c of the mid-sample angle, h/2]``.
        """
        V = self.n_variants
        gains = np.empty((V, 5))
        gains[:, 0], gains[:, 1], gains[:, 2] = self._mgl, self._tmax, self._dd_a
        gains[:, 3], gains[:, 4] = self._mid_c, 0.5 * self.dt
        prop = self._prop.reshape((V,) + self._prop.shape[-2:])
        out = self._out.reshape(V, -1)
        return np.array(out), np.ascontiguousarray(prop), gains

    # ---- outputs --------------------------------------------------------------------------
    def ideal_outputs(self, d=0.0) -> np.ndarray:
        """
        Ideal IMU outputs ``(φ_m, φ̇_m, a_m)`` at the current state with disturbance ``d``.

        ``a_m`` is nonlinear: it uses ``φ̈ = (τ + d + m g l sin φ)/I_0``.
        """
        y = self._out[..., N_STATES:].copy()
        if self.batched:
            phi = self._out[:, 1]
            y[:, 2] += self._dd_a * (d + self._mgl * (np.sin(phi) - phi))
        else:
            phi = float(self._out[1])
            y[2] += self._dd_a * (d + self._mgl * (math.sin(phi) - phi))
        return y

    def measure(self, d=0.0):
        """Ideal and measured (noisy, quantised) IMU outputs: ``(y_ideal, y_measured)``."""
        y = self.ideal_outputs(d)
        return y, self.imu.measure(y)

    # ---- dynamics -------------------------------------------------------------------------
    def step(self, u, d=0.0):
        """
        Advance one sample with request ``u`` and disturbance ``d`` (N·m) held over it.

        Returns the new state.
        """
        h = self.dt
        work = self._work
        out = self._out
        if self.batched:
            # (np.minimum/np.maximum: np.clip costs several times more on small arrays)
            work[:, N_STATES] = np.minimum(np.maximum(u, -self._tmax), self._tmax)
            tau, phi, dphi = out[:, 0], out[:, 1], out[:, 2]
            phi_mid = phi + 0.5 * h * dphi + self._mid_c * (tau + d + self._mgl * np.sin(phi))
            work[:, :N_STATES] = out[:, :N_STATES]
            work[:, N_STATES + 1] = d + self._mgl * (np.sin(phi_mid) - phi_mid)
            self._out = np.matmul(work[:, None, :], self._prop)[:, 0, :]
        else:
            tmax = self._tmax
            u_sat = min(max(float(u), -tmax), tmax)
            tau, phi, dphi = out[:3].tolist()
            phi_mid = phi + 0.5 * h * dphi + self._mid_c * (tau + d + self._mgl * math.sin(phi))
            work[:N_STATES] = out[:N_STATES]
            work[N_STATES] = u_sat
            work[N_STATES + 1] = d + self._mgl * (math.sin(phi_mid) - phi_mid)
            self._out = work @ self._prop
        return self.x
