"""Registers the built-in schemes, in the order of SPEC §2."""

from .pd_plus import PdPlus
from .registry import register

register(PdPlus)
# --- filter-based schemes (SPEC §2.2–2.5) ---
from .pd_daf import PdDaf  # noqa: E402
from .pd_notch import PdNotch, PdNotchDaf  # noqa: E402
from .pd_resonant import PdResonant  # noqa: E402

register(PdDaf)
register(PdResonant)
register(PdNotch)
register(PdNotchDaf)

# --- model-based schemes (SPEC §2.6–2.8) ---
from .kalman_lqr import KalmanLqr  # noqa: E402
from .kalman_pd import KalmanPd  # noqa: E402
from .roo_pd import RooPd  # noqa: E402

register(RooPd)
register(KalmanPd)
register(KalmanLqr)

# --- self-tuning notch schemes (issue 7, docs/ADAPTIVE_NOTCH.md) ---
from .pd_adaptive_notch import PdAdaptiveNotch, PdAdaptiveNotchDaf  # noqa: E402

register(PdAdaptiveNotch)
register(PdAdaptiveNotchDaf)
