"""
Discrete second-order filter sections for the filter-based schemes (SPEC §2.3–2.5).

A continuous section

    G(s) = (b2 s² + b1 s + b0) / (s² + a1 s + a0)

is discretised with the bilinear (Tustin) substitution pre-warped at a frequency ``ω_w``
(rad/s),

    s = c (z − 1)/(z + 1),     c = ω_w / tan(ω_w T / 2),

which maps ``s = jω_w`` exactly onto ``z = e^{jω_w T}``: the discrete response at ``ω_w``
equals the continuous one (a notch zero stays exactly at ``ω_N``, a resonant filter has its
continuous gain at ``ω_f``).  At any other frequency ``Ω`` the discrete response equals the
continuous one at the warped frequency ``c·tan(ΩT/2)``.

Each section is realised as a 2-state discrete state space (controllable canonical form of the
normalised ``H(z) = (n0 z² + n1 z + n2)/(z² + d1 z + d2)``):

    x[k+1] = [[0, 1], [−d2, −d1]] x[k] + [0, 1]ᵀ w[k]
    y[k]   = [n2 − n0 d2,  n1 − n0 d1] x[k] + n0 w[k]

and sections are assembled in cascade (output of one feeds the next) or in parallel (common
input, outputs summed).  Everything here is SISO and returns plain numpy arrays
``(A (n, n), B (n,), C (n,), D float)``.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Sequence

import numpy as np

from .base import SchemeParameterError
from ..model.structure import series_connection


@dataclass(frozen=True)
class DiscreteSection:
    """
    A SISO discrete state space ``x⁺ = A x + B w,  y = C x + D w``.

    Shapes: A (n, n), B (n,), C (n,); D a float.  ``dt`` is the sample period in s.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: float
    dt: float

    def __post_init__(self):
        A = np.asarray(self.A, dtype=float)
        n = A.shape[0] if A.ndim == 2 else -1
        if A.shape != (n, n):
            raise ValueError(f'A: expected a square matrix, got shape {A.shape}')
        B = np.asarray(self.B, dtype=float).reshape(-1)
        C = np.asarray(self.C, dtype=float).reshape(-1)
        if B.shape != (n,) or C.shape != (n,):
            raise ValueError(f'B, C: expected shape ({n},), got {B.shape}, {C.shape}')
        object.__setattr__(self, 'A', A)
        object.__setattr__(self, 'B', B)
        object.__setattr__(self, 'C', C)
        object.__setattr__(self, 'D', float(self.D))

    @property
    def n_states(self) -> int:
        return self.A.shape[0]

    def frequency_response(self, omega) -> np.ndarray:
        """``H(e^{jωT}) = C (zI − A)⁻¹ B + D`` at angular frequencies ``omega`` (rad/s)."""
        return frequency_response(self, omega)


def prewarp_constant(omega_warp: float, dt: float) -> float:
    """Tustin constant ``c = ω_w / tan(ω_w T/2)`` (1/s); ``ω_w`` must be in (0, π/T)."""
    if not (0.0 < omega_warp < math.pi / dt):
        raise ValueError(
            f'omega_warp: must be in (0, π/T = {math.pi / dt:.6g}) rad/s, got {omega_warp}'
        )
    return omega_warp / math.tan(omega_warp * dt / 2.0)


def tustin_biquad(
    num: Sequence[float], den: Sequence[float], omega_warp: float, dt: float
) -> DiscreteSection:
    """
    Discretise ``(b2 s² + b1 s + b0)/(s² + a1 s + a0)`` by Tustin pre-warped at ``omega_warp``.

    Parameters
    ----------
    num : (b2, b1, b0)
        Numerator coefficients, highest power first.
    den : (1, a1, a0)
        Monic denominator coefficients (a leading coefficient ≠ 1 is divided out).
    omega_warp : float
        Pre-warping frequency ω_w, rad/s, 0 < ω_w < π/T.
    dt : float
        Sample period T, s.

    Returns
    -------
    DiscreteSection
        2-state controllable-canonical realisation (see module docstring).

    """
    b2, b1, b0 = (float(v) for v in num)
    a2, a1, a0 = (float(v) for v in den)
    if a2 == 0.0:
        raise ValueError(
            'den: the leading coefficient must be non-zero (a proper 2nd-order section)'
        )
    c = prewarp_constant(omega_warp, dt)
    c2 = c * c
    # (b2 s² + b1 s + b0)(z+1)² with s = c (z−1)/(z+1), collected in powers z², z¹, z⁰
    n = np.array([b2 * c2 + b1 * c + b0, 2.0 * (b0 - b2 * c2), b2 * c2 - b1 * c + b0])
    d = np.array([a2 * c2 + a1 * c + a0, 2.0 * (a0 - a2 * c2), a2 * c2 - a1 * c + a0])
    n = n / d[0]
    d = d / d[0]
    A = np.array([[0.0, 1.0], [-d[2], -d[1]]])
    B = np.array([0.0, 1.0])
    C = np.array([n[2] - n[0] * d[2], n[1] - n[0] * d[1]])
    return DiscreteSection(A, B, C, n[0], dt)


def notch_section(omega: float, damping: float, depth: float, dt: float) -> DiscreteSection:
    """
    Discrete notch ``(s² + 2 g D ω s + ω²)/(s² + 2 D ω s + ω²)``, pre-warped at ω.

    ``depth`` is ``g`` = |G_N(jω)| (0: infinite depth); unity gain at DC and at high frequency.
    """
    return tustin_biquad(
        (1.0, 2.0 * depth * damping * omega, omega**2),
        (1.0, 2.0 * damping * omega, omega**2),
        omega,
        dt,
    )


def lowpass_section(omega: float, damping: float, dt: float) -> DiscreteSection:
    """Discrete unity-DC-gain low-pass ``ω²/(s² + 2 D ω s + ω²)``, pre-warped at ω."""
    return tustin_biquad((0.0, 0.0, omega**2), (1.0, 2.0 * damping * omega, omega**2), omega, dt)


def scaled(section: DiscreteSection, gain: float) -> DiscreteSection:
    """``gain · H`` (the output scaled; the state is unchanged)."""
    return DiscreteSection(section.A, section.B, gain * section.C, gain * section.D, section.dt)


def cascade(sections: Sequence[DiscreteSection]) -> DiscreteSection:
    """
    Series connection ``H = H_m ⋯ H_2 H_1`` (section 1 sees the input), states stacked.

    With ``w_1 = w`` and ``w_{i+1} = y_i = C_i x_i + D_i w_i``, the block lower-triangular
    state matrix has ``A_ii = A_i`` and, below the diagonal, ``B_i`` times the map from the
    stacked state to ``w_i``.
    """
    sections = list(sections)
    if not sections:
        raise ValueError('cascade: need at least one section')
    dt = _common_dt(sections)
    A, B, C, D = series_connection((s.A, s.B, s.C, s.D) for s in sections)
    return DiscreteSection(A, B, C, D, dt)


def parallel(sections: Sequence[DiscreteSection]) -> DiscreteSection:
    """Parallel connection ``H = Σ H_i`` (common input, outputs summed), block-diagonal A."""
    sections = list(sections)
    if not sections:
        raise ValueError('parallel: need at least one section')
    dt = _common_dt(sections)
    n = sum(s.n_states for s in sections)
    A = np.zeros((n, n))
    i = 0
    for s in sections:
        A[i: i + s.n_states, i: i + s.n_states] = s.A
        i += s.n_states
    return DiscreteSection(
        A,
        np.concatenate([s.B for s in sections]),
        np.concatenate([s.C for s in sections]),
        sum(s.D for s in sections),
        dt,
    )


def frequency_response(section: DiscreteSection, omega) -> np.ndarray:
    """``H(e^{jωT}) = C (zI − A)⁻¹ B + D`` of a discrete section at ``omega`` (rad/s)."""
    omega = np.atleast_1d(np.asarray(omega, dtype=float))
    eye = np.eye(section.n_states)
    out = np.empty(omega.shape, dtype=complex)
    for k, w in enumerate(omega.flat):
        z = np.exp(1j * w * section.dt)
        out.flat[k] = section.C @ np.linalg.solve(z * eye - section.A, section.B) + section.D
    return out


def check_filter_frequencies(name: str, omegas: Sequence[float], dt: float):
    """
    Check that every filter frequency lies below the Nyquist frequency π/T (rad/s).

    Raises :class:`SchemeParameterError` naming ``name[i]`` otherwise: Tustin pre-warping is
    undefined there.
    """
    nyquist = math.pi / dt
    for i, w in enumerate(omegas):
        if not (0.0 < w < nyquist):
            raise SchemeParameterError(
                f'{name}[{i}]: must be in (0, π/T_s = {nyquist:.6g}) rad/s '
                f'for T_s = {dt} s, got {w}'
            )


def _common_dt(sections):
    dt = sections[0].dt
    for s in sections[1:]:
        if s.dt != dt:
            raise ValueError(f'sections have different sample periods: {dt} and {s.dt}')
    return dt
