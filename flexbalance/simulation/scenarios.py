"""
Scenario inputs of SPEC §3 as sampled signals (all configurable).

A :class:`Scenario` is the reference ``(φ_des, φ̇_des)`` (rad, rad/s) and the disturbance
torque ``d`` (N·m) at each sample.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np


@dataclass(frozen=True)
class Scenario:
    """
    Sampled inputs of one experiment.

    Attributes
    ----------
    name : str
    dt : float
        Sample period, s.
    reference : ndarray, shape (N, 2)
        ``(φ_des, φ̇_des)`` per sample, rad and rad/s.
    disturbance : ndarray, shape (N,)
        Disturbance torque per sample, N·m.
    event_time : float
        Time of the step / impulse start (s); measures are taken from here.
    amplitude : float
        Step size (rad) or impulse torque (N·m), for normalising measures.

    """

    name: str
    dt: float
    reference: np.ndarray
    disturbance: np.ndarray
    event_time: float = 0.0
    amplitude: float = 0.0

    @property
    def n_samples(self) -> int:
        return len(self.disturbance)

    @property
    def time(self) -> np.ndarray:
        return np.arange(self.n_samples) * self.dt


def _n(duration, dt):
    if not (duration > 0 and math.isfinite(duration)):
        raise ValueError(f'duration: must be a positive number of seconds, got {duration!r}')
    return int(round(duration / dt))


def step_scenario(dt=0.001, step_deg=1.0, step_time=1.0, observe=5.0) -> Scenario:
    """
    ``φ_des`` steps by ``step_deg`` degrees at ``step_time``; observed ``observe`` s after.

    ``φ̇_des`` stays 0 (the derivative of a step is not fed forward).
    """
    n = _n(step_time + observe, dt)
    t = np.arange(n) * dt
    ref = np.zeros((n, 2))
    ref[t >= step_time - 1e-12, 0] = math.radians(step_deg)
    return Scenario('step', dt, ref, np.zeros(n), step_time, math.radians(step_deg))


def impulse_scenario(dt=0.001, torque=280.0, width=0.05, start=1.0, observe=5.0) -> Scenario:
    """Rectangular disturbance torque ``torque`` N·m for ``width`` s from ``start``."""
    n = _n(start + observe, dt)
    t = np.arange(n) * dt
    d = np.where((t >= start - 1e-12) & (t < start + width - 1e-12), torque, 0.0)
    return Scenario('impulse', dt, np.zeros((n, 2)), d, start, torque)


SCENARIOS = {'step': step_scenario, 'impulse': impulse_scenario}
