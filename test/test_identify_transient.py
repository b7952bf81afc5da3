"""
The record's start transient, found from the data, on constructed records.

Expectations are closed forms: white noise of unit RMS with a decaying oscillation
``A e^(−t/τ) sin(2π f t)`` added is loud (block RMS ``√(1 + A² e^(−2t/τ) / 2)`` above the
ratio) until ``t* = τ ln(A / √(2 (ratio² − 1)))``.
"""

import math

from flexbalance.analysis.plant_identification import IdentifySettings
from flexbalance.analysis.plant_record import start_transient
import numpy as np
import pytest

DT = 1e-3
SETTINGS = IdentifySettings()
N = 40_000  # samples of a constructed record


def _found(signals):
    return start_transient(signals, DT, SETTINGS.transient_block_s,
                           SETTINGS.transient_level_ratio, SETTINGS.transient_quiet_s,
                           SETTINGS.transient_max_fraction)


def _noise(columns=4, seed=0):
    return np.random.default_rng(seed).standard_normal((N, columns))


def _ringing(amplitude, tau_s, freq_hz=7.0):
    t = np.arange(N) * DT
    return amplitude * np.exp(-t / tau_s) * np.sin(2 * math.pi * freq_hz * t)


def _loud_until(amplitude, tau_s):
    ratio = SETTINGS.transient_level_ratio
    return tau_s * math.log(amplitude / math.sqrt(2 * (ratio ** 2 - 1)))


@pytest.mark.parametrize('column', [0, 3])  # the command, or an IMU signal alone
def test_a_decaying_catch_is_left_out_up_to_where_it_stops_being_loud(column):
    signals = _noise()
    signals[:, column] += _ringing(60.0, 0.4)
    found = _found(signals)
    expected = _loud_until(60.0, 0.4)
    assert abs(found.samples * DT - expected) <= 2 * SETTINGS.transient_block_s
    assert found.level_nm == pytest.approx(1.0, rel=0.1)
    if column == 0:
        assert found.peak_nm > SETTINGS.transient_level_ratio * found.level_nm


def test_a_stationary_record_keeps_every_sample():
    assert _found(_noise()).samples == 0


def test_a_loud_burst_after_a_quiet_start_is_not_a_start_transient():
    signals = _noise()
    burst = slice(int(3.0 / DT), int(3.3 / DT))
    signals[burst, 0] += 40.0
    assert _found(signals).samples == 0


def test_the_left_out_start_is_bounded():
    signals = _noise()
    signals[:, 1] += _ringing(1e6, 4.0)  # loud far beyond the bound
    found = _found(signals)
    block = int(round(SETTINGS.transient_block_s / DT))
    assert found.samples == int(SETTINGS.transient_max_fraction * (N // block)) * block
