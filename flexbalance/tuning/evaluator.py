"""
Measures of one scheme parameter set on a set of plants, from the linear closed loops.

:class:`LinearEvaluator` is the tuner's inner loop: design the scheme for the nominal plant,
close its linear form around every plant at once, and compute every measure of
:data:`~flexbalance.tuning.linear_evaluation.MEASURES` (see
:mod:`flexbalance.tuning.linear_evaluation` for how).
"""

from __future__ import annotations

import math
from typing import Dict

import numpy as np

from .linear_evaluation import (
    bandwidth,
    disk_margins,
    FastSettings,
    MEASURES,
    Modal,
    PlantSet,
    resonance_peaks,
    saturated_run,
    saturating_loop,
    ScenarioRuns,
    shifted_sum,
    step_responses,
    TIME_MEASURES,
)
from ..analysis.closed_loop import assemble
from ..analysis.time_domain import impulse_metrics, step_metrics


class LinearEvaluator:
    """
    Fast linear measures of parameter sets of one scheme.

    Parameters
    ----------
    scheme_cls : type
        A registered scheme class.
    plants : PlantSet
        Nominal plant first; the scheme is designed for it.
    settings : FastSettings

    """

    def __init__(self, scheme_cls, plants: PlantSet, settings: FastSettings = FastSettings()):
        self.scheme_cls = scheme_cls
        self.plants = plants
        self.settings = settings
        self.dt = plants.dt
        self.runs = ScenarioRuns.spec(self.dt, settings)
        self._torque_max = np.array([p.torque_max for p in plants.plants])
        self._check_hz = plants.bands_hz[:, 0].mean(axis=1)  # middle of each first band

    def scheme(self, params):
        """Return the scheme designed for the nominal plant (raises SchemeParameterError)."""
        return self.scheme_cls(self.plants.nominal, params)

    def measures(self, params) -> Dict[str, np.ndarray]:
        """Every measure for ``params``, each an array over the plants."""
        return self.measures_of(self.scheme(params))

    def measures_of(self, scheme) -> Dict[str, np.ndarray]:
        """Every measure of a designed scheme, each an array over the plants."""
        s = self.settings
        A, B, C, D = assemble(self.plants.matrices, scheme.linear_form())
        b_w = np.zeros(A.shape[:2])
        b_w[:, :9] = self.plants.matrices[1]  # added to u at the plant input
        modal = Modal(A, B, C, D, self.dt, b_w, self._check_hz)
        V = len(self.plants)
        stable = modal.stable
        out = {k: np.full(V, math.nan) for k in MEASURES}
        out['spectral_radius'] = modal.spectral_radius
        if np.any(stable):
            peaks_db, _ = resonance_peaks(modal, self.plants.bands_hz, s.peak_grid,
                                          s.peak_refinements)
            for i in range(peaks_db.shape[1]):
                out[f'resonance_peak_{i + 1}_db'] = peaks_db[:, i]
            out['bandwidth_hz'] = bandwidth(modal, s.bandwidth_grid, s.bandwidth_f_max_hz)
            alpha, gm, pm = disk_margins(modal, self.plants.bands_hz, s.margin_grid)
            out['disk_margin'] = alpha
            out['disk_gain_margin_db'] = gm
            out['disk_phase_margin_deg'] = pm
        which = np.nonzero(stable)[0] if s.time_on_variants else [0] if stable[0] else []
        if len(which):
            self._time_measures(out, scheme, (A, B, C, D), np.asarray(which))
        for key in MEASURES:
            if key != 'spectral_radius':
                out[key] = np.where(stable, out[key], math.nan)
        return out

    def _time_measures(self, out, scheme, loops, idx):
        """Step and impulse measures of the plants ``idx`` (linear; clipped where u saturates)."""
        runs = self.runs
        n = max(runs.n_step, runs.n_impulse)
        A, B, C, D = (x[idx] for x in loops)
        resp = step_responses(A, B, C, D, n, self.settings.block)  # (V, n, [φ_m, u], [r, d])
        t_step = np.arange(runs.n_step) * self.dt
        t_imp = np.arange(runs.n_impulse) * self.dt
        controller = scheme.linear_form()
        for j, v in enumerate(idx):
            tmax = float(self._torque_max[v])
            step = runs.amplitude * resp[j, : runs.n_step, :, 0].T
            pulse = shifted_sum(resp[j, : runs.n_impulse, :, 1].T, runs.impulse)
            for name, series in (('step', step), ('impulse', pulse)):
                if np.max(np.abs(series[1])) >= tmax:  # the command saturates: replay clipped
                    plant_d = tuple(m[v] for m in self.plants.matrices)
                    sat = saturating_loop(plant_d, controller, scheme.core.E)
                    clipped = saturated_run(
                        sat, (A[j], B[j], C[j], D[j]), runs.input_steps(name),
                        series.shape[1], tmax, self.settings.block,
                    )
                    series[:] = math.nan if clipped is None else clipped
            if np.all(np.isfinite(step)):
                sm = step_metrics(t_step, step[0], 0.0, 0.0, runs.amplitude)
                out['settling_time_s'][v] = sm.settling_time_s
                out['overshoot_pct'][v] = sm.overshoot_pct
            if np.all(np.isfinite(pulse)):
                im = impulse_metrics(t_imp, pulse[0], pulse[1], 0.0, tmax, 0.0)
                for key, value in im.as_dict().items():
                    out[key][v] = value


__all__ = ['LinearEvaluator', 'TIME_MEASURES']
