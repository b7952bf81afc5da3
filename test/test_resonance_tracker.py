"""Tests of the online resonance tracker (flexbalance.estimation.resonance_tracker).

Expectations are independent of the tracker: signals synthesised here from resonators with
known natural frequencies (a lightly damped band-pass driven by white noise has its spectral
peak at its natural frequency), pure low-frequency (rigid-body) motion with no resonance at
all, and the slew-rate bound stated by the settings.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal

from flexbalance.estimation import ResonanceTracker, TrackerError, TrackerSettings

DT = 0.001
NOMINAL_HZ = (9.8, 13.8, 15.7)
CONVERGENCE_S = 20.0        # stated convergence time from the start (docs/ADAPTIVE_NOTCH.md)
STEP_MODE1_S = 15.0         # after a 20 % step of all frequencies: first mode tracked within
STEP_ALL_S = 30.0           # ... and all three (the averaged old peaks must fade first)


def resonances(f_hz, n, rng, gains=(1.0, 0.7, 0.7), damping=0.015, noise=1.0):
    """Sum of white-noise-driven band-pass resonators at f_hz plus white measurement noise
    (with the default gains each peak stands 12–20 dB over the floor of the averaged spectrum)."""
    x = np.zeros(n)
    for f, g in zip(f_hz, gains):
        w = 2 * math.pi * f
        b, a = signal.bilinear([0, 0.05 * g * w * w, 0], [1, 2 * damping * w, w * w], fs=1 / DT)
        x += signal.lfilter(b, a, rng.standard_normal(n))
    return x + noise * rng.standard_normal(n)


@pytest.mark.parametrize("seed", [0, 1])
def test_converges_to_known_resonances(seed):
    rng = np.random.default_rng(seed)
    true = np.array(NOMINAL_HZ) * 0.85          # 15 % away from the initial estimates
    x = resonances(true, 40000, rng)
    tr = ResonanceTracker(NOMINAL_HZ, DT)
    est = tr.process(x)                           # one row per decimated sample (20 ms)
    t = (np.arange(len(est)) + 1) * DT * tr.settings.decimation
    err = np.abs(est[t >= CONVERGENCE_S] / true - 1)
    # within 2 % on at least 95 % of the samples after the stated time, for every mode
    assert np.all(np.mean(err < 0.02, axis=0) >= 0.95), np.max(err, axis=0)
    assert np.all(np.abs(np.median(est[t >= CONVERGENCE_S], axis=0) / true - 1) < 0.01)


def test_rigid_body_motion_invents_no_resonance():
    rng = np.random.default_rng(3)
    n = 40000
    t = np.arange(n) * DT
    # pendulum-band motion 1000× the noise: sinusoids, a step-like swing, and a slow ramp
    rigid = (800 * np.sin(2 * math.pi * 0.5 * t) + 500 * np.sin(2 * math.pi * 1.7 * t + 1.0)
             + 300 * np.sin(2 * math.pi * 3.2 * t) + 400 * (t > 15) * (1 - np.exp(-(t - 15) / 0.3))
             + 20 * t)
    x = rigid + rng.standard_normal(n)
    tr = ResonanceTracker(NOMINAL_HZ, DT)
    est = tr.process(x)
    assert tr.frames > 40
    np.testing.assert_array_equal(est[-1], NOMINAL_HZ)      # held exactly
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
    x = np.concatenate([resonances(NOMINAL_HZ, n1, rng, g),
                        resonances(np.array(NOMINAL_HZ) * 0.8, n2, rng, g)])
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
    """The frame analysis never runs in the same call as the sample that triggered it."""
    tr = ResonanceTracker(NOMINAL_HZ, DT)
    rng = np.random.default_rng(0)
    stages = 0
    for v in rng.standard_normal(7000):
        tr.update(float(v))
        stages += tr.work()
    assert tr.frames >= 1 and stages >= 4 * tr.frames


@pytest.mark.parametrize("kw, name", [({"fft_size": 100}, "fft_size"), ({"hop": 0}, "hop"),
                                      ({"averaging": 0.0}, "averaging"),
                                      ({"confidence_low_db": 12.0, "confidence_high_db": 6.0},
                                       "confidence_high_db"),
                                      ({"max_rate": -1.0}, "max_rate")])
def test_invalid_settings(kw, name):
    with pytest.raises(TrackerError, match=name):
        TrackerSettings(**kw)


def test_invalid_initial_and_band():
    with pytest.raises(TrackerError, match="initial_hz"):
        ResonanceTracker((13.8, 9.8), DT)
    with pytest.raises(TrackerError, match="max_frequency_hz"):
        ResonanceTracker(NOMINAL_HZ, DT, TrackerSettings(decimation=40))
