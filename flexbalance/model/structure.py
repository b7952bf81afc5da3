"""
Structural dynamics of the elastic spine (SPEC §1.3).

The spine is a filter ``G_s(s) = Π G_e,i(s)`` acting on the rigid angle φ; its output is the
angle the IMU sees.  Each element is one resonance/anti-resonance pair with static gain 1,

    G_e,i(s) = (s²/ω_z² + 2 D_z s/ω_z + 1) / (s²/ω_p² + 2 D_p s/ω_p + 1),

realised on its own in controllable canonical form; the elements are then chained (the output
of element i drives element i+1).  Multiplying the elements into one 6th-order polynomial
first would give a state matrix with a condition number near 4·10¹¹ (see
:func:`single_canonical_form`, kept only to show that).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .parameters import PlantParameters


@dataclass(frozen=True)
class StateSpaceBlock:
    """
    A single-input single-output realisation ``ẋ = A x + b u,  y = c x + d u``.

    Shapes: ``A`` (n, n), ``b`` (n,), ``c`` (n,), ``d`` scalar.
    """

    A: np.ndarray
    b: np.ndarray
    c: np.ndarray
    d: float

    def frequency_response(self, omega) -> np.ndarray:
        """Return the response ``c (jωI − A)⁻¹ b + d`` at angular frequencies ``omega`` (rad/s)."""
        omega = np.atleast_1d(np.asarray(omega, dtype=float))
        n = self.A.shape[0]
        eye = np.eye(n)
        out = np.empty(omega.shape, dtype=complex)
        for k, w in enumerate(omega):
            out[k] = self.c @ np.linalg.solve(1j * w * eye - self.A, self.b) + self.d
        return out


def element(omega_p: float, damping_p: float, omega_z: float, damping_z: float) -> StateSpaceBlock:
    """
    One resonance/anti-resonance element in controllable canonical form (SPEC §1.3).

    Parameters
    ----------
    omega_p, damping_p : float
        Natural resonance frequency (rad/s) and damping ratio of the poles.
    omega_z, damping_z : float
        Natural anti-resonance frequency (rad/s) and damping ratio of the zeros.

    """
    r = omega_p**2 / omega_z**2
    A = np.array([[0.0, 1.0], [-(omega_p**2), -2.0 * damping_p * omega_p]])
    b = np.array([0.0, 1.0])
    c = np.array(
        [
            omega_p**2 * (1.0 - r),
            2.0 * (omega_p**2 / omega_z) * (damping_z - damping_p * omega_p / omega_z),
        ]
    )
    return StateSpaceBlock(A, b, c, float(r))


def element_transfer_function(s, omega_p, damping_p, omega_z, damping_z):
    """``G_e(s)`` evaluated directly from its rational form (for cross-checks)."""
    s = np.asarray(s, dtype=complex)
    num = s**2 / omega_z**2 + 2.0 * damping_z * s / omega_z + 1.0
    den = s**2 / omega_p**2 + 2.0 * damping_p * s / omega_p + 1.0
    return num / den


def series_connection(blocks):
    """
    Series connection of SISO state-space blocks ``(A, b, c, d)``.

    The output of block i is the input of block i+1; states stacked, block lower-triangular.

    The formula is the same in continuous and discrete time.  Returns ``(A, b, c, d)``.
    """
    A, b, c, d = np.zeros((0, 0)), np.zeros(0), np.zeros(0), 1.0
    for A_i, b_i, c_i, d_i in blocks:
        n, m = A.shape[0], A_i.shape[0]
        A_new = np.zeros((n + m, n + m))
        A_new[:n, :n] = A
        A_new[n:, :n] = np.outer(b_i, c)  # block i is driven by the output so far
        A_new[n:, n:] = A_i
        b = np.concatenate([b, b_i * d])
        c = np.concatenate([d_i * c, c_i])
        d = d_i * d
        A = A_new
    return A, b, c, float(d)


def chain(blocks) -> StateSpaceBlock:
    """
    Series connection: the output of block i is the input of block i+1.

    The result is block lower-triangular: the state of block i only feeds blocks after it.
    """
    return StateSpaceBlock(*series_connection((blk.A, blk.b, blk.c, blk.d) for blk in blocks))


def structure(params: PlantParameters) -> StateSpaceBlock:
    """Return the chained 6-state spine structure ``G_s`` (input φ, output y_s)."""
    wp, wz = params.resonance_omegas, params.antiresonance_omegas
    return chain(
        element(wp[i], params.resonance_damping[i], wz[i], params.antiresonance_damping[i])
        for i in range(3)
    )


def single_canonical_form(params: PlantParameters) -> StateSpaceBlock:
    """
    Return the product polynomial in one controllable canonical form (ill-conditioned).

    Only for comparison (condition number of its state matrix); never used in the model.
    """
    wp, wz = params.resonance_omegas, params.antiresonance_omegas
    num = np.array([1.0])
    den = np.array([1.0])
    for i in range(3):
        dz, dp = params.antiresonance_damping[i], params.resonance_damping[i]
        num = np.polymul(
            num, np.array([1.0, 2 * dz * wz[i], wz[i] ** 2]) * (wp[i] ** 2 / wz[i] ** 2)
        )
        den = np.polymul(den, np.array([1.0, 2 * dp * wp[i], wp[i] ** 2]))
    n = len(den) - 1
    A = np.zeros((n, n))
    A[:-1, 1:] = np.eye(n - 1)
    A[-1, :] = -den[::-1][:-1]
    b = np.zeros(n)
    b[-1] = 1.0
    d = num[0]
    rem = num - d * den  # strictly proper remainder, highest power first
    c = rem[::-1][:-1]
    return StateSpaceBlock(A, b, c, float(d))
