"""
Robustness study of SPEC §4: the scheme keeps its nominal design, the plant varies.

Ten variants, each ±20 % on one group of plant parameters, plus the nominal plant:

==============================  =====================================================
variant                          fields changed (all others identical to nominal)
==============================  =====================================================
``frequencies-20%`` / ``+20%``   ``resonance_freqs_hz`` and ``antiresonance_freqs_hz``
                                 (all six structural frequencies together)
``first_pair-20%`` / ``+20%``    element 0 of ``resonance_freqs_hz`` and of
                                 ``antiresonance_freqs_hz`` (first resonance/anti-resonance)
``damping-20%`` / ``+20%``       ``resonance_damping`` and ``antiresonance_damping``
``length-20%`` / ``+20%``        ``length`` (l)
``inertia-20%`` / ``+20%``       ``inertia_cog`` (I_CoG)
==============================  =====================================================

The first-pair variant keeps each resonance below its anti-resonance, as the parameter
validation requires; at +20 % the first pair (11.8/13.2 Hz) moves between the second
resonance and its anti-resonance — which is what "vary the first pair" means physically.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Dict, List

import numpy as np

from .closed_loop import closed_loop
from .frequency_response import analytic_peaks, resonance_bands
from ..model.parameters import PlantParameters

NOMINAL = 'nominal'
VARIATION = 0.20


def _scaled(values, factor, only_first=False):
    if only_first:
        return (values[0] * factor,) + tuple(values[1:])
    return tuple(v * factor for v in values)


def plant_variants(
    nominal: PlantParameters, variation: float = VARIATION
) -> Dict[str, PlantParameters]:
    """
    Return the nominal plant and the ten ±``variation`` variants (see the module docstring).

    Parameters
    ----------
    nominal : PlantParameters
        The nominal plant.
    variation : float
        Relative change, 0.2 for ±20 %.

    Returns
    -------
    dict name → PlantParameters, ``"nominal"`` first, then the variants in the table's order
    (``-`` before ``+``).

    """
    if not (0.0 < variation < 1.0):
        raise ValueError(f'variation: must be in (0, 1), got {variation!r}')
    pct = int(round(100 * variation))
    out = {NOMINAL: nominal}
    groups = [
        (
            'frequencies',
            lambda p, k: p.replace(
                resonance_freqs_hz=_scaled(p.resonance_freqs_hz, k),
                antiresonance_freqs_hz=_scaled(p.antiresonance_freqs_hz, k),
            ),
        ),
        (
            'first_pair',
            lambda p, k: p.replace(
                resonance_freqs_hz=_scaled(p.resonance_freqs_hz, k, only_first=True),
                antiresonance_freqs_hz=_scaled(p.antiresonance_freqs_hz, k, only_first=True),
            ),
        ),
        (
            'damping',
            lambda p, k: p.replace(
                resonance_damping=_scaled(p.resonance_damping, k),
                antiresonance_damping=_scaled(p.antiresonance_damping, k),
            ),
        ),
        ('length', lambda p, k: p.replace(length=p.length * k)),
        ('inertia', lambda p, k: p.replace(inertia_cog=p.inertia_cog * k)),
    ]
    for group, make in groups:
        for sign in (-1, +1):
            name = f'{group}{"-" if sign < 0 else "+"}{pct}%'
            out[name] = make(nominal, 1.0 + sign * variation)
    return out


VARIANT_FIELDS = {
    'frequencies': ('resonance_freqs_hz', 'antiresonance_freqs_hz'),
    'first_pair': ('resonance_freqs_hz', 'antiresonance_freqs_hz'),
    'damping': ('resonance_damping', 'antiresonance_damping'),
    'length': ('length',),
    'inertia': ('inertia_cog',),
}
"""The dataclass fields each variant group changes (documentation and tests)."""


@dataclass(frozen=True)
class RobustnessSummary:
    """
    Resonance peaks of ``G_d`` over the plant variants.

    Attributes
    ----------
    peaks_db : dict variant name → list of 3 floats (NaN for an unstable variant)
    unstable : list of variant names whose linear closed loop is unstable
    range_db : list of 3 (min, max) over the stable variants
    max_db : list of 3 floats, ``|G_d(jω_r,i)|_max`` over the stable variants

    """

    peaks_db: Dict[str, List[float]]
    unstable: List[str]
    range_db: List[tuple]
    max_db: List[float]

    def as_dict(self):
        return {
            'peaks_db': self.peaks_db,
            'unstable_variants': self.unstable,
            'range_db': [list(r) for r in self.range_db],
            'max_db': self.max_db,
        }


def summarise(peaks_db: Dict[str, List[float]], unstable) -> RobustnessSummary:
    """Range and maximum per resonance over the variants not listed in ``unstable``."""
    stable = [np.asarray(v, dtype=float) for k, v in peaks_db.items() if k not in unstable]
    n = len(next(iter(peaks_db.values()))) if peaks_db else 3
    if stable:
        arr = np.vstack(stable)
        with np.errstate(all='ignore'):
            lo = np.nanmin(arr, axis=0) if np.any(np.isfinite(arr)) else np.full(n, np.nan)
            hi = np.nanmax(arr, axis=0) if np.any(np.isfinite(arr)) else np.full(n, np.nan)
    else:
        lo = hi = np.full(n, np.nan)
    return RobustnessSummary(
        dict(peaks_db),
        list(unstable),
        [(float(a), float(b)) for a, b in zip(lo, hi)],
        [float(b) for b in hi],
    )


def analytic_robustness(scheme, variants: Dict[str, PlantParameters]) -> RobustnessSummary:
    """
    Peaks of the analytic ``G_d`` of ``scheme`` (nominal design) on each plant variant.

    Each variant's peaks are searched around its own resonances.
    """
    peaks, unstable = {}, []
    for name, plant in variants.items():
        cl = closed_loop(scheme, plant)
        if not cl.is_stable:
            unstable.append(name)
            peaks[name] = [math.nan] * 3
            continue
        peaks[name] = [p.magnitude_db for p in analytic_peaks(cl, resonance_bands(plant))]
    return summarise(peaks, unstable)


def unstable_variants(scheme, variants: Dict[str, PlantParameters]) -> List[str]:
    """Names of the variants whose linear closed loop with ``scheme`` is unstable."""
    return [name for name, plant in variants.items() if not closed_loop(scheme, plant).is_stable]
