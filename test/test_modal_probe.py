"""
Tests of the probe identification of the structural modes (flexbalance.estimation.modal_probe).

Expectations independent of the estimator: a synthetic structure built here (three
resonance/anti-resonance elements of known frequencies, ZOH-discretised with scipy), driven by
the tracker's own probe plus a disturbance; the closed-loop poles of a feedback around it
computed here from the closed-loop state matrix (the estimate must be the open-loop pole, not
the closed-loop one); the spectrum of the probe by an FFT of one period.
"""

from __future__ import annotations

import math

from flexbalance.estimation import ModalProbeTracker, ProbeSettings, TrackerError
from flexbalance.estimation.probe import probe_lines, probe_table
import numpy as np
import pytest
from scipy import signal

DT = 0.001
NOMINAL_HZ = (9.8, 13.8, 15.7)
TRUE_P = (8.5, 12.0, 17.0)  # resonances of the synthetic structure, Hz (−13 %, −13 %, +8 %)
TRUE_Z = (9.4, 12.8, 18.0)  # its anti-resonances, Hz
SECONDS = 25.0  # every mode confident by then at this signal-to-noise ratio


def structure(f_p, f_z, damping=0.015):
    """Discrete (ZOH) state space of Π (s²/ω_z² + 2Ds/ω_z + 1)/(s²/ω_p² + 2Ds/ω_p + 1)."""
    A, B, C, D = np.zeros((0, 0)), np.zeros(0), np.zeros(0), 1.0
    for fp, fz in zip(f_p, f_z):
        wp, wz = 2 * math.pi * fp, 2 * math.pi * fz
        num, den = [1 / wz**2, 2 * damping / wz, 1], [1 / wp**2, 2 * damping / wp, 1]
        Ad, Bd, Cd, Dd, _ = signal.cont2discrete(signal.tf2ss(num, den), DT, 'zoh')
        Bd, Cd, Dd = Bd.ravel(), Cd.ravel(), float(Dd.ravel()[0])
        n, m = len(B), len(Bd)
        An = np.zeros((n + m, n + m))
        An[:n, :n], An[n:, :n], An[n:, n:] = A, np.outer(Bd, C), Ad
        A, B, C, D = An, np.concatenate([B, Bd * D]), np.concatenate([Dd * C, Cd]), Dd * D
    return A, B, C, D


def closed_loop_hz(plant, feedback):
    """Pole frequencies (Hz) of ``u = p − feedback · a[k−1]`` around ``plant``."""
    A, B, C, D = plant
    n = len(B)
    Acl = np.zeros((n + 1, n + 1))
    Acl[:n, :n], Acl[:n, n], Acl[n, :n], Acl[n, n] = A, -feedback * B, C, -feedback * D
    s = np.log(np.linalg.eigvals(Acl).astype(complex)) / DT
    f = np.sort(s.imag[(s.imag > 0) & (s.imag < 0.9 * math.pi / DT)] / (2 * math.pi))
    return f


def run(seconds, feedback=0.0, seed=0, settings=None, events=()):
    """
    Drive the synthetic structure with the tracker's probe, a white disturbance and noise.

    ``events``: (time s, new (f_p, f_z)) plant changes or (time s, None) a 200 N·m, 50 ms
    impulse.
    """
    rng = np.random.default_rng(seed)
    plant = structure(TRUE_P, TRUE_Z)
    tr = ModalProbeTracker(NOMINAL_HZ, DT, settings=settings)
    x, a_prev = np.zeros(len(plant[1])), 0.0
    n = int(round(seconds / DT))
    d, noise = 0.5 * rng.standard_normal(n), 0.05 * rng.standard_normal(n)
    changes = {int(round(t / DT)): p for t, p in events}
    pulse = 0
    for k in range(n):
        if k in changes:
            if changes[k] is None:
                pulse = 50
            else:
                plant = structure(*changes[k])
                x = np.zeros(len(plant[1]))
        A, B, C, D = plant
        u = tr.excitation - feedback * a_prev
        w = u + d[k] + (200.0 if pulse > 0 else 0.0)
        pulse -= 1
        a = C @ x + D * w + noise[k]
        x = A @ x + B * w
        tr.push(float(a), float(u))
        while tr.work():
            pass
        a_prev = a
    return tr


def test_probe_is_the_stated_multisine():
    s = ProbeSettings()
    p = probe_table(s, DT)
    assert len(p) == s.fft_size * s.decimation
    assert np.std(p) == pytest.approx(s.probe_rms, rel=1e-9)
    spec = np.abs(np.fft.rfft(p)) / (len(p) / 2)  # amplitude per cycle-per-period bin
    lines = probe_lines(s, DT)
    others = np.setdiff1d(np.arange(len(spec)), lines)
    assert np.max(spec[others]) < 1e-9 * np.max(spec)
    f_lines = lines / (len(p) * DT)
    assert f_lines.min() >= s.band_hz[0] and f_lines.max() <= s.band_hz[1]
    assert np.all(np.diff(lines) == s.line_spacing)
    low, high = spec[lines][f_lines < s.low_lines[0]], spec[lines][f_lines >= s.low_lines[0]]
    np.testing.assert_allclose(low / high.mean(), s.low_lines[1], rtol=1e-9)


def test_open_loop_modes_found_and_confident():
    tr = run(SECONDS)
    assert np.all(tr.confident)
    np.testing.assert_allclose(tr.measured_hz, TRUE_P, rtol=0.005)
    np.testing.assert_allclose(tr.frequencies_hz, TRUE_P, rtol=0.005)  # published (slewed)
    assert np.all(tr.sigma_rel < tr.settings.sigma_confident)


def test_feedback_does_not_move_the_estimate():
    """
    Find the open-loop poles in closed loop.

    The ratio of cross spectra with the probe is the open-loop response: a loop that moves the
    closed-loop poles by 2–5 % leaves the estimates on the open-loop poles.
    """
    feedback = 0.9
    cl = closed_loop_hz(structure(TRUE_P, TRUE_Z), feedback)[:3]
    assert np.all(np.abs(cl / TRUE_P - 1) > 0.018)
    tr = run(SECONDS, feedback=feedback, seed=1)
    assert np.all(tr.confident)
    np.testing.assert_allclose(tr.measured_hz, TRUE_P, rtol=0.005)


def test_without_probe_nothing_is_confident():
    tr = run(15.0, settings=ProbeSettings(probe_rms=0.0), seed=2)
    assert not np.any(tr.confident) and tr.fits > 0
    np.testing.assert_array_equal(tr.frequencies_hz, NOMINAL_HZ)


def test_plant_change_restarts_and_an_impulse_does_not():
    """An impulse is skipped as a transient; a lasting change restarts the average."""
    new_p, new_z = tuple(f * 1.1 for f in TRUE_P), tuple(f * 1.1 for f in TRUE_Z)
    tr = run(25.0 + 25.0, seed=3, events=[(20.0, None), (25.0, (new_p, new_z))])
    assert tr.transients_skipped >= 1 and tr.changes == 1
    assert np.all(tr.confident)
    np.testing.assert_allclose(tr.measured_hz, new_p, rtol=0.005)


def test_push_reports_pending_work_and_work_is_staged():
    tr = ModalProbeTracker(NOMINAL_HZ, DT)
    rng = np.random.default_rng(4)
    stages = pending = 0
    for _ in range(17000):  # the first fit comes after min_frames frames (≈ 14 s)
        pending += tr.push(float(rng.standard_normal()), tr.excitation)
        stages += tr.work()
    assert tr.fits >= 1 and stages >= 8 * tr.fits and pending >= stages


@pytest.mark.parametrize(
    'kw, name',
    [
        ({'line_spacing': 1}, 'line_spacing'),
        ({'fft_size': 100}, 'fft_size'),
        ({'band_hz': (20.0, 10.0)}, 'band_hz'),
        ({'averaging': 0.0}, 'averaging'),
        ({'probe_rms': -1.0}, 'probe_rms'),
        ({'damping': 0.6}, 'damping'),
    ],
)
def test_invalid_settings(kw, name):
    with pytest.raises(TrackerError, match=name):
        ProbeSettings(**kw)


def test_search_ranges_need_probe_lines():
    with pytest.raises(TrackerError, match='band_hz'):
        ModalProbeTracker(NOMINAL_HZ, DT, settings=ProbeSettings(band_hz=(8.0, 21.5)))
    with pytest.raises(TrackerError, match='initial_hz'):
        ModalProbeTracker((13.8, 9.8, 15.7), DT)
