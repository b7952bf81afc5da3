"""
Online identification of the structural resonances (pure numpy, no ROS).

:mod:`.resonance_tracker` estimates the spine's resonance frequencies from a raw IMU signal at
the sample rate with bounded per-sample cost; :mod:`.robustness_adaptive` compares the
self-tuning notch scheme with the fixed notch on the ±20 % frequency variants (SPEC §4).
"""

from .resonance_tracker import ResonanceTracker, TrackerError, TrackerSettings

__all__ = ['ResonanceTracker', 'TrackerError', 'TrackerSettings']
