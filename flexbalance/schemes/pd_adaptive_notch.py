"""
Self-tuning notch schemes.

PD+ with notches that follow the identified resonances, plus modal damping of the first resonance
at the identified frequency (issue 7).

``pd_adaptive_notch`` (and ``pd_adaptive_notch_daf``, the same with ``− K_A s a_m`` on the raw
acceleration, i.e. the adaptive option of ``pd_notch_daf``).  With the current estimates
``ω̂_i = 2π f̂_i`` of :class:`~flexbalance.estimation.ResonanceTracker` (fed with the raw
``s·a_m``, before any filter)::

    φ_f  = N(ω̂) φ_m,   φ̇_f = N(ω̂) φ̇_m           N = Π_i notch(ω̂_i, D_N,i, g_min)
    u_d  = g_d · F(ω̂) (s a_m)                     F = damping path (below)
    u    = K_D (φ̇_des − φ̇_f) + K_P (φ_des − φ_f) − K_A s a_m + u_d − m g l sin(φ_f)

Damping path: ``F = B_θ(ω̂_1, D_f) · N(ω̂_2) N(ω̂_3) · HP(ω_hp)``: a 2nd-order high-pass (keeps
the pendulum band and the a_m feedthrough of the disturbance out), notches at the 2nd and 3rd
resonances (leaves those peaks as they are) and a phase-rotated band-pass at ω̂_1 whose
response there is ``e^{jθ}`` (unit gain)::

    B_θ = cos θ · (2D_f · band) + |sin θ| · (2D_f · high   if θ ≥ 0,   2D_f · low  otherwise)

``θ = π − arg R(ω̂_1) − arg[N(ω̂_2)N(ω̂_3)HP](jω̂_1) + θ_offset``, with ``R`` the residue of the
first structural pole in the path ``u → s a_m`` of the linear plant whose resonances and
anti-resonances are scaled to the estimates (actuator lag, rigid pendulum, half-sample ZOH
delay).  By first-order perturbation the closed-loop pole then moves by ``g_d R e^{jθ}``
(real and negative for θ_offset = 0): damping is added, the frequency stays.

Why the damping path: following the resonances with notches alone cannot lower the first
|G_d| peak — an aligned notch hides the mode from PD+ and leaves it at the structure's own
1.5 % damping (aligned notches on the −20 % variant give −85.1 dB, the fixed nominal notch
−86.1 dB; docs/ADAPTIVE_NOTCH.md).  The identified frequency is what makes a narrow, correctly
phased damping filter possible.

Every 2nd-order section is a trapezoidal (Tustin, pre-warped) state-variable filter with states
``(ic1, ic2)`` (A. Simper's TPT SVF): ``g = tan(ωT/2)``, ``k = 2D``,
``a1 = 1/(1 + g(g + k))``, ``a2 = g a1``, ``a3 = g a2``::

    v1 = a1 ic1 + a2 (w − ic2)       band  (peak 1/k at ω)
    v2 = ic2 + a2 ic1 + a3 (w − ic2) low   (unit DC gain)
    ic1⁺ = 2 v1 − ic1,   ic2⁺ = 2 v2 − ic2
    notch = w − k (1 − g_min) v1,   high = w − k v1 − v2

Its transfer function equals :func:`filters.notch_section` exactly, but its state is
meaningful for any (ω, D): for a slowly varying input ``ic2 ≈ w`` and ``ic1 ≈ 0`` whatever
the coefficients, so retuning moves no state and causes no torque step (a canonical-form
state scales with 1/(ω²T²) and does).  Retuning is further rate-limited by the tracker
(``max_retune_rate``, relative per second) to stay well inside what the notches follow:
``max_retune_rate ≤ ½ D_N,1² ω_1`` (the frequency moves less than half a notch half-width per
notch time constant 1/(D_N ω)).

Cost per sample: the engine's one product plus the tracker's per-sample work (an addition,
a few attribute tests).  A retune writes only what changes — the 2×2 SVF blocks, their cascade
couplings, input rows and output columns, from closed-form coefficients — into a spare work
matrix in three stages and swaps the buffers (no matrix assembly, no ControllerCore: the
analysis core is rebuilt from the work matrix on demand).
"""

from __future__ import annotations

import cmath
from dataclasses import dataclass
import math

import numpy as np

from .base import ControllerCore, N_INPUTS, NonFiniteInputError, param, SchemeParameterError
from .filters import cascade, check_filter_frequencies, DiscreteSection
from .pd_notch import NOTCH_OMEGA, PdNotch, PdNotchDafParameters
from ..estimation.resonance_tracker import ResonanceTracker, TrackerSettings


# ---- state-variable filter sections ----------------------------------------------------------
def svf_coefficients(omega: float, damping: float, dt: float):
    """
    ``(A (2,2), B (2,), rows)`` of the TPT SVF at ``omega`` (rad/s).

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
    """
    Notch ``(s² + 2 g_min D ω s + ω²)/(s² + 2 D ω s + ω²)`` (Tustin pre-warped at ω) in SVF
    coordinates.
    """
    A, B, rows, k = svf_coefficients(omega, damping, dt)
    kk = k * (1.0 - depth)
    c, d = rows['band']
    return DiscreteSection(A, B, -kk * c, 1.0 - kk * d, dt)


def svf_highpass(omega, damping, dt) -> DiscreteSection:
    """High-pass ``s²/(s² + 2 D ω s + ω²)`` in SVF coordinates."""
    A, B, rows, _ = svf_coefficients(omega, damping, dt)
    return DiscreteSection(A, B, *rows['high'], dt)


def svf_rotated_bandpass(omega, damping, theta, dt) -> DiscreteSection:
    """Band-pass whose response at ``omega`` is exactly ``e^{jθ}`` (see module docstring)."""
    A, B, rows, k = svf_coefficients(omega, damping, dt)
    cb, db = rows['band']
    cq, dq = rows['high'] if theta >= 0 else rows['low']
    c, s = math.cos(theta), abs(math.sin(theta))
    return DiscreteSection(A, B, k * (c * cb + s * cq), k * (c * db + s * dq), dt)


def section_response(sec: DiscreteSection, omega: float) -> complex:
    """``H(e^{jωT})`` of a section (scalar)."""
    z = cmath.exp(1j * omega * sec.dt)
    n = sec.n_states
    return complex(sec.C @ np.linalg.solve(z * np.eye(n) - sec.A, sec.B.astype(complex)) + sec.D)


def first_mode_residue(plant, scale) -> complex:
    """
    Residue of the first structural pole of ``u → a_m`` for ``plant`` with its resonance and
    anti-resonance frequencies multiplied by ``scale`` (3 factors), including the actuator
    lag and a half-sample ZOH delay (1/s² · m/s² per N·m).
    """
    wp = [float(w) * float(k) for w, k in zip(plant.resonance_omegas, scale)]
    wz = [float(w) * float(k) for w, k in zip(plant.antiresonance_omegas, scale)]
    dp, dz = plant.resonance_damping, plant.antiresonance_damping
    p1 = complex(-dp[0] * wp[0], wp[0] * math.sqrt(1 - dp[0] ** 2))
    num = lambda s, i: s * s / wz[i] ** 2 + 2 * dz[i] * s / wz[i] + 1  # noqa: E731
    den = lambda s, i: s * s / wp[i] ** 2 + 2 * dp[i] * s / wp[i] + 1  # noqa: E731
    r = num(p1, 0) / (2 * p1 / wp[0] ** 2 + 2 * dp[0] / wp[0])
    for i in range(1, len(wp)):
        r *= num(p1, i) / den(p1, i)
    rigid = 1.0 / (plant.inertia_joint * p1 * p1 - plant.gravity_torque_gain)
    lag = 1.0 / (1.0 + p1 * plant.actuator_time_constant)
    return plant.length * p1 * p1 * r * rigid * lag * cmath.exp(-p1 * plant.sample_period / 2)


# ---- parameters ------------------------------------------------------------------------------
@dataclass(frozen=True)
class PdAdaptiveNotchParameters(PdNotchDafParameters):
    k_p: float = param(
        4000.0,
        'N·m/rad',
        'proportional gain on the filtered angle error',
        minimum=0.0,
        maximum=1.0e5,
        tunable=True,
        tune_bounds=(500.0, 30000.0),
        tune_scale='log',
    )
    k_d: float = param(
        750.0,
        'N·m·s/rad',
        'derivative gain on the filtered rate error',
        minimum=0.0,
        maximum=1.0e4,
        tunable=True,
        tune_bounds=(50.0, 5000.0),
        tune_scale='log',
    )
    k_a: float = param(
        0.0,
        'N·m·s²/m',
        'gain of the negative feedback of the unfiltered s·a_m '
        '(0: pd_adaptive_notch; > 0: the adaptive pd_notch_daf)',
        minimum=0.0,
        maximum=1.0e3,
    )
    acceleration_sign: float = param(
        -1.0,
        '1',
        'sign s of a_m used by the scheme (s·a_m), as in pd_daf (docs/schemes_filters.md)',
        minimum=-1.0,
        maximum=1.0,
    )
    notch_omega: tuple = param(  # the tracker's start: the identified resonances, not tuned
        NOTCH_OMEGA,
        'rad/s',
        'notch frequencies ω_N (< π/T_s)',
        minimum=0.0,
        exclusive_minimum=True,
    )
    notch_damping: tuple = param(
        (0.1, 0.15, 0.15),
        '1',
        'notch damping ratios D_N (width)',
        minimum=0.0,
        maximum=10.0,
        exclusive_minimum=True,
        tunable=True,
        tune_bounds=(0.03, 1.0),
        tune_scale='log',
    )
    adaptation_enabled: bool = param(
        True,
        '',
        'notches and damping filter follow the estimates '
        '(false: they slew back to notch_omega; estimation continues)',
    )
    damping_gain: float = param(
        40.0,
        'N·m·s²/m',
        'g_d, gain of the first-mode damping filter on s·a_m (0: pure adaptive notch)',
        minimum=0.0,
        maximum=1.0e3,
        tunable=True,
        tune_bounds=(0.0, 150.0),
    )
    damping_width: float = param(
        0.15, '1', 'D_f, damping ratio of the damping band-pass', minimum=0.01, maximum=2.0,
        tunable=True, tune_bounds=(0.03, 1.0), tune_scale='log',
    )
    damping_phase_offset_deg: float = param(
        -15.0,
        'deg',
        'θ_offset added to the model-based phase of the damping filter',
        minimum=-90.0,
        maximum=90.0,
        tunable=True,
        tune_bounds=(-60.0, 60.0),
    )
    damping_highpass: float = param(
        40.0, 'rad/s', "corner ω_hp of the damping path's high-pass", minimum=1.0, maximum=1000.0,
        tunable=True, tune_bounds=(10.0, 300.0), tune_scale='log',
    )
    damping_notch_damping: float = param(
        0.25,
        '1',
        "D of the damping path's notches at the 2nd and 3rd resonance",
        minimum=0.01,
        maximum=2.0,
    )
    max_retune_rate: float = param(
        0.3,
        '1/s',
        'largest relative change of the notch frequencies per second',
        minimum=0.01,
        maximum=5.0,
    )
    retune_tolerance: float = param(
        0.005, '1', 'relative frequency change that triggers a retune', minimum=1e-5, maximum=0.1
    )
    estimator_fft_size: int = param(
        256, 'samples', 'periodogram length at the decimated rate', minimum=16, maximum=4096
    )
    estimator_decimation: int = param(
        20, 'samples', 'raw samples per decimated sample', minimum=1, maximum=100
    )
    estimator_averaging: float = param(
        0.2, '1', 'weight of a new frame in the averaged spectrum', minimum=0.001, maximum=1.0
    )
    confidence_low_db: float = param(
        6.0, 'dB', 'peak over floor giving confidence 0', minimum=0.0, maximum=60.0
    )
    confidence_high_db: float = param(
        12.0,
        'dB',
        'peak over floor giving confidence 1 (adaptation needs confidence ≥ 0.5)',
        minimum=0.0,
        maximum=80.0,
    )

    def check(self):
        super().check()
        if not self.confidence_low_db < self.confidence_high_db:
            raise SchemeParameterError('confidence_high_db: must exceed confidence_low_db')
        n = int(self.estimator_fft_size)
        if n != self.estimator_fft_size or n & (n - 1):
            raise SchemeParameterError(
                f'estimator_fft_size: must be a power of two, got {self.estimator_fft_size}'
            )
        if int(self.estimator_decimation) != self.estimator_decimation:
            raise SchemeParameterError('estimator_decimation: must be an integer')
        if sorted(self.notch_omega) != list(self.notch_omega):
            raise SchemeParameterError('notch_omega: must be increasing (mode order)')

    def tracker_settings(self) -> TrackerSettings:
        return TrackerSettings(
            decimation=int(self.estimator_decimation),
            fft_size=int(self.estimator_fft_size),
            hop=int(self.estimator_fft_size) // 4,
            averaging=self.estimator_averaging,
            confidence_low_db=self.confidence_low_db,
            confidence_high_db=self.confidence_high_db,
            max_rate=self.max_retune_rate,
        )


def _adaptive_parts_staged(params, omegas, plant, dt):
    """
    The linear core for notch/damping frequencies ``omegas`` (rad/s, 3 values).

    With the damping output kept apart: ``(core_0, c_d (n,), d_d (5,))`` where ``core_0`` has no
    damping output and ``u_d = g_d (c_d x + d_d v)`` is the damping term per unit gain.

    State order: ``[x_φ (6), x_ω (6), x_damp (6, only if damping_gain > 0)]``, all SVF states.
    A generator: it yields between stages (so a retune spreads over samples) and returns the
    result (see :func:`adaptive_parts` for the one-call form).
    """
    check_filter_frequencies('notch_omega (estimate)', omegas, dt)
    N = cascade(
        [svf_notch(w, d, params.notch_depth, dt) for w, d in zip(omegas, params.notch_damping)]
    )
    n = N.n_states
    sign = params.acceleration_sign
    yield
    if params.damping_gain > 0:
        hp = svf_highpass(params.damping_highpass, 1 / math.sqrt(2), dt)
        secs = [hp] + [svf_notch(w, params.damping_notch_damping, 0.0, dt) for w in omegas[1:]]
        pre = 1.0 + 0j
        for sec in secs:
            pre *= section_response(sec, omegas[0])
        scale = np.asarray(omegas) / np.asarray(params.notch_omega)
        R = sign * first_mode_residue(plant, scale)  # the path u → s·a_m
        theta = (
            math.pi
            - cmath.phase(R)
            - cmath.phase(pre)
            + math.radians(params.damping_phase_offset_deg)
        )
        theta = math.remainder(theta, 2 * math.pi)
        secs.append(svf_rotated_bandpass(omegas[0], params.damping_width, theta, dt))
        yield
        F = cascade(secs)
    else:
        F = DiscreteSection(np.zeros((0, 0)), np.zeros(0), np.zeros(0), 0.0, dt)
    m = F.n_states
    yield
    A = np.zeros((2 * n + m, 2 * n + m))
    B = np.zeros((2 * n + m, N_INPUTS))
    A[:n, :n] = N.A
    A[n: 2 * n, n: 2 * n] = N.A
    A[2 * n:, 2 * n:] = F.A
    B[:n, 0] = N.B
    B[n: 2 * n, 1] = N.B
    B[2 * n:, 2] = sign * F.B
    k_p, k_d = params.k_p, params.k_d
    C = np.concatenate([-k_p * N.C, -k_d * N.C, np.zeros(m)])
    D = np.array([-k_p * N.D, -k_d * N.D, -sign * params.k_a, k_p, k_d])
    C_g = np.concatenate([N.C, np.zeros(n + m)])
    D_g = np.array([N.D, 0.0, 0.0, 0.0, 0.0])
    c_d = np.concatenate([np.zeros(2 * n), F.C])
    d_d = np.array([0.0, 0.0, sign * F.D, 0.0, 0.0])
    return ControllerCore(A, B, C, D, C_g, D_g, np.zeros(2 * n + m)), c_d, d_d


def adaptive_parts(params: PdAdaptiveNotchParameters, omegas, plant, dt):
    """``(core_0, c_d, d_d)`` at ``omegas`` in one call (see :func:`_adaptive_parts_staged`)."""
    gen = _adaptive_parts_staged(params, omegas, plant, dt)
    while True:
        try:
            next(gen)
        except StopIteration as done:
            return done.value


def with_damping(core: ControllerCore, c_d, d_d, gain: float) -> ControllerCore:
    """``core`` with the damping term ``gain·(c_d x + d_d v)`` added to its output."""
    return ControllerCore(
        core.A,
        core.B,
        core.C + gain * c_d,
        core.D + gain * d_d,
        core.C_g,
        core.D_g,
        core.E,
        core.gravity_compensation,
    )


def adaptive_core(params, omegas, plant, dt, gain=None) -> ControllerCore:
    """The full core at ``omegas`` with damping gain ``gain`` (default ``damping_gain``)."""
    core, c_d, d_d = adaptive_parts(params, omegas, plant, dt)
    return with_damping(core, c_d, d_d, params.damping_gain if gain is None else gain)


def work_matrix(core: ControllerCore, c_d, d_d) -> np.ndarray:
    """``M`` with ``z M = [p⁺, u_lin, g, u_d/g_d]`` for ``z = [p, v, u_prev]`` (E = 0 here)."""
    rows_p = np.hstack([core.A.T, core.C[:, None], core.C_g[:, None], c_d[:, None]])
    rows_v = np.hstack([core.B.T, core.D[:, None], core.D_g[:, None], d_d[:, None]])
    row_u = np.zeros((1, rows_p.shape[1]))
    return np.ascontiguousarray(np.vstack([rows_p, rows_v, row_u]))


# ---- in-place retune (closed-form coefficients, no matrix assembly) -------------------------
def _svf_rows(omega, damping, dt):
    """
    Scalar TPT SVF coefficients.

    ``(A, B, band, low, high, k)`` as Python floats, with ``A`` a 2×2 nested list and each output a
    ``((c1, c2), d)`` pair (as in :func:`svf_coefficients`).
    """
    g = math.tan(omega * dt / 2.0)
    k = 2.0 * damping
    a1 = 1.0 / (1.0 + g * (g + k))
    a2 = g * a1
    a3 = g * a2
    A = [[2 * a1 - 1, -2 * a2], [2 * a2, 1 - 2 * a3]]
    B = (2 * a2, 2 * a3)
    band = ((a1, -a2), a2)
    low = ((a2, 1 - a3), a3)
    high = ((-k * a1 - a2, k * a2 - 1 + a3), 1 - k * a2 - a3)
    return A, B, band, low, high, k


def _notch_rows(omega, damping, depth, dt):
    A, B, band, _, _, k = _svf_rows(omega, damping, dt)
    kk = k * (1.0 - depth)
    (c1, c2), d = band
    return A, B, (-kk * c1, -kk * c2), 1.0 - kk * d


def _rotated_rows(omega, damping, theta, dt):
    A, B, band, low, high, k = _svf_rows(omega, damping, dt)
    (cb, db) = band
    (cq, dq) = high if theta >= 0 else low
    c, s = math.cos(theta), abs(math.sin(theta))
    return A, B, (k * (c * cb[0] + s * cq[0]), k * (c * cb[1] + s * cq[1])), k * (c * db + s * dq)


def _cascade_rows(sections):
    """
    Series connection of 2-state sections ``(A, B, C, D)`` (as :func:`filters.cascade`) in
    plain floats: ``(A n×n nested list, B, C, D)``.
    """
    n = 2 * len(sections)
    A = [[0.0] * n for _ in range(n)]
    B, C, D = [], [], 1.0
    for i, (Ai, Bi, Ci, Di) in enumerate(sections):
        r = 2 * i
        for a in range(2):
            row = A[r + a]
            for j, cj in enumerate(C):  # input of section i = C x_prev + D w
                row[j] = Bi[a] * cj
            row[r] = Ai[a][0]
            row[r + 1] = Ai[a][1]
        B = B + [Bi[0] * D, Bi[1] * D]
        C = [Di * cj for cj in C] + [Ci[0], Ci[1]]
        D = Di * D
    return A, B, C, D


def _tustin_response(kind, omega, damping, nu):
    """
    Continuous prototype at ``s = jν`` (ν = warped frequency).

    A Tustin section pre-warped at ``omega`` responds at Ω as the prototype at ``ν = ω
    tan(ΩT/2)/tan(ωT/2)``.
    """
    den = complex(omega * omega - nu * nu, 2 * damping * omega * nu)
    return (-nu * nu if kind == 'high' else omega * omega - nu * nu) / den


def damping_phase(params, omegas, plant, dt) -> float:
    """θ of the damping band-pass at ``omegas`` (module docstring), closed form."""
    w1 = omegas[0]
    t1 = math.tan(w1 * dt / 2)
    hp_w = params.damping_highpass
    pre = _tustin_response('high', hp_w, 1 / math.sqrt(2), hp_w * t1 / math.tan(hp_w * dt / 2))
    for w in omegas[1:]:
        pre *= _tustin_response(
            'notch', w, params.damping_notch_damping, w * t1 / math.tan(w * dt / 2)
        )
    scale = [w / w0 for w, w0 in zip(omegas, params.notch_omega)]
    R = params.acceleration_sign * first_mode_residue(plant, scale)
    theta = (
        math.pi - cmath.phase(R) - cmath.phase(pre) + math.radians(params.damping_phase_offset_deg)
    )
    return math.remainder(theta, 2 * math.pi)


def _svf_high_rows(omega, dt):
    A, B, _, _, (c, d), _ = _svf_rows(omega, 1 / math.sqrt(2), dt)
    return A, B, c, d


def _write_cascade(M, casc, s0, inp, n_states, out_cols, in_gain=1.0):
    """
    Write a cascade (from :func:`_cascade_rows`) fed by input ``inp`` into the work matrix
    ``M`` (transposed layout, see :func:`work_matrix`) at states ``s0..``; ``out_cols`` lists
    ``(column, gain)`` receiving ``gain·(C x + D w)``.
    """
    A, B, C, D = casc
    n = len(B)
    M[s0: s0 + n, s0: s0 + n] = np.array(A).T
    M[n_states + inp, s0: s0 + n] = [in_gain * b for b in B]
    for col, gain in out_cols:
        M[s0: s0 + n, col] = [gain * c for c in C]
        M[n_states + inp, col] = gain * in_gain * D


# ---- the scheme ------------------------------------------------------------------------------
class PdAdaptiveNotch(PdNotch):
    """
    PD+ on notch-filtered (φ_m, φ̇_m) with notches and a first-mode damping filter that
    follow the online resonance estimate (see the module docstring).

    Supervision of the damping filter (it hides the mode it damps, so the mode is measured
    with the damping off): phases locked → moving → refining → locked, see
    :meth:`_supervise_frame`.  Without a confident peak (a well damped mode, weak excitation)
    the state and the estimate hold.  The gain multiplies a separate column of the work
    matrix, so ramping it costs nothing and moves no state.

    Runs one plant (measurement shape (3,)) or a batch (V, 3): a batch runs V independent
    copies (each with its own tracker), so each variant adapts to itself.
    """

    name = 'pd_adaptive_notch'
    description = 'PD+ with self-tuning notches and first-mode damping (online resonance tracking)'
    Parameters = PdAdaptiveNotchParameters
    presets = {
        # grid search over g_d, D_f, ω_hp, damping-path notches and PD gains on the analytic
        # closed loop at the aligned design, scored by the ±20 % frequency variants' first
        # peak and the nominal §4 measures against pd_notch "tuned" (docs/ADAPTIVE_NOTCH.md)
        'tuned': {},
        'notch_only': {'damping_gain': 0.0, 'k_p': 3000.0, 'k_d': 600.0},
    }
    default_preset = 'tuned'

    FOLLOW_CONFIDENCE = 0.5  # a refining peak this confident moves the target
    LOCK_CONFIDENCE = 0.5  # ... this confident and within LOCK_TOLERANCE of the notch locks
    LOCK_TOLERANCE = 0.01
    UNLOCK_CONFIDENCE = 0.5  # near peak (UNLOCK_TOLERANCE .. NOTCH_CLEARANCE away)
    FAR_CONFIDENCE = 0.5  # far peak (≥ NOTCH_CLEARANCE away: not the damped mode)
    UNLOCK_TOLERANCE = 0.025
    NOTCH_CLEARANCE = 0.08  # a peak this far from the notch is a moved mode: coarse jump
    REFINE_FRAMES = 5  # frames averaged (equal weights) before the target follows
    LOCK_FRAMES = 12  # frames averaged before locking (≈ 19 s of samples)
    DAMPING_RAMP_TIME = 1.0  # s, 0 → full damping gain
    RETUNE_PERIOD = 100  # samples between retune checks (10 Hz: ≤ 3 % steps at 0.3/s)

    def __init__(self, plant, params=None):
        self._omegas = None  # notch frequencies of the installed design (rad/s)
        self._tracker = None
        self._clones = None
        self._locked = True  # the nominal design is trusted until a peak says otherwise
        self._phase = 'locked'  # locked | moving | refining (see _supervise)
        self._gain_fraction = 1.0
        self._frames_seen = 0
        super().__init__(plant, params)

    # ---- design --------------------------------------------------------------------------
    def design(self, params: PdAdaptiveNotchParameters) -> ControllerCore:
        initial_hz = np.asarray(params.notch_omega) / (2 * math.pi)
        if (
            self._tracker is None
            or self._tracker.settings != params.tracker_settings()
            or not np.array_equal(self._tracker.initial_hz, initial_hz)
        ):
            self._tracker = ResonanceTracker(initial_hz, self.dt, params.tracker_settings())
            self._omegas = np.asarray(params.notch_omega, dtype=float)
            self._frames_seen = 0
            self._locked, self._phase, self._gain_fraction = True, 'locked', 1.0
            # the first mode's target is set by the supervisor (_supervise), not by the tracker
            self._tracker.accept_confidence[0] = math.inf
        core, self._c_d, self._d_d = adaptive_parts(
            params, tuple(self._omegas), self.plant, self.dt
        )
        return core

    def _install(self, params):
        super()._install(params)
        self._M = work_matrix(self.core, self._c_d, self._d_d)
        # retunes write the next design into this spare buffer, then swap (double buffering);
        # both buffers share every frequency-independent entry
        self._M_spare = self._M.copy()
        self._job = None
        self._retune_counter = self.RETUNE_PERIOD
        self._revision_seen = -1
        self._sign = params.acceleration_sign
        self._damping_now = self._gain_fraction * params.damping_gain
        self._update_transition()
        self._gain_step = self.dt / self.DAMPING_RAMP_TIME
        for c in self._clones or ():
            c._install_from_parent(params)

    def _install_from_parent(self, params):
        last_v = np.array(self._last_v)
        self._install(params)
        self._reinitialise(last_v, self.last_command)

    @property
    def core(self) -> ControllerCore:
        """
        The linear core (without the damping term) of the design in use.

        After an in-place retune it is rebuilt from the work matrix on first access (analysis,
        reset only).
        """
        if self._core is None:
            M, n = self._M, self._n
            self._core = ControllerCore(
                M[:n, :n].T,
                M[n: n + N_INPUTS, :n].T,
                M[:n, n],
                M[n: n + N_INPUTS, n],
                M[:n, n + 1],
                M[n: n + N_INPUTS, n + 1],
                np.zeros(n),
            )
            self._c_d = M[:n, n + 2].copy()
            self._d_d = M[n: n + N_INPUTS, n + 2].copy()
        return self._core

    @core.setter
    def core(self, value):
        self._core = value

    @property
    def damping_gain_in_use(self) -> float:
        """The damping gain g_d applied now (N·m·s²/m)."""
        return self._gain_fraction * self.params.damping_gain

    def _wanted_omegas(self):
        if self.params.adaptation_enabled:
            return 2 * math.pi * self._tracker.frequencies_hz
        return np.asarray(self.params.notch_omega)

    # ---- running -------------------------------------------------------------------------
    def reset(self, measurement, last_command=0.0, reference=(0.0, 0.0)):
        """Bumpless initialisation (see :meth:`Scheme.reset`); the estimates are kept."""
        y = np.asarray(measurement, dtype=float)
        if y.ndim == 2:
            V = y.shape[0]
            u = np.broadcast_to(np.asarray(last_command, dtype=float), (V,))
            r = np.broadcast_to(np.asarray(reference, dtype=float), (V, 2))
            if self._clones is None or len(self._clones) != V:
                self._clones = [type(self)(self.plant, self.params) for _ in range(V)]
            for c, yi, ui, ri in zip(self._clones, y, u, r):
                c.reset(yi, float(ui), ri)
            self.last_command = np.array(u, dtype=float)
            return self
        self._clones = None
        return super().reset(measurement, last_command, reference)

    def _output(self):
        w = self._z @ self._M
        n = self._n
        u = w[..., n] + self.damping_gain_in_use * w[..., n + 2]
        if self._gravity:
            u = u - self._mgl * np.sin(w[..., n + 1])
        return u + self._offset

    def step(self, measurement, reference=(0.0, 0.0)):
        """
        One sample (see :meth:`Scheme.step`).

        The command, then the tracker's per-sample work and at most one stage of pending analysis
        or retuning.
        """
        y = np.asarray(measurement, dtype=float)
        if y.ndim != 1:
            return self._step_clones(y, reference)
        z = self._z
        if y.shape != (3,) or z.ndim != 1:
            raise ValueError(f'measurement: expected shape {z.shape[:-1] + (3,)}, got {y.shape}')
        n = self._n
        z[n: n + 3] = y
        z[n + 3: n + 5] = reference
        w = z @ self._M
        u = float(w[n]) + self._damping_now * float(w[n + 2])
        if self._gravity:
            u -= self._mgl * math.sin(w[n + 1])
        u += self._offset
        if not math.isfinite(u):
            bad = z[n: n + 5].tolist()
            np.nan_to_num(z[n: n + 5], copy=False, nan=0.0, posinf=0.0, neginf=0.0)
            raise NonFiniteInputError(f'{self.name}: non-finite input {bad}; state kept')
        tmax = self._tmax
        u = min(max(u, -tmax), tmax)
        z[:n] = w[:n]
        z[n + 5] = u
        self._offset *= self._decay
        self.last_command = u
        # the tracker's per-sample accumulation inlined (y is finite here: u was) and the
        # supervision only when something is pending — this runs on every sample
        tr = self._tracker
        tr._acc += self._sign * float(y[2])
        tr._count += 1
        if tr._count >= tr._decimation:
            tr._decimated()
        if (
            tr._job is not None
            or self._job is not None
            or self._transition
            or tr.revision != self._revision_seen
        ):
            self._adapt_pending()
        return u

    def _adapt_pending(self):
        """
        At most one stage of frame analysis or retuning, the retune check when the estimates moved.

        And the ramp/phase logic while something is changing.
        """
        tr = self._tracker
        if tr._job is not None:
            tr.work()
            if tr._job is None and tr.frames != self._frames_seen:
                self._frames_seen = tr.frames
                self._supervise()
        elif self._job is not None:
            try:
                next(self._job)
            except StopIteration:
                self._job = None
        elif tr.revision != self._revision_seen:
            # the estimates (or the switch) changed: check at most every RETUNE_PERIOD samples
            self._retune_counter -= 1
            if self._retune_counter <= 0:
                self._retune_check()
        if self._transition:
            self._transition_step()

    def _retune_check(self):
        params = self.params
        tr = self._tracker
        self._retune_counter = self.RETUNE_PERIOD
        self._revision_seen = tr.revision
        want = self._wanted_omegas().tolist()
        tol = params.retune_tolerance
        if any(abs(w / o - 1.0) > tol for w, o in zip(want, self._omegas.tolist())):
            self._job = self._retune_job(want)

    def _update_transition(self):
        """Recompute whether the gain ramp or the moving phase needs per-sample attention."""
        target = 1.0 if (self._locked or not self.params.adaptation_enabled) else 0.0
        self._gain_target = target
        self._transition = self._gain_fraction != target or self._phase == 'moving'

    def _transition_step(self):
        params = self.params
        tr = self._tracker
        # damping gain ramps towards its supervised target (a scalar per sample)
        target = self._gain_target
        f = self._gain_fraction
        if f != target:
            self._gain_fraction = (
                min(f + self._gain_step, target)
                if target > f
                else max(f - self._gain_step, target)
            )
            self._damping_now = self._gain_fraction * params.damping_gain
        if (
            self._phase == 'moving'
            and self._gain_fraction == 0.0
            and self._job is None
            and abs(self._omegas[0] / (2 * math.pi * tr.target_hz[0]) - 1.0)
            <= params.retune_tolerance
        ):
            # damping off and the notch on the coarse estimate: measure the mode afresh with this
            # loop (frames taken with another loop show a peak pulled elsewhere), equal weights
            tr.forget_spectrum()
            tr.averaging_floor = 0.0
            self._frames_seen = 0
            self._phase = 'refining'
        self._update_transition()

    def _supervise(self):
        self._supervise_frame()
        self._update_transition()

    def _supervise_frame(self):
        """
        After each analysed frame: the first mode's target and the damping lock.

        Why this procedure: the closed-loop peak of s·a_m is the plant resonance only where the
        loop has (almost) no gain, i.e. with the notch on it.  With the notch ≥ 8 % away the PD
        loop pulls the peak 1–2 % down (−20 % side, analytic) and a mis-tuned damping filter
        up to 6 %; with the damping off and the notch within 6 % the pull is < 0.6 %, within
        3 % < 0.25 % (docs/ADAPTIVE_NOTCH.md).  And the peak of a 10 s average scatters by
        ≈ 1 %, so the lock waits for ≈ 19 s of data.

        locked: hold.  A peak more than UNLOCK_TOLERANCE from the estimate with confidence
          ≥ UNLOCK_CONFIDENCE, or NOTCH_CLEARANCE or more away with confidence ≥
          FAR_CONFIDENCE, unlocks (damping ramps to 0) → moving; a far peak becomes the
          (coarse) target at once.
        moving: once the damping is off and the notch on the target, the spectrum restarts
          (fresh window, equal-weight running mean) → refining (see :meth:`_adapt`).
        refining: from REFINE_FRAMES frames on, every peak with confidence ≥
          FOLLOW_CONFIDENCE becomes the target (the notch follows, the average goes on); from
          LOCK_FRAMES on, a peak with confidence ≥ LOCK_CONFIDENCE within LOCK_TOLERANCE of the
          notch locks (damping back on).  No confident peak:
          keep averaging, hold.
        """
        tr = self._tracker
        conf, meas, est = tr.confidence[0], tr.measured_hz[0], tr.frequencies_hz[0]
        if not (math.isfinite(meas) and tr.frames >= tr.settings.min_frames):
            return  # nothing trustworthy: hold
        if not self.params.adaptation_enabled:
            return
        _lo, _hi = tr._lo_hz[0], tr._hi_hz[0]
        if self._phase == 'locked':
            dev = abs(meas / est - 1.0)
            far = dev >= self.NOTCH_CLEARANCE
            if (far and conf >= self.FAR_CONFIDENCE) or (
                dev > self.UNLOCK_TOLERANCE and conf >= self.UNLOCK_CONFIDENCE
            ):
                self._locked = False  # the mode has moved away from the filter
                self._phase = 'moving'
                if far:  # clearly moved: jump there (coarse)
                    tr.set_target(0, meas)
        elif self._phase == 'refining':
            if tr.frames >= self.REFINE_FRAMES and conf >= self.FOLLOW_CONFIDENCE:
                tr.set_target(0, meas)
                notch_hz = self._omegas[0] / (2 * math.pi)
                if (
                    tr.frames >= self.LOCK_FRAMES
                    and conf >= self.LOCK_CONFIDENCE
                    and abs(meas / notch_hz - 1.0) <= self.LOCK_TOLERANCE
                ):
                    tr.averaging_floor = tr.settings.averaging
                    self._locked = True
                    self._phase = 'locked'

    def _step_clones(self, y, reference):
        if self._clones is None or y.shape != (len(self._clones), 3):
            raise ValueError(
                f'measurement: batch shape {y.shape}; call reset() with a batch first'
            )
        r = np.broadcast_to(np.asarray(reference, dtype=float), (y.shape[0], 2))
        u = np.array([c.step(yi, ri) for c, yi, ri in zip(self._clones, y, r)])
        self.last_command = u
        return u

    def _retune_job(self, omegas):
        """
        Retune to ``omegas`` (rad/s) in stages of a few µs each (one per sample).

        Closed-form SVF coefficients written in place into the spare work matrix — only the filter
        blocks, their input rows and output columns change — then the buffers are swapped.

        SVF states keep their meaning, so the state vector carries over unchanged (no torque
        step; tested).  Three stages: notch cascades (angle and rate paths) | damping path
        sections (phase θ from the model residue) | its cascade and the swap.
        """
        params = self.params
        omegas = tuple(float(w) for w in omegas)
        check_filter_frequencies('notch_omega (estimate)', omegas, self.dt)
        dt, n = self.dt, self._n
        M = self._M_spare
        notch = _cascade_rows(
            [
                _notch_rows(w, d, params.notch_depth, dt)
                for w, d in zip(omegas, params.notch_damping)
            ]
        )
        m_n = len(notch[1])
        u_col, g_col, d_col = n, n + 1, n + 2
        _write_cascade(M, notch, 0, 0, n, [(u_col, -params.k_p), (g_col, 1.0)])
        _write_cascade(M, notch, m_n, 1, n, [(u_col, -params.k_d)])
        yield
        if n > 2 * m_n:
            theta = damping_phase(params, omegas, self.plant, dt)
            secs = (
                [_svf_high_rows(params.damping_highpass, dt)]
                + [_notch_rows(w, params.damping_notch_damping, 0.0, dt) for w in omegas[1:]]
                + [_rotated_rows(omegas[0], params.damping_width, theta, dt)]
            )
            yield
            _write_cascade(
                M, _cascade_rows(secs), 2 * m_n, 2, n, [(d_col, 1.0)], params.acceleration_sign
            )
        if params is not self.params or self._M_spare is not M:
            return  # parameters changed meanwhile; drop this retune
        self._M, self._M_spare = M, self._M
        self._core = None  # rebuilt on demand from the work matrix
        self._omegas = np.array(omegas)

    # ---- interface for the node and the analysis -----------------------------------------
    @property
    def tracker(self) -> ResonanceTracker:
        return self._tracker

    @property
    def notch_omegas(self) -> np.ndarray:
        """Notch frequencies (rad/s) of the design in use."""
        return np.array(self._omegas)

    @property
    def clones(self):
        """The per-variant copies of a batch run (None for a single plant)."""
        return self._clones

    def set_adaptation(self, enabled: bool):
        """Switch adaptation on/off (same as ``set_parameters(adaptation_enabled=...)``)."""
        self.set_parameters(adaptation_enabled=bool(enabled))

    def set_parameters(self, **changes):
        """
        As :meth:`Scheme.set_parameters`; changing only ``adaptation_enabled`` redesigns nothing.

        The notches slew to the new target at the retune rate, bumplessly.
        """
        if set(changes) == {'adaptation_enabled'}:
            self.params = self.params.replace(**changes)
            self._revision_seen = -1  # forces a retune check
            self._update_transition()
            for c in self._clones or ():
                c.set_parameters(**changes)
            return
        super().set_parameters(**changes)

    def diagnostics(self) -> dict:
        """
        Estimates (Hz), confidence (0..1) and state of the adaptation, JSON-ready.

        Keys: ``adapting`` (bool, the parameter), ``estimates_hz`` (published tracker estimates,
        3), ``confidence`` (3), ``notch_hz`` (notches in use, 3), ``damping_locked`` (bool),
        ``damping_gain`` (in use, N·m·s²/m), ``measured_hz`` (last peaks, NaN if none),
        ``prominence_db``, ``frames``.  For a batch: a list of such dicts, one per variant.
        """
        if self._clones is not None:
            return [c.diagnostics() for c in self._clones]
        tr = self._tracker
        return {
            'adapting': bool(self.params.adaptation_enabled),
            'estimates_hz': tr.frequencies_hz.tolist(),
            'confidence': tr.confidence.tolist(),
            'notch_hz': (self._omegas / (2 * math.pi)).tolist(),
            'damping_locked': bool(self._locked),
            'damping_gain': float(self.damping_gain_in_use),
            'measured_hz': tr.measured_hz.tolist(),
            'prominence_db': tr.prominence_db.tolist(),
            'frames': int(tr.frames),
        }

    def linear_form(self):
        """The linear controller at the design in use (current estimate and damping gain)."""
        if self._clones is not None:
            raise ValueError('linear_form: a batch has one design per variant; use .clones[i]')
        core = with_damping(self.core, self._c_d, self._d_d, self.damping_gain_in_use)
        return core.linearised(self._mgl)


class PdAdaptiveNotchDaf(PdAdaptiveNotch):
    """``pd_notch_daf`` with the adaptive notches and damping: ``− K_A s a_m`` on the raw a_m."""

    name = 'pd_adaptive_notch_daf'
    description = (
        'PD+ with self-tuning notches, first-mode damping and direct acceleration feedback'
    )
    presets = {'tuned': {'k_a': 5.0}, 'notch_only': {'k_a': 5.0, 'damping_gain': 0.0}}
    default_preset = 'tuned'


__all__ = [
    'PdAdaptiveNotch',
    'PdAdaptiveNotchDaf',
    'PdAdaptiveNotchParameters',
    'adaptive_core',
    'adaptive_parts',
    'with_damping',
    'work_matrix',
    'svf_notch',
    'svf_highpass',
    'svf_rotated_bandpass',
    'first_mode_residue',
    'NOTCH_OMEGA',
]
