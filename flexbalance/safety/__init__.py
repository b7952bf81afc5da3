"""
The controller-side safety layer (pure, no ROS).

:mod:`.supervisor` — :class:`~.supervisor.SafeController`, the supervised controller (input
and stamp checks, fallback, final clamp); :mod:`.checks` — physical bounds, the state bound,
the safety configuration, the clamp and the command deadman; :mod:`.stamps` — stamp checks
(latency baseline, sample clock, rate check, interleaving).
"""

from .checks import (
    check_measurement,
    check_quaternion,
    check_reference,
    COUNTERS,
    PhysicalBounds,
    SafetyConfig,
    SafetyError,
    state_bound,
    TorqueClamp,
)
from .stamps import InterleaveDetector, RateCheck, SampleClock, StampMonitor, StampPolicy
from .supervisor import SafeController

__all__ = [
    'check_measurement',
    'check_quaternion',
    'check_reference',
    'COUNTERS',
    'InterleaveDetector',
    'PhysicalBounds',
    'RateCheck',
    'SafeController',
    'SafetyConfig',
    'SafetyError',
    'SampleClock',
    'StampMonitor',
    'StampPolicy',
    'state_bound',
    'TorqueClamp',
]
