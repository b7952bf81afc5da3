"""
Is a recorded step or impulse run a result at all?  Checks made before SPEC §4 measures count.

A run where the pendulum fell, where the step or impulse never reached the loop, where the
actuator was saturated for most of the window or where most samples are missing has no
settling time or overshoot worth a number: :func:`check_run` names what went wrong, and the
caller reports an error with that reason instead of the measures.  Pure functions on arrays,
like :mod:`flexbalance.analysis.time_domain`.

The thresholds, stated once here:

* fall: ``|φ|`` beyond :func:`flexbalance.simulation.fault_runs.fall_angle` (the static recovery
  limit ``asin(T_max / (m g l))``, 12.9° for the nominal plant), or a non-finite ``φ``;
* too few samples: fewer than :data:`MIN_SAMPLE_FRACTION` of the window's ``T_end / T_s``
  samples, or none after the event;
* step not reached: ``φ`` never covered :data:`STEP_REACH_FRACTION` of the step towards the
  target after the step time;
* impulse not reached: the peak ``|φ − φ(0)|`` after the event stays below both
  :data:`IMPULSE_REACH_FRACTION` of the excursion the pulse alone gives the free rigid body,
  ``½ (|T_d| / I_0) w²``, and :data:`IMPULSE_NOISE_RATIO` × the peak before the event;
* saturated: ``|u| ≥ T_max`` on more than :data:`SATURATED_FRACTION` of the samples after the
  event;
* not delivered: the caller says the reference / disturbance did not reach its subscriber.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Optional, Tuple

import numpy as np

from ..model.parameters import PlantParameters
from ..simulation.fault_runs import fall_angle

MIN_SAMPLE_FRACTION = 0.95
STEP_REACH_FRACTION = 0.5
IMPULSE_REACH_FRACTION = 0.25
IMPULSE_NOISE_RATIO = 4.0
SATURATED_FRACTION = 0.5


@dataclass(frozen=True)
class RunCheck:
    """
    Verdict on one recorded run.

    Attributes
    ----------
    reasons : tuple of str
        What is wrong, most fundamental first; empty if the run is a valid result.
    samples : int
        Samples in the window ``[0, end_time)``.
    expected_samples : int
        The samples a complete window holds, ``round(end_time / T_s)``.
    max_abs_phi_deg : float
        Largest ``|φ|`` in the window, deg (``inf`` if not finite).
    response_deg : float
        Largest movement after the event: towards the target for a step (signed, deg of
        ``φ − φ(0)``), ``|φ − φ(0)|`` for an impulse.
    saturated_fraction : float
        Fraction of the samples after the event with ``|u| ≥ T_max``.

    """

    reasons: Tuple[str, ...]
    samples: int
    expected_samples: int
    max_abs_phi_deg: float
    response_deg: float
    saturated_fraction: float

    @property
    def ok(self) -> bool:
        """Return True if nothing is wrong."""
        return not self.reasons

    @property
    def reason(self) -> Optional[str]:
        """Return the reasons joined by ``'; '``, or None for a valid run."""
        return '; '.join(self.reasons) if self.reasons else None

    def as_dict(self) -> dict:
        """Return the figures behind the verdict (JSON-ready; non-finite values as None)."""
        out = {
            'samples': self.samples,
            'expected_samples': self.expected_samples,
            'max_abs_phi_deg': self.max_abs_phi_deg,
            'response_deg': self.response_deg,
            'saturated_fraction': self.saturated_fraction,
        }
        return {
            k: (None if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in out.items()
        }


def impulse_free_excursion(plant: PlantParameters, torque: float, width: float) -> float:
    """
    Return the angle (rad) a pulse ``torque`` [N·m] × ``width`` [s] turns the free rigid body.

    ``½ (|T_d| / I_0) w²``: the excursion over the pulse itself, before gravity or a
    controller act (0.33° for the SPEC §3 impulse, 280 N·m for 50 ms, on the nominal plant).
    """
    return 0.5 * abs(torque) / plant.inertia_joint * width**2


def check_run(
    t,
    phi,
    u,
    scenario: str,
    event_time: float,
    end_time: float,
    amplitude: float,
    plant: PlantParameters,
    delivered: bool = True,
    impulse_width: float = 0.05,
) -> RunCheck:
    """
    Check a step or impulse record before its measures are reported.

    Parameters
    ----------
    t : array_like, shape (N,)
        Sample times from the start of the run, s.
    phi : array_like, shape (N,)
        The angle the measures use (``φ_m``), rad.
    u : array_like, shape (N,)
        Command answering each sample, N·m.
    scenario : {'step', 'impulse'}
        Which SPEC §3 scenario the record is.
    event_time, end_time : float
        Step / impulse time and end of the window, s from the start.
    amplitude : float
        Step size (rad) or pulse torque (N·m).
    plant : PlantParameters
        For ``T_max``, the fall angle, ``I_0`` and ``T_s``.
    delivered : bool
        False if the caller knows the reference / disturbance did not reach its subscriber.
    impulse_width : float
        Pulse length, s.

    Returns
    -------
    RunCheck
        The reasons (none for a valid run) and the figures behind them.

    """
    if scenario not in ('step', 'impulse'):
        raise ValueError(f"scenario: expected 'step' or 'impulse', got {scenario!r}")
    t, phi, u = _window(t, phi, u, end_time, plant.sample_period)
    dt = plant.sample_period
    expected = int(round(end_time / dt))
    after = t >= event_time - 1e-9
    finite = bool(np.all(np.isfinite(phi)))
    max_abs = float(np.max(np.abs(phi))) if len(phi) and finite else math.inf
    sat = float(np.mean(np.abs(u[after]) >= plant.torque_max * (1 - 1e-9))) if any(after) else 0.0
    what = 'reference step' if scenario == 'step' else 'disturbance pulse'
    reasons = []
    if len(t) < MIN_SAMPLE_FRACTION * expected or not np.any(after):
        reasons.append(
            f'too few samples: {len(t)} of the {expected} in the {end_time:g} s window '
            f'({np.count_nonzero(after)} after the event)'
        )
    limit = fall_angle(plant)
    if len(phi) and max_abs > limit:
        reasons.append(
            f'fell: |phi| reached {_deg(max_abs)} deg, past the {math.degrees(limit):.1f} deg '
            f'the actuator can hold (asin(T_max / m g l))'
        )
    if not delivered:
        reasons.append(f'the {scenario} never reached the loop: the {what} was not delivered')
    response = _response(t, phi, after, scenario, amplitude, plant, impulse_width, reasons)
    if sat > SATURATED_FRACTION:
        reasons.append(
            f'saturated: |u| at T_max = {plant.torque_max:g} N·m on {100 * sat:.0f} % of the '
            f'window after the event'
        )
    return RunCheck(tuple(reasons), int(len(t)), expected, math.degrees(max_abs), response, sat)


def _window(t, phi, u, end_time, dt):
    """Return ``t, phi, u`` as float arrays, cut to ``[0, end_time)``; ValueError on bad shapes."""
    t, phi, u = (np.asarray(v, dtype=float) for v in (t, phi, u))
    if not (t.shape == phi.shape == u.shape and t.ndim == 1):
        raise ValueError(
            f't, phi, u: expected equal 1-D shapes, got {t.shape}, {phi.shape}, {u.shape}'
        )
    inside = t < end_time - 0.5 * dt
    return t[inside], phi[inside], u[inside]


def _deg(x):
    return f'{math.degrees(x):.1f}' if math.isfinite(x) else str(x)


def _response(t, phi, after, scenario, amplitude, plant, width, reasons) -> float:
    """Movement after the event (deg); appends a reason if the event left no trace."""
    if not np.any(after) or not np.all(np.isfinite(phi)):
        return math.nan
    rel = phi - phi[0]
    if scenario == 'step':
        if amplitude == 0:
            reasons.append('step of zero size: nothing to measure')
            return 0.0
        moved = float(np.max(rel[after] * math.copysign(1.0, amplitude)))
        if moved < STEP_REACH_FRACTION * abs(amplitude):
            reasons.append(
                f'the step never reached the loop: phi moved {math.degrees(moved):.3g} deg '
                f'towards the {math.degrees(amplitude):.3g} deg step'
            )
        return math.degrees(moved)
    moved = float(np.max(np.abs(rel[after])))
    before = float(np.max(np.abs(rel[~after]))) if np.any(~after) else 0.0
    needed = max(
        IMPULSE_REACH_FRACTION * impulse_free_excursion(plant, amplitude, width),
        IMPULSE_NOISE_RATIO * before,
    )
    if moved < needed or amplitude == 0:
        reasons.append(
            f'the impulse never reached the loop: |phi| moved at most {math.degrees(moved):.3g} '
            f'deg after it ({math.degrees(before):.3g} deg before)'
        )
    return math.degrees(moved)
