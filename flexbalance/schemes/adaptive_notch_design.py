"""
The self-tuning notch's linear design at given mode frequencies (:mod:`.pd_adaptive_notch`).

The notch cascades at the tracked (or prior) frequencies, one damping path per mode with its
band-pass phase set from the mode's residue (docs/ADAPTIVE_NOTCH.md), assembled into one
:class:`~.base.ControllerCore`; the first mode's damping term is kept apart so the scheme can
ramp its gain. :func:`design_stages` builds it in stages, so a retune spreads over samples.
"""

from __future__ import annotations

import cmath
import math

import numpy as np

from .base import ControllerCore, N_INPUTS
from .filters import cascade, check_filter_frequencies
from .modal_filters import (
    mode_residue,
    section_response,
    svf_highpass,
    svf_notch,
    svf_rotated_bandpass,
)
from ..model.linear import row_order_matrix


def design_stages(params, omegas, wide, damped, plant, dt, prior=(False,) * 3):
    """
    Build the linear core for notch/damping frequencies ``omegas`` (rad/s), staged.

    ``prior[i]``: mode i gets its prior notch (``prior_notch_damping``); else ``wide[i]``: its
    wide notch, else its narrow one; ``damped[i]``: its damping path is in the output
    (for modes ≥ 2; the first mode's path is returned apart, per unit gain, for the ramp).
    A generator that yields between cascades and returns ``(core, c_d, d_d)``: ``core`` with
    the damping of modes ≥ 2, ``u_d = g c_d x + g d_d v`` the first mode's damping term.

    State order: ``[x_φ, x_ω, x_F1, x_F2, …]`` (notch cascades, then one damping path per mode
    with ``damping_gain > 0``); all SVF states, the layout independent of ``omegas``.
    """
    check_filter_frequencies('notch_omega (estimate)', omegas, dt)
    widths = [
        pd if p else (wd if w else nd)
        for p, w, nd, wd, pd in zip(
            prior, wide, params.notch_damping, params.wide_notch_damping,
            params.prior_notch_damping,
        )
    ]
    N = cascade([svf_notch(w, d, params.notch_depth, dt) for w, d in zip(omegas, widths)])
    sign = params.acceleration_sign
    scale = np.asarray(omegas) / np.asarray(params.notch_omega)
    paths = []
    for i, g in enumerate(params.damping_gain):
        if g <= 0:
            continue
        yield
        secs = [svf_highpass(params.damping_highpass, 1 / math.sqrt(2), dt)] + [
            svf_notch(w, params.damping_notch_damping, 0.0, dt)
            for j, w in enumerate(omegas)
            if j != i
        ]
        pre = np.prod([section_response(sec, omegas[i]) for sec in secs])
        yield
        R = sign * mode_residue(plant, scale, i)
        theta = math.pi - cmath.phase(R) - cmath.phase(pre)
        theta += math.radians(params.damping_phase_offset_deg[i])
        theta = math.remainder(theta, 2 * math.pi)
        secs.append(svf_rotated_bandpass(omegas[i], params.damping_width[i], theta, dt))
        gain = 1.0 if i == 0 else (g if damped[i] else 0.0)
        paths.append((i, gain, cascade(secs)))
    yield
    n = N.n_states
    m = sum(F.n_states for _, _, F in paths)
    A = np.zeros((2 * n + m, 2 * n + m))
    B = np.zeros((2 * n + m, N_INPUTS))
    A[:n, :n] = A[n: 2 * n, n: 2 * n] = N.A
    B[:n, 0] = B[n: 2 * n, 1] = N.B
    k_p, k_d = params.k_p, params.k_d
    C = np.concatenate([-k_p * N.C, -k_d * N.C, np.zeros(m)])
    D = np.array([-k_p * N.D, -k_d * N.D, -sign * params.k_a, k_p, k_d])
    c_d, d_d = np.zeros(2 * n + m), np.zeros(N_INPUTS)
    o = 2 * n
    for i, gain, F in paths:
        q = F.n_states
        A[o: o + q, o: o + q] = F.A
        B[o: o + q, 2] = sign * F.B
        c, d = (c_d, d_d) if i == 0 else (C, D)
        c[o: o + q] += gain * F.C
        d[2] += gain * sign * F.D
        o += q
    C_g = np.concatenate([N.C, np.zeros(n + m)])
    D_g = np.array([N.D, 0.0, 0.0, 0.0, 0.0])
    return ControllerCore(A, B, C, D, C_g, D_g, np.zeros(2 * n + m)), c_d, d_d


def adaptive_parts(params, omegas, plant, dt, wide=(False,) * 3, damped=(True,) * 3,
                   prior=(False,) * 3):
    """Return ``(core, c_d, d_d)`` at ``omegas`` in one call (see :func:`design_stages`)."""
    gen = design_stages(
        params, tuple(omegas), tuple(wide), tuple(damped), plant, dt, tuple(prior)
    )
    while True:
        try:
            next(gen)
        except StopIteration as done:
            return done.value


def with_damping(core: ControllerCore, c_d, d_d, gain: float) -> ControllerCore:
    """Return ``core`` with the damping term ``gain·(c_d x + d_d v)`` added to its output."""
    return ControllerCore(
        core.A, core.B, core.C + gain * c_d, core.D + gain * d_d, core.C_g, core.D_g, core.E,
        core.gravity_compensation,
    )


def adaptive_core(params, omegas, plant, dt, gain=None, **modes) -> ControllerCore:
    """Return the full core at ``omegas`` with first-mode damping gain ``gain`` (default g_1)."""
    core, c_d, d_d = adaptive_parts(params, omegas, plant, dt, **modes)
    return with_damping(core, c_d, d_d, params.damping_gain[0] if gain is None else gain)


def work_matrix(core: ControllerCore, c_d, d_d) -> np.ndarray:
    """Return ``M`` with ``z M = [p⁺, u_lin, g, u_d/g_1]`` for ``z = [p, v, u_prev]`` (E = 0)."""
    rows_p = np.hstack([core.A.T, core.C[:, None], core.C_g[:, None], c_d[:, None]])
    rows_v = np.hstack([core.B.T, core.D[:, None], core.D_g[:, None], d_d[:, None]])
    row_u = np.zeros((1, rows_p.shape[1]))
    return row_order_matrix(np.vstack([rows_p, rows_v, row_u]))  # as the base engine's


__all__ = ['adaptive_core', 'adaptive_parts', 'design_stages', 'with_damping', 'work_matrix']
