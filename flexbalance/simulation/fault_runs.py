"""
Offline closed loop with injected IMU faults and the controller node's safety layer (pure).

Per sample ``k`` (the real-time plant node's order; the plant applies the latest command for at
most ``command_timeout``, :class:`~flexbalance.safety.checks.CommandDeadman`)::

    y_ideal[k], y[k] = IMU(x[k], d[k])
    s[k]             = FaultModel.apply(k, y[k])          corrupted, or nothing if dropped
    arrivals         = samples sent L samples ago          (latency L = round(latency / T_s))
    for each arrival j:  status, u_j = SafeController.process(stamp j, arrival k, s[j], r[j])
                         command ← u_j  if accepted
    no accepted sample for `timeout` s → command ← 0 (the node's timeout_action 'zero')
    u[k]             = CommandDeadman.applied(k)           the command, or 0 once it is too old
    x[k+1]           = plant(x[k], u[k], d[k])

With no fault configured this is :func:`flexbalance.simulation.simulator.simulate` exactly
(the safety layer passes valid samples through), which the tests check.  The same loop runs
in lockstep on the plant and controller nodes (``faults.*`` plant parameters).
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Callable, Optional

import numpy as np

from .fault_injection import FaultConfig, FaultModel
from .scenarios import Scenario
from .simulator import SimulationResult, with_ideal_sensor
from ..model.parameters import PlantParameters
from ..model.plant import FlexiblePendulum
from ..safety.checks import COMMAND_TIMEOUT, CommandDeadman
from ..safety.checks import SafetyConfig
from ..safety.supervisor import SafeController
from ..schemes.registry import make_scheme


def fall_angle(params: PlantParameters) -> float:
    """
    Return the static recovery limit ``asin(T_max / (m g l))`` (rad).

    Beyond it the actuator cannot even hold the pendulum at rest — it has fallen (12.9° for the
    nominal plant).
    """
    return math.asin(min(1.0, params.torque_max / params.gravity_torque_gain))


@dataclass
class FaultRun:
    """A run with faults: the time series plus what the safety layer and the faults counted."""

    result: SimulationResult
    counts: dict
    fault_counts: dict
    upright: bool
    max_abs_phi: float
    rms_phi_error: float


def simulate_with_faults(
    params: PlantParameters,
    scheme,
    scenario: Scenario,
    faults: FaultConfig,
    *,
    seed=0,
    fault_seed=0,
    make_fallback: Optional[Callable] = None,
    safety: SafetyConfig = SafetyConfig(),
    timeout: float = 0.1,
    command_timeout: float = COMMAND_TIMEOUT,
    ideal_sensor=False,
) -> FaultRun:
    """
    Run ``scheme`` through ``scenario`` with ``faults`` injected into its IMU stream.

    Parameters
    ----------
    params : PlantParameters
        The plant.
    scheme : Scheme
        The supervised scheme.
    scenario : Scenario
        Reference and disturbance signals.
    faults : FaultConfig
        The faults the plant injects into its IMU stream.
    seed : int
        IMU noise seed (as :func:`simulate`).
    fault_seed : int
        Seed of the fault model's random drops and noise bursts.
    make_fallback : callable, optional
        Builds the fallback scheme (default PD+ nominal).
    safety : SafetyConfig
        The supervisor's configuration.
    timeout : float
        s; the node's IMU timeout (zero torque).
    command_timeout : float
        s; the plant's command deadman (zero torque once the latest command is this old).
    ideal_sensor : bool
        Switch the IMU noise and quantisation off.

    """
    if ideal_sensor:
        params = with_ideal_sensor(params)
    make_fallback = make_fallback or (lambda: make_scheme('pd_plus', params, preset='nominal'))
    plant = FlexiblePendulum(params, seed=seed)
    plant.reset()
    model = FaultModel(faults, plant.dt, seed=fault_seed)
    sc = SafeController(scheme, make_fallback, params.torque_max, plant.dt, safety)
    deadman = CommandDeadman(command_timeout)
    result, timeouts = _run(plant, model, sc, scenario, timeout, deadman)
    counts = dict(
        sc.counts,
        timeouts=timeouts,
        fallback_active=sc.fallback_active,
        command_timeouts=deadman.timeouts,
    )
    phi = result.x[:, 1]
    finite = bool(np.all(np.isfinite(phi)))
    max_abs = float(np.max(np.abs(phi))) if finite else math.inf
    err = phi - scenario.reference[:, 0]
    return FaultRun(
        result,
        counts,
        dict(model.counts),
        upright=finite and max_abs < fall_angle(params),
        max_abs_phi=max_abs,
        rms_phi_error=float(np.sqrt(np.mean(err**2))) if finite else math.inf,
    )


def _run(plant, model, sc: SafeController, scenario, timeout, deadman: CommandDeadman):
    """Run the sample loop of :func:`simulate_with_faults`; return the result and timeouts."""
    names = [(0.0, getattr(sc.scheme, 'name', '?'))]  # the scheme at the start
    N = scenario.n_samples
    dt = plant.dt
    dt_ns = int(round(dt * 1e9))
    ref = scenario.reference
    dist = scenario.disturbance
    xs = np.empty((N, 9))
    yi = np.empty((N, 3))
    ym = np.empty((N, 3))
    us = np.empty(N)
    last_ok = None
    timeout_samples = int(round(timeout / dt))
    timed_out = False
    timeouts = 0
    for k in range(N):
        d = dist[k]
        y_ideal, y = plant.measure(d)
        sent = model.apply(k, y)
        now_ns = k * dt_ns
        for j, sample in model.delayed(k, sent):
            status, u = sc.process(j * dt_ns, now_ns, sample, ref[j])
            if status == 'ok':
                deadman.receive(u, now_ns)
                last_ok = k
                timed_out = False
        if last_ok is not None and k - last_ok >= timeout_samples and not timed_out:
            timed_out = True
            timeouts += 1
            sc.last_command = 0.0
            sc.restart()
        if timed_out:
            deadman.receive(0.0, now_ns)  # the controller's timeout commands
        command = deadman.applied(now_ns)
        xs[k], yi[k], ym[k], us[k] = plant.x, y_ideal, y, command
        plant.step(command, d)
    t = np.arange(N) * dt
    result = SimulationResult(t, xs, yi, ym, us, np.array(ref), np.array(dist), names, 0.0, dt)
    return result, timeouts
