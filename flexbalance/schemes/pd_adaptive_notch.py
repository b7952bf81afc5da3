"""Self-tuning notch schemes: PD+ with notches that follow the identified resonances, plus
modal damping of the first resonance at the identified frequency (issue 7).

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

Cost per sample: the engine's one product plus the tracker's per-sample work; a retune
(new matrices) is computed in stages over several samples and swapped in whole.
"""

from __future__ import annotations

import cmath
import math
from dataclasses import dataclass

import numpy as np

from ..estimation.resonance_tracker import ResonanceTracker, TrackerSettings
from .base import ControllerCore, N_INPUTS, NonFiniteInputError, SchemeParameterError, param
from .filters import DiscreteSection, cascade, check_filter_frequencies
from .pd_notch import NOTCH_OMEGA, PdNotchDafParameters, PdNotch


# ---- state-variable filter sections ----------------------------------------------------------
def svf_coefficients(omega: float, damping: float, dt: float):
    """``(A (2,2), B (2,), rows)`` of the TPT SVF at ``omega`` (rad/s); ``rows`` maps output name
    (band, low, high) to ``(C (2,), D)``; ``k = 2·damping``."""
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
    return A, B, {"band": band, "low": low, "high": high}, k


def svf_notch(omega, damping, depth, dt) -> DiscreteSection:
    """Notch ``(s² + 2 g_min D ω s + ω²)/(s² + 2 D ω s + ω²)`` (Tustin pre-warped at ω) in SVF
    coordinates."""
    A, B, rows, k = svf_coefficients(omega, damping, dt)
    kk = k * (1.0 - depth)
    c, d = rows["band"]
    return DiscreteSection(A, B, -kk * c, 1.0 - kk * d, dt)


def svf_highpass(omega, damping, dt) -> DiscreteSection:
    """High-pass ``s²/(s² + 2 D ω s + ω²)`` in SVF coordinates."""
    A, B, rows, _ = svf_coefficients(omega, damping, dt)
    return DiscreteSection(A, B, *rows["high"], dt)


def svf_rotated_bandpass(omega, damping, theta, dt) -> DiscreteSection:
    """Band-pass whose response at ``omega`` is exactly ``e^{jθ}`` (see module docstring)."""
    A, B, rows, k = svf_coefficients(omega, damping, dt)
    cb, db = rows["band"]
    cq, dq = rows["high"] if theta >= 0 else rows["low"]
    c, s = math.cos(theta), abs(math.sin(theta))
    return DiscreteSection(A, B, k * (c * cb + s * cq), k * (c * db + s * dq), dt)


def section_response(sec: DiscreteSection, omega: float) -> complex:
    """``H(e^{jωT})`` of a section (scalar)."""
    z = cmath.exp(1j * omega * sec.dt)
    n = sec.n_states
    return complex(sec.C @ np.linalg.solve(z * np.eye(n) - sec.A, sec.B.astype(complex)) + sec.D)


def first_mode_residue(plant, scale) -> complex:
    """Residue of the first structural pole of ``u → a_m`` for ``plant`` with its resonance and
    anti-resonance frequencies multiplied by ``scale`` (3 factors), including the actuator
    lag and a half-sample ZOH delay (1/s² · m/s² per N·m)."""
    wp = np.asarray(plant.resonance_omegas) * scale
    wz = np.asarray(plant.antiresonance_omegas) * scale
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
    k_p: float = param(4000.0, "N·m/rad", "proportional gain on the filtered angle error",
                       minimum=0.0, maximum=1.0e5)
    k_d: float = param(750.0, "N·m·s/rad", "derivative gain on the filtered rate error",
                       minimum=0.0, maximum=1.0e4)
    k_a: float = param(0.0, "N·m·s²/m", "gain of the negative feedback of the unfiltered s·a_m "
                       "(0: pd_adaptive_notch; > 0: the adaptive pd_notch_daf)",
                       minimum=0.0, maximum=1.0e3)
    acceleration_sign: float = param(-1.0, "1", "sign s of a_m used by the scheme (s·a_m), as in "
                                     "pd_daf (docs/schemes_filters.md)", minimum=-1.0, maximum=1.0)
    notch_damping: tuple = param((0.1, 0.15, 0.15), "1", "notch damping ratios D_N (width)",
                                 minimum=0.0, maximum=10.0, exclusive_minimum=True)
    adaptation_enabled: bool = param(True, "", "notches and damping filter follow the estimates "
                                     "(false: they slew back to notch_omega; estimation continues)")
    damping_gain: float = param(40.0, "N·m·s²/m", "g_d, gain of the first-mode damping filter "
                                "on s·a_m (0: pure adaptive notch)", minimum=0.0, maximum=1.0e3)
    damping_width: float = param(0.15, "1", "D_f, damping ratio of the damping band-pass",
                                 minimum=0.01, maximum=2.0)
    damping_phase_offset_deg: float = param(-15.0, "deg", "θ_offset added to the model-based "
                                            "phase of the damping filter", minimum=-90.0, maximum=90.0)
    damping_highpass: float = param(40.0, "rad/s", "corner ω_hp of the damping path's high-pass",
                                    minimum=1.0, maximum=1000.0)
    damping_notch_damping: float = param(0.15, "1", "D of the damping path's notches at the 2nd "
                                         "and 3rd resonance", minimum=0.01, maximum=2.0)
    max_retune_rate: float = param(0.3, "1/s", "largest relative change of the notch frequencies "
                                   "per second", minimum=0.01, maximum=5.0)
    retune_tolerance: float = param(0.005, "1", "relative frequency change that triggers a "
                                    "retune", minimum=1e-5, maximum=0.1)
    estimator_fft_size: int = param(256, "samples", "periodogram length at the decimated rate",
                                    minimum=16, maximum=4096)
    estimator_decimation: int = param(20, "samples", "raw samples per decimated sample",
                                      minimum=1, maximum=100)
    estimator_averaging: float = param(0.1, "1", "weight of a new frame in the averaged spectrum",
                                       minimum=0.001, maximum=1.0)
    confidence_low_db: float = param(6.0, "dB", "peak over floor giving confidence 0",
                                     minimum=0.0, maximum=60.0)
    confidence_high_db: float = param(12.0, "dB", "peak over floor giving confidence 1 "
                                      "(adaptation needs confidence ≥ 0.5)", minimum=0.0, maximum=80.0)

    def check(self):
        super().check()
        if not self.confidence_low_db < self.confidence_high_db:
            raise SchemeParameterError("confidence_high_db: must exceed confidence_low_db")
        n = int(self.estimator_fft_size)
        if n != self.estimator_fft_size or n & (n - 1):
            raise SchemeParameterError(f"estimator_fft_size: must be a power of two, got {self.estimator_fft_size}")
        if int(self.estimator_decimation) != self.estimator_decimation:
            raise SchemeParameterError("estimator_decimation: must be an integer")
        if sorted(self.notch_omega) != list(self.notch_omega):
            raise SchemeParameterError("notch_omega: must be increasing (mode order)")

    def tracker_settings(self) -> TrackerSettings:
        return TrackerSettings(decimation=int(self.estimator_decimation),
                               fft_size=int(self.estimator_fft_size),
                               hop=int(self.estimator_fft_size) // 8,
                               averaging=self.estimator_averaging,
                               confidence_low_db=self.confidence_low_db,
                               confidence_high_db=self.confidence_high_db,
                               max_rate=self.max_retune_rate)


def _adaptive_parts_staged(params, omegas, plant, dt):
    """The linear core for notch/damping frequencies ``omegas`` (rad/s, 3 values), with the
    damping output kept apart: ``(core_0, c_d (n,), d_d (5,))`` where ``core_0`` has no damping
    output and ``u_d = g_d (c_d x + d_d v)`` is the damping term per unit gain.

    State order: ``[x_φ (6), x_ω (6), x_damp (6, only if damping_gain > 0)]``, all SVF states.
    A generator: it yields between stages (so a retune spreads over samples) and returns the
    result (see :func:`adaptive_parts` for the one-call form).
    """
    check_filter_frequencies("notch_omega (estimate)", omegas, dt)
    N = cascade([svf_notch(w, d, params.notch_depth, dt)
                 for w, d in zip(omegas, params.notch_damping)])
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
        R = sign * first_mode_residue(plant, scale)     # the path u → s·a_m
        theta = math.pi - cmath.phase(R) - cmath.phase(pre) + math.radians(params.damping_phase_offset_deg)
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
    A[n:2 * n, n:2 * n] = N.A
    A[2 * n:, 2 * n:] = F.A
    B[:n, 0] = N.B
    B[n:2 * n, 1] = N.B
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
    return ControllerCore(core.A, core.B, core.C + gain * c_d, core.D + gain * d_d, core.C_g,
                          core.D_g, core.E, core.gravity_compensation)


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


# ---- the scheme ------------------------------------------------------------------------------
class PdAdaptiveNotch(PdNotch):
    """PD+ on notch-filtered (φ_m, φ̇_m) with notches and a first-mode damping filter that
    follow the online resonance estimate (see the module docstring).

    Supervision of the damping filter (it hides the mode it damps, so it must not be engaged
    while the estimate is still moving): the damping gain ramps (in ``DAMPING_RAMP_TIME``) to
    ``damping_gain`` once ``LOCK_FRAMES`` confident first-mode peaks in a row agree with the
    estimate within ``LOCK_TOLERANCE`` (confidence ≥ ``LOCK_CONFIDENCE``), and back to 0 when
    a peak with confidence ≥ ``UNLOCK_CONFIDENCE`` lies more than ``UNLOCK_TOLERANCE`` away.  Without a confident peak (a well damped mode, weak excitation)
    the state and the estimate hold.  The gain multiplies a separate column of the work
    matrix, so ramping it costs nothing and moves no state.

    Runs one plant (measurement shape (3,)) or a batch (V, 3): a batch runs V independent
    copies (each with its own tracker), so each variant adapts to itself.
    """

    name = "pd_adaptive_notch"
    description = "PD+ with self-tuning notches and first-mode damping (online resonance tracking)"
    Parameters = PdAdaptiveNotchParameters
    presets = {
        # grid search over g_d, D_f, ω_hp, damping-path notches and PD gains on the analytic
        # closed loop at the aligned design, scored by the ±20 % frequency variants' first
        # peak and the nominal §4 measures against pd_notch "tuned" (docs/ADAPTIVE_NOTCH.md)
        "tuned": {},
        "notch_only": {"damping_gain": 0.0, "k_p": 3000.0, "k_d": 600.0},
    }
    default_preset = "tuned"

    LOCK_FRAMES = 4
    LOCK_CONFIDENCE = 0.75
    LOCK_TOLERANCE = 0.01
    UNLOCK_CONFIDENCE = 0.25
    UNLOCK_TOLERANCE = 0.025
    NOTCH_CLEARANCE = 0.08
    DAMPING_RAMP_TIME = 1.0      # s, 0 → full damping gain
    RETUNE_PERIOD = 50           # samples between retune checks (20 Hz)

    def __init__(self, plant, params=None):
        self._omegas = None          # notch frequencies of the installed design (rad/s)
        self._tracker = None
        self._clones = None
        self._locked = True          # the nominal design is trusted until a peak says otherwise
        self._agree = 0
        self._gain_fraction = 1.0
        self._frames_seen = 0
        super().__init__(plant, params)

    # ---- design --------------------------------------------------------------------------
    def design(self, params: PdAdaptiveNotchParameters) -> ControllerCore:
        initial_hz = np.asarray(params.notch_omega) / (2 * math.pi)
        if self._tracker is None or self._tracker.settings != params.tracker_settings() or \
                not np.array_equal(self._tracker.initial_hz, initial_hz):
            self._tracker = ResonanceTracker(initial_hz, self.dt, params.tracker_settings())
            self._omegas = np.asarray(params.notch_omega, dtype=float)
            self._frames_seen = 0
            self._locked, self._agree, self._gain_fraction = True, 0, 1.0
            # the first mode's target is set by the supervisor (_supervise), not by the tracker
            self._tracker.accept_confidence[0] = math.inf
        core, self._c_d, self._d_d = adaptive_parts(params, tuple(self._omegas), self.plant, self.dt)
        return core

    def _install(self, params):
        super()._install(params)
        self._M = work_matrix(self.core, self._c_d, self._d_d)
        self._job = None
        self._retune_counter = self.RETUNE_PERIOD
        self._gain_step = self.dt / self.DAMPING_RAMP_TIME
        for c in self._clones or ():
            c._install_from_parent(params)

    def _install_from_parent(self, params):
        last_v = np.array(self._last_v)
        self._install(params)
        self._reinitialise(last_v, self.last_command)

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
        """One sample (see :meth:`Scheme.step`): the command, then the tracker's per-sample
        work and at most one stage of pending analysis or retuning."""
        y = np.asarray(measurement, dtype=float)
        if y.ndim != 1:
            return self._step_clones(y, reference)
        z = self._z
        if y.shape != (3,) or z.ndim != 1:
            raise ValueError(f"measurement: expected shape {z.shape[:-1] + (3,)}, got {y.shape}")
        n = self._n
        z[n:n + 3] = y
        z[n + 3:n + 5] = reference
        w = z @ self._M
        u = float(w[n]) + self._gain_fraction * self.params.damping_gain * float(w[n + 2])
        if self._gravity:
            u -= self._mgl * math.sin(w[n + 1])
        u += self._offset
        if not math.isfinite(u):
            bad = z[n:n + 5].tolist()
            np.nan_to_num(z[n:n + 5], copy=False, nan=0.0, posinf=0.0, neginf=0.0)
            raise NonFiniteInputError(f"{self.name}: non-finite input {bad}; state kept")
        tmax = self._tmax
        u = min(max(u, -tmax), tmax)
        z[:n] = w[:n]
        z[n + 5] = u
        self._offset *= self._decay
        self.last_command = u
        self._adapt(float(y[2]))
        return u

    def _adapt(self, a_m):
        params = self.params
        tr = self._tracker
        tr.update(params.acceleration_sign * a_m)
        if tr.work():
            if tr.frames != self._frames_seen and tr._job is None:
                self._frames_seen = tr.frames
                self._supervise()
        else:
            job = self._job
            if job is not None:
                try:
                    next(job)
                except StopIteration:
                    self._job = None
            else:
                self._retune_counter -= 1
                if self._retune_counter <= 0:
                    self._retune_counter = self.RETUNE_PERIOD
                    want = self._wanted_omegas()
                    if np.max(np.abs(want / self._omegas - 1.0)) > params.retune_tolerance:
                        self._job = self._retune_job(want)
        # damping gain ramps towards its supervised target (free: a scalar per sample)
        target = 1.0 if (self._locked or not params.adaptation_enabled) else 0.0
        f = self._gain_fraction
        if f != target:
            self._gain_fraction = min(f + self._gain_step, target) if target > f \
                else max(f - self._gain_step, target)
            if self._gain_fraction == 0.0 and not self._locked:
                # the damping is off: measure the mode with the notch-only loop from scratch
                # (frames taken with the mis-tuned damping show a pulled, biased peak)
                tr.forget_spectrum()
                self._frames_seen = 0

    def _supervise(self):
        """After each analysed frame: the first mode's target and the damping lock.

        Locked: hold; a peak (confidence ≥ UNLOCK_CONFIDENCE) more than UNLOCK_TOLERANCE from
        the estimate unlocks (the damping ramps to 0, then the spectrum restarts).
        Unlocked, damping off: a peak at least NOTCH_CLEARANCE away from the notch in use is
        measured with the notch out of its way — the loop barely pulls it — and becomes the
        target at once; a peak close to the notch is pulled towards the notch by the loop, so
        it only confirms: LOCK_FRAMES such peaks within LOCK_TOLERANCE of the estimate, with
        the notch arrived, lock (damping on).
        """
        tr = self._tracker
        conf, meas, est = tr.confidence[0], tr.measured_hz[0], tr.frequencies_hz[0]
        if not (math.isfinite(meas) and tr.frames >= tr.settings.min_frames):
            return                                   # nothing trustworthy: hold
        dev = abs(meas / est - 1.0)
        if self._locked:
            if dev > self.UNLOCK_TOLERANCE and conf >= self.UNLOCK_CONFIDENCE:
                self._locked = False                 # the mode has moved away from the filter
                self._agree = 0
            return
        if self._gain_fraction > 0.0 or not self.params.adaptation_enabled:
            return                                   # still ramping the damping down
        notch_hz = self._omegas[0] / (2 * math.pi)
        far = abs(meas / notch_hz - 1.0) >= self.NOTCH_CLEARANCE
        if (far and conf >= self.UNLOCK_CONFIDENCE) or \
                (not far and dev > self.LOCK_TOLERANCE and conf >= self.LOCK_CONFIDENCE):
            # far: measured with the notch out of the way; near: pulled towards the notch,
            # so it under-states the error and successive corrections approach the mode
            tr.target_hz[0] = min(max(meas, tr._lo_hz[0]), tr._hi_hz[0])
            self._agree = 0
        elif dev <= self.LOCK_TOLERANCE and conf >= self.LOCK_CONFIDENCE and \
                abs(notch_hz / tr.target_hz[0] - 1.0) <= self.params.retune_tolerance:
            self._agree += 1
            if self._agree >= self.LOCK_FRAMES:
                self._locked = True
        else:
            self._agree = 0
        if not self._locked and abs(tr.target_hz[0] / notch_hz - 1.0) <= self.params.retune_tolerance \
                and tr.frames >= 2 * tr.settings.min_frames and self._agree == 0 \
                and abs(meas / notch_hz - 1.0) < self.NOTCH_CLEARANCE:
            # arrived on a far measurement and the mode is now hidden near the notch: lock
            self._locked = True

    def _step_clones(self, y, reference):
        if self._clones is None or y.shape != (len(self._clones), 3):
            raise ValueError(f"measurement: batch shape {y.shape}; call reset() with a batch first")
        r = np.broadcast_to(np.asarray(reference, dtype=float), (y.shape[0], 2))
        u = np.array([c.step(yi, ri) for c, yi, ri in zip(self._clones, y, r)])
        self.last_command = u
        return u

    def _retune_job(self, omegas):
        """New design at ``omegas`` in stages (one per sample), swapped in whole at the end.

        SVF states keep their meaning, so the state vector carries over unchanged."""
        params = self.params
        omegas = tuple(float(w) for w in omegas)
        yield
        core, c_d, d_d = yield from _adaptive_parts_staged(params, omegas, self.plant, self.dt)
        yield
        M = work_matrix(core, c_d, d_d)
        yield
        if core.n_states != self._n or params is not self.params:
            return                      # parameters changed meanwhile; drop this retune
        self.core, self._c_d, self._d_d, self._M = core, c_d, d_d, M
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
        """As :meth:`Scheme.set_parameters`; changing only ``adaptation_enabled`` redesigns
        nothing: the notches slew to the new target at the retune rate, bumplessly."""
        if set(changes) == {"adaptation_enabled"}:
            self.params = self.params.replace(**changes)
            for c in self._clones or ():
                c.set_parameters(**changes)
            return
        super().set_parameters(**changes)

    def diagnostics(self) -> dict:
        """Estimates (Hz), confidence (0..1) and state of the adaptation, JSON-ready.

        Keys: ``adapting`` (bool, the parameter), ``estimates_hz`` (published tracker estimates,
        3), ``confidence`` (3), ``notch_hz`` (notches in use, 3), ``damping_locked`` (bool),
        ``damping_gain`` (in use, N·m·s²/m), ``measured_hz`` (last peaks, NaN if none),
        ``prominence_db``, ``frames``.  For a batch: a list of such dicts, one per variant.
        """
        if self._clones is not None:
            return [c.diagnostics() for c in self._clones]
        tr = self._tracker
        return {"adapting": bool(self.params.adaptation_enabled),
                "estimates_hz": tr.frequencies_hz.tolist(),
                "confidence": tr.confidence.tolist(),
                "notch_hz": (self._omegas / (2 * math.pi)).tolist(),
                "damping_locked": bool(self._locked),
                "damping_gain": float(self.damping_gain_in_use),
                "measured_hz": tr.measured_hz.tolist(),
                "prominence_db": tr.prominence_db.tolist(),
                "frames": int(tr.frames)}

    def linear_form(self):
        """The linear controller at the design in use (current estimate and damping gain)."""
        if self._clones is not None:
            raise ValueError("linear_form: a batch has one design per variant; use .clones[i]")
        core = with_damping(self.core, self._c_d, self._d_d, self.damping_gain_in_use)
        return core.linearised(self._mgl)


class PdAdaptiveNotchDaf(PdAdaptiveNotch):
    """``pd_notch_daf`` with the adaptive notches and damping: ``− K_A s a_m`` on the raw a_m."""

    name = "pd_adaptive_notch_daf"
    description = "PD+ with self-tuning notches, first-mode damping and direct acceleration feedback"
    presets = {"tuned": {"k_a": 5.0},
               "notch_only": {"k_a": 5.0, "damping_gain": 0.0}}
    default_preset = "tuned"


__all__ = ["PdAdaptiveNotch", "PdAdaptiveNotchDaf", "PdAdaptiveNotchParameters", "adaptive_core",
           "adaptive_parts", "with_damping", "work_matrix",
           "svf_notch", "svf_highpass", "svf_rotated_bandpass", "first_mode_residue", "NOTCH_OMEGA"]
