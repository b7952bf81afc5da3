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
from dataclasses import dataclass, field
import math
from typing import Callable, Optional

import numpy as np

from .adaptive_robustness import apply_adapted_robustness
from .closed_loop import closed_loop
from .identification import (
    analytic_bandwidth,
    analytic_peaks,
    closed_loop_response,
    IdentificationSettings,
    identified_bandwidth,
    identified_peak,
    low_coherence_bands,
    resonance_bands,
    tfestimate,
)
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
from .time_domain import impulse_metrics, rms, step_metrics
from ..model.parameters import PlantParameters

# SPEC §4 requirements: measure → (comparison, limit)
REQUIREMENTS = {
    'settling_time_s': ('<=', 1.0),
    'overshoot_pct': ('<', 20.0),
    'impulse_min_deg': ('>', -0.3),
    'impulse_max_deg': ('<', 1.5),
    'bandwidth_hz': ('>', 1.34),
}

# For "versus aggressive PD+": which direction of each measure is better.
LOWER_IS_BETTER = {
    'settling_time_s': True,
    'overshoot_pct': True,
    'impulse_max_deg': True,
    'impulse_min_deg': False,
    'bandwidth_hz': False,
}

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
        import dataclasses

        return dataclasses.replace(self, **changes)

    def cost(self, dt: float = 0.001) -> float:
        """
        Simulated samples one evaluation takes.

        Weighting a variant batch by its cost (for progress bars and scheduling).
        """
        n = (2.0 + self.step_observe_s + 1.0 + self.impulse_observe_s) / dt
        if not self.fast:
            n += self.reference_sweep.total_s / dt
            n += _BATCH_COST * self.disturbance_sweep.total_s / dt
            n += (self.walking.start_s + self.walking.duration_s) / dt
        return n


def requirement_check(measures: dict) -> dict:
    """
    Each SPEC §4 requirement: ``{measure: {"value", "op", "limit", "met"}}``.

    A missing or non-finite value fails its requirement.
    """
    out = {}
    for key, (op, limit) in REQUIREMENTS.items():
        v = measures.get(key)
        ok = (
            v is not None
            and math.isfinite(v)
            and {'<=': v <= limit, '<': v < limit, '>': v > limit}[op]
        )
        out[key] = {'value': v, 'op': op, 'limit': limit, 'met': bool(ok)}
    return out


def versus_baseline(result: dict, baseline: dict) -> dict:
    """
    Each measure of ``result`` against the same measure of ``baseline`` (aggressive PD+
    measured in the same run).

    Returns ``{measure: {"value", "baseline", "difference", "at_least_as_good"}}`` for the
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

    for key, lower in LOWER_IS_BETTER.items():
        out[key] = entry(result.get(key), baseline.get(key), lower)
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
    Identified versus analytic: differences and whether they are within the tolerances.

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
    ``y`` minus its mean over the quiet lead before the sweep starts (the resting output,
    e.g. a quantisation offset of the measured angle), as :func:`tfestimate` expects.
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
    from ..model.parameters import nominal_parameters
    from ..schemes import make_scheme, scheme_class
    from ..simulation import impulse_scenario, simulate, step_scenario

    plant = plant or nominal_parameters()
    cls = scheme_class(name)
    preset = preset if preset is not None else cls.default_preset
    dt = plant.sample_period
    total = settings.cost(dt)
    done = [0.0]

    def stage(label, n_samples):
        base = done[0]
        done[0] += n_samples
        if progress is None:
            return None
        progress(base / total, label)
        return lambda frac: progress((base + frac * n_samples) / total, label)

    scheme = make_scheme(name, plant, preset)

    def new_scheme():
        # a fresh copy per run (the simulator resets it anyway); designing once is cheaper
        return copy.deepcopy(scheme)

    cl = closed_loop(scheme)
    stable = cl.is_stable
    bands = resonance_bands(plant)
    label = f'{name}/{preset}' if preset else name
    out = {
        'scheme': name,
        'preset': preset,
        'label': label,
        'description': cls.description,
        'params': scheme.params.to_dict(),
        'fast': settings.fast,
        'ideal_sensor': settings.ideal_sensor,
        'seed': seed,
        'stable': bool(stable),
        'spectral_radius': cl.spectral_radius,
        'eigenvalues_z': [[float(e.real), float(e.imag)] for e in cl.eigenvalues],
    }
    fig = {}

    # ---- step and impulse -------------------------------------------------------------------
    step = step_scenario(dt=dt, observe=settings.step_observe_s)
    res = simulate(
        plant,
        new_scheme(),
        step,
        seed=seed,
        ideal_sensor=settings.ideal_sensor,
        progress=stage(f'{label}: step', step.n_samples),
    )
    phi_m = res.y_ideal[:, 0]
    sm = step_metrics(res.t, phi_m, step.event_time, phi_m[0], phi_m[0] + step.amplitude)
    out['settling_time_s'] = sm.settling_time_s
    out['overshoot_pct'] = sm.overshoot_pct
    stride = max(1, int(settings.series_stride))
    fig['step'] = {
        't': res.t[::stride],
        'y': res.y_ideal[::stride],
        'u': res.u[::stride],
        'event_time': step.event_time,
        'amplitude': step.amplitude,
    }

    imp = impulse_scenario(dt=dt, observe=settings.impulse_observe_s)
    res = simulate(
        plant,
        new_scheme(),
        imp,
        seed=seed + 1,
        ideal_sensor=settings.ideal_sensor,
        progress=stage(f'{label}: impulse', imp.n_samples),
    )
    phi_m = res.y_ideal[:, 0]
    im = impulse_metrics(res.t, phi_m, res.u, imp.event_time, plant.torque_max, phi_m[0])
    out.update(im.as_dict())
    fig['impulse'] = {
        't': res.t[::stride],
        'y': res.y_ideal[::stride],
        'u': res.u[::stride],
        'tau': res.tau[::stride],
        'd': res.disturbance[::stride],
        'event_time': imp.event_time,
        'torque_max': plant.torque_max,
    }

    # ---- analytic frequency domain ------------------------------------------------------------
    bw_analytic = analytic_bandwidth(cl) if stable else math.nan
    peaks_analytic = analytic_peaks(cl, bands)
    out['bandwidth_hz_analytic'] = _finite_or_none(bw_analytic)
    out['resonance_peaks_db_analytic'] = [p.magnitude_db for p in peaks_analytic]
    out['resonance_peaks_hz_analytic'] = [p.frequency_hz for p in peaks_analytic]
    f_plot = np.unique(
        np.concatenate(
            [np.geomspace(0.1, 30.0, 1500), *[np.linspace(lo, hi, 200) for lo, hi in bands]]
        )
    )
    fig['analytic'] = {
        'f': f_plot,
        'G_r': closed_loop_response(cl, f_plot, 'phi_des'),
        'G_d': closed_loop_response(cl, f_plot, 'd'),
    }
    variants = plant_variants(plant, settings.variation)
    rob_a = analytic_robustness(scheme, variants)
    out['robust_peaks_db_analytic'] = rob_a.peaks_db
    out['robust_peaks_db_range_analytic'] = [list(r) for r in rob_a.range_db]
    out['robust_peaks_db_max_analytic'] = rob_a.max_db
    out['unstable_variants'] = rob_a.unstable

    # ---- identification and walking -------------------------------------------------------------
    identify = not settings.fast and stable
    out['identified'] = bool(identify)
    if identify:
        ident = settings.identification
        rs = reference_sweep_scenario(dt, settings.reference_sweep)
        band = (settings.reference_sweep.f_start_hz, settings.reference_sweep.f_stop_hz)
        res = simulate(
            plant,
            new_scheme(),
            rs,
            seed=seed + 2,
            ideal_sensor=settings.ideal_sensor,
            progress=stage(f'{label}: reference sweep', rs.n_samples),
        )
        est_r = tfestimate(rs.reference[:, 0], _from_rest(res.y[:, 0], rs), dt, ident, band)
        out['bandwidth_hz'] = _finite_or_none(identified_bandwidth(est_r))
        out['reference_sweep_peak_u_nm'] = float(np.max(np.abs(res.u)))

        ds = disturbance_sweep_scenario(dt, settings.disturbance_sweep)
        band = (settings.disturbance_sweep.f_start_hz, settings.disturbance_sweep.f_stop_hz)
        names = list(variants)
        res = simulate(
            [variants[n] for n in names],
            new_scheme(),
            ds,
            seed=seed + 3,
            ideal_sensor=settings.ideal_sensor,
            progress=stage(
                f'{label}: disturbance sweep ×{len(names)}', _BATCH_COST * ds.n_samples
            ),
        )
        est_all = tfestimate(ds.disturbance, _from_rest(res.y[:, :, 0], ds), dt, ident, band)
        peaks_by_variant, peak_objs = {}, {}
        for i, vname in enumerate(names):
            if vname in rob_a.unstable:
                peaks_by_variant[vname] = [math.nan] * 3
                continue
            pk = [identified_peak(est_all.variant(i), b) for b in resonance_bands(variants[vname])]
            peak_objs[vname] = pk
            peaks_by_variant[vname] = [p.magnitude_db for p in pk]
        nominal_peaks = peak_objs[NOMINAL]
        out['resonance_peaks_db'] = [p.magnitude_db for p in nominal_peaks]
        out['resonance_peaks_hz'] = [p.frequency_hz for p in nominal_peaks]
        out['resonance_peaks_coherence'] = [p.coherence for p in nominal_peaks]
        out['resonance_peaks_valid'] = [p.valid for p in nominal_peaks]
        out['disturbance_sweep_peak_u_nm'] = float(np.max(np.abs(res.u[:, 0])))
        rob = summarise(peaks_by_variant, rob_a.unstable)
        out['robust_peaks_db'] = rob.peaks_db
        out['robust_peaks_db_range'] = [list(r) for r in rob.range_db]
        out['robust_peaks_db_max'] = rob.max_db
        est_d = est_all.variant(0)
        inband = (est_r.frequency_hz >= band[0]) & (est_r.frequency_hz <= band[1])
        out['coherence_valid_fraction'] = {
            'G_r': float(np.mean(est_r.valid[inband])),
            'G_d': float(np.mean(est_d.valid[inband])),
        }
        out['low_coherence_bands_hz'] = {
            'G_r': low_coherence_bands(est_r, band),
            'G_d': low_coherence_bands(est_d, band),
        }
        out['coherence_min'] = ident.coherence_min
        keep = est_r.frequency_hz <= band[1]
        fig['identified'] = {
            'f': est_r.frequency_hz[keep],
            'G_r': est_r.response[keep],
            'G_r_coherence': est_r.coherence[keep],
            'G_r_valid': est_r.valid[keep],
            'G_d': est_d.response[keep],
            'G_d_coherence': est_d.coherence[keep],
            'G_d_valid': est_d.valid[keep],
        }

        out['identified_vs_analytic'] = _agreement(out)

        ws = walking_scenario(dt, settings.walking, seed=seed)
        res = simulate(
            plant,
            new_scheme(),
            ws,
            seed=seed + 4,
            ideal_sensor=settings.ideal_sensor,
            progress=stage(f'{label}: walking', ws.n_samples),
        )
        after = res.t >= ws.event_time - 1e-12
        err = res.y_ideal[after] - np.column_stack([res.reference[after], np.zeros(after.sum())])
        out['walking_rmse'] = {
            'phi_m_deg': float(np.degrees(rms(err[:, 0]))),
            'dphi_m_deg_s': float(np.degrees(rms(err[:, 1]))),
            'a_m_m_s2': float(rms(err[:, 2])),
            'u_rms_nm': float(rms(res.u[after])),
            'u_peak_nm': float(np.max(np.abs(res.u[after]))),
        }
    else:
        # fast mode (or an unstable nominal loop, where identification is meaningless)
        use = settings.fast and stable
        out['bandwidth_hz'] = out['bandwidth_hz_analytic'] if use else None
        out['resonance_peaks_db'] = list(out['resonance_peaks_db_analytic']) if use else [None] * 3
        out['resonance_peaks_hz'] = list(out['resonance_peaks_hz_analytic']) if use else [None] * 3
        out['robust_peaks_db'] = rob_a.peaks_db
        out['robust_peaks_db_range'] = [list(r) for r in rob_a.range_db]
        out['robust_peaks_db_max'] = rob_a.max_db
        out['walking_rmse'] = None

    # a scheme that adapts online: robustness at the design it reaches (docs/ADAPTIVE_NOTCH.md)
    apply_adapted_robustness(out, scheme, variants, seed)
    out['requirements'] = requirement_check(out)
    out['requirements_met'] = all(r['met'] for r in out['requirements'].values())
    if progress is not None:
        progress(1.0, f'{label}: done')
    if keep_series:
        out['figure_data'] = fig
    return out
