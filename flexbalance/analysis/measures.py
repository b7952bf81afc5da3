"""
The SPEC §4 measures of one scheme: the one evaluator every caller uses.

* :func:`step_impulse_measures` — ``T_5%``, ``Δh`` from the +1° step and ``φ_i,max``,
  ``φ_i,min`` and the control effort from the 280 N·m impulse, on the nonlinear plant with the
  offline simulator, measured on the *ideal* IMU angle; a run in which the pendulum falls
  (``|φ_m|`` beyond :func:`~flexbalance.simulation.fault_runs.fall_angle`, or not finite) gives
  ``inf`` for its angle measures, never a number.

The report (:func:`flexbalance.analysis.performance.evaluate_scheme`) takes its time-domain
measures from :func:`step_impulse_measures` and adds the analytic and identified frequency
responses and the verdict.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
import math
from typing import Callable, Optional

import numpy as np

from .time_domain import impulse_metrics, step_metrics
from ..model.parameters import PlantParameters
from ..simulation.fault_runs import fall_angle
from ..simulation.scenarios import impulse_scenario, Scenario, step_scenario
from ..simulation.simulator import simulate, SimulationResult

#: ``stage(label, n_samples)`` → a progress callback ``f(fraction)`` for that run, or None.
StageFactory = Callable[[str, int], Optional[Callable[[float], None]]]


@dataclass(frozen=True)
class StepImpulse:
    """
    The step and impulse runs of one scheme and their measures.

    Attributes
    ----------
    measures : dict
        ``settling_time_s`` (s), ``overshoot_pct`` (%), ``impulse_max_deg``,
        ``impulse_min_deg`` (°), ``effort_peak_nm``, ``effort_rms_nm`` (N·m),
        ``saturation_time_s`` (s).
    step, impulse : Scenario
        The scenarios run.
    step_run, impulse_run : SimulationResult
        Their time series.

    """

    measures: dict
    step: Scenario
    step_run: SimulationResult
    impulse: Scenario
    impulse_run: SimulationResult


def _fell(phi, plant):
    return not np.all(np.isfinite(phi)) or float(np.max(np.abs(phi))) > fall_angle(plant)


def step_impulse_measures(
    scheme,
    plant: Optional[PlantParameters] = None,
    *,
    seed: int = 0,
    ideal_sensor: bool = True,
    step_observe_s: float = 5.0,
    impulse_observe_s: float = 5.0,
    stage: Optional[StageFactory] = None,
) -> StepImpulse:
    """
    Run the step and the impulse scenario of SPEC §3 and measure them (SPEC §4).

    Parameters
    ----------
    scheme : Scheme
        Designed scheme; each run gets a fresh copy (the simulator resets it).
    plant : PlantParameters, optional
        The plant (default: the scheme's nominal plant).
    seed : int
        IMU-noise seed of the step run; the impulse run uses ``seed + 1``.
    ideal_sensor : bool
        Switch IMU noise and quantisation off (the measures use the ideal angle either way;
        the noise changes what the controller sees).
    step_observe_s, impulse_observe_s : float
        Observation time after the step / impulse, s.
    stage : callable, optional
        ``stage(label, n_samples)`` is called before each run and may return its progress
        callback.

    Returns
    -------
    StepImpulse

    """
    plant = plant or scheme.plant
    dt = plant.sample_period
    step = step_scenario(dt=dt, observe=step_observe_s)
    impulse = impulse_scenario(dt=dt, observe=impulse_observe_s)
    runs = []
    for offset, (label, scenario) in enumerate((('step', step), ('impulse', impulse))):
        progress = stage(label, scenario.n_samples) if stage is not None else None
        runs.append(
            simulate(
                plant,
                copy.deepcopy(scheme),
                scenario,
                seed=seed + offset,
                ideal_sensor=ideal_sensor,
                progress=progress,
            )
        )
    step_run, impulse_run = runs
    phi = step_run.y_ideal[:, 0]
    sm = step_metrics(step_run.t, phi, step.event_time, phi[0], phi[0] + step.amplitude)
    measures = sm.as_dict()
    if _fell(phi, plant):
        measures.update(settling_time_s=math.inf, overshoot_pct=math.inf)
    phi = impulse_run.y_ideal[:, 0]
    im = impulse_metrics(
        impulse_run.t, phi, impulse_run.u, impulse.event_time, plant.torque_max, phi[0]
    )
    measures.update(im.as_dict())
    if _fell(phi, plant):
        measures.update(impulse_max_deg=math.inf, impulse_min_deg=-math.inf)
    return StepImpulse(measures, step, step_run, impulse, impulse_run)
