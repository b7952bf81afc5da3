"""
Time-domain performance measures of SPEC §4, from sampled time series.

Pure functions on arrays, so they work on offline simulations, on data recorded from ROS
topics and on a real robot's logs alike.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
import math

import numpy as np


@dataclass(frozen=True)
class StepMetrics:
    """
    Step-response measures.

    settling_time_s : time after the step until the output stays within ±band of the step
        around the target (``inf`` if it never does within the record).
    overshoot_pct : peak excursion beyond the target, % of the step (0 if none).
    """

    settling_time_s: float
    overshoot_pct: float

    def as_dict(self):
        return asdict(self)


@dataclass(frozen=True)
class ImpulseMetrics:
    """Impulse-response measures: extreme angles after the impulse (deg) and control effort."""

    impulse_max_deg: float
    impulse_min_deg: float
    effort_peak_nm: float
    effort_rms_nm: float
    saturation_time_s: float

    def as_dict(self):
        return asdict(self)


def _check(t, y):
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    if t.ndim != 1 or y.shape[:1] != t.shape:
        raise ValueError(
            f't and y must have the same length along the first axis, got {t.shape}, {y.shape}'
        )
    return t, y


def settling_time(t, y, step_time, initial, target, band=0.05) -> float:
    """
    Return the time (s) after ``step_time`` until ``y`` stays within its band of ``target``.

    The band is ``±band·|target − initial|``.  Returns ``inf`` if the last sample is still
    outside the band.
    """
    t, y = _check(t, y)
    step = abs(target - initial)
    if step == 0:
        raise ValueError('settling_time: the step size (target − initial) must be non-zero')
    after = t >= step_time - 1e-12
    outside = np.abs(y - target) > band * step
    idx = np.nonzero(outside & after)[0]
    if len(idx) == 0:
        return 0.0
    last = idx[-1]
    if last == len(t) - 1:
        return math.inf
    return float(t[last + 1] - step_time)


def overshoot(t, y, step_time, initial, target) -> float:
    """Overshoot in % of the step: the largest excursion beyond ``target`` after the step."""
    t, y = _check(t, y)
    step = target - initial
    if step == 0:
        raise ValueError('overshoot: the step size (target − initial) must be non-zero')
    after = t >= step_time - 1e-12
    excess = (y[after] - target) / step
    return float(max(0.0, 100.0 * np.max(excess)))


def step_metrics(t, y, step_time, initial, target, band=0.05) -> StepMetrics:
    """``T_5%`` and ``Δh`` of a step response (SPEC §4)."""
    return StepMetrics(
        settling_time(t, y, step_time, initial, target, band),
        overshoot(t, y, step_time, initial, target),
    )


def impulse_metrics(t, phi, u, event_time, torque_max, baseline=0.0) -> ImpulseMetrics:
    """
    Return the impulse response measures after ``event_time``.

    ``φ_i,max``, ``φ_i,min`` (deg, relative to ``baseline`` rad) and the control effort over
    the same window: peak ``|u|``, RMS of ``u`` (N·m), and time (s) with ``|u| ≥ torque_max``
    (actuator saturated).
    """
    t, phi = _check(t, phi)
    u = np.asarray(u, dtype=float)
    after = t >= event_time - 1e-12
    if not np.any(after):
        raise ValueError('impulse_metrics: no samples after the event')
    p = phi[after] - baseline
    ua = u[after]
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    return ImpulseMetrics(
        impulse_max_deg=float(np.degrees(np.max(p))),
        impulse_min_deg=float(np.degrees(np.min(p))),
        effort_peak_nm=float(np.max(np.abs(ua))),
        effort_rms_nm=float(np.sqrt(np.mean(ua**2))),
        saturation_time_s=float(np.count_nonzero(np.abs(ua) >= torque_max * (1 - 1e-9)) * dt),
    )


def rms(x, axis=0):
    """Root-mean-square along ``axis``."""
    x = np.asarray(x, dtype=float)
    return np.sqrt(np.mean(x**2, axis=axis))
