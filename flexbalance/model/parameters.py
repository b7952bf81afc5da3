"""
Validated physical parameters of the flexible inverted pendulum (SPEC §1.6).

Everything is SI: kg, m, s, rad, N·m.  Frequencies of the structure are given as
*damped* frequencies in Hz (as the source does); :func:`natural_frequency` turns them
into natural frequencies in rad/s, ``ω = 2π f_d / sqrt(1 − D²)``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field, fields
import math
from pathlib import Path
import sys
from typing import Any, Mapping

import numpy as np
import yaml

from ..errors import ParameterError
from ..units import check_fields, param

_POSITIVE = {'exclusive_minimum': True}


def natural_frequency(damped_frequency_hz, damping):
    """
    Natural frequency (rad/s) of a second-order element from its damped frequency.

    Parameters
    ----------
    damped_frequency_hz : float or array_like
        Damped frequency ``f_d`` in Hz.
    damping : float or array_like
        Damping ratio ``D`` (0 ≤ D < 1).

    Returns
    -------
    float or ndarray
        ``ω = 2π f_d / sqrt(1 − D²)`` in rad/s.

    """
    f = np.asarray(damped_frequency_hz, dtype=float)
    d = np.asarray(damping, dtype=float)
    return 2.0 * np.pi * f / np.sqrt(1.0 - d**2)


@dataclass(frozen=True)
class ImuParameters:
    """
    Measurement-error model of the IMU (SPEC §1.5).

    Applied per signal in the order noise (additive white Gaussian, variance in SI units²) then
    quantisation (interval Δ).

    Signals are ordered ``(φ_m [rad], φ̇_m [rad/s], a_m [m/s²])``.
    ``ideal=True`` switches both off.
    """

    noise_variance: tuple = param(
        (5.7245e-9, 1.3231e-6, 1.6849e-3),
        'rad², (rad/s)², (m/s²)²',
        'IMU noise variances of (φ_m, φ̇_m, a_m)',
        0.0,
    )
    quantisation: tuple = param(
        (1.7453e-4, 1.0e-12, 1.0e-5),
        'rad, rad/s, m/s²',
        'IMU quantisation intervals of (φ_m, φ̇_m, a_m); 0 = none',
        0.0,
    )
    ideal: bool = param(False, '', 'true: no IMU noise and no quantisation')

    def __post_init__(self):
        check_fields(self, ParameterError, 'imu.')

    @property
    def quantisation_variance(self) -> np.ndarray:
        """Return the quantisation's variance ``Δ²/12`` per signal (SI units²; 0 if ideal)."""
        if self.ideal:
            return np.zeros(3)
        return np.asarray(self.quantisation) ** 2 / 12.0


@dataclass(frozen=True)
class PlantParameters:
    """
    Physical parameters of the frontal flexible pendulum (nominal LOLA, SPEC §1.6).

    Each field states its unit, range and meaning once, in its :func:`~flexbalance.units.param`
    declaration; the ROS parameters, ``config/plant.yaml`` and the table of docs/MODEL.md are
    generated from them.  ``imu`` is the measurement-error model (:class:`ImuParameters`, or a
    mapping of its fields).  Beyond each field's range, every resonance lies below its
    anti-resonance and every anti-resonance below the Nyquist frequency.
    """

    gravity: float = param(9.81, 'm/s²', 'gravitational acceleration g', 0.0, **_POSITIVE)
    mass: float = param(60.885, 'kg', 'upper-body mass m', 0.0, **_POSITIVE)
    length: float = param(0.9, 'm', 'joint to CoG (and IMU) length l', 0.0, **_POSITIVE)
    inertia_cog: float = param(10.66, 'kg·m²', 'inertia about the CoG, I_CoG', 0.0, **_POSITIVE)
    resonance_freqs_hz: tuple = param(
        (9.8, 13.8, 15.7), 'Hz', 'damped resonance frequencies f_d,p of the spine (3)', 0.0,
        **_POSITIVE,
    )
    resonance_damping: tuple = param(
        (0.015, 0.015, 0.015), '1', 'resonance damping ratios D_p (3)', 0.0, 1.0,
        exclusive_maximum=True,
    )
    antiresonance_freqs_hz: tuple = param(
        (11.0, 14.6, 16.5), 'Hz', 'damped anti-resonance frequencies f_d,z of the spine (3)',
        0.0, **_POSITIVE,
    )
    antiresonance_damping: tuple = param(
        (0.015, 0.015, 0.015), '1', 'anti-resonance damping ratios D_z (3)', 0.0, 1.0,
        exclusive_maximum=True,
    )
    torque_max: float = param(120.0, 'N·m', 'actuator saturation T_max', 0.0, **_POSITIVE)
    actuator_time_constant: float = param(
        0.035, 's', 'first-order actuator lag T_act', 0.0, **_POSITIVE
    )
    sample_period: float = param(
        0.001, 's', 'IMU and controller sample period', 0.0, **_POSITIVE
    )
    imu: ImuParameters = field(default_factory=ImuParameters)

    def __post_init__(self):
        check_fields(self, ParameterError)
        nyquist = 0.5 / self.sample_period
        for i, (fp, fz) in enumerate(zip(self.resonance_freqs_hz, self.antiresonance_freqs_hz)):
            if fp >= fz:
                raise ParameterError(
                    f'resonance_freqs_hz[{i}]: resonance {fp} Hz must lie below its '
                    f'anti-resonance antiresonance_freqs_hz[{i}] = {fz} Hz'
                )
            if fz >= nyquist:
                raise ParameterError(
                    f'antiresonance_freqs_hz[{i}]: {fz} Hz is not below the Nyquist '
                    f'frequency {nyquist} Hz'
                )
        if isinstance(self.imu, Mapping):
            object.__setattr__(self, 'imu', ImuParameters(**dict(self.imu)))
        elif not isinstance(self.imu, ImuParameters):
            raise ParameterError(
                f'imu: expected an ImuParameters or a mapping, got {type(self.imu).__name__}'
            )

    # ---- derived quantities -------------------------------------------------------------
    @property
    def inertia_joint(self) -> float:
        """I_0 = I_CoG + m l² (Steiner), kg·m²."""
        return self.inertia_cog + self.mass * self.length**2

    @property
    def gravity_torque_gain(self) -> float:
        """Gravity torque gain ``m g l`` in N·m/rad: the gravity torque is ``m g l sin φ``."""
        return self.mass * self.gravity * self.length

    @property
    def unstable_pole(self) -> float:
        """sqrt(m g l / I_0), the rate (1/s) at which the uncontrolled pendulum falls."""
        return math.sqrt(self.gravity_torque_gain / self.inertia_joint)

    @property
    def resonance_omegas(self) -> np.ndarray:
        """Natural resonance frequencies ω_p (rad/s)."""
        return natural_frequency(self.resonance_freqs_hz, self.resonance_damping)

    @property
    def antiresonance_omegas(self) -> np.ndarray:
        """Natural anti-resonance frequencies ω_z (rad/s)."""
        return natural_frequency(self.antiresonance_freqs_hz, self.antiresonance_damping)

    def replace(self, **changes) -> 'PlantParameters':
        """Return a copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        """Plain-Python dict in the layout of ``config/plant.yaml``'s parameters."""
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name != 'imu'}
        for k, v in out.items():
            if isinstance(v, tuple):
                out[k] = list(v)
        out['imu'] = {
            'noise_variance': list(self.imu.noise_variance),
            'quantisation': list(self.imu.quantisation),
            'ideal': self.imu.ideal,
        }
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> 'PlantParameters':
        """
        Build from a mapping; unknown keys are an error (catches typos in YAML files).

        Nested ``imu`` may be a mapping, or its keys may be flattened as ``imu.noise_variance``.
        """
        data = dict(data)
        imu = dict(data.pop('imu', {}) or {})
        for key in list(data):
            if key.startswith('imu.'):
                imu[key[4:]] = data.pop(key)
        known = {f.name for f in fields(cls)} - {'imu'}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ParameterError(f'unknown plant parameter(s) {unknown}; valid: {sorted(known)}')
        imu_known = {f.name for f in fields(ImuParameters)}
        imu_unknown = sorted(set(imu) - imu_known)
        if imu_unknown:
            raise ParameterError(
                f'unknown imu parameter(s) {imu_unknown}; valid: {sorted(imu_known)}'
            )
        return cls(imu=ImuParameters(**imu), **data)

    @classmethod
    def from_yaml(cls, path, node: str = 'plant') -> 'PlantParameters':
        """Load from a ROS 2 parameter file (``<node>: ros__parameters: {...}``)."""
        return cls.from_dict(load_ros_parameters(path, node))


def load_ros_parameters(path, node: str) -> dict:
    """
    Read the ``ros__parameters`` mapping of ``node`` from a ROS 2 parameter YAML file.

    Dotted ROS parameter names stay nested dicts as YAML writes them.
    """
    text = Path(path).read_text()
    doc = yaml.safe_load(text) or {}
    for key in (node, f'/{node}', '/**'):
        if key in doc and isinstance(doc[key], Mapping):
            params = doc[key].get('ros__parameters')
            if params is None:
                raise ParameterError(f"{path}: section {key!r} has no 'ros__parameters'")
            return dict(params)
    raise ParameterError(f'{path}: no section for node {node!r} (found {sorted(doc)})')


def default_config_dir() -> Path:
    """
    Return the directory holding ``plant.yaml`` and ``controller.yaml``.

    Searched in this order; the first directory that contains ``plant.yaml`` wins:

    1. the source checkout (plain checkout on ``PYTHONPATH`` or ``pip install -e``):
       ``<repo>/config``, recognised by ``<repo>/package.xml`` next to the package;
    2. the prefix this module was installed into, found from its own location
       (``<prefix>/lib/pythonX.Y/site-packages/flexbalance`` →
       ``<prefix>/share/flexbalance/config``):
       colcon's ``<install>/flexbalance``, ``pip install`` into a venv, ``--user`` or ``--prefix``;
    3. ``<sys.prefix>/share/flexbalance/config`` (pip's ``data_files`` of the running interpreter);
    4. the ament index share directory of ``flexbalance`` (``AMENT_PREFIX_PATH``).

    Returns
    -------
    pathlib.Path
        The config directory.

    Raises
    ------
    FileNotFoundError
        If none of the candidates holds ``plant.yaml``; the message lists them.

    """
    package_dir = Path(__file__).resolve().parent.parent  # .../flexbalance
    share_tail = Path('share') / 'flexbalance' / 'config'
    candidates = []
    if (package_dir.parent / 'package.xml').is_file():
        candidates.append(package_dir.parent / 'config')
    # site-packages → pythonX.Y → lib → prefix (Debian's lib/python3/dist-packages is as deep).
    candidates.extend(ancestor / share_tail for ancestor in list(package_dir.parent.parents)[:3])
    candidates.append(Path(sys.prefix) / share_tail)
    try:  # the ament index exists only in a ROS environment
        from ament_index_python.packages import get_package_share_directory

        candidates.append(Path(get_package_share_directory('flexbalance')) / 'config')
    except Exception:  # ament index absent (plain pip) or flexbalance not in AMENT_PREFIX_PATH
        pass
    for candidate in candidates:
        if (candidate / 'plant.yaml').is_file():
            return candidate
    raise FileNotFoundError(
        'flexbalance config directory (with plant.yaml) not found; searched: '
        + ', '.join(str(c) for c in candidates)
    )


def nominal_parameters() -> PlantParameters:
    """Nominal LOLA frontal-plane parameters (the defaults, equal to config/plant.yaml)."""
    return PlantParameters()
