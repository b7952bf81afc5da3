"""
Filter sections and model terms of the self-tuning notch schemes (:mod:`.pd_adaptive_notch`).

Every 2nd-order section is a trapezoidal (Tustin, pre-warped) state-variable filter with
states ``(ic1, ic2)`` (A. Simper's TPT SVF): ``g = tan(ωT/2)``, ``k = 2D``,
``a1 = 1/(1 + g(g + k))``, ``a2 = g a1``, ``a3 = g a2``::

    v1 = a1 ic1 + a2 (w − ic2)       band  (peak 1/k at ω)
    v2 = ic2 + a2 ic1 + a3 (w − ic2) low   (unit DC gain)
    ic1⁺ = 2 v1 − ic1,   ic2⁺ = 2 v2 − ic2
    notch = w − k (1 − g_min) v1,   high = w − k v1 − v2

Its transfer function equals :func:`.filters.notch_section` exactly, but its state is
meaningful for any (ω, D): for a slowly varying input ``ic2 ≈ w`` and ``ic1 ≈ 0`` whatever
the coefficients, so a retune moves no state and causes no torque step (a canonical-form state
scales with 1/(ω²T²) and does).

The rotated band-pass has the response ``e^{jθ}`` (unit gain) at its frequency::

    B_θ = cos θ · (2D · band) + |sin θ| · (2D · high   if θ ≥ 0,   2D · low  otherwise)

:func:`mode_residue` is the residue of a structural pole of ``u → a_m`` of the linear plant
(SPEC §1.4) with its frequencies scaled to the estimates, and :func:`rigid_factor` the part of
``u → a_m`` without the structure (both with the actuator lag and a half-sample ZOH delay).
"""

from __future__ import annotations

import cmath
import math

import numpy as np

from .filters import DiscreteSection


def svf_coefficients(omega: float, damping: float, dt: float):
    """
    Return ``(A (2,2), B (2,), rows, k)`` of the TPT SVF at ``omega`` (rad/s).

    ``rows`` maps output name (band, low, high) to ``(C (2,), D)``; ``k = 2·damping``.
    """
    g = math.tan(omega * dt / 2.0)
    k = 2.0 * damping
    a1 = 1.0 / (1.0 + g * (g + k))
    a2 = g * a1
    a3 = g * a2
    A = np.array([[2 * a1 - 1, -2 * a2], [2 * a2, 1 - 2 * a3]])
    B = np.array([2 * a2, 2 * a3])
    band = (np.array([a1, -a2]), a2)
    low = (np.array([a2, 1 - a3]), a3)
    high = (-k * band[0] - low[0], 1 - k * band[1] - low[1])
    return A, B, {'band': band, 'low': low, 'high': high}, k


def svf_notch(omega, damping, depth, dt) -> DiscreteSection:
    """Return the notch ``(s² + 2 g_min D ω s + ω²)/(s² + 2 D ω s + ω²)`` (Tustin at ω), SVF."""
    A, B, rows, k = svf_coefficients(omega, damping, dt)
    kk = k * (1.0 - depth)
    c, d = rows['band']
    return DiscreteSection(A, B, -kk * c, 1.0 - kk * d, dt)


def svf_highpass(omega, damping, dt) -> DiscreteSection:
    """Return the high-pass ``s²/(s² + 2 D ω s + ω²)`` in SVF coordinates."""
    A, B, rows, _ = svf_coefficients(omega, damping, dt)
    return DiscreteSection(A, B, *rows['high'], dt)


def svf_rotated_bandpass(omega, damping, theta, dt) -> DiscreteSection:
    """Return the band-pass whose response at ``omega`` is exactly ``e^{jθ}`` (module doc)."""
    A, B, rows, k = svf_coefficients(omega, damping, dt)
    cb, db = rows['band']
    cq, dq = rows['high'] if theta >= 0 else rows['low']
    c, s = math.cos(theta), abs(math.sin(theta))
    return DiscreteSection(A, B, k * (c * cb + s * cq), k * (c * db + s * dq), dt)


def section_response(sec: DiscreteSection, omega: float) -> complex:
    """Return ``H(e^{jωT})`` of a section (scalar)."""
    z = cmath.exp(1j * omega * sec.dt)
    n = sec.n_states
    return complex(sec.C @ np.linalg.solve(z * np.eye(n) - sec.A, sec.B.astype(complex)) + sec.D)


def mode_residue(plant, scale, mode: int) -> complex:
    """
    Return the residue of structural pole ``mode`` of ``u → a_m`` (1/s² · m/s² per N·m).

    For ``plant`` with its resonance and anti-resonance frequencies multiplied by ``scale``
    (one factor per element), including the actuator lag and a half-sample ZOH delay.
    """
    wp = [float(w) * float(k) for w, k in zip(plant.resonance_omegas, scale)]
    wz = [float(w) * float(k) for w, k in zip(plant.antiresonance_omegas, scale)]
    dp, dz = plant.resonance_damping, plant.antiresonance_damping
    i = mode
    p = complex(-dp[i] * wp[i], wp[i] * math.sqrt(1 - dp[i] ** 2))

    def num(j):
        return p * p / wz[j] ** 2 + 2 * dz[j] * p / wz[j] + 1

    r = num(i) / (2 * p / wp[i] ** 2 + 2 * dp[i] / wp[i])
    for j in range(len(wp)):
        if j != i:
            r *= num(j) / (p * p / wp[j] ** 2 + 2 * dp[j] * p / wp[j] + 1)
    return r * p * p * _rigid(plant, p)


def _rigid(plant, s):
    rigid = plant.length / (plant.inertia_joint * s * s - plant.gravity_torque_gain)
    lag = 1.0 / (1.0 + s * plant.actuator_time_constant)
    return rigid * lag * np.exp(-s * plant.sample_period / 2)


def rigid_factor(plant):
    """Return ``f(s)``: ``u → a_m`` of ``plant`` with a rigid spine (rigid body, lag, delay)."""
    return lambda s: s * s * _rigid(plant, np.asarray(s))
