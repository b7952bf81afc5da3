"""The H1 estimator's Welch spectra against scipy's ``welch`` and ``csd``, to the bit."""

import math
import warnings

from flexbalance.analysis import frequency_response
from flexbalance.analysis.frequency_response import (
    _pad_by_segment,
    IdentificationSettings,
    tfestimate,
    welch_spectra,
)
import numpy as np
import pytest
from scipy.signal import csd, lfilter, welch


def _scipy_spectra(x, y, fs, nperseg, noverlap):
    """``welch(x)``, ``welch(y)``, ``csd(x, y)`` as scipy computes them (x broadcast over y)."""
    kw = {
        'fs': fs,
        'window': 'hann',
        'nperseg': nperseg,
        'noverlap': noverlap,
        'detrend': 'constant',
        'axis': 0,
    }
    f, pxx = welch(x, **kw)
    _, pyy = welch(y, **kw)
    _, pxy = csd(x if y.ndim == 1 else x[:, None], y, **kw)
    return f, pxx, pyy, pxy


def _signals(n, columns, seed):
    """Return a white input and outputs filtered from it plus noise (1-D for ``columns`` 0)."""
    rng = np.random.default_rng(seed)
    x = rng.standard_normal(n)
    outs = [
        lfilter([0.2, 0.1], [1.0, -0.6 - 0.03 * k], x) + 0.1 * rng.standard_normal(n)
        for k in range(max(columns, 1))
    ]
    return x, (outs[0] if columns == 0 else np.column_stack(outs))


@pytest.mark.parametrize(
    'n, columns, nperseg, noverlap, pad',
    [
        (1000, 0, 64, 48, False),  # 1-D, even segment
        (1001, 0, 63, 47, True),  # 1-D, odd segment, padded
        (2048, 11, 256, 192, True),  # the sweep's (N, 11) outputs
        (777, 1, 101, 50, False),  # one column, odd segment, the record's end dropped
        (3000, 3, 200, 0, False),  # no overlap
        (40, 2, 64, 20, False),  # record shorter than a segment: scipy shortens it
    ],
)
def test_spectra_equal_scipy_welch_and_csd_to_the_bit(n, columns, nperseg, noverlap, pad):
    x, y = _signals(n, columns, seed=n)
    if pad:
        x, y = _pad_by_segment(x, y, nperseg, noverlap)
    with warnings.catch_warnings():
        warnings.simplefilter('ignore')  # the short record's warning, from both
        expected = _scipy_spectra(x, y, 500.0, nperseg, noverlap)
        got = welch_spectra(x, y, 500.0, nperseg, noverlap)
    for name, e, g in zip(('f', 'Pxx', 'Pyy', 'Pxy'), expected, got):
        assert g.dtype == e.dtype and g.shape == e.shape, name
        assert np.array_equal(g, e), name


@pytest.mark.parametrize('columns', [0, 11])
@pytest.mark.parametrize('segment_s, pad', [(2.048, True), (1.001, True), (2.0, False)])
def test_estimate_equals_the_estimate_from_scipy(columns, segment_s, pad, monkeypatch):
    dt = 0.002
    x, y = _signals(6000, columns, seed=7 + columns)
    settings = IdentificationSettings(segment_s=segment_s, pad=pad, coherence_min=0.5)
    band = (0.5, 100.0)
    got = tfestimate(x, y, dt, settings, band)
    # the estimate as it was computed before: from scipy's three Welch calls
    monkeypatch.setattr(frequency_response, 'welch_spectra', _scipy_spectra)
    expected = tfestimate(x, y, dt, settings, band)
    for field in ('frequency_hz', 'response', 'coherence', 'valid'):
        np.testing.assert_array_equal(getattr(got, field), getattr(expected, field))
    assert np.any(got.valid)  # the comparison covers valid bins


def test_short_record_warns_and_too_short_raises():
    x, y = _signals(40, 0, seed=1)
    with pytest.warns(UserWarning, match='nperseg'):
        f, pxx, _, _ = welch_spectra(x, y, 1.0, 64, 20)
    assert len(f) == 40 // 2 + 1  # the segment shortened to the record
    assert np.all(np.isfinite(pxx))
    with pytest.raises(ValueError, match='noverlap'), warnings.catch_warnings():
        warnings.simplefilter('ignore')
        welch_spectra(x, y, 1.0, 64, 48)
    with pytest.raises(ValueError, match='empty'):
        welch_spectra(np.zeros(0), np.zeros(0), 1.0, 64, 48)


def test_white_input_spectrum_is_its_variance_over_half_the_rate():
    # independent expectation: the one-sided density of unit white noise is 2/fs
    fs = 100.0
    x, _ = _signals(200000, 0, seed=3)
    f, pxx, pyy, pxy = welch_spectra(x, x, fs, 256, 192)
    inner = (f > 0) & (f < fs / 2)
    assert np.mean(pxx[inner]) == pytest.approx(2.0 / fs, rel=0.01)
    assert np.array_equal(pxx, pyy)
    assert np.max(np.abs(pxy.imag)) <= 1e-12 * np.max(pxx) and math.isfinite(pxy[1].real)


def test_an_older_scipy_gets_its_own_welch_and_csd(monkeypatch):
    """Without scipy's ShortTimeFFT (scipy < 1.12) the spectra are scipy's three calls."""
    x, y = _signals(3000, 11, seed=3)
    fast = welch_spectra(x, y, 500.0, 256, 128)
    monkeypatch.setattr(frequency_response, 'ShortTimeFFT', None)
    for name, e, g in zip(('f', 'Pxx', 'Pyy', 'Pxy'), fast, welch_spectra(x, y, 500.0, 256, 128)):
        assert np.array_equal(g, e), name
