"""
Is a designed scheme safe to run? Stable on its design plant, with a stated margin.

A balancing robot falls at zero torque, and it falls as surely under gains that destabilise
the loop; so a scheme (a new gain set, a preset, a swap) is run only if its linear closed
loop on the plant it was designed for (:func:`~flexbalance.analysis.closed_loop.assemble`,
at the IMU's sample period) passes both checks the tuner already computes
(:mod:`flexbalance.tuning.linear_evaluation`):

* **spectral radius** ``ρ < 1``: every closed-loop mode decays;
* **disk margin** ``α ≥`` :data:`MIN_DISK_MARGIN` at the plant input (balanced, skew 0): the
  loop stays stable for any simultaneous gain change within the disk's gain margin and phase
  change within its phase margin, so modelling errors, the actuator's lag and the IMU's delay
  leave it upright.

The tuner asks more of what it ships (docs/TUNING.md: ``α ≥ 0.3`` on every plant of the ±20 %
box); this is the floor below which nothing runs.  A check is a few closed-loop eigenvalue
problems and one frequency sweep: fast enough for a parameter service (docs/BENCHMARKS.md).
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Optional

import numpy as np

from .linear_evaluation import disk_margins, FastSettings, Modal, PlantSet
from ..analysis.closed_loop import assemble
from ..errors import SchemeParameterError

MIN_DISK_MARGIN = 0.1
"""Smallest balanced disk margin α at the plant input a scheme may run with (±0.87 dB, ±5.7°)."""

__all__ = ['check_stable_with_margin', 'MIN_DISK_MARGIN', 'StabilityMargins', 'stability_margins']


@dataclass(frozen=True)
class StabilityMargins:
    """
    Stability of a scheme's linear closed loop on its design plant.

    Attributes
    ----------
    spectral_radius : float
        Largest |eigenvalue| of the discrete closed loop (< 1: stable).
    disk_margin : float
        Balanced disk margin α at the plant input; NaN for an unstable loop (no margin).
    gain_margin_db, phase_margin_deg : float
        The gain (dB) and phase (°) margins of that disk; NaN for an unstable loop.

    """

    spectral_radius: float
    disk_margin: float
    gain_margin_db: float
    phase_margin_deg: float

    def refusal(self) -> Optional[str]:
        """Return why a scheme with these margins must not run, or None if it may."""
        rho = self.spectral_radius
        if not rho < 1.0:  # NaN too
            return (
                f'the closed loop on the design plant is unstable (spectral radius {rho:.6g} ≥ 1)'
            )
        if not self.disk_margin >= MIN_DISK_MARGIN:
            return (
                f'the closed loop on the design plant has disk margin α = '
                f'{self.disk_margin:.3g} < {MIN_DISK_MARGIN:g} (gain margin '
                f'{self.gain_margin_db:.2f} dB, phase margin {self.phase_margin_deg:.1f}°)'
            )
        return None


def stability_margins(scheme, settings: FastSettings = FastSettings()) -> StabilityMargins:
    """
    Return the spectral radius and disk margin of ``scheme``'s loop on its design plant.

    Parameters
    ----------
    scheme : Scheme
        A designed scheme; its ``plant`` is the design plant.
    settings : FastSettings
        The disk margin's frequency grid (the tuner's).

    Returns
    -------
    StabilityMargins

    """
    plants = PlantSet.from_mapping({'design': scheme.plant})
    A, B, C, D = assemble(plants.matrices, scheme.linear_form())
    if not np.all(np.isfinite(A)):  # gains so large that the loop overflows
        return StabilityMargins(math.inf, math.nan, math.nan, math.nan)
    rho = float(np.max(np.abs(np.linalg.eigvals(A[0]))))
    if not rho < 1.0:  # no margin to speak of (and huge gains would upset the balancing)
        return StabilityMargins(rho, math.nan, math.nan, math.nan)
    b_w = np.zeros(A.shape[:2])
    b_w[:, :9] = plants.matrices[1]  # a signal added to the command at the plant input
    modal = Modal(A, B, C, D, plants.dt, b_w, plants.bands_hz[:, 0].mean(axis=1))
    alpha, gm, pm = disk_margins(modal, plants.bands_hz, settings.margin_grid)
    return StabilityMargins(rho, float(alpha[0]), float(gm[0]), float(pm[0]))


def check_stable_with_margin(scheme) -> StabilityMargins:
    """
    Return the margins of ``scheme``, or refuse it.

    Raises
    ------
    SchemeParameterError
        ``"<scheme>: refused: …"`` with the figure, when the loop on the design plant is
        unstable or its disk margin is below :data:`MIN_DISK_MARGIN`.

    """
    margins = stability_margins(scheme)
    why = margins.refusal()
    if why is not None:
        raise SchemeParameterError(f'{scheme.name}: refused: {why}')
    return margins
