"""
Degenerate fits of the plant's parameters: what was checked, what was found (docs/IDENTIFY.md).

A least-squares fit always returns numbers; these checks say which of them the data do not
hold.  On the fit's Jacobian (columns: log-ratios of the free entries): its numerical rank and
condition, and the entries that make up its weak directions.  On the fitted plant: a resonance
and an anti-resonance that cancel (closer than their bandwidths), a mode at the edge of the
fitted band or outside it, a damping at the edge of the physical range, two resonances (or two
anti-resonances) merged into one.  Every entry any check names is *not identified*.
"""

from __future__ import annotations

import math

import numpy as np

RANK_TOLERANCE = 1e-10  # a singular value below this share of the largest is numerically zero
CONDITION_MAX = 1e7  # a Jacobian condition beyond this is rank deficient in practice
WEAK_SHARE = 0.3  # an entry with more than this share of a weak direction is not identified
DAMPING_RANGE = (5e-4, 0.5)  # a fitted damping outside: at the edge of what a spine can have
EDGE_BANDWIDTHS = 1.0  # a mode within this many half-power half-widths of a band edge
CHECKS = ('rank', 'condition', 'weak_directions', 'cancellations', 'band_edges', 'bounds',
          'merged_modes')
KINDS = (('resonance_freqs_hz', 'resonance_damping'),
         ('antiresonance_freqs_hz', 'antiresonance_damping'))


def _modes(plant, kind):
    """Return ``[(index, damped Hz, damping, natural rad/s)]`` of one kind of mode."""
    freq_name, damp_name = kind
    rows = []
    for i, (f, d) in enumerate(zip(getattr(plant, freq_name), getattr(plant, damp_name))):
        rows.append((i, f, d, 2 * math.pi * f / math.sqrt(1 - d * d)))
    return rows


def _entries(kind, i):
    return [f'{kind[0]}[{i}]', f'{kind[1]}[{i}]']


def jacobian_checks(jacobian, free_names) -> dict:
    """
    Return the rank, condition and the entries of the weak directions of a fit's Jacobian.

    Columns are scaled to unit norm first (an entry's own scale is not a degeneracy); a weak
    direction is a right singular vector whose singular value is below ``1/CONDITION_MAX`` of
    the largest.
    """
    J = np.asarray(jacobian, dtype=float)
    if J.size == 0:
        return {'rank': 0, 'n_free': 0, 'condition': math.inf, 'weak_entries': []}
    norms = np.linalg.norm(J, axis=0)
    scaled = J / np.where(norms > 0, norms, 1.0)
    _, sv, vt = np.linalg.svd(scaled, full_matrices=False)
    rank = int(np.sum(sv > sv[0] * RANK_TOLERANCE))
    condition = float(sv[0] / sv[-1]) if sv[-1] > 0 else math.inf
    weak = set(np.array(free_names)[norms == 0].tolist())
    for s, v in zip(sv, vt):
        if s < sv[0] / CONDITION_MAX:
            weak.update(np.array(free_names)[v ** 2 > WEAK_SHARE].tolist())
    return {'rank': rank, 'n_free': len(free_names), 'condition': condition,
            'weak_entries': sorted(weak)}


def plant_checks(plant, band_hz) -> dict:
    """
    Return the cancellations, band-edge modes, dampings at a bound and merged modes of ``plant``.

    A resonance and an anti-resonance cancel when their natural frequencies are closer than the
    sum of their half-power half-widths ``D ω``; two modes of one kind merge on the same rule.
    """
    resonances, antiresonances = (_modes(plant, kind) for kind in KINDS)
    cancellations, merged, edges, bounds = [], [], [], []
    for i, _, dp, wp in resonances:
        for j, _, dz, wz in antiresonances:
            if abs(wp - wz) < dp * wp + dz * wz:
                cancellations.append({'resonance': i, 'antiresonance': j,
                                      'separation_hz': abs(wp - wz) / (2 * math.pi),
                                      'bandwidth_hz': (dp * wp + dz * wz) / (2 * math.pi)})
    for kind, rows in zip(KINDS, (resonances, antiresonances)):
        for (i, _, d1, w1), (j, _, d2, w2) in zip(rows, rows[1:]):
            if abs(w2 - w1) < d1 * w1 + d2 * w2:
                merged.append({'field': kind[0], 'modes': [i, j]})
        for i, f, d, _ in rows:
            half_width = EDGE_BANDWIDTHS * d * f
            if f - half_width < band_hz[0] or f + half_width > band_hz[1]:
                edges.append({'field': kind[0], 'mode': i, 'frequency_hz': f,
                              'band_hz': list(band_hz)})
            if not DAMPING_RANGE[0] <= d <= DAMPING_RANGE[1]:
                bounds.append({'field': kind[1], 'mode': i, 'damping': d,
                               'range': list(DAMPING_RANGE)})
    return {'cancellations': cancellations, 'band_edges': edges, 'at_bounds': bounds,
            'merged_modes': merged}


def check_degeneracy(plant, jacobian, free_names, band_hz) -> dict:
    """
    Run every check on a fit and name the entries it leaves not identified.

    Parameters
    ----------
    plant : PlantParameters
        The fitted plant.
    jacobian : ndarray, shape (R, P)
        Jacobian of the fit's weighted residuals in its free log-ratios.
    free_names : list of str
        The P free entries (``'mass'``, ``'resonance_damping[1]'``).
    band_hz : (float, float)
        The fitted band, Hz.

    Returns
    -------
    dict
        ``checked`` (names of the checks), each check's findings, ``not_identified`` (entry
        names), ``degenerate`` (a structural finding: rank, cancellation, merge, edge, bound).

    """
    found = jacobian_checks(jacobian, free_names)
    found.update(plant_checks(plant, band_hz))
    names = set(found['weak_entries'])
    for c in found['cancellations']:
        names.update(_entries(KINDS[0], c['resonance']) + _entries(KINDS[1], c['antiresonance']))
    for m in found['merged_modes']:
        kind = KINDS[0] if m['field'] == KINDS[0][0] else KINDS[1]
        for i in m['modes']:
            names.update(_entries(kind, i))
    for e in found['band_edges']:
        names.update(_entries(KINDS[0] if e['field'] == KINDS[0][0] else KINDS[1], e['mode']))
    for b in found['at_bounds']:
        names.add(f"{b['field']}[{b['mode']}]")
    rank_deficient = found['rank'] < found['n_free'] or found['condition'] > CONDITION_MAX
    found['rank_deficient'] = bool(rank_deficient)
    found['degenerate'] = bool(rank_deficient or found['cancellations'] or found['merged_modes']
                               or found['band_edges'] or found['at_bounds'])
    found['not_identified'] = sorted(names)
    found['checked'] = list(CHECKS)
    return found


def describe(found) -> list:
    """Return one warning per finding of :func:`check_degeneracy` (empty when none)."""
    out = []
    if found['rank_deficient']:
        out.append(f"the fit's Jacobian is rank deficient (rank {found['rank']} of "
                   f"{found['n_free']}, condition {found['condition']:.3g})")
    for c in found['cancellations']:
        out.append(f"resonance {c['resonance'] + 1} and anti-resonance {c['antiresonance'] + 1} "
                   f"cancel ({c['separation_hz']:.3g} Hz apart, bandwidths "
                   f"{c['bandwidth_hz']:.3g} Hz)")
    for m in found['merged_modes']:
        out.append(f"{m['field']} {m['modes'][0] + 1} and {m['modes'][1] + 1} merge")
    for e in found['band_edges']:
        out.append(f"{e['field']}[{e['mode']}] at {e['frequency_hz']:.4g} Hz is at the edge of "
                   f"the fitted band {e['band_hz'][0]:g}–{e['band_hz'][1]:g} Hz")
    for b in found['at_bounds']:
        out.append(f"{b['field']}[{b['mode']}] = {b['damping']:.3g} is at the edge of the "
                   f"physical range {b['range'][0]:g}–{b['range'][1]:g}")
    return out
