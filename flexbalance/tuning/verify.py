"""
Verification of a tuned parameter set on the nonlinear, noisy, saturating simulator.

What the tuner reports are these figures, not the linear ones it searched with:

* step and impulse on the nominal plant, as the report measures them
  (:func:`flexbalance.analysis.performance.evaluate_scheme`: same scenarios, same seeds
  ``seed`` and ``seed + 1``, ideal IMU angle for the measures, noisy IMU for the controller);
* the impulse (and, if a goal needs it, the step) on every other plant of the set in one
  vectorised run; a plant whose run falls (|φ| > 0.5 rad) or does not decay counts as
  unstable, whatever its linear eigenvalues say;
* unless ``fast``: ``ω_c`` identified from the reference sweep (seed + 2) and the ``|G_d|``
  peaks identified from the disturbance sweep on every plant (seed + 3), H1 estimator;
  with ``fast`` both stay the analytic (linear) values;
* the disk margins are linear by nature (a margin of the linearised loop).

Each measure carries its source (``nonlinear``, ``identified`` or ``linear``).
"""

from __future__ import annotations

from dataclasses import dataclass
import math
import time
from typing import Dict, List

import numpy as np

from .linear_evaluation import impulse_size, MEASURES, PlantSet, TIME_MEASURES
from ..analysis.frequency_response import (
    IdentificationSettings,
    identified_bandwidth,
    identified_peak,
    resonance_bands,
    tfestimate,
)
from ..analysis.performance import EvaluationSettings
from ..analysis.signals import disturbance_sweep_scenario, reference_sweep_scenario
from ..analysis.time_domain import impulse_metrics, step_metrics
from ..simulation import impulse_scenario, simulate, step_scenario

FALL_ANGLE = 0.5  # rad: a run whose rigid angle leaves ±0.5 rad (29°) has fallen
DECAY_FRACTION = 0.2  # the last second of an impulse run must stay below this × its peak


@dataclass
class Verification:
    """
    Verified measures over the plants (arrays as the fast evaluator's), with their sources.

    Attributes
    ----------
    measures : dict measure → ndarray (V,)
    sources : dict measure → str
    nonlinear_stable : list of bool
    fast : bool
    wall_time_s : float

    """

    measures: Dict[str, np.ndarray]
    sources: Dict[str, str]
    nonlinear_stable: List[bool]
    fast: bool
    wall_time_s: float


def _step_figures(res, scenario):
    phi = res.y_ideal[..., 0]
    return step_metrics(res.t, phi, scenario.event_time, phi[0], phi[0] + scenario.amplitude)


def _settled(res, event_time):
    """Per plant: no fall and the impulse response decays (see the module docstring)."""
    phi = np.atleast_2d(res.y_ideal[..., 0].T).T  # (N, V)
    rigid = np.atleast_2d(res.phi.T).T
    dev = np.abs(phi - phi[0])
    after = res.t >= event_time
    last = res.t >= res.t[-1] - 1.0
    peak = np.max(dev[after], axis=0)
    no_fall = np.all(np.abs(rigid) < FALL_ANGLE, axis=0) & np.all(np.isfinite(rigid), axis=0)
    return no_fall & (np.max(dev[last], axis=0) <= DECAY_FRACTION * peak)


def verify(scheme_cls, params, plants: PlantSet, linear: Dict[str, np.ndarray], *,
           fast: bool, seed: int = 0, time_on_variants: bool = False,
           impulse_torque_nm=None) -> Verification:
    """
    Measure ``params`` of ``scheme_cls`` on the nonlinear simulator (see module docstring).

    Parameters
    ----------
    scheme_cls : type
        The scheme class; it is designed for the nominal plant.
    params : SchemeParameters
        The parameter set to verify.
    plants : PlantSet
        Nominal plant first.
    linear : dict
        The fast evaluator's measures of the same parameters (the linear-only measures and,
        with ``fast``, the frequency-domain ones are taken from here).
    fast : bool
        Skip the sweeps (bandwidth and peaks stay linear).
    seed : int
        IMU-noise seed (see the module docstring for the offsets).
    time_on_variants : bool
        Also measure the step on every plant (needed by goals ``over: variants``).
    impulse_torque_nm : float, optional
        Torque of the impulse, N·m (default SPEC §3's).

    """
    t0 = time.perf_counter()
    settings = EvaluationSettings(fast=fast)
    nominal = plants.nominal
    dt = nominal.sample_period
    scheme = scheme_cls(nominal, params)
    V = len(plants)
    out = {k: np.array(linear[k], dtype=float) for k in MEASURES}
    sources = dict.fromkeys(MEASURES, 'linear')
    for k in TIME_MEASURES:
        out[k] = np.full(V, math.nan)
        sources[k] = 'nonlinear'
    step = step_scenario(dt=dt, observe=settings.step_observe_s)
    imp = impulse_scenario(dt=dt, observe=settings.impulse_observe_s,
                           **impulse_size(impulse_torque_nm))

    res = simulate(nominal, scheme, step, seed=seed)
    sm = _step_figures(res, step)
    out['settling_time_s'][0], out['overshoot_pct'][0] = sm.settling_time_s, sm.overshoot_pct
    res = simulate(nominal, scheme, imp, seed=seed + 1)
    stable = [bool(_settled(res, imp.event_time)[0])]
    _impulse_into(out, 0, res, imp, nominal.torque_max)
    if V > 1:
        others = list(plants.plants[1:])
        res = simulate(others, scheme, imp, seed=seed + 5)
        stable += [bool(s) for s in _settled(res, imp.event_time)]
        for j in range(V - 1):
            _impulse_into(out, j + 1, res, imp, others[j].torque_max, j)
        if time_on_variants:
            res = simulate(others, scheme, step, seed=seed + 6)
            for j in range(V - 1):
                phi = res.y_ideal[:, j, 0]
                sm = step_metrics(res.t, phi, step.event_time, phi[0], phi[0] + step.amplitude)
                out['settling_time_s'][j + 1] = sm.settling_time_s
                out['overshoot_pct'][j + 1] = sm.overshoot_pct
    fallen = ~np.asarray(stable)
    for k in TIME_MEASURES:
        out[k] = np.where(fallen, math.nan, out[k])  # a fall is never a number
    out['spectral_radius'] = np.where(fallen, math.inf, out['spectral_radius'])
    sources['spectral_radius'] = 'linear + nonlinear run'
    if not fast and stable[0]:
        _identify(out, sources, scheme, plants, settings, seed)
    return Verification(out, sources, stable, fast, time.perf_counter() - t0)


def _impulse_into(out, v, res, scenario, torque_max, column=None):
    phi = res.y_ideal[..., 0] if column is None else res.y_ideal[:, column, 0]
    u = res.u if column is None else res.u[:, column]
    im = impulse_metrics(res.t, phi, u, scenario.event_time, torque_max, phi[0])
    for key, value in im.as_dict().items():
        out[key][v] = value


def _from_rest(y, scenario):
    """``y`` minus its mean over the quiet lead (the resting output), as tfestimate expects."""
    n_lead = int(round(scenario.event_time / scenario.dt))
    return y - np.mean(y[:n_lead], axis=0) if n_lead >= 1 else y


def _identify(out, sources, scheme, plants, settings: EvaluationSettings, seed):
    """Identify the bandwidth (nominal) and the |G_d| peaks (every linearly stable plant)."""
    ident: IdentificationSettings = settings.identification
    dt = plants.dt
    rs = reference_sweep_scenario(dt, settings.reference_sweep)
    band = (settings.reference_sweep.f_start_hz, settings.reference_sweep.f_stop_hz)
    res = simulate(plants.nominal, scheme, rs, seed=seed + 2)
    est = tfestimate(rs.reference[:, 0], _from_rest(res.y[:, 0], rs), dt, ident, band)
    bw = identified_bandwidth(est)
    out['bandwidth_hz'][0] = bw if math.isfinite(bw) else math.nan
    sources['bandwidth_hz'] = 'identified'
    ds = disturbance_sweep_scenario(dt, settings.disturbance_sweep)
    band = (settings.disturbance_sweep.f_start_hz, settings.disturbance_sweep.f_stop_hz)
    res = simulate(list(plants.plants), scheme, ds, seed=seed + 3)
    y = res.y[:, :, 0] if res.y.ndim == 3 else res.y[:, None, 0]
    est = tfestimate(ds.disturbance, _from_rest(y, ds), dt, ident, band)
    for v, plant in enumerate(plants.plants):
        if not out['spectral_radius'][v] < 1.0:
            continue
        peaks = [identified_peak(est.variant(v), b) for b in resonance_bands(plant)]
        for i, p in enumerate(peaks):
            out[f'resonance_peak_{i + 1}_db'][v] = p.magnitude_db
    for i in range(3):
        sources[f'resonance_peak_{i + 1}_db'] = 'identified'


__all__ = ['Verification', 'verify']
