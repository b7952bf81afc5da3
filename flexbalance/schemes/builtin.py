"""Register the built-in schemes, in the order of SPEC §2."""

from .kalman_lqr import KalmanLqr
from .kalman_pd import KalmanPd
from .pd_adaptive_notch import PdAdaptiveNotch, PdAdaptiveNotchDaf
from .pd_daf import PdDaf
from .pd_notch import PdNotch, PdNotchDaf
from .pd_plus import PdPlus
from .pd_resonant import PdResonant
from .registry import register
from .roo_pd import RooPd

register(PdPlus)
# filter-based schemes (SPEC §2.2–2.5)
register(PdDaf)
register(PdResonant)
register(PdNotch)
register(PdNotchDaf)
# model-based schemes (SPEC §2.6–2.8)
register(RooPd)
register(KalmanPd)
register(KalmanLqr)
# self-tuning notch schemes (docs/ADAPTIVE_NOTCH.md)
register(PdAdaptiveNotch)
register(PdAdaptiveNotchDaf)
