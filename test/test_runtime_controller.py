"""
The controller's policy without DDS: :class:`ControllerRuntime` fed samples and clocks by hand.

Built from the pieces the node runs (a registered scheme, ``SafeController``, ``ImuDecoder``,
``Schedule``); every command is checked against a second path — the scheme's own ``step`` on
the decoded sample, the closed-form clamp, the watchdog's stated timeout on clock values
chosen here.
"""

import math

from flexbalance.imu.decoder import DecoderConfig, ImuDecoder
from flexbalance.imu.frames import decode, encode_vectors, ImuMounting
from flexbalance.model import nominal_parameters
from flexbalance.model.plant import FlexiblePendulum
from flexbalance.runtime.controller import ControllerRuntime, COST_KEYS, cost_values
from flexbalance.runtime.status import ERROR, OK, WARN
from flexbalance.safety.checks import SafetyConfig
from flexbalance.safety.sources import TrustedSource
from flexbalance.safety.supervisor import SafeController
from flexbalance.schemes import make_scheme
from flexbalance.topics import Schedule
import numpy as np
import pytest

PLANT = nominal_parameters()
DT_NS = int(round(PLANT.sample_period * 1e9))
TMAX = PLANT.torque_max
MOUNTING = ImuMounting(length=PLANT.length, gravity=PLANT.gravity)
FRAME = 'imu_link'
T0 = 10**12  # ns: the node clock at sample 0 (any offset: only differences count)
TIMEOUT = 0.05  # s


class Events:
    """The runtime's log and info lines, kept."""

    def __init__(self):
        self.warnings, self.infos = [], []


def runtime_of(scheme='pd_notch', action='zero', reference=None, decoder=None, config=None):
    events = Events()
    safe = SafeController(
        make_scheme(scheme, PLANT), lambda: make_scheme('pd_plus', PLANT), TMAX,
        PLANT.sample_period, config or SafetyConfig(), log=events.warnings.append,
    )
    runtime = ControllerRuntime(
        safe, decoder or ImuDecoder(MOUNTING),
        Schedule((0.0, 0.0)) if reference is None else reference, FRAME,
        TIMEOUT, action, log=events.warnings.append, info=events.infos.append,
    )
    return runtime, events


def fields(y):
    """Return the Imu fields an IMU mounted as MOUNTING reports for ``y = (φ_m, φ̇_m, a_m)``."""
    return encode_vectors(*(float(v) for v in y), MOUNTING)


def warmed(runtime, y, n=20):
    """Send ``n`` samples of ``y`` (a reset is bumpless: the first command is 0); the last."""
    for k in range(n):
        u = send(runtime, k, y)
    return u


def send(runtime, k, y, now_ns=None, frame=FRAME, cov_o=0.0, cov_w=0.0, field_values=None):
    """Sample ``k`` (stamp k·T_s) with signals ``y``, received at ``now_ns`` (T0 + k·T_s)."""
    q, w, f = field_values or fields(y)
    stamp = k * DT_NS
    now = T0 + stamp if now_ns is None else now_ns
    return runtime.on_sample(
        stamp // 10**9, stamp % 10**9, frame, q, w, f, cov_o, cov_w, now
    )


def closed_loop(runtime, n, tilt=math.radians(2.0), switch=None):
    """Run the runtime on the ideal plant for ``n`` samples; the commands and the inputs."""
    plant = FlexiblePendulum(PLANT, seed=0)
    plant.reset(tilt=tilt)
    commands, inputs = [], []
    for k in range(n):
        if switch is not None and k == switch[0]:
            runtime.pending = switch[1]
        y_ideal, _ = plant.measure()
        q, w, f = fields(y_ideal)
        inputs.append(decode(q, w, f, MOUNTING))  # the second decoder: the closed-form one
        u = send(runtime, k, y_ideal)
        commands.append(u)
        plant.step(u)
    return np.array(commands), np.array(inputs), plant


# ---- the command ------------------------------------------------------------------------------
def test_the_command_is_the_schemes_own_step_on_the_decoded_sample_with_the_reference_scheduled():
    runtime, _ = runtime_of('kalman_lqr')
    step_at, phi_des = 150, 0.03
    assert runtime.on_reference(step_at * DT_NS, [phi_des], [], runtime.safe.config.bounds) is None
    u, y, plant = closed_loop(runtime, 400)
    twin = make_scheme('kalman_lqr', PLANT)  # the second path: the scheme by itself
    twin.reset(y[0], 0.0, (0.0, 0.0))
    for k in range(len(u)):
        r = (phi_des, 0.0) if k >= step_at else (0.0, 0.0)
        expected = min(max(twin.step(y[k], r), -TMAX), TMAX)
        assert u[k] == pytest.approx(expected, rel=1e-9, abs=1e-9 * TMAX), k
    assert runtime.counts['samples'] == len(u) and runtime.answered
    assert abs(plant.x[1] - phi_des) < 0.01  # it follows the reference: upright, near φ_des


def test_a_saturated_command_is_the_clamp_and_is_counted():
    runtime, _ = runtime_of('pd_plus')
    # far over, for long: the PD asks for more than T_max (its reset is bumpless, from 0)
    u = np.array([send(runtime, k, (0.8, 2.0, 0.0)) for k in range(200)])
    assert np.abs(u).max() == TMAX and np.all(np.abs(u) <= TMAX)
    assert runtime.counts['saturated'] == np.count_nonzero(np.abs(u) == TMAX) > 0


# ---- references -------------------------------------------------------------------------------
def test_references_outside_the_bounds_or_without_a_position_are_refused_and_counted():
    reference = Schedule((0.0, 0.0), capacity=1)
    runtime, _ = runtime_of(reference=reference)
    bounds = runtime.safe.config.bounds
    assert 'without position[0]' in runtime.on_reference(0, [], [], bounds)
    why = runtime.on_reference(0, [2 * bounds.max_reference_angle], [], bounds)
    assert 'phi_des' in why and 'the reference in force is kept' in why
    assert 'dphi_des' in runtime.on_reference(0, [0.0], [math.nan], bounds)
    assert runtime.on_reference(5 * DT_NS, [0.01], [0.1], bounds) is None
    assert 'schedule is full' in runtime.on_reference(9 * DT_NS, [0.02], [], bounds)
    assert runtime.counts['rejected_references'] == 4
    assert reference.at(5 * DT_NS) == (0.01, 0.1)  # the accepted one, at its stamp
    assert reference.at(9 * DT_NS) == (0.01, 0.1)  # the dropped one never comes


# ---- rejected and refused samples -------------------------------------------------------------
@pytest.mark.parametrize('case, counter', [
    ('frame', 'rejected_frame'),
    ('nonfinite', 'rejected_nonfinite'),
    ('quaternion', 'rejected_quaternion'),
    ('bounds', 'rejected_bounds'),
])
def test_a_rejected_sample_gives_no_command_and_is_counted(case, counter):
    runtime, events = runtime_of()
    q, w, f = fields((0.01, 0.0, 0.0))
    kwargs = {
        'frame': {'frame': 'base_link', 'field_values': (q, w, f)},
        'nonfinite': {'field_values': (q, (math.nan, 0.0, 0.0), f)},
        'quaternion': {'field_values': (tuple(1.1 * c for c in q), w, f)},
        'bounds': {'field_values': fields((2.0, 0.0, 0.0))},  # |φ| beyond π/2
    }[case]
    assert send(runtime, 0, (), **kwargs) is None and not runtime.answered
    assert runtime.counts[counter] == 1 and runtime.counts['rejected_samples'] == 1
    assert runtime.counts['samples'] == 0 and runtime.last_valid_ns is None
    assert any('rejected IMU sample' in line for line in events.warnings)
    status = runtime.status(T0)
    assert status.level == WARN and status.message == 'waiting for IMU data'


def test_a_message_whose_bytes_are_no_imu_message_gives_no_command_and_is_counted():
    runtime, events = runtime_of()

    def read(data):
        if data == b'garbage':
            raise ValueError('not a sensor_msgs/Imu')
        return (0, 0, FRAME, *fields((0.01, 0.0, 0.0)), 0.0, 0.0)

    assert runtime.on_message(read, b'garbage', T0) == (None, 0, 0) and not runtime.answered
    assert runtime.counts['rejected_undecodable'] == 1 and runtime.counts['samples'] == 0
    assert any('not a sensor_msgs/Imu' in line for line in events.warnings)
    expected, _ = runtime_of()
    u = send(expected, 0, (0.01, 0.0, 0.0))
    assert runtime.on_message(read, b'imu', T0) == (u, 0, 0) and runtime.answered


def test_a_rejected_sample_after_valid_ones_is_named_in_the_next_status_only():
    runtime, _ = runtime_of()
    for k in range(3):
        send(runtime, k, (0.01, 0.0, 0.0))
    assert runtime.status(T0 + 3 * DT_NS).level == OK
    assert send(runtime, 3, (0.01, 0.0, 0.0), frame='base_link') is None
    status = runtime.status(T0 + 4 * DT_NS)
    assert status.level == WARN and '1 rejected samples' in status.message
    assert runtime.status(T0 + 5 * DT_NS).level == OK  # nothing new since


def test_a_stream_without_a_gyro_is_refused_with_zero_torque_until_a_usable_sample_comes():
    runtime, events = runtime_of('pd_plus')
    assert warmed(runtime, (0.05, 0.0, 0.0)) != 0.0
    assert send(runtime, 20, (0.05, 0.0, 0.0), cov_w=-1.0) == 0.0
    assert runtime.counts['refused_no_rate'] == 1 and runtime.counts['samples'] == 20
    status = runtime.status(T0 + 21 * DT_NS)
    assert status.level == ERROR and status.message.startswith('refused: ')
    # data is arriving: no timeout counted from before the refusal
    assert runtime.check_timeout(T0 + 20 * DT_NS + int(TIMEOUT * 1e9) - 1) == (None, False)
    # a usable message again: the scheme answers, restarted (bumpless from the 0 N·m sent)
    u = send(runtime, 21, (0.05, 0.0, 0.0))
    assert runtime.answered and runtime.safe.refusal is None
    twin = make_scheme('pd_plus', PLANT)
    twin.reset(np.array([0.05, 0.0, 0.0]), 0.0, (0.0, 0.0))
    assert u == pytest.approx(twin.step(np.array([0.05, 0.0, 0.0]), (0.0, 0.0)), abs=1e-12)


def test_a_stream_without_orientation_with_orientation_source_message_is_refused():
    decoder = ImuDecoder(MOUNTING, DecoderConfig(orientation_source='message'))
    runtime, _ = runtime_of(decoder=decoder)
    assert send(runtime, 0, (0.05, 0.0, 0.0), cov_o=-1.0) == 0.0
    assert runtime.counts['refused_no_orientation'] == 1


def test_a_duplicate_is_answered_with_the_last_command_and_an_old_stamp_with_none():
    runtime, _ = runtime_of('pd_plus')
    send(runtime, 0, (0.02, 0.0, 0.0))
    u = send(runtime, 1, (0.03, 0.0, 0.0))
    assert send(runtime, 1, (0.03, 0.0, 0.0)) == u and runtime.counts['duplicates'] == 1
    assert send(runtime, 0, (0.02, 0.0, 0.0)) is None and runtime.counts['rejected_old'] == 1


# ---- the watchdog -----------------------------------------------------------------------------
@pytest.mark.parametrize('action', ['zero', 'hold'])
def test_the_watchdog_fires_exactly_timeout_after_the_last_valid_sample(action):
    runtime, events = runtime_of('pd_plus', action=action)
    timeout_ns = int(TIMEOUT * 1e9)
    assert runtime.check_timeout(T0) == (None, False)  # no data yet: nothing to protect
    last = warmed(runtime, (0.05, 0.0, 0.0))
    assert last != 0.0
    t_last = T0 + 19 * DT_NS  # the last valid sample's arrival
    for k in range(20, 25):  # rejected samples are no sign of life
        assert send(runtime, k, (0.05, 0.0, 0.0), frame='base_link') is None
    assert runtime.check_timeout(t_last + timeout_ns - 1) == (None, False)
    expected = 0.0 if action == 'zero' else last
    assert runtime.check_timeout(t_last + timeout_ns) == (expected, True)
    assert runtime.check_timeout(t_last + 2 * timeout_ns) == (expected, False)  # every tick
    assert runtime.counts['timeouts'] == 1 and runtime.timed_out
    assert sum('IMU timeout' in line for line in events.warnings) == 1
    status = runtime.status(t_last + 2 * timeout_ns)
    assert status.level == ERROR and status.message == f'IMU timeout ({action})'
    assert status.values['timed_out'] == 'True'
    assert float(status.values['imu_age_s']) == pytest.approx(2 * TIMEOUT)
    u = send(runtime, 200, (0.05, 0.0, 0.0))  # data back: the scheme restarted from it
    twin = make_scheme('pd_plus', PLANT)
    twin.reset(np.array([0.05, 0.0, 0.0]), expected, (0.0, 0.0))
    assert u == pytest.approx(twin.step(np.array([0.05, 0.0, 0.0]), (0.0, 0.0)), rel=1e-12)
    assert not runtime.timed_out and any('IMU data back' in line for line in events.infos)
    assert runtime.status(T0 + 200 * DT_NS).level == OK


def test_a_newly_trusted_writer_starts_afresh():
    runtime, _ = runtime_of()
    send(runtime, 0, (0.01, 0.0, 0.0))
    runtime.source_switched()
    assert runtime.check_timeout(T0 + 10 * int(TIMEOUT * 1e9)) == (None, False)
    assert runtime.status(T0).message == 'waiting for IMU data'
    assert send(runtime, 0, (0.01, 0.0, 0.0)) is not None  # its own stamps: an earlier one too


# ---- several publishers -----------------------------------------------------------------------
@pytest.mark.parametrize('action', ['zero', 'hold'])
def test_several_publishers_hold_the_safe_state_until_a_valid_sample_after_they_leave(action):
    runtime, _ = runtime_of('pd_plus', action=action)
    last = send(runtime, 0, (0.05, 0.0, 0.0))
    why = '2 publishers on /imu: IMU ignored, safe state'
    assert runtime.publishers_changed(why) and not runtime.publishers_changed(why)
    expected = 0.0 if action == 'zero' else last
    assert runtime.safe_command() == expected
    assert send(runtime, 1, (0.05, 0.0, 0.0)) is None and runtime.counts['ignored_samples'] == 1
    assert runtime.check_timeout(T0 + DT_NS) == (expected, False)  # at once, not after timeout
    status = runtime.status(T0 + DT_NS)
    assert (status.level, status.message) == (ERROR, why)
    assert runtime.counts['publisher_conflicts'] == 1
    assert runtime.publishers_changed('') and not runtime.publishers_changed('')
    assert runtime.timed_out and runtime.status(T0).level == ERROR  # until data comes
    assert send(runtime, 2, (0.05, 0.0, 0.0)) is not None and not runtime.timed_out


def test_other_writers_and_dropped_foreign_samples_are_named_in_a_warning():
    runtime, _ = runtime_of()
    trusted, foreign = bytes(range(16)), bytes(range(1, 17))
    names = {trusted: 'imu_driver', foreign: 'rogue'}
    runtime.source = TrustedSource(
        'imu', 1.0, '', names.get, log=lambda text: None, info=lambda text: None,
        counts=runtime.counts,
    )
    assert runtime.source.admit(trusted, T0)
    send(runtime, 0, (0.01, 0.0, 0.0))
    assert not runtime.source.admit(foreign, T0 + DT_NS)
    runtime.other_writers = ['spare_imu']
    status = runtime.status(T0 + DT_NS)
    assert status.level == WARN and 'foreign samples' in status.message
    assert status.message.endswith('other IMU publishers, not used: spare_imu, rogue')
    assert status.values['imu_source'].startswith('imu_driver (')
    assert status.values['foreign_sources'] == f'rogue ({foreign.hex()}): 1 dropped'
    assert status.values['other_imu_publishers'] == 'spare_imu'


# ---- the swap ---------------------------------------------------------------------------------
def test_a_swap_at_the_next_sample_is_bumpless():
    window, switch = 150, 300
    runtime, events = runtime_of('pd_notch')
    candidate = make_scheme('kalman_lqr', PLANT)
    runtime.safe.prepare(candidate)  # as the node does, in its parameter callback
    u, _, plant = closed_loop(runtime, switch + window + 1, switch=(switch, candidate))
    assert runtime.safe.scheme is candidate and runtime.pending is None
    assert runtime.counts['swaps'] == 1
    assert any('switched scheme pd_notch → kalman_lqr' in line for line in events.infos)
    jump = abs(u[switch] - u[switch - 1])
    before = np.abs(np.diff(u[switch - window: switch])).max()
    after = np.abs(np.diff(u[switch + 1:])).max()
    assert jump <= max(before, after), (jump, before, after)
    assert abs(plant.x[1]) < math.radians(2.0)  # upright on the new scheme


def test_a_scheme_that_raises_is_replaced_by_the_fallback_and_the_status_says_so():
    runtime, events = runtime_of('pd_notch')
    send(runtime, 0, (0.01, 0.0, 0.0))

    def broken(y, reference):
        raise RuntimeError('broken scheme')

    runtime.safe.scheme.step = broken
    u = send(runtime, 1, (0.01, 0.0, 0.0))
    assert u is not None and runtime.safe.fallback_active
    status = runtime.status(T0 + 2 * DT_NS)
    assert status.level == ERROR and status.message.startswith('running fallback pd_plus: ')
    assert 'broken scheme' in status.message and status.values['fallback_active'] == 'True'


def test_a_third_of_the_rate_warns_at_once_and_is_refused_once_the_start_check_measured_it():
    config = SafetyConfig(rate_window=5)
    runtime, _ = runtime_of('pd_plus', config=config)
    third_hz = 1e9 / (3 * DT_NS)  # every third sample: under min_rate_fraction of nominal
    for k in range(0, 3 * 20, 3):
        assert send(runtime, k, (0.01, 0.0, 0.0)) is not None
    status = runtime.status(T0 + 60 * DT_NS)
    assert status.level == WARN and f'IMU rate {third_hz:.1f} Hz too low' in status.message
    assert status.values['stamp_rate_check'] == 'measuring'
    span_ns = int(config.stamps.rate_check_time * 1e9)
    u = [send(runtime, k, (0.01, 0.0, 0.0)) for k in range(60, span_ns // DT_NS + 6, 3)]
    assert u[-1] == 0.0 and runtime.counts['refused_rate'] >= 1
    status = runtime.status(T0 + span_ns)
    assert status.level == ERROR and status.message.startswith('refused: IMU stamps arrive at')
    assert status.values['stamp_rate_check'] == 'failed'
    assert float(status.values['measured_stamp_rate_hz']) == pytest.approx(third_hz, rel=1e-3)


# ---- status values ----------------------------------------------------------------------------
def test_the_cost_values_are_the_median_p99_and_max_of_the_costs():
    ns = list(range(1000, 101_000, 1000))  # 1 … 100 µs
    assert cost_values(ns) == dict(zip(COST_KEYS, ('51.0', '100.0', '100.0')))
    assert cost_values([]) == dict.fromkeys(COST_KEYS, 'nan')
    runtime, _ = runtime_of()
    runtime.costs.extend(reversed(ns))  # the status sorts them
    values = runtime.status(T0).values
    assert [values[k] for k in COST_KEYS] == ['51.0', '100.0', '100.0']
    assert runtime.costs == [] and runtime.status(T0).values[COST_KEYS[0]] == 'nan'


def test_a_scheme_with_online_estimation_has_its_diagnostics_in_the_status():
    runtime, _ = runtime_of('pd_adaptive_notch')
    for k in range(5):
        send(runtime, k, (0.01, 0.0, 0.0))
    scheme = runtime.safe.scheme
    values = runtime.status(T0 + 5 * DT_NS).values
    diagnostics = scheme.diagnostics()
    assert diagnostics

    def same(text, value):  # floats to 4 significant digits, the rest as str()
        if isinstance(value, float):
            return float(text) == pytest.approx(value, rel=1e-3, nan_ok=True)
        return text == str(value)

    for key, value in diagnostics.items():
        text = values[f'{scheme.name}.{key}']
        if isinstance(value, (list, tuple)):
            parts = text.split(', ')
            assert len(parts) == len(value) and all(map(same, parts, value)), key
        else:
            assert same(text, value), key
    assert not any(k.startswith('pd_notch.') for k in runtime_of()[0].status(T0).values)
