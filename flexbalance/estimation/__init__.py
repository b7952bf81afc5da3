"""
Online identification of the structural resonances (pure numpy, no ROS).

:mod:`.modal_probe` measures the open-loop response ``u → a_m`` with a probe torque and fits
the structural modes to it, with a confidence per mode (used by the self-tuning notch schemes);
:mod:`.resonance_tracker` tracks the peaks of the closed-loop spectrum of a raw IMU signal
(no probe; the loop pulls the peaks, docs/ADAPTIVE_NOTCH.md).  Both run at the sample rate with
bounded per-sample cost.
"""

from .modal_probe import ModalProbeTracker
from .probe import ProbeSettings
from .resonance_tracker import ResonanceTracker, TrackerError, TrackerSettings

__all__ = [
    'ModalProbeTracker',
    'ProbeSettings',
    'ResonanceTracker',
    'TrackerError',
    'TrackerSettings',
]
