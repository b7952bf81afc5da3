"""
The plant's physical parameters from a closed-loop recording (docs/IDENTIFY.md).

The pendulum is open-loop unstable and the controller that balanced it is unknown, so the
model is estimated from closed-loop data:

1. **Frequency responses** from the commanded torque ``u`` to each IMU signal
   ``(φ_m, φ̇_m, a_m)``.  With the excitation ``r`` (known, uncorrelated with the noise), the
   responses ``T_yr`` and ``T_ur`` are estimated by the local polynomial method (LPM): in a
   window of ``2n+1`` DFT bins of the whole record around each bin, ``Y = T(k) R + transient``
   with both ``T`` and the transient (leakage of a non-periodic record) polynomials in the bin
   offset; the residual gives the noise covariance of every bin.  Then ``G = T_yr / T_ur`` (the
   indirect, joint input-output method: unbiased by noise fed back through the loop) with its
   variance from the LPM covariance by linearisation.  Without ``r`` the same LPM runs from
   ``u`` directly (the direct method, biased where the noise fed back dominates ``u``).
2. **Weighted nonlinear least squares** of the physical parameters on those responses:
   the discrete (ZOH, one sample from ``u[k]`` to ``y[k+1]``) response of the linear model
   (:func:`flexbalance.model.linear_model`, actuator lag included), residuals weighted by the
   inverse variance of each bin (a maximum-likelihood estimator for Gaussian FRF errors),
   started from the prior's rigid-body part and resonances picked from the measured structure
   response.  CI95 from the Jacobian; parameters the data do not determine are fixed at the
   prior and named.
3. **Noise variances** of the IMU from the high band of the measured spectra, where the loop
   no longer moves the signals; the prior's quantisation share ``Δ²/12`` is removed.
4. **Time-domain maximum likelihood** (:func:`refine_time_domain`, the default), from step 2: the
   output error ``y − G_θ u`` of the recorded command ``u``, whitened by each signal's noise,
   the model run in modal coordinates (the unstable mode backward from its end value) and
   the modes' boundary values projected out.  The noise is white and the controller causal,
   so this is the closed-loop maximum-likelihood estimate without a model of the controller.
   Step 2's estimate is kept when the refinement fails or does not lower the output error.

Every fit is checked for degeneracy (:mod:`.plant_degeneracy`) and the frequency-domain fit
restarted until one is not degenerate (:func:`recovered_fit`); an IMU delay is estimated
(:func:`sensor_delay`); entries the data do not determine are reported not identified; the
intervals of the time-domain estimate allow for model error (:mod:`.plant_intervals`).

Refusals (:class:`IdentificationRefused`) name what is wrong with the recording and what to
record instead: too short, a fall, saturated, too little excitation, an essential entry not
identified.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
import time
from typing import Optional

import numpy as np

from .plant_degeneracy import check_degeneracy, DAMPING_RANGE, describe
from .plant_frequency import (  # noqa: F401  (public names of the identification)
    advanced,
    excited_band,
    frequency_responses,
    FrequencyResponses,
    local_polynomial,
    noise_variances,
)
from .plant_intervals import (
    BLOCK_S,
    coloured_slow_band,
    INTERVAL_METHODS,
    parameter_table,
    sandwich_ci95,
    SLOW_BAND_HZ,
    SLOW_FIELDS,
)
from .plant_model_fit import (  # noqa: F401
    _names,
    _plant_from,
    _value,
    ENTRIES,
    fit_plant,
    MEASURED_CHANNELS,
    MODE_FIELDS,
    model_response,
    ordered_modes,
    picked_modes,
    SCALAR_FIELDS,
    structure_response,
    time_domain_fit,
)
from .plant_record import (  # noqa: F401  (IdentificationRefused: public here)
    check_recording,
    IdentificationRefused,
    start_transient,
)
from .plant_time_domain import (  # noqa: F401
    forced_modal_response,
    modal_responses,
    refine_time_domain,
    SegmentedOutputError,
)
from ..model.linear import one_blas_thread
from ..model.parameters import ImuParameters, ParameterError, PlantParameters

ALWAYS_FIXED = ('gravity', 'torque_max', 'imu.quantisation')
ESTIMATORS = ('time_domain', 'frequency_domain')


@dataclass(frozen=True)
class IdentifySettings:
    """
    How the plant is identified.

    Attributes
    ----------
    band_hz : (float, float)
        Frequencies fitted, Hz (clipped to the excitation's band when it is known).
    lpm_half_width : int
        Bins on each side of the LPM window (``2n+1`` bins of ``1/T_record`` Hz).
    lpm_degree : int
        Degree of the LPM polynomials in the bin offset.
    coherence_min : float
        A bin counts as coherent for a signal when its LPM coherence reaches this.
    coherent_fraction_min : float
        Refuse when fewer bins of the band than this fraction are coherent (u and an IMU signal).
    min_duration_s : float
        Refuse shorter recordings (of the excitation, when it is known), s.
    saturated_fraction_max : float
        Refuse when more samples than this fraction have ``|u| ≥ T_max``.
    fall_angle_rad : float
        ``|φ_m|`` beyond this is a fall, rad.
    noise_band_hz : (float, float)
        Band of the noise-variance estimate, as fractions of the sample rate.
    relative_ci_max : float
        A fitted parameter whose CI95 half-width exceeds this fraction of its value is not
        identifiable from the data: it is fixed at the prior and the rest refitted.
    estimator : str
        ``'time_domain'``: the frequency-domain fit refined by time-domain maximum likelihood
        (:func:`refine_time_domain`); ``'frequency_domain'``: the frequency-domain fit alone.
    segment_s : float or None
        Segment length of the time-domain fit, s (each segment's boundary states are solved
        anew); None: the whole record is one segment, which keeps all of the slow rigid-body
        information.
    transient_block_s : float
        Block over which the command's RMS is taken to find the record's loud start, s.
    transient_level_ratio : float
        A block is part of the loud start when the RMS of the command or of an IMU signal
        exceeds this many times that signal's median block's.
    transient_quiet_s : float
        A span this long without a loud block ends the start transient, s.
    transient_max_fraction : float
        At most this fraction of the record is left out as its start transient.

    """

    band_hz: tuple = (0.3, 30.0)
    lpm_half_width: int = 6
    lpm_degree: int = 2
    coherence_min: float = 0.5
    coherent_fraction_min: float = 0.3
    min_duration_s: float = 20.0
    saturated_fraction_max: float = 0.002
    fall_angle_rad: float = 1.0
    noise_band_hz: tuple = (0.2, 0.45)
    relative_ci_max: float = 1.0
    estimator: str = 'time_domain'
    segment_s: Optional[float] = None
    transient_block_s: float = 0.1
    transient_level_ratio: float = 4.0
    transient_quiet_s: float = 1.0
    transient_max_fraction: float = 0.25

    def __post_init__(self):
        if self.estimator not in ESTIMATORS:
            raise ValueError(f'unknown estimator {self.estimator!r}: one of '
                             f'{", ".join(ESTIMATORS)}')
        if self.segment_s is not None and not self.segment_s > 0:
            raise ValueError(f'segment_s must be positive, got {self.segment_s!r}')


@dataclass
class IdentificationResult:
    """What :func:`identify_plant` found; see :meth:`as_dict` for ``identify.json``."""

    plant: PlantParameters
    parameters: dict
    fixed: list
    fit: dict
    responses: FrequencyResponses
    model_response: np.ndarray
    time_fit: dict
    warnings: list = field(default_factory=list)
    wall_time_s: float = 0.0
    frequency_domain_plant: Optional[PlantParameters] = None  # the refinement's start
    interval_method: str = ''
    degeneracy: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        """Plain-Python content of ``identify.json``."""
        return {
            'parameters': self.parameters,
            'fixed': self.fixed,
            'fit': self.fit,
            'warnings': self.warnings,
            'interval_method': self.interval_method,
            'degeneracy': self.degeneracy,
            'wall_time_s': self.wall_time_s,
        }


DELAY_MAX_SAMPLES = 2  # IMU delays tried, samples
DELAY_COST_DROP = 2.0  # a delay is kept when the likelihood cost falls by more than this
DELAY_TRIAL_ITERATIONS = 8  # time-domain iterations of each delay's trial (from a near fit)


# ---- recovery from degenerate fits ----------------------------------------------------------
@dataclass
class _Candidate:
    """One frequency-domain fit from one start, with its degeneracy findings."""

    label: str
    plant: PlantParameters
    ci: dict
    info: dict
    fixed: list
    degeneracy: dict

    @property
    def rank_key(self):
        """Order of preference: not degenerate first, then the lower cost."""
        return (self.degeneracy['degenerate'], self.info['cost'])


def _held(plant, prior, names):
    """
    Return ``plant`` with the entries ``names`` held for the refit.

    Each stays where the fit put it, unless the fit ran it out of what a spine can have (a
    damping outside :data:`DAMPING_RANGE`, which would leave every later fit degenerate):
    then it is held at the prior's value, where that keeps the modes paired.
    """
    for entry, name in zip(ENTRIES, _names(ENTRIES)):
        value = _value(plant, name)
        if name in set(names) and 'damping[' in name and not (
                DAMPING_RANGE[0] <= value <= DAMPING_RANGE[1]):
            try:
                plant = _plant_from([math.log(_value(prior, name) / value)], [entry], plant)
            except ParameterError:
                pass
    return plant


def _fit_from(label, responses, prior, dt, settings, start, band) -> _Candidate:
    """Fit in the frequency domain from ``start``, holding entries of CI95 beyond the limit."""
    fixed = []
    for _ in range(4):
        plant, ci, info = fit_plant(responses, prior, dt, fixed, start)
        worst = max(ci, key=ci.get)
        if ci[worst] <= settings.relative_ci_max:
            break
        fixed.append(worst)
        start = _held(plant, prior, fixed)
    degeneracy = check_degeneracy(plant, info['jacobian_matrix'], info['free'], band)
    return _Candidate(label, plant, ci, info, fixed, degeneracy)


def _starts(responses, prior, dt, warnings):
    """Return the starts of the frequency-domain fit: the measured peaks and dips, the prior."""
    starts = []
    picked = picked_modes(responses, prior, dt)
    if picked is not None:
        starts.append(('measured peaks', prior.replace(resonance_freqs_hz=tuple(picked[0]),
                                                       antiresonance_freqs_hz=tuple(picked[1]))))
    else:
        warnings.append('resonances not found in the measured response: the fit starts at '
                        "the prior's")
    return starts + [('prior', prior)]


def recovered_fit(y, u, dt, prior, excitation, responses, band, settings, warnings):
    """
    Return the best frequency-domain fit over several starts and the candidates tried.

    Starts, in order until a fit is not degenerate: the measured peaks, the prior, and (the
    excitation known) the direct estimate (``u`` measured) as a start for the indirect fit.
    The best is the lowest cost among the fits that are not degenerate (else among all).
    """
    candidates = []
    for label, start in _starts(responses, prior, dt, warnings):
        candidates.append(_fit_from(label, responses, prior, dt, settings, start, band))
        if not candidates[-1].degeneracy['degenerate']:
            break
    best = min(candidates, key=lambda c: c.rank_key)
    if best.degeneracy['degenerate'] and excitation is not None:
        direct = frequency_responses(y, u, dt, None, band, settings)
        via = _fit_from('direct', direct, prior, dt, settings, best.plant, band)
        candidates.append(_fit_from('indirect from the direct estimate', responses, prior, dt,
                                    settings, via.plant, band))
        best = min(candidates, key=lambda c: c.rank_key)
    tried = [{'start': c.label, 'cost': c.info['cost'], 'degenerate': c.degeneracy['degenerate'],
              'not_identified': c.degeneracy['not_identified']} for c in candidates]
    return best, tried


def sensor_delay(y, u, dt, responses, prior, settings, best, band):
    """
    Return ``(samples, candidate)``: the IMU delay whose removal fits best, and that fit.

    A delay is a phase ``ω d T_s`` the model cannot make (the actuator lag's phase saturates
    below the resonances).  For each delay up to :data:`DELAY_MAX_SAMPLES` the frequency-domain
    fit is restarted from ``best`` on the responses without it, refined in the time domain on
    the record shifted by the delay, and the delays compared by that maximum likelihood (the
    whitened output error over every frequency the loop moves, not only the excited band: white
    residuals, so a drop of :data:`DELAY_COST_DROP` is a likelihood-ratio margin).  Every
    delay's likelihood is a bar the next must beat, but a degenerate fit is taken only over
    another degenerate one: a delay whose fit is degenerate is never passed over for a longer
    one that fits no better (an unmodelled mode's phase would otherwise read as delay).
    """
    noise = noise_variances(y, dt, prior, settings.noise_band_hz)
    sigma = np.sqrt(np.clip(noise + prior.imu.quantisation_variance, 1e-30, None))

    def likelihood_cost(samples, candidate):
        # every delay on the same samples of y: costs of equally many residuals compare
        shifted = (y[DELAY_MAX_SAMPLES:], u[DELAY_MAX_SAMPLES - samples:len(u) - samples], dt)
        try:
            info = refine_time_domain(*shifted, candidate.plant, candidate.info['free'], sigma,
                                      None, DELAY_TRIAL_ITERATIONS)[2]
        except (ValueError, np.linalg.LinAlgError):
            info = {'cost': math.inf}
        unrefined = float(np.sum(SegmentedOutputError(*shifted, sigma)(candidate.plant) ** 2))
        return min(info['cost'], unrefined)

    chosen, fit, cost = 0, best, likelihood_cost(0, best)
    for samples in range(1, DELAY_MAX_SAMPLES + 1):
        trial = _fit_from(f'{best.label}, IMU delay {samples}', advanced(responses, samples, dt),
                          prior, dt, settings, best.plant, band)
        trial_cost = likelihood_cost(samples, trial)
        if trial_cost < cost - DELAY_COST_DROP:
            # a degenerate fit's likelihood still bars a longer delay that does no better
            if not trial.degeneracy['degenerate'] or fit.degeneracy['degenerate']:
                chosen, fit = samples, trial
            cost = trial_cost
    return chosen, fit


def _refined(y, u, dt, prior, best, noise, band, settings, warnings):
    """Refine ``best`` in the time domain; None when it fails, is worse, or is degenerate."""
    sigma = np.sqrt(np.clip(noise + prior.imu.quantisation_variance, 1e-30, None))
    segment = None if settings.segment_s is None else int(round(settings.segment_s / dt))
    try:
        plant, ci, info = refine_time_domain(y, u, dt, best.plant, best.info['free'], sigma,
                                             segment)
    except (ValueError, np.linalg.LinAlgError) as exc:
        warnings.append(f'time-domain refinement failed ({exc}): the frequency-domain '
                        f'estimate is kept')
        return None
    if not (np.isfinite(info['cost']) and info['cost'] <= info['start_cost']):
        warnings.append('time-domain refinement did not lower the output error: the '
                        'frequency-domain estimate is kept')
        return None
    if not info['converged']:
        warnings.append(f"time-domain refinement stopped after {info['evaluations']} "
                        f'evaluations before it converged: its start was far from the '
                        f'optimum, the estimate may be too')
    degeneracy = check_degeneracy(plant, info['jacobian_matrix'], info['free'], band)
    if degeneracy['degenerate'] and not best.degeneracy['degenerate']:
        warnings.append('time-domain refinement is degenerate (' + '; '.join(
            describe(degeneracy)) + '): the frequency-domain estimate is kept')
        return None
    coloured = coloured_slow_band(info['residuals'], dt, settings.noise_band_hz)
    if coloured:
        ratios = ', '.join(f'{name} {ratio:.1f}×' for name, ratio in coloured.items())
        warnings.append(
            f'the output error is not white in {SLOW_BAND_HZ[0]:g}–{SLOW_BAND_HZ[1]:g} Hz '
            f'({ratios} its white level): the robot does something the model has no term for '
            f'in its slow motion (joint friction, a nonlinearity); {", ".join(SLOW_FIELDS)} '
            f'may be biased beyond their ci95')
    rows = int(round(BLOCK_S / dt)) * 3
    sandwich = sandwich_ci95(info['jacobian_matrix'], info['residuals'], rows)
    # the two estimators weight the data differently: their distance measures model error
    relative = np.sqrt(sandwich ** 2 + np.asarray(info['x']) ** 2)
    ci = dict(zip(info['free'], map(float, relative)))
    return _Candidate('time domain', plant, ci, info, best.fixed, degeneracy)


# ---- the whole identification ---------------------------------------------------------------
#: Entries without which the model is no model of the robot: refused when not identified.
ESSENTIAL = ('resonance_freqs_hz[0]', 'antiresonance_freqs_hz[0]', 'length', 'mass',
             'actuator_time_constant')


def _excited_span(y, u, dt, prior, excitation, settings, warnings):
    """Cut the record to the excitation's span (refusing a zero one), or warn of its absence."""
    if excitation is None:
        warnings.append(
            'no excitation topic: the direct method (u measured) is used; it is biased where '
            'noise fed back through the controller dominates u — record the excitation topic'
        )
        return y, u, None
    excitation = np.asarray(excitation, dtype=float)
    active = np.nonzero(np.abs(excitation) > 0)[0]
    if not len(active):
        raise IdentificationRefused(
            'too little excitation: the excitation topic is zero throughout; record with '
            'excitation.enabled: true (excitation.rms_nm: 3)'
        )
    span = slice(active[0], active[-1] + 1)
    check_recording(y[span], u[span], dt, prior.torque_max, settings, 'the excitation')
    return y[span], u[span], excitation[span]


def _without_start_transient(y, u, excitation, dt, prior, settings):
    """Leave out the record's loud start (:func:`start_transient`), checking what remains."""
    found = start_transient(np.column_stack([u, y]), dt, settings.transient_block_s,
                            settings.transient_level_ratio, settings.transient_quiet_s,
                            settings.transient_max_fraction)
    if found.samples:
        y, u = y[found.samples:], u[found.samples:]
        excitation = None if excitation is None else excitation[found.samples:]
        check_recording(y, u, dt, prior.torque_max, settings,
                        'the record after its start transient')
    return y, u, excitation, found


def _fit_band(settings, excitation, excitation_band_hz, duration_s, dt):
    """Return the fitted band and the excited band (found from the excitation if not given)."""
    band = tuple(settings.band_hz)
    if excitation is not None and excitation_band_hz is None:
        excitation_band_hz = excited_band(excitation, dt)
    if excitation_band_hz is not None:
        # an LPM window reaching past the excited band has nothing to fit: stay inside it
        inset = (settings.lpm_half_width + 1) / duration_s
        band = (max(band[0], excitation_band_hz[0] + inset),
                min(band[1], excitation_band_hz[1] - inset))
    return band, excitation_band_hz


def _coherent_fraction(responses, band, settings) -> float:
    """Share of the band coherent for u and an IMU signal; refused below the limit."""
    coherent = (responses.input_coherence >= settings.coherence_min) & np.any(
        responses.coherence >= settings.coherence_min, axis=1
    )
    fraction = float(np.mean(coherent)) if len(coherent) else 0.0
    if fraction < settings.coherent_fraction_min:
        raise IdentificationRefused(
            f'too little excitation: only {100 * fraction:.0f} % of the band '
            f'{band[0]:g}–{band[1]:g} Hz is coherent (γ² ≥ {settings.coherence_min:g}; '
            f'{100 * settings.coherent_fraction_min:.0f} % needed); record 60 s with the '
            f'excitation on (excitation.enabled: true, rms_nm: 3, multisine '
            f'{band[0]:g}–{band[1]:g} Hz)'
        )
    return fraction


def _refuse_undetermined(not_identified, findings, band):
    """Refuse a fit that leaves an entry of :data:`ESSENTIAL` not identified."""
    essential = [e for e in ESSENTIAL if e in not_identified]
    if essential:
        reasons = '; '.join(describe(findings)) or 'their intervals exceed their values'
        raise IdentificationRefused(
            f'not identified: {", ".join(essential)} ({reasons}); record 60 s or more with '
            f'the excitation topic and a multisine of 3 N·m RMS or more over a band reaching '
            f'past the highest anti-resonance (fitted band {band[0]:g}–{band[1]:g} Hz)'
        )


def _not_identified_warnings(not_identified, fixed) -> list:
    out = []
    for name in not_identified:
        why = ('its interval exceeded its value: held at an earlier fit' if name in fixed
               else 'a degenerate fit')
        out.append(f'{name}: not identified ({why}); identify.json gives no ci95, only a '
                   f'prior_interval')
    return out


def _coherent_bands(responses, settings) -> dict:
    out = {}
    for i, name in enumerate(MEASURED_CHANNELS):
        ok = responses.coherence[:, i] >= settings.coherence_min
        fs = responses.frequency_hz[ok]
        out[name] = {'band_hz': [float(fs.min()), float(fs.max())] if len(fs) else None,
                     'coherent_fraction': float(np.mean(ok))}
    return out


def _fit_summary(final, estimator, responses, band, excitation_band_hz, fraction, tf,
                 settings, duration_s, dt) -> dict:
    info = final.info
    refinement = info if estimator == 'time_domain_ml' else None
    return {
        'method': responses.method,
        'estimator': estimator,
        'start': final.label,
        'time_domain': None if refinement is None else {
            k: refinement[k]
            for k in ('start_cost', 'cost', 'residual_variance_ratio', 'jacobian_condition',
                      'evaluations', 'converged')
        } | {'segment_s': settings.segment_s},
        'band_hz': list(band),
        'excitation_band_hz': None if excitation_band_hz is None else list(excitation_band_hz),
        'coherent_fraction': fraction,
        'vaf_pct': tf['vaf_pct'],
        'coherent_band': _coherent_bands(responses, settings),
        'jacobian': {
            k: info[k]
            for k in ('jacobian_condition', 'jacobian_rank', 'n_free', 'residual_variance_ratio')
        },
        'free': info['free'],
        'duration_s': duration_s,
        'sample_period_s': dt,
    }


def identify_plant(y, u, dt, prior: PlantParameters, excitation=None,
                   settings: IdentifySettings = IdentifySettings(), excitation_band_hz=None):
    """
    Identify the plant from a closed-loop recording (module docstring).

    Parameters
    ----------
    y : array_like, shape (N, 3)
        Measured ``(φ_m, φ̇_m, a_m)`` at the sample instants.
    u : array_like, shape (N,)
        Total commanded torque answering each sample (excitation included), N·m.
    dt : float
        Sample period, s.
    prior : PlantParameters
        Start of the fit and source of the fixed fields.
    excitation : array_like, shape (N,), optional
        The excitation torque added to the command at each sample; the record is cut to its
        span.  Without it the direct method is used.
    settings : IdentifySettings
        LPM window, band, refusal limits.
    excitation_band_hz : (float, float), optional
        The excited band (narrows the fitted band); by default found from ``excitation``.

    Returns
    -------
    IdentificationResult

    Raises
    ------
    IdentificationRefused
        Too short, a fall, saturated, too little excitation, an essential entry not identified.

    """
    # the model's matrices are ≤ 10×10 and called thousands of times: BLAS threads only add
    # overhead there, and contend for the cores on a busy machine
    with one_blas_thread():
        return _identify(y, u, dt, prior, excitation, settings, excitation_band_hz)


def _identify(y, u, dt, prior, excitation, settings, excitation_band_hz):
    """Run :func:`identify_plant` (its arguments)."""
    started = time.perf_counter()
    y, u, warnings = np.asarray(y, dtype=float), np.asarray(u, dtype=float), []
    check_recording(y, u, dt, prior.torque_max, settings)
    y, u, excitation = _excited_span(y, u, dt, prior, excitation, settings, warnings)
    y, u, excitation, transient = _without_start_transient(y, u, excitation, dt, prior, settings)
    band, excitation_band_hz = _fit_band(settings, excitation, excitation_band_hz, len(u) * dt, dt)
    prior = prior.replace(sample_period=dt)
    responses = frequency_responses(y, u, dt, excitation, band, settings)
    fraction = _coherent_fraction(responses, band, settings)
    best, tried = recovered_fit(y, u, dt, prior, excitation, responses, band, settings, warnings)
    delay, best = sensor_delay(y, u, dt, responses, prior, settings, best, band)
    if delay:  # the time-domain fit and the figures see the plant without the delay
        y, u, responses = y[delay:], u[:-delay], advanced(responses, delay, dt)
        warnings.append(f'the IMU reports {delay} sample(s) late (a delay the plant file has '
                        f'no field for); the parameters are of the plant without it')
        if best.degeneracy['degenerate']:  # the starts again, on the responses without it
            again, tried_again = recovered_fit(y, u, dt, prior, excitation, responses, band,
                                               settings, [])
            tried += [row | {'imu_delay_samples': delay} for row in tried_again]
            best = min((best, again), key=lambda c: c.rank_key)
    noise = noise_variances(y, dt, prior, settings.noise_band_hz)
    imu = ImuParameters(tuple(noise), prior.imu.quantisation, prior.imu.ideal)
    final, estimator = best, 'frequency_domain'
    if settings.estimator == 'time_domain':
        refined = _refined(y, u, dt, prior, best, noise, band, settings, warnings)
        if refined is not None:
            final, estimator = refined, 'time_domain_ml'
    plant = final.plant.replace(imu=imu)
    not_identified = sorted(set(final.degeneracy['not_identified']) | set(final.fixed))
    _refuse_undetermined(not_identified, final.degeneracy, band)
    parameters = parameter_table(plant, final.ci, not_identified, prior)
    parameters['imu.noise_variance'] = {'value': noise.tolist(), 'ci95': [None] * 3,
                                        'identified': [True] * 3}
    warnings += describe(final.degeneracy) + _not_identified_warnings(not_identified, final.fixed)
    degeneracy = dict(final.degeneracy) | {'starts': tried}
    tf = time_domain_fit(plant, y, u, dt, band)
    fit = _fit_summary(final, estimator, responses, band, excitation_band_hz, fraction, tf,
                       settings, len(u) * dt, dt)
    fit |= {'imu_delay_samples': delay, 'start_transient': transient.as_dict(dt)}
    return IdentificationResult(
        plant=plant, parameters=parameters, fixed=list(ALWAYS_FIXED) + final.fixed, fit=fit,
        responses=responses, model_response=model_response(plant, responses.frequency_hz, dt),
        time_fit=tf, warnings=warnings, wall_time_s=time.perf_counter() - started,
        frequency_domain_plant=best.plant.replace(imu=imu),
        interval_method=INTERVAL_METHODS[estimator], degeneracy=degeneracy,
    )
