"""
Evaluate one scheme through every scenario and measure everything SPEC §4 asks for.

:func:`evaluate_scheme` runs, for one scheme and preset, on the offline simulator:

1. the step (φ_des +1°) and the impulse (280 N·m for 50 ms) — ``T_5%``, ``Δh``,
   ``φ_i,max``, ``φ_i,min`` on the *ideal* IMU angle, control effort (peak, RMS, time at
   saturation) during the impulse;
2. the reference sweep (chirp on φ_des, ``φ̇_des = 0``) — identified ``G_r`` and bandwidth;
3. the disturbance sweep (chirp on d) on the nominal plant and the ten ±20 % variants in one
   vectorised run — identified ``G_d``, its resonance peaks, and their range over the
   variants;
4. the walking-like scenario — RMSE of each ideal IMU signal;

and computes the analytic counterparts from the linearised closed loop (bandwidth, peaks,
robustness, eigenvalues).  ``fast=True`` skips 2–4 and reports the analytic values instead.

The returned dict has the keys of one scheme entry of ``results.json`` (docs/ANALYSIS.md).
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass, field
import math
from typing import Callable, Optional

import numpy as np

from .adaptive_robustness import apply_adapted_robustness
from .closed_loop import closed_loop
from .frequency_response import (
    analytic_bandwidth,
    analytic_peaks,
    closed_loop_response,
    IdentificationSettings,
    identified_bandwidth,
    identified_peaks,
    low_coherence_bands,
    resonance_bands,
    tfestimate,
)
from .measures import step_impulse_measures
from .requirements import check_requirements, REQUIREMENTS, requirements_met
from .robustness import analytic_robustness, NOMINAL, plant_variants, summarise, VARIATION
from .signals import (
    DISTURBANCE_SWEEP,
    disturbance_sweep_scenario,
    REFERENCE_SWEEP,
    reference_sweep_scenario,
    SweepSettings,
    walking_scenario,
    WalkingSettings,
)
from .time_domain import rms
from ..model.parameters import nominal_parameters, PlantParameters
from ..schemes import make_scheme, scheme_class
from ..simulation import simulate

# The measures compared with aggressive PD+, in table order; the better direction of each is
# its requirement's (lower is better for a maximum).
COMPARED_MEASURES = (
    'settling_time_s',
    'overshoot_pct',
    'impulse_max_deg',
    'impulse_min_deg',
    'bandwidth_hz',
)

BASELINE_LABEL = 'pd_plus/aggressive'

# Relative simulation cost of a batch of 11 plant variants against one plant (measured:
# the scheme and plant steps are vectorised, so it is far below 11).
_BATCH_COST = 3.0


@dataclass(frozen=True)
class EvaluationSettings:
    """
    What :func:`evaluate_scheme` runs.

    Attributes
    ----------
    reference_sweep, disturbance_sweep : SweepSettings
    walking : WalkingSettings
    identification : IdentificationSettings
    variation : float
        Relative plant change of the robustness variants (0.2 = ±20 %).
    fast : bool
        Analytic frequency-domain measures only (no sweeps, no walking run).
    ideal_sensor : bool
        Switch IMU noise and quantisation off in every run (cross-checks, tests).
    step_observe_s, impulse_observe_s : float
        Observation time after the step / impulse, s.
    series_stride : int
        Keep every n-th sample of the step and impulse time series for figures.

    """

    reference_sweep: SweepSettings = REFERENCE_SWEEP
    disturbance_sweep: SweepSettings = DISTURBANCE_SWEEP
    walking: WalkingSettings = field(default_factory=WalkingSettings)
    identification: IdentificationSettings = field(default_factory=IdentificationSettings)
    variation: float = VARIATION
    fast: bool = False
    ideal_sensor: bool = False
    step_observe_s: float = 5.0
    impulse_observe_s: float = 5.0
    series_stride: int = 4

    def replace(self, **changes):
        return dataclasses.replace(self, **changes)

    def cost(self, dt: float = 0.001) -> float:
        """
        Return the simulated samples one evaluation takes.

        A variant batch is weighted by its cost (for progress bars and scheduling).
        """
        n = (2.0 + self.step_observe_s + 1.0 + self.impulse_observe_s) / dt
        if not self.fast:
            n += self.reference_sweep.total_s / dt
            n += _BATCH_COST * self.disturbance_sweep.total_s / dt
            n += (self.walking.start_s + self.walking.duration_s) / dt
        return n


def versus_baseline(result: dict, baseline: dict) -> dict:
    """
    Compare each measure of ``result`` with that of ``baseline``.

    The baseline is aggressive PD+ measured in the same run.  Returns
    ``{measure: {"value", "baseline", "difference", "at_least_as_good"}}`` for the
    requirement measures and, per resonance, ``resonance_peak_i_db`` (lower is better).
    """
    out = {}

    def entry(v, b, lower_better):
        finite = v is not None and b is not None and math.isfinite(v) and math.isfinite(b)
        diff = v - b if finite else None
        if finite:
            good = v <= b + 1e-12 if lower_better else v >= b - 1e-12
        else:  # inf settling time and the like: only as good if both are equally bad
            good = v is not None and b is not None and v == b
        return {'value': v, 'baseline': b, 'difference': diff, 'at_least_as_good': bool(good)}

    for key in COMPARED_MEASURES:
        out[key] = entry(result.get(key), baseline.get(key), REQUIREMENTS[key].upper_bound)
    peaks = result.get('resonance_peaks_db') or [None] * 3
    base = baseline.get('resonance_peaks_db') or [None] * 3
    for i, (v, b) in enumerate(zip(peaks, base)):
        out[f'resonance_peak_{i + 1}_db'] = entry(v, b, True)
    return out


# Identified and analytic values agree when within these (the cross-check tolerances).
PEAK_AGREEMENT_DB = 1.5
BANDWIDTH_AGREEMENT_REL = 0.05


def _agreement(out: dict) -> dict:
    """
    Return identified versus analytic: differences and whether they are within tolerance.

    Disagreement means the identification is not trustworthy there: a peak narrower than the
    frequency resolution (a nearly unstable mode), noise-driven wander of the angle at low
    frequency, or nonlinearity (saturation) during the sweep.
    """

    def diff(a, b):
        return (
            a - b
            if a is not None and b is not None and math.isfinite(a) and math.isfinite(b)
            else None
        )

    peaks = [
        diff(a, b) for a, b in zip(out['resonance_peaks_db'], out['resonance_peaks_db_analytic'])
    ]
    bw_a, bw_i = out.get('bandwidth_hz_analytic'), out.get('bandwidth_hz')
    bw_rel = diff(bw_i, bw_a) / bw_a if diff(bw_i, bw_a) is not None and bw_a else None
    robust = [
        diff(a, b) for a, b in zip(out['robust_peaks_db_max'], out['robust_peaks_db_max_analytic'])
    ]
    return {
        'peaks_db_difference': peaks,
        'peaks_agree': [d is not None and abs(d) <= PEAK_AGREEMENT_DB for d in peaks],
        'bandwidth_relative_difference': bw_rel,
        'bandwidth_agrees': bw_rel is not None and abs(bw_rel) <= BANDWIDTH_AGREEMENT_REL,
        'robust_max_db_difference': robust,
        'robust_max_agree': [d is not None and abs(d) <= PEAK_AGREEMENT_DB for d in robust],
        'tolerances': {
            'peak_db': PEAK_AGREEMENT_DB,
            'bandwidth_relative': BANDWIDTH_AGREEMENT_REL,
        },
    }


def _from_rest(y, scenario):
    """
    Return ``y`` minus its mean over the quiet lead before the sweep starts.

    That is the resting output (e.g. a quantisation offset of the measured angle), which
    :func:`tfestimate` expects removed.
    """
    n_lead = int(round(scenario.event_time / scenario.dt))
    if n_lead < 1:
        return y
    return y - np.mean(y[:n_lead], axis=0)


def _finite_or_none(v):
    return float(v) if v is not None and math.isfinite(v) else None


def evaluate_scheme(
    name: str,
    preset: Optional[str] = None,
    plant: Optional[PlantParameters] = None,
    settings: EvaluationSettings = EvaluationSettings(),
    seed: int = 0,
    progress: Optional[Callable[[float, str], None]] = None,
    keep_series: bool = False,
) -> dict:
    """
    Run scheme ``name`` (preset ``preset``) through every scenario and measure it.

    Parameters
    ----------
    name : str
        Registered scheme name.
    preset : str, optional
        Its preset (default: the scheme's default preset).
    plant : PlantParameters, optional
        Nominal plant (default: nominal LOLA).
    settings : EvaluationSettings
        What to run (fast or full, scenario and identification settings).
    seed : int
        IMU-noise seed (each scenario uses ``seed`` plus a fixed offset) and walking-noise seed.
    progress : callable(fraction, stage), optional
        Called as the runs advance.
    keep_series : bool
        Add a ``"figure_data"`` entry (time series and frequency responses as arrays; not
        JSON-serialisable as is) for the report's figures.

    Returns
    -------
    dict
        The measures (see docs/ANALYSIS.md for every key and unit).

    """
    plant = plant or nominal_parameters()
    preset = preset if preset is not None else scheme_class(name).default_preset
    run = _Evaluation(name, preset, plant, settings, seed, progress)
    run.time_domain()
    run.analytic()
    run.out['identified'] = bool(not settings.fast and run.stable)
    if run.out['identified']:
        est_r = run.reference_sweep()
        est_d, band = run.disturbance_sweep()
        run.coherence(est_r, est_d, band)
        run.out['identified_vs_analytic'] = _agreement(run.out)
        run.walking()
    else:
        run.analytic_in_place_of_identified()
    out = run.out
    # a scheme that adapts online: robustness at the design it reaches (docs/ADAPTIVE_NOTCH.md)
    apply_adapted_robustness(out, run.scheme, run.variants, seed)
    out['requirements'] = check_requirements(out)
    out['requirements_met'] = requirements_met(out)
    if progress is not None:
        progress(1.0, f'{run.label}: done')
    if keep_series:
        out['figure_data'] = run.fig
    return out


class _Evaluation:
    """
    One scheme row of :func:`evaluate_scheme`, measured stage by stage.

    Each stage adds its measures to :attr:`out` (the row of ``results.json``, keys in the
    documented order) and its arrays to :attr:`fig` (the report's figure data).
    """

    def __init__(self, name, preset, plant, settings, seed, progress):
        self.plant, self.settings, self.seed = plant, settings, seed
        self.dt = plant.sample_period
        self.label = f'{name}/{preset}' if preset else name
        self._progress = progress
        self._total = settings.cost(self.dt)
        self._done = 0.0
        self.scheme = make_scheme(name, plant, preset)
        self.cl = closed_loop(self.scheme)
        self.stable = self.cl.is_stable
        self.variants = plant_variants(plant, settings.variation)
        self.fig = {}
        self.out = {
            'scheme': name,
            'preset': preset,
            'label': self.label,
            'description': scheme_class(name).description,
            'params': self.scheme.params.to_dict(),
            'fast': settings.fast,
            'ideal_sensor': settings.ideal_sensor,
            'seed': seed,
            'stable': bool(self.stable),
            'spectral_radius': self.cl.spectral_radius,
            'eigenvalues_z': [[float(e.real), float(e.imag)] for e in self.cl.eigenvalues],
        }

    def stage(self, what, n_samples):
        """Return the progress callback of a run of ``n_samples`` (weighted by its cost)."""
        base = self._done
        self._done += n_samples
        if self._progress is None:
            return None
        label, progress, total = f'{self.label}: {what}', self._progress, self._total
        progress(base / total, label)
        return lambda frac: progress((base + frac * n_samples) / total, label)

    def simulate(self, plant, scenario, seed_offset, what, cost=1.0):
        """Run a fresh copy of the scheme through ``scenario`` (designing once is cheaper)."""
        return simulate(
            plant,
            copy.deepcopy(self.scheme),
            scenario,
            seed=self.seed + seed_offset,
            ideal_sensor=self.settings.ideal_sensor,
            progress=self.stage(what, cost * scenario.n_samples),
        )

    def time_domain(self):
        """Step and impulse: the SPEC §4 time-domain measures (seeds ``seed``, ``seed + 1``)."""
        s = self.settings
        runs = step_impulse_measures(
            self.scheme,
            self.plant,
            seed=self.seed,
            ideal_sensor=s.ideal_sensor,
            step_observe_s=s.step_observe_s,
            impulse_observe_s=s.impulse_observe_s,
            stage=self.stage,
        )
        self.out.update(runs.measures)
        stride = max(1, int(s.series_stride))
        res, step = runs.step_run, runs.step
        self.fig['step'] = {
            't': res.t[::stride],
            'y': res.y_ideal[::stride],
            'u': res.u[::stride],
            'event_time': step.event_time,
            'amplitude': step.amplitude,
        }
        res, imp = runs.impulse_run, runs.impulse
        self.fig['impulse'] = {
            't': res.t[::stride],
            'y': res.y_ideal[::stride],
            'u': res.u[::stride],
            'tau': res.tau[::stride],
            'd': res.disturbance[::stride],
            'event_time': imp.event_time,
            'torque_max': self.plant.torque_max,
        }

    def analytic(self):
        """Bandwidth, peaks and robustness of the linear closed loop."""
        cl, out = self.cl, self.out
        bands = resonance_bands(self.plant)
        peaks = analytic_peaks(cl, bands)
        out['bandwidth_hz_analytic'] = _finite_or_none(
            analytic_bandwidth(cl) if self.stable else math.nan
        )
        out['resonance_peaks_db_analytic'] = [p.magnitude_db for p in peaks]
        out['resonance_peaks_hz_analytic'] = [p.frequency_hz for p in peaks]
        f_plot = np.unique(
            np.concatenate(
                [np.geomspace(0.1, 30.0, 1500), *[np.linspace(lo, hi, 200) for lo, hi in bands]]
            )
        )
        self.fig['analytic'] = {
            'f': f_plot,
            'G_r': closed_loop_response(cl, f_plot, 'phi_des'),
            'G_d': closed_loop_response(cl, f_plot, 'd'),
        }
        self.robust = analytic_robustness(self.scheme, self.variants)
        out['robust_peaks_db_analytic'] = self.robust.peaks_db
        out['robust_peaks_db_range_analytic'] = [list(r) for r in self.robust.range_db]
        out['robust_peaks_db_max_analytic'] = self.robust.max_db
        out['unstable_variants'] = self.robust.unstable

    def reference_sweep(self):
        """Identify ``G_r`` from the reference sweep (seed ``seed + 2``); return the estimate."""
        s = self.settings
        rs = reference_sweep_scenario(self.dt, s.reference_sweep)
        band = (s.reference_sweep.f_start_hz, s.reference_sweep.f_stop_hz)
        res = self.simulate(self.plant, rs, 2, 'reference sweep')
        y = _from_rest(res.y[:, 0], rs)
        est_r = tfestimate(rs.reference[:, 0], y, self.dt, s.identification, band)
        self.out['bandwidth_hz'] = _finite_or_none(identified_bandwidth(est_r))
        self.out['reference_sweep_peak_u_nm'] = float(np.max(np.abs(res.u)))
        return est_r

    def disturbance_sweep(self):
        """
        Identify ``G_d`` on every plant variant at once (seed ``seed + 3``).

        Returns the nominal estimate and the swept band.
        """
        s, variants, unstable = self.settings, self.variants, self.robust.unstable
        ds = disturbance_sweep_scenario(self.dt, s.disturbance_sweep)
        band = (s.disturbance_sweep.f_start_hz, s.disturbance_sweep.f_stop_hz)
        names = list(variants)
        what = f'disturbance sweep ×{len(names)}'
        res = self.simulate([variants[n] for n in names], ds, 3, what, _BATCH_COST)
        y = _from_rest(res.y[:, :, 0], ds)
        est_all = tfestimate(ds.disturbance, y, self.dt, s.identification, band)
        peaks_by_variant, peak_objs = {}, {}
        for i, vname in enumerate(names):
            if vname in unstable:
                peaks_by_variant[vname] = [math.nan] * 3
                continue
            pk = [peak for _, peak in identified_peaks(est_all.variant(i), variants[vname])]
            peak_objs[vname] = pk
            peaks_by_variant[vname] = [p.magnitude_db for p in pk]
        out = self.out
        nominal_peaks = peak_objs[NOMINAL]
        out['resonance_peaks_db'] = [p.magnitude_db for p in nominal_peaks]
        out['resonance_peaks_hz'] = [p.frequency_hz for p in nominal_peaks]
        out['resonance_peaks_coherence'] = [p.coherence for p in nominal_peaks]
        out['resonance_peaks_valid'] = [p.valid for p in nominal_peaks]
        out['disturbance_sweep_peak_u_nm'] = float(np.max(np.abs(res.u[:, 0])))
        rob = summarise(peaks_by_variant, unstable)
        out['robust_peaks_db'] = rob.peaks_db
        out['robust_peaks_db_range'] = [list(r) for r in rob.range_db]
        out['robust_peaks_db_max'] = rob.max_db
        return est_all.variant(0), band

    def coherence(self, est_r, est_d, band):
        """Coherence summaries of both estimates in ``band`` and the identified figure data."""
        out = self.out
        inband = (est_r.frequency_hz >= band[0]) & (est_r.frequency_hz <= band[1])
        out['coherence_valid_fraction'] = {
            'G_r': float(np.mean(est_r.valid[inband])),
            'G_d': float(np.mean(est_d.valid[inband])),
        }
        out['low_coherence_bands_hz'] = {
            'G_r': low_coherence_bands(est_r, band),
            'G_d': low_coherence_bands(est_d, band),
        }
        out['coherence_min'] = self.settings.identification.coherence_min
        keep = est_r.frequency_hz <= band[1]
        self.fig['identified'] = {
            'f': est_r.frequency_hz[keep],
            'G_r': est_r.response[keep],
            'G_r_coherence': est_r.coherence[keep],
            'G_r_valid': est_r.valid[keep],
            'G_d': est_d.response[keep],
            'G_d_coherence': est_d.coherence[keep],
            'G_d_valid': est_d.valid[keep],
        }

    def walking(self):
        """RMSE of each ideal IMU signal under the walking-like load (seed ``seed + 4``)."""
        ws = walking_scenario(self.dt, self.settings.walking, seed=self.seed)
        res = self.simulate(self.plant, ws, 4, 'walking')
        after = res.t >= ws.event_time - 1e-12
        err = res.y_ideal[after] - np.column_stack([res.reference[after], np.zeros(after.sum())])
        self.out['walking_rmse'] = {
            'phi_m_deg': float(np.degrees(rms(err[:, 0]))),
            'dphi_m_deg_s': float(np.degrees(rms(err[:, 1]))),
            'a_m_m_s2': float(rms(err[:, 2])),
            'u_rms_nm': float(rms(res.u[after])),
            'u_peak_nm': float(np.max(np.abs(res.u[after]))),
        }

    def analytic_in_place_of_identified(self):
        """
        Fill the identified keys in fast mode (analytic values) or for an unstable loop.

        Identification is meaningless on an unstable nominal loop: its keys stay empty.
        """
        out, rob = self.out, self.robust
        use = self.settings.fast and self.stable
        out['bandwidth_hz'] = out['bandwidth_hz_analytic'] if use else None
        out['resonance_peaks_db'] = list(out['resonance_peaks_db_analytic']) if use else [None] * 3
        out['resonance_peaks_hz'] = list(out['resonance_peaks_hz_analytic']) if use else [None] * 3
        out['robust_peaks_db'] = rob.peaks_db
        out['robust_peaks_db_range'] = [list(r) for r in rob.range_db]
        out['robust_peaks_db_max'] = rob.max_db
        out['walking_rmse'] = None
