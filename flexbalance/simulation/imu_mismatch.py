"""
A recording that differs from the model the way a real robot does: what its IMU sees.

Three mismatches, all off by default (:class:`ImuMismatch`), applied to the plant's ideal IMU
signals ``(φ_m, φ̇_m, a_m)`` in the order they arise on a robot, then the sensor's own errors:

1. an **unmodelled spine mode**: one more resonance/anti-resonance element of SPEC §1.3 at the
   end of the spine chain (static gain 1, equal dampings, the anti-resonance where the gain
   above the mode is ``1 − mode_gain``), on the three signals alike, as the chain acts on
   ``y_s`` and so on its derivatives; sampled by the bilinear transform pre-warped at the
   resonance, so the response at the resonance is the element's own;
2. a **mount tilt** ``θ``: the sensor turned by ``θ`` about the plane's axis reports the angle
   ``φ_m + θ`` and, on its turned tangential axis, ``a_m cos θ + l φ̇_m² sin θ`` gravity-free
   — its specific force there (the accelerometer's reading, :mod:`flexbalance.imu.frames`)
   is that minus ``g sin(φ_m + θ)``: ``−g sin θ`` at rest (a bag's up-axis component, encoded
   from the three signals, is exact at rest and leaves out ``a_m sin θ`` in motion);
3. the sensor's noise and quantisation (SPEC §1.5, the plant's IMU parameters and seed);
4. an **IMU delay** of whole samples: sample ``k`` reports what was measured at ``k − N``
   (the first measurement before that).

The controller acts on the mismatched measurement, as on a robot: :func:`simulate_mismatched`
wraps the scheme (:class:`MismatchedScheme`) and runs the plant with an ideal sensor, the
noise being added here after the mode and the tilt.  The wrapped scheme runs on the reference
loop; without a mismatch the plain :func:`~flexbalance.simulation.simulator.simulate` runs.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, fields, replace
import math

import numpy as np

from .simulator import simulate, SimulationResult
from ..errors import ParameterError
from ..model.imu import ImuErrorModel
from ..model.parameters import PlantParameters
from ..units import param

MODE_NYQUIST_FRACTION = 0.4  # the mode's anti-resonance at most this fraction of the sample rate


@dataclass(frozen=True)
class ImuMismatch:
    """How the recorded IMU differs from the model's (options ``--imu-*`` of ``simulate``)."""

    mode_hz: float = param(
        0.0, 'Hz', 'damped resonance frequency of an unmodelled spine mode (0: none)', 0.0, 500.0
    )
    mode_damping: float = param(
        0.02, '', 'damping of the unmodelled mode (resonance and anti-resonance)', 0.001, 0.5
    )
    mode_gain: float = param(
        0.2, '', "the mode's share of the angle: the gain above it is 1 − mode_gain", 0.01, 0.9
    )
    delay_samples: int = param(0, 'samples', 'IMU delay', 0, 50)
    tilt_deg: float = param(0.0, '°', 'IMU mount tilt about the plane axis', -30.0, 30.0)

    def __post_init__(self):
        for f in fields(self):
            value = getattr(self, f.name)
            integer = f.type in ('int', int)
            if (
                isinstance(value, bool)
                or not isinstance(value, int if integer else (int, float))
                or not math.isfinite(value)
                or not f.metadata['min'] <= value <= f.metadata['max']
            ):
                kind = 'a whole number' if integer else 'a number'
                raise ParameterError(
                    f'imu mismatch {f.name}: expected {kind} in [{f.metadata["min"]}, '
                    f'{f.metadata["max"]}] {f.metadata["unit"]}, got {value!r}'
                )

    @property
    def active(self) -> bool:
        return self.mode_hz > 0 or self.delay_samples > 0 or self.tilt_deg != 0

    def mode_frequencies(self):
        """Return the mode's natural ``(ω_p, ω_z)`` (rad/s; SPEC §1.3's damped-frequency rule)."""
        omega_p = 2 * math.pi * self.mode_hz / math.sqrt(1 - self.mode_damping ** 2)
        return omega_p, omega_p / math.sqrt(1 - self.mode_gain)


def mode_filter(mismatch: ImuMismatch, sample_period: float):
    """
    Return the sampled mode element ``(b, a)`` (``a[0] = 1``), or None without a mode.

    Raises
    ------
    ParameterError
        The anti-resonance above ``MODE_NYQUIST_FRACTION`` of the sample rate.

    """
    if mismatch.mode_hz <= 0:
        return None
    wp, wz = mismatch.mode_frequencies()
    limit = 2 * math.pi * MODE_NYQUIST_FRACTION / sample_period
    if wz > limit:
        raise ParameterError(
            f'imu mismatch mode_hz: its anti-resonance {wz / (2 * math.pi):.4g} Hz is above '
            f'{MODE_NYQUIST_FRACTION:g}·sample rate; lower mode_hz or mode_gain'
        )
    damping = mismatch.mode_damping
    c = wp / math.tan(wp * sample_period / 2)  # s = c (z − 1)/(z + 1), exact at ω_p
    num = (1 / wz ** 2, 2 * damping / wz, 1.0)
    den = (1 / wp ** 2, 2 * damping / wp, 1.0)

    def sampled(p):
        return np.array([p[0] * c * c + p[1] * c + p[2], 2 * (p[2] - p[0] * c * c),
                         p[0] * c * c - p[1] * c + p[2]])

    b, a = sampled(num), sampled(den)
    return b / a[0], a / a[0]


class MismatchedImu:
    """
    The mismatched IMU, one sample per call: mode, tilt, sensor errors, delay.

    Parameters
    ----------
    mismatch : ImuMismatch
    plant : PlantParameters
        Its sample period, ``l`` (the IMU's distance from the joint) and IMU errors.
    seed : int
        Noise seed (the plant's own would give the same draws).
    ideal_sensor : bool
        No noise or quantisation.

    """

    def __init__(self, mismatch: ImuMismatch, plant: PlantParameters, seed=0,
                 ideal_sensor=False):
        self.mismatch = mismatch
        self.length = plant.length
        self.filter = mode_filter(mismatch, plant.sample_period)
        self.tilt = math.radians(mismatch.tilt_deg)
        self.errors = None if ideal_sensor or plant.imu.ideal else ImuErrorModel(plant.imu, seed)
        self._state = np.zeros((2, 3))
        self._history = deque(maxlen=mismatch.delay_samples + 1)

    def reset(self, y_ideal) -> np.ndarray:
        """Start at rest on ``y_ideal``; return its mismatched view (no noise, no step)."""
        y = np.asarray(y_ideal, dtype=float)
        if self.filter is not None:
            b, a = self.filter  # the state of a constant input passing at gain 1
            self._state[1] = (b[2] - a[2]) * y
            self._state[0] = (b[1] - a[1]) * y + self._state[1]
        self._history.clear()
        return self._tilted(y)

    def _tilted(self, y):
        if not self.tilt:
            return y
        phi, rate, acc = y
        centripetal = self.length * rate * rate
        return np.array([phi + self.tilt, rate,
                         acc * math.cos(self.tilt) + centripetal * math.sin(self.tilt)])

    def measure(self, y_ideal) -> np.ndarray:
        """Return what the IMU reports at this sample for the plant's ideal ``y_ideal``."""
        y = np.asarray(y_ideal, dtype=float)
        if self.filter is not None:
            b, a = self.filter  # transposed direct form II, the three signals at once
            out = b[0] * y + self._state[0]
            self._state[0] = b[1] * y - a[1] * out + self._state[1]
            self._state[1] = b[2] * y - a[2] * out
            y = out
        y = self._tilted(y)
        if self.errors is not None:
            y = self.errors.measure(y)
        self._history.append(y)
        return self._history[0]


class MismatchedScheme:
    """A scheme acting on the mismatched IMU; ``measured`` keeps what it was given."""

    def __init__(self, scheme, imu: MismatchedImu):
        self.scheme = scheme
        self.imu = imu
        self.name = getattr(scheme, 'name', type(scheme).__name__)
        self.measured = []

    @property
    def last_command(self):
        return self.scheme.last_command

    def reset(self, measurement, last_command, reference):
        """Reset the IMU on the plant's first sample and the scheme on its view of it."""
        self.measured = []
        self.scheme.reset(self.imu.reset(measurement), last_command, reference)

    def step(self, measurement, reference) -> float:
        """Return the scheme's command for the mismatched measurement of this sample."""
        y = self.imu.measure(measurement)
        self.measured.append(y)
        return self.scheme.step(y, reference)


def simulate_mismatched(params: PlantParameters, scheme, mismatch: ImuMismatch, *, seed=0,
                        ideal_sensor=False, **options) -> SimulationResult:
    """
    Run :func:`~flexbalance.simulation.simulator.simulate` with the IMU mismatched.

    One plant only.  The result's ``y`` is what the mismatched IMU reported (and the scheme
    acted on); ``y_ideal`` stays the model's own IMU view without any error, the truth.
    ``options`` are the other keywords of ``simulate`` (``n_samples``, ``progress``, ...).
    """
    if not mismatch.active:
        return simulate(params, scheme, seed=seed, ideal_sensor=ideal_sensor, **options)
    if not isinstance(params, PlantParameters) or isinstance(scheme, (list, tuple)):
        raise ValueError('simulate_mismatched: one plant and one scheme')
    if options.get('switches'):
        raise ValueError('simulate_mismatched: no scheme switches')
    imu = MismatchedImu(mismatch, params, seed, ideal_sensor)
    wrapped = MismatchedScheme(scheme, imu)
    options['engine'] = 'reference'  # the compiled loop runs plain schemes only
    res = simulate(params, wrapped, seed=seed, ideal_sensor=True, **options)
    return replace(res, y=np.array(wrapped.measured))
