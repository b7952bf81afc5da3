"""
Faults the plant injects into its IMU stream (pure, seeded, per sample ``k``).

Random drop with probability ``p`` and drop bursts (start probability per sample, fixed
length), extra latency of ``L`` samples, a bias step ``b`` from ``t_b``, a noise burst ``σ``
over ``[t_n, t_n + T_n)``, a sensor stuck at its value over ``[t_s, t_s + T_s)`` —
:class:`FaultModel` applies a :class:`FaultConfig`.  The plant node and the offline fault
study (:mod:`flexbalance.simulation.fault_runs`) run the same object.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Optional, Tuple

import numpy as np

from ..errors import SafetyError
from ..units import check_fields, param

__all__ = ['FaultConfig', 'FaultModel']


_UNITS = 'rad, rad/s, m/s²'


@dataclass(frozen=True)
class FaultConfig:
    """
    Faults the plant injects into its IMU stream (all off by default).

    Each field states its unit, range and meaning once, in its :func:`~flexbalance.units.param`
    declaration (the plant node's ``faults.*`` parameters are generated from them); a negative
    time means "never".  A stuck sensor keeps its value while the stamps keep advancing.
    """

    drop_probability: float = param(
        0.0, '', 'probability of dropping each IMU sample (independent)', 0.0, 1.0
    )
    burst_probability: float = param(
        0.0, '', 'probability per sample that a drop burst starts', 0.0, 1.0
    )
    burst_length: int = param(0, 'samples', 'samples per drop burst', 0, 10**9)
    latency: float = param(
        0.0, 's', 'extra delay of every IMU message (rounded to whole samples)', 0.0
    )
    bias_time: float = param(-1.0, 's', 'time of a sensor bias step (< 0 = never)')
    bias: Tuple[float, float, float] = param(
        (0.0, 0.0, 0.0), _UNITS, 'bias step added to (phi_m, dphi_m, a_m) from bias_time'
    )
    noise_time: float = param(-1.0, 's', 'start of a noise burst (< 0 = never)')
    noise_duration: float = param(0.0, 's', 'length of the noise burst', 0.0)
    noise_std: Tuple[float, float, float] = param(
        (0.0, 0.0, 0.0), _UNITS, 'std of the Gaussian noise burst on (phi_m, dphi_m, a_m)', 0.0
    )
    stuck_time: float = param(-1.0, 's', 'time the sensor freezes at its value (< 0 = never)')
    stuck_duration: float = param(0.0, 's', 'how long it stays stuck', 0.0)

    def __post_init__(self):
        check_fields(self, SafetyError, 'faults.')

    @property
    def active(self) -> bool:
        return (
            self.drop_probability > 0
            or (self.burst_probability > 0 and self.burst_length > 0)
            or self.latency > 0
            or self.bias_time >= 0
            or self.noise_time >= 0
            or self.stuck_time >= 0
        )


class FaultModel:
    """
    Applies a :class:`FaultConfig` to the IMU samples, one call per sample (seeded).

    ``apply(k, y)`` returns the sample to publish — ``None`` if dropped — and :meth:`delayed`
    turns a stream into the latency-shifted one: samples emerge ``latency_samples`` later.
    """

    def __init__(self, config: FaultConfig, sample_period: float, seed: int = 0):
        self.config = config
        self.dt = float(sample_period)
        self.rng = np.random.default_rng(seed)
        self.latency_samples = int(round(config.latency / self.dt))
        self._burst_left = 0
        self._stuck_value = None
        self._queue: deque = deque()
        self.counts = {
            'dropped': 0,
            'bursts': 0,
            'biased': 0,
            'noisy': 0,
            'stuck': 0,
            'delayed': 0,
        }

    def _in(self, t, start, duration):
        return start >= 0 and start <= t < start + duration

    def corrupt(self, k: int, y) -> np.ndarray:
        """Bias, noise burst and stuck sensor applied to sample ``k`` (no drop, no delay)."""
        c = self.config
        t = k * self.dt
        out = np.array(y, dtype=float)
        if self._in(t, c.stuck_time, c.stuck_duration):
            if self._stuck_value is None:
                self._stuck_value = out.copy()
            self.counts['stuck'] += 1
            out = self._stuck_value.copy()
        else:
            self._stuck_value = None
        if c.bias_time >= 0 and t >= c.bias_time:
            out += c.bias
            self.counts['biased'] += 1
        if self._in(t, c.noise_time, c.noise_duration):
            out += self.rng.standard_normal(3) * np.asarray(c.noise_std)
            self.counts['noisy'] += 1
        return out

    def dropped(self, k: int) -> bool:
        """Whether sample ``k`` is lost (random drop or inside a burst)."""
        c = self.config
        if self._burst_left > 0:
            self._burst_left -= 1
            self.counts['dropped'] += 1
            return True
        if (
            c.burst_probability > 0
            and c.burst_length > 0
            and self.rng.random() < c.burst_probability
        ):
            self._burst_left = c.burst_length - 1
            self.counts['bursts'] += 1
            self.counts['dropped'] += 1
            return True
        if c.drop_probability > 0 and self.rng.random() < c.drop_probability:
            self.counts['dropped'] += 1
            return True
        return False

    def apply(self, k: int, y) -> Optional[np.ndarray]:
        """Sample ``k`` as it leaves the sensor: corrupted, or None if dropped."""
        out = self.corrupt(k, y)
        return None if self.dropped(k) else out

    def delayed(self, k: int, item):
        """
        Push ``(k, item)`` (item None = nothing sent).

        Return the list of ``(k', item')`` due at sample ``k`` (those sent ``latency_samples``
        earlier).
        """
        if item is not None:
            self._queue.append((k, item))
            if self.latency_samples:
                self.counts['delayed'] += 1
        due = []
        while self._queue and self._queue[0][0] + self.latency_samples <= k:
            due.append(self._queue.popleft())
        return due
