"""IMU stamp checks (flexbalance.safety.stamps) and their use in SafeController, offline."""

import math

from flexbalance.imu.decoder import ImuSample
from flexbalance.imu.tilt import TiltEstimator, TiltSettings
from flexbalance.model.parameters import PlantParameters
from flexbalance.safety.checks import SafetyConfig
from flexbalance.safety.stamps import (
    InterleaveDetector,
    RateCheck,
    SampleClock,
    StampMonitor,
    StampPolicy,
)
from flexbalance.safety.supervisor import SafeController
from flexbalance.schemes.registry import make_scheme
import numpy as np
import pytest

MS = 1_000_000
PLANT = PlantParameters()


def test_delayed_first_sample_after_a_restart_does_not_make_the_stream_future():
    # a regression: after stamps.reset() a delayed first sample set the baseline, and the on-time
    # samples after it were rejected as "future" until the next timeout
    m = StampMonitor()
    for k in range(50):  # a settled stream, 0.2 ms latency
        assert m.classify(k * MS, k * MS + 200_000) == 'ok'
    m.reset()  # the node's IMU timeout
    t0 = 1000 * MS
    assert m.classify(t0, t0 + 300 * MS) == 'ok'  # the first sample arrives 300 ms late
    verdicts = [m.classify(t0 + k * MS, t0 + k * MS + 200_000) for k in range(1, 100)]
    assert set(verdicts) == {'ok'}
    # once settled, a real jump of the stamps ahead of the clock is still "future"
    assert m.classify(t0 + 200 * MS, t0 + 100 * MS) == 'future'


def test_sample_clock_fills_missed_samples_like_the_stamp_gap():
    c = SampleClock(MS, 50 * MS)
    stamps = [0, 1, 2, 5, 6, 7, 17, 18]  # ms: 2 missed, then 9 missed
    n = [c.advance(s * MS) for s in stamps]
    assert n == [1, 1, 1, 3, 1, 1, 10, 1]
    # with no window it is exactly round((t − t_last)/T) on any stream
    c0, last = SampleClock(MS, 0), None
    rng = np.random.default_rng(0)
    t = np.cumsum(rng.uniform(0.3, 3.7, 200)) * MS
    for s in t.astype(np.int64):
        expected = 1 if last is None else max(1, int(round((s - last) / MS)))
        assert c0.advance(int(s)) == expected
        last = int(s)


def bursty_stamps(n, period_ns, per_burst, spacing_ns=10_000):
    """Return USB-style stamps: ``per_burst`` samples stamped on arrival 10 µs apart."""
    return [
        (k // per_burst + 1) * per_burst * period_ns + (k % per_burst) * spacing_ns
        for k in range(n)
    ]


def test_bursty_stream_steps_once_per_message():
    T = 5 * MS  # 200 Hz, 9 samples per 45 ms USB transfer
    c = SampleClock(T, 50 * MS)
    n = [c.advance(s) for s in bursty_stamps(900, T, 9)]
    assert n == [1] * 900
    # a real loss (one whole transfer) is still seen: 9 missed samples filled
    stamps = bursty_stamps(90, T, 9)
    c = SampleClock(T, 50 * MS)
    n = [c.advance(s) for s in stamps[:45] + stamps[54:]]
    assert sum(n) == 90 and max(n) == 10


@pytest.mark.parametrize(
    'stamps,ok',
    [
        ([k * MS for k in range(600)], True),  # 1 kHz
        ([int(k * 1.04 * MS) for k in range(600)], True),  # 4 % slow: within 5 %
        ([int(k * 1.06 * MS) for k in range(600)], False),  # 6 % slow
        ([k * 2 * MS for k in range(600)], False),  # 500 Hz
        ([int(k * 0.94 * MS) for k in range(600)], False),  # 6 % fast
        (bursty_stamps(600, MS, 45), True),  # 1 kHz in 45 ms transfers
        ([k * MS for k in range(900) if k % 10 != 3], True),  # 10 % of samples lost
        ([(k // 2) * 2 * MS for k in range(600)], True),  # a 2 ms stamp clock: pairs repeat
    ],
)
def test_rate_check_at_start(stamps, ok):
    rc = RateCheck(MS, 0.05, 0.5)
    verdicts = [rc.add(s) for s in stamps]
    decided = [v for v in verdicts if v is not None]
    assert decided, 'no verdict'
    assert (decided[0] == '') == ok, decided[0]
    if not ok:
        assert 'sample_rate' in decided[0] and 'Hz' in decided[0]


def test_interleaved_streams_are_named():
    # two publishers, different clock bases (two plants started apart): alternate old/ok
    det = InterleaveDetector(MS, 64)
    m = StampMonitor()
    reasons = []
    for k in range(200):
        for base in (5_000 * MS, 100 * MS):
            s = base + k * MS
            reasons.append(det.observe(s, m.classify(s, s)))
    assert reasons[-1] is not None and 'interleaved' in reasons[-1]
    # two publishers on one clock: all in order, twice the messages the stamps' span holds
    det = InterleaveDetector(MS, 64)
    for k in range(100):
        for offset in (0, 300_000):
            reason = det.observe(k * MS + offset, 'ok')
    assert reason is not None and 'interleaved' in reason
    # neither a bursty stream nor a restarted one (a single switch to old stamps) is flagged
    det = InterleaveDetector(5 * MS, 64)
    assert all(det.observe(s, 'ok') is None for s in bursty_stamps(500, 5 * MS, 9))
    det = InterleaveDetector(MS, 64)
    flags = [det.observe(k * MS, 'ok') for k in range(100)]
    flags += [det.observe(k * MS, 'old') for k in range(100)]
    assert all(f is None for f in flags)


def _interleave_by_definition(recent, period_ns, window):
    """Return the detector's verdict computed from the whole window (its definition)."""
    if len(recent) < window:
        return None
    old = [s for s, ok in recent if not ok]
    flags = [ok for _, ok in recent]
    switches = sum(a != b for a, b in zip(flags, flags[1:]))
    least = InterleaveDetector.OLD_FRACTION * window
    if len(old) >= least and switches >= least:
        if sum(b > a for a, b in zip(old, old[1:])) >= 0.8 * (len(old) - 1):
            return 'old stream'
    ok = [s for s, accepted in recent if accepted]
    if len(ok) >= 2:
        ratio = (len(ok) - 1) * period_ns / max(max(ok) - min(ok), 1)
        if ratio >= InterleaveDetector.RATE_RATIO:
            return 'too many'
    return None


@pytest.mark.parametrize('seed', range(6))
def test_interleave_detector_keeps_its_definition_per_sample(seed):
    """The O(1) bookkeeping gives, at every sample, what the whole window gives."""
    rng = np.random.default_rng(seed)
    window = int(rng.integers(8, 40))
    det = InterleaveDetector(MS, window)
    recent = []
    stamp, second = 10_000 * MS, 2_000 * MS
    for k in range(3000):
        phase = (k // 300) % 4  # clean, two streams, fast driver, jittery
        if phase == 1 and k % 2:
            second += MS
            s, verdict = second, 'old'
        else:
            stamp += MS // 2 if phase == 2 else int(MS * rng.uniform(0.2, 1.8))
            s = stamp - (int(rng.integers(0, 3 * MS)) if phase == 3 else 0)
            verdict = str(rng.choice(['ok', 'ok', 'ok', 'late', 'future', 'repeat']))
        got = det.observe(s, verdict)
        recent = (recent + [(s, verdict not in ('old', 'future'))])[-window:]
        want = _interleave_by_definition(recent, MS, window)
        assert (got is None) == (want is None), (k, got, want)
        if want == 'old stream':
            assert 'second, increasing stream' in got
        elif want == 'too many':
            assert 'messages per sample period' in got


def controller(scheme='pd_plus', **kw):
    cfg = SafetyConfig(stamps=StampPolicy(rate_tolerance=kw.pop('rate_tolerance', 0.05)), **kw)
    return SafeController(
        make_scheme(scheme, PLANT),
        lambda: make_scheme('pd_plus', PLANT),
        PLANT.torque_max,
        PLANT.sample_period,
        cfg,
        tilt=TiltEstimator(TiltSettings(), PLANT.sample_period, PLANT.length, PLANT.gravity),
    )


def test_low_rate_check_does_not_flap_on_its_threshold():
    # a 500 Hz stream at a 1 kHz design sits on min_rate_fraction = 0.5
    sc = controller(rate_tolerance=0.0)
    rng = np.random.default_rng(3)
    t = 0
    for _ in range(3000):
        t += int(2 * MS + rng.normal(0, 0.05 * MS))
        sc.process(t, t, (0.0, 0.0, 0.0), (0.0, 0.0))
    assert sc.counts['low_rate_events'] <= 1


def test_the_estimated_tilt_is_used_without_orientation():
    sc = controller()
    phi = 0.02
    f_t = -PLANT.gravity * math.sin(phi)  # a still IMU tilted by phi
    f_u = PLANT.gravity * math.cos(phi)
    for k in range(3000):
        sample = ImuSample(math.nan, 0.0, math.nan, f_t, f_u)
        status, u = sc.process(k * MS, k * MS, sample, (0, 0))
        assert status == 'ok'
    assert sc.last_measurement[0] == pytest.approx(phi, abs=1e-6)
    assert sc.last_measurement[2] == pytest.approx(0.0, abs=1e-5)  # a_m: gravity put back
    # the same stream with orientation uses the orientation, never the estimate
    status, _ = sc.process(3000 * MS, 3000 * MS, ImuSample(0.01, 0.0, 0.0, f_t, f_u), (0, 0))
    assert status == 'ok' and sc.last_measurement[0] == 0.01


def test_wrong_rate_is_refused_with_zero_torque_and_the_reason():
    sc = controller()
    out = [sc.process(k * 2 * MS, k * 2 * MS, (0.01, 0.0, 0.0), (0, 0)) for k in range(400)]
    assert out[-1] == ('refused', 0.0)
    assert 'sample_rate' in sc.refusal and sc.counts['refused_rate'] > 0
    sc.restart()  # a new stream (after a timeout) is checked afresh
    assert sc.refusal is None


def test_repeated_stamp_with_new_data_is_a_sample_and_a_resend_is_a_duplicate():
    sc = controller(rate_tolerance=0.0)
    assert sc.process(0, 0, (0.01, 0.0, 0.0), (0, 0))[0] == 'ok'
    assert sc.process(0, 0, (0.01, 0.0, 0.0), (0, 0))[0] == 'duplicate'
    assert sc.process(0, 0, (0.011, 0.0, 0.0), (0, 0))[0] == 'ok'
    assert sc.counts['repeated_stamps'] == 1 and sc.counts['samples'] == 2


def test_interleaved_streams_refuse_then_recover():
    sc = controller(rate_tolerance=0.0)
    for k in range(300):
        for base in (5_000 * MS, 100 * MS):
            status, u = sc.process(base + k * MS, base + k * MS, (0.01, 0.0, 0.0), (0, 0))
    assert sc.refusal is not None and 'interleaved' in sc.refusal and u == 0.0
    for k in range(300, 500):  # the second publisher is gone
        status, u = sc.process(5_000 * MS + k * MS, 5_000 * MS + k * MS, (0.01, 0.0, 0.0), (0, 0))
    assert status == 'ok' and sc.refusal is None
