"""
The topic contract (flexbalance.topics), against independent expectations.

Alignment is checked against a brute-force lookup per sample on random stamps (repeats,
samples only one IMU stream has, commands answering some samples, changes in any order); the
schedule rule against a per-sample replay of what arrived before each sample; the φ_m stream
rule on streams with a missing sample and with a recorded non-finite angle.
"""

import math

from flexbalance import topics
from flexbalance.analysis.recorded import aligned_series, evaluate
from flexbalance.imu.frames import ImuMounting
from flexbalance.model import nominal_parameters
from flexbalance.recording.bag import typestore
from flexbalance.recording.messages import wrench_message
from flexbalance.topics import (
    align,
    effective_stamp,
    NO_SAMPLE,
    phi_signal,
    PLANE_TORQUE_AXIS,
    Schedule,
    stamp_ns,
    torque_about,
)
import numpy as np
import pytest

PLANT = nominal_parameters()


# ---- fields and stamps ----------------------------------------------------------------------
def test_stamps_and_torque_read_the_same_from_rosbags_and_rclpy_messages():
    ns = 1_234_567_890_123
    msg = wrench_message(ns, 'sagittal', -2.5)  # rosbags types
    assert stamp_ns(msg.header.stamp) == ns
    assert torque_about(msg, 'sagittal') == -2.5 and torque_about(msg, 'frontal') == 0.0
    time_type = typestore().types['builtin_interfaces/msg/Time']
    assert stamp_ns(time_type(sec=3, nanosec=999_999_999)) == 3_999_999_999
    messages = pytest.importorskip('flexbalance.nodes.messages')  # rclpy present
    from geometry_msgs.msg import WrenchStamped

    w = WrenchStamped()
    w.header.stamp = messages.ns_to_stamp(ns)
    messages.set_torque(w, 'frontal', 7.25)
    assert stamp_ns(w.header.stamp) == ns and torque_about(w, 'frontal') == 7.25
    # the nodes' names are the contract's functions, not second definitions
    assert messages.PLANE_TORQUE_AXIS is PLANE_TORQUE_AXIS


def test_the_planes_torque_axis_is_the_imus_standard_rotation_axis():
    for plane, axis in PLANE_TORQUE_AXIS.items():
        assert ImuMounting.for_plane(plane).axis == axis
    assert set(PLANE_TORQUE_AXIS) == {'frontal', 'sagittal'}


# ---- the schedule rule ----------------------------------------------------------------------
def test_stamp_zero_takes_effect_after_the_last_sample_seen():
    assert effective_stamp(5_000, 9_000) == 5_000  # a stamp is when it takes effect
    assert effective_stamp(0, 9_000) == 9_001
    assert effective_stamp(0, NO_SAMPLE) == 0  # before any sample: from the first one
    got = effective_stamp(np.array([0, 7, 0]), np.array([10, 20, NO_SAMPLE]))
    np.testing.assert_array_equal(got, [11, 7, 0])


def test_schedule_applies_a_stamp_zero_change_at_the_next_sample_and_keeps_arrival_order():
    s = Schedule('a')
    s.add(0, 'b')  # before any sample
    assert s.at(100) == 'b'
    s.add(0, 'c')
    assert s.at(100) == 'b'  # the sample already seen: not "the next one"
    assert s.at(101) == 'c'
    s.add(500, 'd')
    s.add(500, 'e')  # equal stamps: arrival order, the last one stays
    assert s.at(499) == 'c' and s.at(500) == 'e' and len(s) == 0


def test_a_full_schedule_drops_the_latest_stamped_change_and_keeps_those_due_first():
    s = Schedule(0.0, capacity=3)
    assert all(s.add(stamp, float(stamp)) for stamp in (300, 100, 200))
    assert not s.add(10**18, -1.0)  # far ahead, the schedule full: this one goes
    assert not s.add(50, 50.0)  # due first: kept, the latest (300) goes instead
    assert len(s) == 3
    assert [s.at(t) for t in (50, 100, 200, 300)] == [50.0, 100.0, 200.0, 200.0]
    flood = Schedule(0.0, capacity=100)
    kept = sum(flood.add(10**15 + k, 1.0) for k in range(10_000))
    assert kept == 100 and len(flood) == 100  # the memory held is the capacity's
    flood.add(7, 2.0)
    assert flood.at(7) == 2.0  # a change due soon still gets through


def test_the_nodes_schedule_and_the_recordings_alignment_agree():
    """Per-sample Schedule (the nodes) == held(effective stamps) (the recording), random run."""
    rng = np.random.default_rng(3)
    sample_stamps = np.cumsum(rng.integers(1, 4, size=300)) * 1_000
    schedule = Schedule(0.0)
    changes, in_node = [], []
    for k, stamp in enumerate(sample_stamps):
        for _ in range(rng.poisson(0.2)):  # changes that arrive just before sample k
            ahead = 0 if rng.random() < 0.5 else int(stamp + rng.integers(0, 40) * 1_000)
            value = float(rng.normal())
            last = sample_stamps[k - 1] if k else NO_SAMPLE
            changes.append((effective_stamp(ahead, last), value))
            schedule.add(ahead, value)
        in_node.append(schedule.at(int(stamp)))
    assert len(changes) > 30
    eff = np.array([c[0] for c in changes])
    vals = np.array([[c[1]] for c in changes])
    recorded = topics.held(sample_stamps, eff, vals, [0.0])[:, 0]
    np.testing.assert_array_equal(recorded, in_node)


# ---- align ----------------------------------------------------------------------------------
def _brute_force(grid_kind, imu, ideal, command, reference):
    """Per sample, by looping over the messages: the expected alignment."""
    m_st, m_v = imu
    i_st, i_v = ideal
    grid = sorted(set(m_st.tolist()) | (set(i_st.tolist()) if grid_kind == 'either' else set()))

    def first_of(stamps, values, s):
        for j in range(len(stamps)):  # arrival order
            if stamps[j] == s:
                return values[j], True
        return np.full(3, np.nan), False

    def in_force(stamps, values, s, initial):
        best = None
        for j in range(len(stamps)):  # the largest stamp ≤ s; among equal, the last arrived
            if stamps[j] <= s and (best is None or stamps[j] >= stamps[best]):
                best = j
        return values[best] if best is not None else np.asarray(initial, dtype=float)

    rows = []
    for s in grid:
        y, has_y = first_of(m_st, m_v, s)
        yi, has_yi = first_of(i_st, i_v, s)
        rows.append({
            'y': y, 'measured': has_y, 'y_ideal': yi, 'ideal': has_yi,
            'u': in_force(command[0], command[1], s, [0.0])[0],
            'answered': bool(np.any(command[0] == s)),
            'reference': in_force(reference[0], reference[1], s, [0.0, 0.0]),
        })
    return np.array(grid), rows


@pytest.mark.parametrize('grid', ['imu', 'either'])
@pytest.mark.parametrize('seed', [0, 1, 2])
def test_align_equals_a_brute_force_lookup_per_sample(grid, seed):
    rng = np.random.default_rng(seed)
    imu_st = rng.integers(0, 200, size=150) * 10  # repeats and any order
    ideal_st = rng.integers(0, 220, size=120) * 10  # some only here, some missing
    cmd_st = rng.choice(imu_st, size=90)  # answers (some twice) ...
    cmd_st = np.r_[cmd_st, rng.integers(0, 2_200, size=10)]  # ... and stray stamps
    ref_st = rng.integers(-50, 2_300, size=25)
    imu = (imu_st, rng.normal(size=(len(imu_st), 3)))
    ideal = (ideal_st, rng.normal(size=(len(ideal_st), 3)))
    command = (cmd_st, rng.normal(size=(len(cmd_st), 1)))
    reference = (ref_st, rng.normal(size=(len(ref_st), 2)))
    got = align(imu, ideal, command, reference, None, grid=grid)
    stamps, rows = _brute_force(grid, imu, ideal, command, reference)
    np.testing.assert_array_equal(got.stamp_ns, stamps)
    np.testing.assert_allclose(got.t, (stamps - stamps[0]) * 1e-9)
    for key in ('y', 'y_ideal', 'measured', 'ideal', 'u', 'answered', 'reference'):
        np.testing.assert_array_equal(getattr(got, key), np.array([r[key] for r in rows]), key)
    np.testing.assert_array_equal(got.disturbance, np.zeros(len(stamps)))
    assert got.duplicates == len(imu_st) - len(set(imu_st.tolist()))
    has = got.first >= 0  # the measured message each sample came from
    np.testing.assert_array_equal(has, got.measured)
    np.testing.assert_array_equal(imu_st[got.first[has]], stamps[has])


def test_align_refuses_a_record_without_samples():
    with pytest.raises(ValueError, match='no IMU samples'):
        align(None, None)
    with pytest.raises(ValueError, match='grid'):
        align((np.array([1]), np.zeros((1, 3))), grid='all')


# ---- which φ_m ------------------------------------------------------------------------------
def _series(n=400, ideal_nan_at=None, ideal_missing_at=None):
    """Return the records of a resting run (φ = 0.1 mrad), the ideal stream as asked."""
    stamps = np.arange(n) * int(round(PLANT.sample_period * 1e9))
    records = {k: [] for k in ('imu', 'imu_ideal', 'command', 'reference', 'disturbance')}
    for k, s in enumerate(stamps.tolist()):
        records['imu'].append((s, 1e-4 + 1e-5 * math.sin(k), 0.0, 0.0))
        if k != ideal_missing_at:
            phi = math.nan if k == ideal_nan_at else 1e-4
            records['imu_ideal'].append((s, phi, 0.0, 0.0))
        records['command'].append((s, 0.0))
    return aligned_series(records)


def test_auto_takes_the_complete_ideal_stream():
    series = _series()
    phi, used, samples = phi_signal(
        series['y'], series['y_ideal'], series['ideal'], series['measured'], 'auto'
    )
    assert used == 'ideal' and samples.all()
    np.testing.assert_array_equal(phi, series['y_ideal'][:, 0])


def test_a_recorded_non_finite_ideal_angle_is_a_fall_not_a_switch_to_the_measured_stream():
    series = _series(ideal_nan_at=300)
    phi, used, samples = phi_signal(
        series['y'], series['y_ideal'], series['ideal'], series['measured'], 'auto'
    )
    assert used == 'ideal' and samples[300] and math.isnan(phi[300])
    # the measured stream reads finite there: the rule must not fall back to it
    assert np.all(np.isfinite(series['y'][:, 0]))
    end = (len(series['t']) - 1) * PLANT.sample_period
    report = evaluate(series, 'impulse', 0.1, end, 280.0, PLANT)
    assert report['status'] == 'error' and report['impulse_max_deg'] is None
    assert report['reason'].startswith('fell')
    assert 'fell' not in evaluate(_series(), 'impulse', 0.1, end, 280.0, PLANT)['reason']


def test_an_ideal_stream_with_a_missing_sample_gives_way_to_the_measured_one():
    series = _series(ideal_missing_at=10)
    assert not series['ideal'][10] and math.isnan(series['y_ideal'][10, 0])
    phi, used, samples = phi_signal(
        series['y'], series['y_ideal'], series['ideal'], series['measured'], 'auto'
    )
    assert used == 'measured' and samples.all()
    np.testing.assert_array_equal(phi, series['y'][:, 0])
    with pytest.raises(ValueError, match='misses 1 of 400'):
        phi_signal(series['y'], series['y_ideal'], series['ideal'], series['measured'], 'ideal')
    # within a window the ideal stream covers, it is the truth again
    window = np.arange(400) > 10
    _, used, _ = phi_signal(
        series['y'], series['y_ideal'], series['ideal'], series['measured'], 'auto', rows=window
    )
    assert used == 'ideal'


def test_without_an_ideal_stream_the_measured_one_is_used():
    n = 5
    y = np.ones((n, 3))
    none = np.zeros(n, dtype=bool)
    phi, used, samples = phi_signal(y, np.full((n, 3), np.nan), none, ~none, 'auto')
    assert used == 'measured' and samples.all()
    with pytest.raises(ValueError, match='signal'):
        phi_signal(y, y, ~none, ~none, 'best')
