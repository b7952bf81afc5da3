"""
Tests of the online resonance tracker (flexbalance.estimation.resonance_tracker).

Expectations are independent of the tracker: signals synthesised here from resonators with
known natural frequencies (a lightly damped band-pass driven by white noise has its spectral
peak at its natural frequency), pure low-frequency (rigid-body) motion with no resonance at
all, the slew-rate bound stated by the settings, and a brute-force enumeration as a second
implementation of the peak-to-mode matching.
"""

from __future__ import annotations

import itertools
import math

from flexbalance.estimation import ResonanceTracker, TrackerError, TrackerSettings
from flexbalance.estimation.matching import (
    CONSISTENCY_WEIGHT,
    FIRST_MODE_WEIGHT,
    matching_search,
)
import numpy as np
import pytest
from scipy import signal

DT = 0.001
NOMINAL_HZ = (9.8, 13.8, 15.7)
CONVERGENCE_S = 30.0  # stated convergence time from the start, all three modes
CONVERGENCE_MODE1_S = 20.0  # ... first mode (docs/ADAPTIVE_NOTCH.md)
STEP_MODE1_S = 15.0  # after a 20 % step of all frequencies: first mode tracked within
STEP_ALL_S = 30.0  # ... and all three (the averaged old peaks must fade first)


def resonances(f_hz, n, rng, gains=(1.0, 0.7, 0.7), damping=0.015, noise=1.0):
    """
    Return white-noise-driven band-pass resonators at f_hz plus white measurement noise.

    With the default gains the first peak stands ≈ 17 dB, the others 6–10 dB over their
    surroundings in the averaged spectrum.
    """
    x = np.zeros(n)
    for f, g in zip(f_hz, gains):
        w = 2 * math.pi * f
        b, a = signal.bilinear([0, 0.05 * g * w * w, 0], [1, 2 * damping * w, w * w], fs=1 / DT)
        x += signal.lfilter(b, a, rng.standard_normal(n))
    return x + noise * rng.standard_normal(n)


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_converges_to_known_resonances(seed):
    rng = np.random.default_rng(seed)
    true = np.array(NOMINAL_HZ) * 0.85  # 15 % away from the initial estimates
    x = resonances(true, 40000, rng)
    tr = ResonanceTracker(NOMINAL_HZ, DT)
    est = tr.process(x)  # one row per decimated sample (20 ms)
    t = (np.arange(len(est)) + 1) * DT * tr.settings.decimation
    # every published estimate within 2 % from the stated times on
    err = np.abs(est / true - 1)
    assert np.all(err[t >= CONVERGENCE_MODE1_S, 0] < 0.02), np.max(
        err[t >= CONVERGENCE_MODE1_S, 0]
    )
    assert np.all(err[t >= CONVERGENCE_S] < 0.02), np.max(err[t >= CONVERGENCE_S], axis=0)


def test_rigid_body_motion_invents_no_resonance():
    rng = np.random.default_rng(3)
    n = 40000
    t = np.arange(n) * DT
    # pendulum-band motion 1000× the noise: sinusoids, a step-like swing, and a slow ramp
    rigid = (
        800 * np.sin(2 * math.pi * 0.5 * t)
        + 500 * np.sin(2 * math.pi * 1.7 * t + 1.0)
        + 300 * np.sin(2 * math.pi * 3.2 * t)
        + 400 * (t > 15) * (1 - np.exp(-(t - 15) / 0.3))
        + 20 * t
    )
    x = rigid + rng.standard_normal(n)
    tr = ResonanceTracker(NOMINAL_HZ, DT)
    est = tr.process(x)
    s = tr.settings
    # every hop after the first full window is a frame (none is a transient: the motion is steady)
    assert tr.frames + tr.transients_skipped == (n // s.decimation - s.fft_size) // s.hop + 1
    np.testing.assert_array_equal(est[-1], NOMINAL_HZ)  # held exactly
    assert np.all(tr.confidence < 0.5)


def test_weak_excitation_holds_estimate():
    rng = np.random.default_rng(4)
    x = resonances(np.array(NOMINAL_HZ) * 0.9, 30000, rng, gains=(0.02, 0.01, 0.01))
    tr = ResonanceTracker(NOMINAL_HZ, DT)
    est = tr.process(x)
    np.testing.assert_array_equal(est[-1], NOMINAL_HZ)
    assert np.all(tr.confidence < 0.5)


def test_step_change_of_frequencies_is_tracked_within_rate_limit():
    rng = np.random.default_rng(5)
    n1, n2 = 25000, 35000
    # equally strong modes: a weak higher mode can be matched late (docs/ADAPTIVE_NOTCH.md)
    g = (1.0, 1.0, 1.0)
    x = np.concatenate(
        [resonances(NOMINAL_HZ, n1, rng, g), resonances(np.array(NOMINAL_HZ) * 0.8, n2, rng, g)]
    )
    s = TrackerSettings()
    tr = ResonanceTracker(NOMINAL_HZ, DT, s)
    est = tr.process(x)
    t = (np.arange(len(est)) + 1) * DT * s.decimation
    before = est[(t > 20) & (t <= n1 * DT)]
    assert np.all(np.abs(before / np.array(NOMINAL_HZ) - 1) < 0.02)
    new = 0.8 * np.array(NOMINAL_HZ)
    assert np.all(np.abs(est[t >= n1 * DT + STEP_MODE1_S, 0] / new[0] - 1) < 0.02)
    after = est[t >= n1 * DT + STEP_ALL_S]
    assert np.all(np.abs(after / new - 1) < 0.02), after[-1]
    # never faster than the slew-rate limit (relative per decimated sample)
    rel = np.abs(np.diff(est, axis=0)) / est[:-1]
    assert np.max(rel) <= s.max_rate * s.decimation * DT * (1 + 1e-9)


def test_stage_work_is_split():
    """
    The frame analysis never runs in the sample that completes the frame.

    And it is spread over at least four calls (FFT | peak bins | refinement | matching and
    adoption).
    """
    tr = ResonanceTracker(NOMINAL_HZ, DT)
    rng = np.random.default_rng(0)
    stages = 0
    for v in rng.standard_normal(9000):
        tr.update(float(v))
        stages += tr.work()
    assert tr.frames >= 1 and stages >= 4 * tr.frames


def test_push_is_update_and_reports_pending_work():
    """``push`` (the per-sample API of a caller that runs the stages) equals ``update``."""
    rng = np.random.default_rng(1)
    x = resonances(np.array(NOMINAL_HZ), 12000, rng)
    a, b = ResonanceTracker(NOMINAL_HZ, DT), ResonanceTracker(NOMINAL_HZ, DT)
    for v in x:
        a.update(float(v))
        a.work()
        pending = b.push(float(v))
        assert pending == b.pending
        if pending:
            b.work()
    assert b.push(math.nan) == b.pending  # a non-finite sample is ignored
    np.testing.assert_array_equal(a.frequencies_hz, b.frequencies_hz)
    assert a.frames == b.frames > 0


def brute_force_matching(peaks, f, lo, hi, s, held, adopts, spacing):
    """
    Second implementation.

    Every assignment of a peak (or none) to each mode, filtered by the documented rules, scored as
    documented; the first best in enumeration order.
    """
    m, sep = len(f), 1 + s.min_separation
    best = (None, [None] * m)
    for assign in itertools.product([None] + list(range(len(peaks))), repeat=m):
        used = [j for j in assign if j is not None]
        if used != sorted(set(used)):
            continue  # each peak once, in mode order
        ok, pairs, bound = True, [], 0.0
        for i, j in enumerate(assign):
            if j is None:
                r = held[i]
                ok &= r >= bound
                bound = r * sep
                continue
            fp, prom = peaks[j]
            x = math.log(fp / f[i])
            c = min(
                max(
                    (prom - s.confidence_low_db) / (s.confidence_high_db - s.confidence_low_db), 0
                ),
                1,
            )
            r = fp if adopts(i, c) else held[i]
            ok &= abs(x) <= s.search_ratio and lo[i] <= fp <= hi[i] and fp >= bound and r >= bound
            ok &= i == m - 1 or fp <= f[i] * spacing[i] / sep
            ok &= i == 0 or fp >= f[i] * sep / spacing[i - 1]
            bound = max(fp, r) * sep
            pairs.append((i, c, x, prom))
        if not ok:
            continue
        total = sum(c for _, c, _, _ in pairs)
        if len(pairs) > 1 and total > 0:
            mean = sum(c * x for _, c, x, _ in pairs) / total
            total -= CONSISTENCY_WEIGHT * sum(abs(x - mean) for _, _, x, _ in pairs)
        total += (FIRST_MODE_WEIGHT - 1) * sum(c for i, c, _, _ in pairs if i == 0)
        key = (
            round(total, 9),
            -sum(i * c for i, c, _, _ in pairs),
            sum(p for *_, p in pairs),
            -sum(abs(x) for _, _, x, _ in pairs),
        )
        if best[0] is None or key > best[0]:
            best = (key, list(assign))
    return best[1]


def test_matching_equals_brute_force():
    s = TrackerSettings()
    rng = np.random.default_rng(11)
    f0 = np.array(NOMINAL_HZ)
    lo, hi = f0 * (1 - s.max_deviation), f0 * (1 + s.max_deviation)
    checked = 0
    for trial in range(150):
        f = f0 * rng.uniform(0.8, 1.2)
        held = f * rng.uniform(0.97, 1.03, 3)
        peaks = sorted(
            (float(rng.uniform(6, 22)), float(rng.uniform(6, 14)))
            for _ in range(rng.integers(1, 6))
        )
        thresholds = rng.choice([0.5, math.inf], 3)
        adopts = lambda i, c: c >= thresholds[i]  # noqa: E731
        spacing = [f0[1] / f0[0], rng.choice([f0[2] / f0[1], math.inf])]
        gen = matching_search(peaks, f, lo, hi, s, 2, held, adopts, spacing)
        try:
            while True:
                next(gen)
        except StopIteration as done:
            got = done.value
        want = brute_force_matching(peaks, f, lo, hi, s, held, adopts, spacing)
        # itertools.product enumerates in the documented tie order (no peak first, then peaks
        # ascending, mode by mode), so even exact ties must agree
        assert got == want, (peaks, f, got, want)
        checked += any(j is not None for j in want)
    assert checked > 50


@pytest.mark.parametrize(
    'kw, name',
    [
        ({'fft_size': 100}, 'fft_size'),
        ({'hop': 0}, 'hop'),
        ({'averaging': 0.0}, 'averaging'),
        ({'confidence_low_db': 12.0, 'confidence_high_db': 6.0}, 'confidence_high_db'),
        ({'max_rate': -1.0}, 'max_rate'),
    ],
)
def test_invalid_settings(kw, name):
    with pytest.raises(TrackerError, match=name):
        TrackerSettings(**kw)


def test_invalid_initial_and_band():
    with pytest.raises(TrackerError, match='initial_hz'):
        ResonanceTracker((13.8, 9.8), DT)
    with pytest.raises(TrackerError, match='max_frequency_hz'):
        ResonanceTracker(NOMINAL_HZ, DT, TrackerSettings(decimation=40))
