"""
Self-tuning notch schemes: PD+ with notches and modal damping that follow the structural modes.

``pd_adaptive_notch`` (SPEC §2.9; and ``pd_adaptive_notch_daf``, SPEC §2.10, the same with
``− K_A s a_m`` on the raw acceleration).  With the estimates ``ω̂_i = 2π f̂_i`` of
:class:`~flexbalance.estimation.modal_probe.ModalProbeTracker` (the open-loop response
``u → s·a_m`` measured with a small probe torque ``p`` the scheme adds to its command)::

    φ_f  = N φ_m,   φ̇_f = N φ̇_m            N = Π_i notch(ω̂_i, D_i)
    u    = K_D (φ̇_des − φ̇_f) + K_P (φ_des − φ_f) − K_A s a_m + Σ_i g_i F_i (s a_m)
           − m g l sin(φ_f) + p

Per mode i the supervision (:meth:`PdAdaptiveNotch._supervise`) decides:

* *prior* (from the start, until the mode's first confident estimate): nothing is known yet
  but the plant box around the nominal model, so the design must not rely on the nominal
  frequencies: a notch as wide as the box requires (``prior_notch_damping``, tuned for the
  box) at ``notch_omega`` and no damping for that mode;
* *tracking* (the estimator is confident, ``σ_f/f`` small): narrow notch (``notch_damping``) and
  damping at the estimate;
* *unconfirmed* (confidence lost, or no confident estimate after ``confirm_time``): no damping
  for that mode and a wide notch — at the last confident estimate with ``wide_notch_damping``,
  or, for a mode never confident, the prior's notch kept as it is — a wide notch rather than a
  wrong narrow one, and no mis-phased damping.

The design before any confident estimate (every mode *prior*: the box-robust frozen design) is
what the scheme's :meth:`~PdAdaptiveNotch.linear_form` returns at construction; with
``adaptation_enabled`` false the scheme runs the nominal design instead (every mode narrow and
damped at ``notch_omega``).

Damping path of mode i: ``F_i = B_θi(ω̂_i, D_f,i) · Π_{j≠i} notch'(ω̂_j) · HP(ω_hp)``: a
high-pass (pendulum band and the a_m feedthrough of the disturbance out), notches at the other
modes (their peaks left as they are) and a phase-rotated band-pass whose response at ω̂_i is
``e^{jθ_i}``, ``θ_i = π − arg R_i − arg[Π notch' HP](jω̂_i) + θ_offset,i`` with ``R_i`` the
residue of structural pole i of ``u → s a_m`` of the plant model scaled to the estimates
(:func:`~.modal_filters.mode_residue`).  By first-order perturbation the closed-loop pole then
moves by ``g_i R_i e^{jθ_i}`` (real and negative for θ_offset = 0): damping is added, the
frequency stays.  Why: an aligned notch hides its mode from PD+ and leaves it at the
structure's own damping — notches alone cannot lower the peaks (docs/ADAPTIVE_NOTCH.md).

Sections are TPT state-variable filters (:mod:`.modal_filters`): their states do not depend on
the coefficients at low frequency, so a retune moves no state and no torque.  The notch
frequencies follow the published estimates, which slew at ≤ ``max_retune_rate`` per second.

Engine: the scheme runs on :meth:`Scheme.step` with its hooks: the first mode's damping is the
auxiliary output column (its gain ramps without a redesign), the probe is the per-sample
excitation, and ``_after_step`` feeds the estimator and runs at most one stage of analysis or
retuning per sample.  A retune rebuilds the design in stages (one cascade per sample) and swaps
the work matrix whole.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from .adaptive_notch_design import (
    adaptive_core,
    adaptive_parts,
    design_stages,
    with_damping,
    work_matrix,
)
from .base import ControllerCore, Scheme, SchemeParameterError
from .fields import damping_ratios, derivative_gain, filter_frequencies, proportional_gain
from .modal_filters import rigid_factor
from .pd_notch import NOTCH_OMEGA, PdNotch, PdNotchDafParameters
from ..estimation.modal_probe import ModalProbeTracker
from ..estimation.probe import probe_param, ProbeSettings
from ..units import param


PRIOR_NOTCH_DAMPING = (0.15, 0.2, 0.2)  # D_N before a mode's first confident estimate


def _triple(default, unit, description, minimum=0.0, maximum=None, exclusive_minimum=False):
    return param(default, unit, description, minimum, maximum, exclusive_minimum)


@dataclass(frozen=True)
class PdAdaptiveNotchParameters(PdNotchDafParameters):
    """Parameters of :class:`PdAdaptiveNotch` (per-mode values are triples, mode order)."""

    k_p: float = proportional_gain(4000.0, 'the filtered angle error')
    k_d: float = derivative_gain(750.0, 'the filtered rate error')
    notch_omega: tuple = filter_frequencies(  # the tracker's start: the identified resonances
        NOTCH_OMEGA, 'notch frequencies ω_N (< π/T_s)'
    )
    k_a: float = param(
        0.0,
        'N·m·s²/m',
        'gain of the negative feedback of the unfiltered s·a_m '
        '(0: pd_adaptive_notch; > 0: the adaptive pd_notch_daf)',
        0.0,
        1.0e3,
    )
    acceleration_sign: float = param(
        -1.0, '1', 'sign s of a_m used by the scheme (s·a_m), as in pd_daf', -1.0, 1.0
    )
    notch_damping: tuple = damping_ratios(
        (0.1, 0.15, 0.15), 'D_N of a notch at a confident estimate (and in the nominal design)'
    )
    wide_notch_damping: tuple = damping_ratios(
        (0.3, 0.4, 0.4), 'D_N of the notch of a mode unconfirmed after a confident estimate'
    )
    prior_notch_damping: tuple = damping_ratios(
        PRIOR_NOTCH_DAMPING, 'D_N of the notch of a mode never confident (at notch_omega)',
        (0.05, 2.0),
    )
    adaptation_enabled: bool = param(
        True,
        '',
        'notches and damping follow the estimates (false: the nominal design; estimation '
        'continues)',
    )
    damping_gain: tuple = _triple(
        (70.0, 40.0, 60.0),
        'N·m·s²/m',
        'g_i, gain of the damping filter of mode i on s·a_m (0: no damping path)',
        0.0,
        1.0e3,
    )
    damping_width: tuple = _triple(
        (0.25, 0.1, 0.1), '1', 'D_f,i, damping ratio of the damping band-pass', 0.01, 2.0
    )
    damping_phase_offset_deg: tuple = _triple(
        (-30.0, 0.0, 0.0), 'deg', 'θ_offset,i added to the model phase', -90.0, 90.0
    )
    damping_highpass: float = param(
        40.0, 'rad/s', "corner ω_hp of the damping paths' high-pass", 1.0, 1000.0
    )
    damping_notch_damping: float = param(
        0.25, '1', 'D of the notches at the other modes in a damping path', 0.01, 2.0
    )
    max_retune_rate: float = probe_param('max_rate', 0.01, 5.0)
    retune_tolerance: float = param(
        0.005, '1', 'relative frequency change that triggers a retune', 1e-5, 0.1
    )
    confirm_time: float = param(
        25.0, 's', 'a mode not confident by then (from the start) is unconfirmed', 0.0, 1e4
    )
    probe_rms: float = probe_param('probe_rms', 0.0, 50.0)
    estimator_averaging: float = probe_param('averaging', 0.001, 1.0)
    estimator_sigma: float = probe_param('sigma_confident', 1e-4, 0.1)
    estimator_detection: float = probe_param('detection', 1.0, 1e4)

    def check(self):
        super().check()
        if sorted(self.notch_omega) != list(self.notch_omega):
            raise SchemeParameterError('notch_omega: must be increasing (mode order)')

    def tracker_settings(self, sample_period: float = 0.001) -> ProbeSettings:
        """Return the probe settings at ``sample_period`` (s), decimated rate as at 1 kHz."""
        return ProbeSettings(
            decimation=max(1, round(ProbeSettings.decimation * 0.001 / sample_period)),
            probe_rms=self.probe_rms,
            averaging=self.estimator_averaging,
            sigma_confident=self.estimator_sigma,
            detection=self.estimator_detection,
            max_rate=self.max_retune_rate,
        )


# ---- the scheme ------------------------------------------------------------------------------
class PdAdaptiveNotch(PdNotch):
    """
    PD+ on notch-filtered (φ_m, φ̇_m) with notches and modal damping that follow the modes.

    See the module docstring.  Runs one plant (measurement shape (3,)) or a batch (V, 3): a
    batch runs V independent copies (each with its own estimator), so each variant adapts to
    itself.
    """

    name = 'pd_adaptive_notch'
    description = 'PD+ with self-tuning notches and modal damping (online probe identification)'
    Parameters = PdAdaptiveNotchParameters
    presets = {
        # damping gains, widths and phase offsets from a grid on the analytic closed loop of
        # the aligned design, scored by the ±20 % frequency and first-pair variants' peaks and
        # the nominal §4 measures (docs/ADAPTIVE_NOTCH.md)
        'tuned': {},
        'notch_only': {'damping_gain': (0.0, 0.0, 0.0), 'k_p': 3000.0, 'k_d': 600.0},
    }
    # the tuner's result on the ±20 % box (shipped as 'robust', docs/TUNING.md) tunes the initial
    # design only: once the modes are tracked its bandwidth misses SPEC §4, which 'tuned' meets
    default_preset = 'tuned'
    # the report measures its robustness after convergence; the box checks (tuning.joint) its
    # initial design, linear_form() at construction: every mode prior
    adapts_online = True

    _hooked = True
    DAMPING_RAMP_TIME = 1.0  # s, first-mode damping 0 ↔ full gain
    RETUNE_PERIOD = 100  # samples between retune checks (10 Hz: ≤ 3 % steps at 0.3/s)

    def __init__(self, plant, params=None):
        self._tracker = None
        self._clones = None
        super().__init__(plant, params)

    # ---- design --------------------------------------------------------------------------
    def design(self, params: PdAdaptiveNotchParameters) -> ControllerCore:
        initial_hz = np.asarray(params.notch_omega) / (2 * math.pi)
        tr = self._tracker
        if (
            tr is None
            or tr.settings != params.tracker_settings(self.dt)
            or not np.array_equal(tr.initial_hz, initial_hz)
        ):
            self._tracker = ModalProbeTracker(
                initial_hz, self.dt, rigid_factor(self.plant), params.tracker_settings(self.dt)
            )
            m = len(initial_hz)
            self._omegas = np.asarray(params.notch_omega, dtype=float)
            self._ever = [False] * m  # a mode was confident once
            # before any estimate: every mode prior (adapting) or the nominal design (not)
            adapting = bool(params.adaptation_enabled)
            self._wide = (False,) * m
            self._damped, self._prior = (not adapting,) * m, (adapting,) * m
            self._want_modes = self._modes  # set by the supervision
            self._excitation = self._tracker.excitation
            self._samples = 0
            self._fits_seen = 0
            self._gain_fraction = 0.0 if adapting else 1.0
        core, self._c_d, self._d_d = adaptive_parts(
            params, self._omegas, self.plant, self.dt, *self._modes
        )
        return core

    def _install(self, params):
        super()._install(params)
        self._M = work_matrix(self.core, self._c_d, self._d_d)
        self._job = None
        self._retune_counter = self.RETUNE_PERIOD
        self._revision_seen = -1
        self._sign = params.acceleration_sign
        self._gain_step = self.dt / self.DAMPING_RAMP_TIME
        self._update_gain()
        for c in self._clones or ():
            last_v = np.array(c._last_v)
            c._install(params)
            c._reinitialise(last_v, c.last_command)

    @property
    def _modes(self):
        """Return the mode states of the design in use: ``(wide, damped, prior)``."""
        return self._wide, self._damped, self._prior

    @property
    def damping_gain_in_use(self) -> float:
        """Return the first mode's damping gain applied now (N·m·s²/m)."""
        return self._gain_fraction * self.params.damping_gain[0]

    def _update_gain(self):
        self._gain_target = 1.0 if self._damped[0] else 0.0
        self._ramping = self._gain_fraction != self._gain_target
        self._aux_gain = self.damping_gain_in_use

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

    def _step_batch(self, y, reference):
        if self._clones is None or y.shape != (len(self._clones), 3):
            raise ValueError(
                f'measurement: batch shape {y.shape}; call reset() with a batch first'
            )
        r = np.broadcast_to(np.asarray(reference, dtype=float), (y.shape[0], 2))
        u = np.array([c.step(yi, ri) for c, yi, ri in zip(self._clones, y, r)])
        self.last_command = u
        return u

    def _after_step(self, y, u):
        """Feed the estimator; at most one stage of analysis or retuning (engine hook)."""
        tr = self._tracker
        self._samples += 1
        if (
            tr.push(self._sign * float(y[2]), u)
            or self._job is not None
            or self._ramping
            or tr.revision != self._revision_seen
        ):
            self._adapt_pending()
        self._excitation = tr.excitation

    def _adapt_pending(self):
        tr = self._tracker
        if tr.pending:
            tr.work()
            if not tr.pending and tr.fits != self._fits_seen:
                self._fits_seen = tr.fits
                self._supervise()
        elif self._job is not None:
            try:
                next(self._job)
            except StopIteration:
                self._job = None
        elif tr.revision != self._revision_seen:
            self._retune_counter -= 1
            if self._retune_counter <= 0:
                self._retune_check()
        if self._ramping:
            f, target = self._gain_fraction, self._gain_target
            step = self._gain_step
            self._gain_fraction = min(f + step, target) if target > f else max(f - step, target)
            self._update_gain()

    def _supervise(self):
        """
        After each fit: every mode's state (prior | tracking | unconfirmed, module docstring).

        A change of a mode's state, like a moved estimate, is picked up by the retune check.
        """
        tr = self._tracker
        m = len(self._wide)
        wide, damped, prior = [False] * m, [True] * m, [False] * m
        if self.params.adaptation_enabled:
            late = self._samples * self.dt >= self.params.confirm_time
            for i, ok in enumerate(tr.confident):
                self._ever[i] = self._ever[i] or bool(ok)
                wide[i] = not ok and (self._ever[i] or late)
                damped[i] = bool(ok)
                prior[i] = not self._ever[i]
        want = (tuple(wide), tuple(damped), tuple(prior))
        if want != self._want_modes:
            self._want_modes = want
            self._revision_seen = -1  # forces a retune check
            self._retune_counter = 0

    def _wanted(self):
        if self.params.adaptation_enabled:
            omegas = 2 * math.pi * self._tracker.frequencies_hz
        else:
            omegas = np.asarray(self.params.notch_omega)
        return omegas, self._want_modes

    def _retune_check(self):
        self._retune_counter = self.RETUNE_PERIOD
        self._revision_seen = self._tracker.revision
        omegas, modes = self._wanted()
        tol = self.params.retune_tolerance
        moved = np.any(np.abs(omegas / self._omegas - 1.0) > tol)
        if moved or modes != self._modes:
            self._job = self._retune_job(omegas, *modes)

    def _retune_job(self, omegas, wide, damped, prior=(False,) * 3):
        """
        Retune to ``omegas`` (rad/s) and the mode states, one cascade per sample.

        SVF states keep their meaning, so the state vector carries over unchanged (no torque
        step; tested); the work matrix is swapped whole at the end.
        """
        params = self.params
        omegas = tuple(float(w) for w in omegas)
        stages = design_stages(params, omegas, wide, damped, self.plant, self.dt, prior)
        core, c_d, d_d = yield from stages
        yield
        M = work_matrix(core, c_d, d_d)
        if params is not self.params:
            return  # parameters changed meanwhile; drop this retune
        self._M, self.core, self._c_d, self._d_d = M, core, c_d, d_d
        self._omegas = np.array(omegas)
        self._wide, self._damped, self._prior = tuple(wide), tuple(damped), tuple(prior)
        self._update_gain()

    # ---- a compiled sample loop's view ---------------------------------------------------
    @property
    def compiles_hooks(self) -> bool:
        """Return whether a compiled loop may run this object's hooks (they are these)."""
        cls = type(self)
        return (
            cls.step is Scheme.step
            and cls._after_step is PdAdaptiveNotch._after_step
            and cls._adapt_pending is PdAdaptiveNotch._adapt_pending
            and type(self._tracker) is ModalProbeTracker
        )

    def compiled_hooks(self):
        """
        Return the hooks' state for a compiled sample loop: ``(floats, ints, tracker)``.

        ``floats``: ``[auxiliary gain (N·m·s²/m), excitation (N·m), gain fraction, its target,
        its step per sample, g_1 (N·m·s²/m), acceleration sign]``; ``ints``: ``[samples run,
        tracker revision seen, samples to the retune check, ramping, retune pending]``; the
        tracker (:meth:`ModalProbeTracker.loop_state`).  Per sample the loop pushes the
        tracker, counts down to the retune check and ramps the gain; the rest of
        :meth:`_after_step` is :meth:`compiled_tail`'s.
        """
        floats = [self._aux_gain, float(self._excitation), self._gain_fraction,
                  self._gain_target, self._gain_step, self.params.damping_gain[0], self._sign]
        ints = [self._samples, self._revision_seen, self._retune_counter, int(self._ramping),
                int(self._job is not None)]
        return floats, ints, self._tracker

    def set_compiled_hooks(self, floats, ints):
        """Take the hooks' state a compiled loop advanced (layout: :meth:`compiled_hooks`)."""
        self._aux_gain, self._excitation, self._gain_fraction = floats[:3]
        self._samples, _, self._retune_counter, ramping = ints[:4]
        self._ramping = bool(ramping)

    def compiled_tail(self):
        """Run the rest of :meth:`_after_step` for a sample a compiled loop ran to the push."""
        self._adapt_pending()
        self._excitation = self._tracker.excitation

    # ---- interface for the node and the analysis -----------------------------------------
    @property
    def tracker(self) -> ModalProbeTracker:
        return self._tracker

    @property
    def retune_pending(self) -> bool:
        """Return True while a staged retune runs (one stage per sample)."""
        return self._job is not None

    @property
    def notch_omegas(self) -> np.ndarray:
        """Notch frequencies (rad/s) of the design in use."""
        return np.array(self._omegas)

    @property
    def clones(self):
        """Return the per-variant copies of a batch run (None for a single plant)."""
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
            self._supervise()
            self._revision_seen = -1
            for c in self._clones or ():
                c.set_parameters(**changes)
            return
        super().set_parameters(**changes)

    def diagnostics(self) -> dict:
        """
        Estimates (Hz), confidence (0..1) and state of the adaptation, JSON-ready.

        Keys: ``adapting`` (bool, the parameter), ``estimates_hz`` (published estimates, 3),
        ``confidence`` (3), ``confident`` (3 bools), ``notch_hz`` (notches in use, 3),
        ``wide`` (3 bools: unconfirmed modes), ``prior`` (3 bools: modes never confident, with
        their prior notch), ``damping_gain`` (first mode's, in use,
        N·m·s²/m), ``measured_hz`` (last fitted poles), ``sigma_rel``, ``frames``.  For a batch:
        a list of such dicts, one per variant.
        """
        if self._clones is not None:
            return [c.diagnostics() for c in self._clones]
        tr = self._tracker
        return {
            'adapting': bool(self.params.adaptation_enabled),
            'estimates_hz': tr.frequencies_hz.tolist(),
            'confidence': tr.confidence.tolist(),
            'confident': [bool(c) for c in tr.confident],
            'notch_hz': (self._omegas / (2 * math.pi)).tolist(),
            'wide': list(self._wide),
            'prior': list(self._prior),
            'damping_gain': float(self.damping_gain_in_use),
            'measured_hz': tr.measured_hz.tolist(),
            'sigma_rel': tr.sigma_rel.tolist(),
            'frames': int(tr.frames),
        }

    def linear_form(self):
        """Return the linear controller of the design in use (estimates, damping gain now)."""
        if self._clones is not None:
            raise ValueError('linear_form: a batch has one design per variant; use .clones[i]')
        core = with_damping(self.core, self._c_d, self._d_d, self.damping_gain_in_use)
        return core.linearised(self._mgl)


class PdAdaptiveNotchDaf(PdAdaptiveNotch):
    """``pd_notch_daf`` with the adaptive notches and damping: ``− K_A s a_m`` on the raw a_m."""

    name = 'pd_adaptive_notch_daf'
    description = (
        'PD+ with self-tuning notches, modal damping and direct acceleration feedback'
    )
    presets = {
        # less damping than pd_adaptive_notch: with the DAF the impulse deflection is near its
        # limit (φ_i,max < 1.5°) already, and the damping path adds to it (docs/ADAPTIVE_NOTCH.md)
        'tuned': {
            'k_a': 5.0,
            'damping_gain': (40.0, 20.0, 30.0),
            'damping_width': (0.15, 0.1, 0.1),
            'damping_phase_offset_deg': (-15.0, 0.0, 0.0),
            'prior_notch_damping': (0.1, 0.15, 0.15),
        },
        'notch_only': {'k_a': 5.0, 'damping_gain': (0.0, 0.0, 0.0)},
    }
    # the tuner's result (shipped as 'robust', docs/TUNING.md) misses φ_i,max of SPEC §4, which
    # 'tuned' meets; the initial design of 'tuned' meets the box goals, not the margin goal
    default_preset = 'tuned'


__all__ = [
    'PdAdaptiveNotch',
    'PdAdaptiveNotchDaf',
    'PdAdaptiveNotchParameters',
    'adaptive_core',
    'adaptive_parts',
    'with_damping',
    'work_matrix',
    'NOTCH_OMEGA',
]
