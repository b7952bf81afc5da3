"""
Order-keeping matching of spectral peaks to structural modes (used by :mod:`.resonance_tracker`).

See :func:`matching_search`.
"""

from __future__ import annotations

import math

CONSISTENCY_WEIGHT = 3.0
FIRST_MODE_WEIGHT = 2.0  # the first mode's confidence counts double in the matching score


def matching_search(
    peaks, f, lo, hi, settings, leaves_per_stage=None, held=None, adopts=None, spacing=None
):
    """
    Find the best order-keeping matching of ``peaks`` to modes (a generator).

    ``peaks`` [(f Hz, prominence dB)] sorted by frequency, modes with estimates ``f`` (Hz) and
    allowed ranges ``[lo, hi]``; the generator yields after every ``leaves_per_stage``
    complete matchings scored (None: never) and returns the peak index per mode (None:
    unmatched).

    Admissible pair: the peak within ``search_ratio`` (log distance) of the mode's estimate and
    inside its range, and, with ``spacing`` (m−1 ratios ρ_i, e.g. f0_{i+1}/f0_i of the initial
    frequencies; ∞ switches the rule off for a pair), no nearer to where a neighbouring mode
    would be if the structure scaled uniformly:
    ``f_i (1+min_separation)/ρ_{i−1} ≤ f_peak ≤ f_i ρ_i/(1+min_separation)`` (a mode hidden by
    its damping filter must not take its neighbour's peak).  Order: with ``r_i`` the frequency
    mode i holds after this frame (its
    peak if ``adopts(i, confidence)``, else ``held[i]``, default ``f``), every mode's peak and
    ``r_i`` lie at least ``1 + min_separation`` above both ``r`` and the peak of the mode
    below (pruned while the matching is built) — so a mode can neither take a peak at or
    below its lower neighbour nor end up below it, even if that neighbour's peak is only
    measured, not adopted.
    Score: Σ confidence − CONSISTENCY_WEIGHT Σ |shift − mean shift| over the matched modes
    (shifts ``log(f_peak/f_est)``, mean weighted by confidence: the modes of one structure move
    together), plus (FIRST_MODE_WEIGHT − 1) × the first mode's confidence (the mode the damping
    filter needs; without it a weak extra match lets mode 2 take the first mode's peak).
    Ties go to the lower mode (larger residue), then to the more prominent peaks
    (a new peak grows while the averaged old one fades), then to the smaller distances, then
    to the first enumerated ("no peak" before the peaks, peaks in frequency order).
    """
    s = settings
    m = len(f)
    sep = 1.0 + s.min_separation
    span = s.confidence_high_db - s.confidence_low_db
    f = [float(v) for v in f]
    held = f if held is None else [float(v) for v in held]
    up = [math.inf] * m
    down = [0.0] * m
    if spacing is not None:
        for i in range(m - 1):
            if math.isfinite(spacing[i]):
                up[i] = f[i] * spacing[i] / sep
                down[i + 1] = f[i + 1] * sep / spacing[i]
    # per mode: admissible (j, f_peak, confidence, log shift, prominence, frequency held after)
    options = [
        _admissible(peaks, i, f[i], lo[i], hi[i], down[i], up[i], held[i], adopts, s, span)
        for i in range(m)
    ]
    best_key, best = None, [None] * m
    leaves = 0
    # explicit depth-first stack: (mode i, next peak index allowed, lower bound, pairs)
    stack = [(0, 0, 0.0, ())]
    while stack:
        i, start, bound, pairs = stack.pop()
        if i == m:
            key = _score(pairs)
            if best_key is None or key > best_key:
                best_key = key
                best = [None] * m
                for p in pairs:
                    best[p[0]] = p[1]
            leaves += 1
            if leaves_per_stage and leaves % leaves_per_stage == 0:
                yield
            continue
        # children pushed in reverse so they pop in enumeration order ("no peak" first)
        children = []
        if held[i] >= bound:
            children.append((i + 1, start, held[i] * sep, pairs))
        for j, fp, c, x, prom, r in options[i]:
            if j >= start and fp >= bound and r >= bound:
                children.append(
                    (i + 1, j + 1, max(fp, r) * sep, pairs + ((i, j, fp, c, x, prom),))
                )
        stack.extend(reversed(children))
    return best


def _score(pairs):
    """Return the sort key of one complete matching (pairs ``(i, j, f, conf, shift, prom)``)."""
    total = 0.0
    for p in pairs:
        total += p[3]
    if len(pairs) > 1 and total > 0:
        mean = sum(p[3] * p[4] for p in pairs) / total
        total -= CONSISTENCY_WEIGHT * sum(abs(p[4] - mean) for p in pairs)
    if pairs and pairs[0][0] == 0:
        total += (FIRST_MODE_WEIGHT - 1.0) * pairs[0][3]
    return (
        round(total, 9),
        -sum(p[0] * p[3] for p in pairs),
        sum(p[5] for p in pairs),
        -sum(abs(p[4]) for p in pairs),
    )


def _admissible(peaks, i, f_i, lo, hi, down, up, held, adopts, s, span):
    """Return mode ``i``'s admissible peaks ``(j, f, confidence, shift, prominence, held)``."""
    row = []
    for j, (fp, prom) in enumerate(peaks):
        x = math.log(fp / f_i)
        if abs(x) <= s.search_ratio and lo <= fp <= hi and down <= fp <= up:
            c = min(max((prom - s.confidence_low_db) / span, 0.0), 1.0)
            r = fp if (adopts is None or adopts(i, c)) else held
            row.append((j, fp, c, x, prom, r))
    return row
