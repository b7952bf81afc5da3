"""
Online identification of the structural resonances (pure numpy, no ROS).

:mod:`.modal_probe` measures the open-loop response ``u → a_m`` with a probe torque and fits
the structural modes to it, with a confidence per mode (used by the self-tuning notch schemes);
it runs at the sample rate with bounded per-sample cost.
"""

from .modal_probe import ModalProbeTracker
from .probe import ProbeSettings, TrackerError

__all__ = [
    'ModalProbeTracker',
    'ProbeSettings',
    'TrackerError',
]
