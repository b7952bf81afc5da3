"""
Bounds of the nodes' scheduled inputs from the network: the disturbance and the reference.

Any participant of the domain can publish on ``disturbance`` and ``reference``; a value is used
only if it is finite and physically possible, else it is dropped and counted (the node says so
in ``/diagnostics``), and the schedule of pending changes holds at most
:data:`~flexbalance.topics.SCHEDULE_CAPACITY` entries (:class:`~flexbalance.topics.Schedule`).

* **disturbance** ``|d| ≤`` :data:`DISTURBANCE_LIMIT_FACTOR` ``· T_max``: a simulated push of
  any strength a test may want (the SPEC's impulse is 280 N·m, 2.3 T_max), far from where the
  simulated plant's state or its IMU's numbers stop being finite;
* **reference** (the controller): ``|φ_des|``, ``|φ̇_des|`` within the controller's
  ``limits.max_reference_*`` (:func:`~flexbalance.safety.checks.check_reference`); the metrics
  node, which records what was sent, drops only what no torso can do (:func:`recorded_reference`
  with the IMU plausibility bounds ``limits.max_angle``, ``limits.max_rate``).
"""

from __future__ import annotations

import math
from typing import Optional

from .checks import check_reference, PhysicalBounds

DISTURBANCE_LIMIT_FACTOR = 100.0
"""Largest accepted disturbance torque, in multiples of the actuator's ``torque_max``."""

__all__ = [
    'check_disturbance', 'DISTURBANCE_LIMIT_FACTOR', 'disturbance_limit', 'recorded_reference',
]


def disturbance_limit(torque_max: float) -> float:
    """Return the largest accepted ``|d|``, N·m, for an actuator of ``torque_max`` N·m."""
    return DISTURBANCE_LIMIT_FACTOR * torque_max


def check_disturbance(d: float, torque_max: float) -> Optional[str]:
    """Return why a disturbance torque ``d`` (N·m) is dropped, or None if it is used."""
    if not math.isfinite(d):
        return f'disturbance: non-finite torque {d!r}'
    limit = disturbance_limit(torque_max)
    if abs(d) > limit:
        return (
            f'disturbance: {d:.6g} N·m outside ±{limit:g} N·m '
            f'({DISTURBANCE_LIMIT_FACTOR:g} × torque_max)'
        )
    return None


def recorded_reference(phi_des: float, dphi_des: float, bounds: PhysicalBounds) -> Optional[str]:
    """Return why the metrics node drops a reference (not finite, beyond any torso), or None."""
    possible = PhysicalBounds(
        max_reference_angle=bounds.max_angle, max_reference_rate=bounds.max_rate
    )
    return check_reference(phi_des, dphi_des, possible)
