"""The built-in schemes, in the order of SPEC §2 (the registry registers them in this order)."""

from .kalman_lqr import KalmanLqr
from .kalman_pd import KalmanPd
from .pd_adaptive_notch import PdAdaptiveNotch, PdAdaptiveNotchDaf
from .pd_daf import PdDaf
from .pd_notch import PdNotch, PdNotchDaf
from .pd_plus import PdPlus
from .pd_resonant import PdResonant
from .roo_pd import RooPd

BUILTIN_SCHEMES = (
    PdPlus,
    # filter-based schemes (SPEC §2.2–2.5)
    PdDaf,
    PdResonant,
    PdNotch,
    PdNotchDaf,
    # model-based schemes (SPEC §2.6–2.8)
    RooPd,
    KalmanPd,
    KalmanLqr,
    # self-tuning notch schemes (docs/ADAPTIVE_NOTCH.md)
    PdAdaptiveNotch,
    PdAdaptiveNotchDaf,
)
