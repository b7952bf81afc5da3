"""
Recorded runs as rosbag2 bags: the writer, the reader and ``flexbalance analyze`` (no ROS).

The truths are independent of the code under test: a damped second-order step in closed form
written by ``rosbags`` itself (not the project's writer) as REP-145 Imu messages built by hand,
the offline simulator's own measures, and the analytic closed loop for an identified G_d.
"""

import json
import math
import shutil

from flexbalance.analysis.closed_loop import closed_loop
from flexbalance.analysis.frequency_response import closed_loop_response
from flexbalance.analysis.signals import DISTURBANCE_SWEEP, disturbance_sweep_scenario
from flexbalance.cli import main
from flexbalance.model import nominal_parameters
from flexbalance.recording import bag as bagmod
from flexbalance.recording.analyze import AnalysisOptions, analyze_bag
from flexbalance.recording.bag import BagError, BagWriter, RUN_TOPICS, typestore
from flexbalance.recording.events import Event, parse_given_events
from flexbalance.recording.messages import export_simulation, reference_message
from flexbalance.recording.run import TopicNames
from flexbalance.schemes import make_scheme
from flexbalance.simulation import simulate, with_ideal_sensor
import numpy as np
import pytest
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from scipy.optimize import brentq
import yaml

P = nominal_parameters()
G, L = 9.81, 0.9
DT_NS = 1_000_000
STORES = typestore()
T = STORES.types


# ---- a bag written by rosbags itself, REP 145 by hand ---------------------------------------
def _header(ns):
    return T['std_msgs/msg/Header'](
        stamp=T['builtin_interfaces/msg/Time'](sec=ns // 10**9, nanosec=ns % 10**9),
        frame_id='imu_link',
    )


def _imu(ns, phi, dphi, a_m):
    """Frontal plane, standard mounting: roll φ about x, tangential direction −y (REP 145)."""
    v3 = T['geometry_msgs/msg/Vector3']
    return T['sensor_msgs/msg/Imu'](
        header=_header(ns),
        orientation=T['geometry_msgs/msg/Quaternion'](
            x=math.sin(phi / 2), y=0.0, z=0.0, w=math.cos(phi / 2)
        ),
        orientation_covariance=np.zeros(9),
        angular_velocity=v3(x=dphi, y=0.0, z=0.0),
        angular_velocity_covariance=np.zeros(9),
        # specific force incl. gravity: f·(−y) = a_m − g sin φ, f_z = g cos φ − l φ̇²
        linear_acceleration=v3(
            x=0.0, y=-(a_m - G * math.sin(phi)), z=G * math.cos(phi) - L * dphi**2
        ),
        linear_acceleration_covariance=np.zeros(9),
    )


def _wrench(ns, torque_x):
    v3 = T['geometry_msgs/msg/Vector3']
    return T['geometry_msgs/msg/WrenchStamped'](
        header=_header(ns),
        wrench=T['geometry_msgs/msg/Wrench'](force=v3(x=0.0, y=0.0, z=0.0),
                                             torque=v3(x=torque_x, y=0.0, z=0.0)),
    )


ZETA, F_N, STEP, T_STEP = 0.3, 1.5, math.radians(1.0), 1.0
SIGMA = ZETA * 2 * math.pi * F_N
W_D = 2 * math.pi * F_N * math.sqrt(1 - ZETA**2)


def _second_order(tau):
    """Closed-form unit step response of 1/(s²/ω_n² + 2ζ s/ω_n + 1), and its derivatives."""
    tau = np.maximum(tau, 0.0)
    e = np.exp(-SIGMA * tau)
    y = 1 - e * (np.cos(W_D * tau) + SIGMA / W_D * np.sin(W_D * tau))
    wn2 = SIGMA**2 + W_D**2
    dy = e * wn2 / W_D * np.sin(W_D * tau)
    ddy = e * wn2 / W_D * (W_D * np.cos(W_D * tau) - SIGMA * np.sin(W_D * tau))
    return y, dy, ddy


def _true_settling(band=0.05):
    """Return the last time the closed-form error leaves ±band (root after the last peak)."""
    # error extrema at τ_n = nπ/ω_d with |e| = e^{−σ τ_n}; the last one above the band:
    n = math.floor(math.log(1 / band) / (SIGMA * math.pi / W_D))
    t_n = n * math.pi / W_D
    err = lambda tau: abs(_second_order(np.array([tau]))[0][0] - 1) - band  # noqa: E731
    zero = t_n + (math.pi / 2 + math.atan(SIGMA / W_D)) / W_D  # cos(ω_d τ − φ) = 0 after τ_n
    return brentq(err, t_n, zero, xtol=1e-13)


def _write_library_bag(path, storage, n=5000, drop=(), with_command=True, latency_ns=0):
    """Write a rosbag2 bag with ``rosbags.rosbag2.Writer`` (the library, not our writer)."""
    k = np.arange(n)
    t = k * 1e-3
    y, dy, ddy = _second_order(t - T_STEP)
    phi, dphi = STEP * y, STEP * dy
    u = 50.0 * (STEP - phi) - 5.0 * dphi  # any command; its effort is checked against numpy
    plugin = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}[storage]
    with Writer(path, version=9, storage_plugin=plugin) as w:
        c_imu = w.add_connection('/imu', 'sensor_msgs/msg/Imu', typestore=STORES)
        c_ref = w.add_connection('/reference', 'sensor_msgs/msg/JointState', typestore=STORES)
        c_cmd = w.add_connection('/command', 'geometry_msgs/msg/WrenchStamped', typestore=STORES)
        for i in k:
            ns = int(i) * DT_NS
            if i == int(T_STEP * 1000):
                msg = reference_message(ns, STEP, 0.0)
                w.write(c_ref, ns, STORES.serialize_cdr(msg, 'sensor_msgs/msg/JointState'))
            if i in drop:
                continue
            msg = _imu(ns, phi[i], dphi[i], L * STEP * ddy[i])
            w.write(c_imu, ns, STORES.serialize_cdr(msg, 'sensor_msgs/msg/Imu'))
            if with_command:
                w.write(c_cmd, ns + latency_ns,
                        STORES.serialize_cdr(_wrench(ns, u[i]), 'geometry_msgs/msg/WrenchStamped'))
    return t, phi, u


@pytest.mark.parametrize('storage,as_file', [('mcap', False), ('sqlite3', False), ('mcap', True)])
def test_library_written_second_order_step_is_measured_as_its_closed_form(
    tmp_path, storage, as_file
):
    t, phi, u = _write_library_bag(tmp_path / 'bag', storage, latency_ns=2_000_000)
    path = tmp_path / 'bag' / f'bag.{storage if storage == "mcap" else "db3"}' if as_file else (
        tmp_path / 'bag'
    )
    result, _ = analyze_bag(path)
    (ev,) = result['events']
    assert ev['kind'] == 'step' and ev['time_s'] == pytest.approx(T_STEP, abs=1e-12)
    assert ev['amplitude'] == pytest.approx(STEP, rel=1e-15)
    # closed form: overshoot exp(−πζ/√(1−ζ²)); the sampled peak is lower by ≤ ω_n² dt²/8
    true_os = 100 * math.exp(-math.pi * ZETA / math.sqrt(1 - ZETA**2))
    wn2 = SIGMA**2 + W_D**2
    assert ev['overshoot_pct'] == pytest.approx(true_os, abs=100 * wn2 * 1e-6 / 8 + 1e-9)
    assert ev['overshoot_pct'] <= true_os + 1e-9
    # the sampled settling time is the first sample after the true last band crossing
    true_ts = _true_settling()
    assert true_ts <= ev['settling_time_s'] + 1e-9 <= true_ts + 1e-3 + 2e-9
    after = t >= T_STEP
    assert ev['effort_peak_nm'] == pytest.approx(np.max(np.abs(u[after])), rel=1e-12)
    assert ev['effort_rms_nm'] == pytest.approx(np.sqrt(np.mean(u[after] ** 2)), rel=1e-12)
    assert ev['failures'] == {} and ev['not_measured'] == {}
    assert result['latency']['median_s'] == pytest.approx(2e-3, abs=1e-12)
    assert result['gaps'] == [] and result['signal'] == 'measured'


def test_a_directory_whose_metadata_disagrees_with_its_storage_is_still_read(tmp_path):
    # rosbags pairs metadata.yaml topics with the storage's by QoS too; a converted or edited
    # bag (like rosbag2's own test bags) would otherwise read as empty
    t, phi, _ = _write_library_bag(tmp_path / 'bag', 'mcap', n=1500)
    meta_path = tmp_path / 'bag' / 'metadata.yaml'
    meta = yaml.safe_load(meta_path.read_text())
    qos = {'history': 'keep_last', 'depth': 7, 'reliability': 'reliable',
           'durability': 'volatile', 'deadline': {'sec': 0, 'nsec': 0},
           'lifespan': {'sec': 0, 'nsec': 0}, 'liveliness': 'automatic',
           'liveliness_lease_duration': {'sec': 0, 'nsec': 0},
           'avoid_ros_namespace_conventions': False}
    for topic in meta['rosbag2_bagfile_information']['topics_with_message_count']:
        topic['topic_metadata']['offered_qos_profiles'] = [qos]
    meta_path.write_text(yaml.safe_dump(meta))
    with Reader(tmp_path / 'bag') as r:  # the library alone: nothing
        assert not list(r.messages())
    result, series = analyze_bag(tmp_path / 'bag')
    np.testing.assert_allclose(series['samples'].y[:, 0], phi, rtol=0, atol=1e-15)
    assert result['events'][0]['kind'] == 'step'


def test_gaps_are_reported_and_missing_topics_named(tmp_path):
    _write_library_bag(tmp_path / 'bag', 'mcap', drop=set(range(2000, 2010)) | {3000})
    result, _ = analyze_bag(tmp_path / 'bag')
    assert [(g['after_s'], g['missing_samples']) for g in result['gaps']] == [
        (pytest.approx(1.999), 10),
        (pytest.approx(2.999), 1),
    ]
    assert result['events'][0]['gaps_in_window'] == 2
    with pytest.raises(BagError, match=r"'/robot/imu' is not in the bag; it has /command "
                       r'\(geometry_msgs/msg/WrenchStamped, 4989 messages\), /imu'):
        analyze_bag(tmp_path / 'bag', AnalysisOptions(topics=TopicNames(imu='/robot/imu')))
    with pytest.raises(BagError, match='has type geometry_msgs/msg/WrenchStamped, expected '
                       'sensor_msgs/msg/Imu'):
        analyze_bag(tmp_path / 'bag', AnalysisOptions(topics=TopicNames(imu='command')))
    with pytest.raises(BagError, match="disturbance topic 'push' is not in the bag"):
        analyze_bag(tmp_path / 'bag', AnalysisOptions(
            topics=TopicNames(disturbance='push', required=frozenset({'imu', 'disturbance'}))))


def test_a_bag_with_imu_only_is_analysed_for_what_it_holds(tmp_path):
    f_vib, n = 9.75, 8000  # on a bin of the 0.25 Hz spectrum
    with Writer(tmp_path / 'bag', version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c = w.add_connection('/imu', 'sensor_msgs/msg/Imu', typestore=STORES)
        for i in range(n):
            a_m = 0.2 * math.sin(2 * math.pi * f_vib * i * 1e-3)
            w.write(c, i * DT_NS, STORES.serialize_cdr(_imu(i * DT_NS, 0.001, 0.0, a_m),
                                                       'sensor_msgs/msg/Imu'))
    code = main(['analyze', str(tmp_path / 'bag'), '--out', str(tmp_path / 'out')])
    assert code == 0
    result = json.loads((tmp_path / 'out' / 'analysis.json').read_text())
    assert result['events'] == []
    assert result['a_m_spectrum']['peaks_hz'][0] == pytest.approx(f_vib, abs=1e-9)
    assert result['a_m_spectrum']['rms_m_s2'] == pytest.approx(0.2 / math.sqrt(2), rel=1e-3)
    assert result['rates_hz']['imu_from_stamps'] == pytest.approx(1000.0)
    reasons = {m['measure'].split(' (')[0]: m['reason'] for m in result['not_measured']}
    assert reasons['step response'] == 'no reference topic in the bag'
    assert reasons['impulse response'] == 'no disturbance topic in the bag'
    assert reasons['effort and latency'] == 'no command topic in the bag'
    text = (tmp_path / 'out' / 'analysis.md').read_text()
    assert '## Not measured' in text and 'no reference topic in the bag' in text
    assert (tmp_path / 'out' / 'spectrum.png').stat().st_size > 0


def test_a_fall_is_a_failure_never_a_number(tmp_path):
    n = 3000
    with Writer(tmp_path / 'bag', version=9, storage_plugin=StoragePlugin.SQLITE3) as w:
        c = w.add_connection('/imu', 'sensor_msgs/msg/Imu', typestore=STORES)
        for i in range(n):
            phi = 0.0 if i < 1000 else 0.5 * ((i - 1000) * 1e-3) ** 2  # falls: 1 rad at 2.41 s
            w.write(c, i * DT_NS, STORES.serialize_cdr(_imu(i * DT_NS, phi, 0.0, 0.0),
                                                       'sensor_msgs/msg/Imu'))
    for kind in ('step', 'impulse'):
        result, _ = analyze_bag(tmp_path / 'bag', AnalysisOptions(events=[Event(kind, 1.0)]))
        (ev,) = result['events']
        measured = ('settling_time_s', 'overshoot_pct') if kind == 'step' else (
            'impulse_max_deg', 'impulse_min_deg')
        for name in measured:
            assert ev[name] is None
            assert ev['failures'][name].startswith('fall: |φ_m| passed 57° at t = 2.415 s')
    with pytest.raises(ValueError, match='two events at 1.0 s'):
        parse_given_events('step@1.0,impulse@1')
    with pytest.raises(ValueError, match="KIND@TIME .* got 'push@2'"):
        parse_given_events('push@2')


def test_simulate_bag_analysed_equals_the_simulators_measures(tmp_path, capsys):
    for scenario in ('step', 'impulse'):
        bag = tmp_path / f'{scenario}_bag'
        assert main(['simulate', '--scenario', scenario, '--scheme', 'pd_notch', '--seed', '5',
                     '--quiet', '--bag', str(bag), '--json', str(tmp_path / 's.json')]) == 0
        assert main(['analyze', str(bag), '--out', str(tmp_path / f'{scenario}_out'),
                     '--no-figures']) == 0
        figures = json.loads((tmp_path / 's.json').read_text())['figures']
        (ev,) = json.loads((tmp_path / f'{scenario}_out' / 'analysis.json').read_text())['events']
        assert ev['kind'] == scenario
        for name in ('settling_time_s', 'overshoot_pct', 'impulse_max_deg', 'impulse_min_deg',
                     'effort_peak_nm', 'effort_rms_nm'):
            if name in figures:
                assert ev[name] == pytest.approx(figures[name], rel=1e-12, abs=1e-12), name


def test_disturbance_sweep_gives_g_d_agreeing_with_the_analytic_closed_loop(tmp_path):
    sweep = DISTURBANCE_SWEEP.replace(duration_s=20.0)
    sc = disturbance_sweep_scenario(settings=sweep)
    scheme = make_scheme('pd_plus', P)
    res = simulate(P, scheme, sc, seed=0, ideal_sensor=True)
    export_simulation(res, tmp_path / 'bag', with_ideal_sensor(P))
    result, _ = analyze_bag(tmp_path / 'bag')
    (gd,) = result['identification']
    assert gd['name'] == 'G_d' and result['sweeps'][0]['signal'] == 'disturbance'
    valid = gd['valid'] & (gd['frequency_hz'] > 0.5) & (gd['frequency_hz'] < 20.0)
    assert np.count_nonzero(valid) > 100
    analytic = closed_loop_response(closed_loop(scheme), gd['frequency_hz'][valid], 'd')
    err = gd['magnitude_db'][valid] - 20 * np.log10(np.abs(analytic))
    assert np.max(np.abs(err)) < 1.5  # the report's identified-vs-analytic agreement
    peak = max(gd['resonance_peaks'], key=lambda p: p['magnitude_db'])
    assert peak['valid']


# ---- the writer ------------------------------------------------------------------------------
def test_writer_loses_at_most_the_flush_period_at_any_kill_point(tmp_path, monkeypatch):
    clock = [100.0]
    monkeypatch.setattr(bagmod.time, 'monotonic', lambda: clock[0])
    w = BagWriter(tmp_path / 'bag', RUN_TOPICS, flush_period_s=0.5)
    topic = 'reference'
    written = []  # (clock time, position value)
    for k in range(400):
        clock[0] += 0.01  # 100 messages per second
        w.write_message(topic, k * DT_NS, reference_message(k * DT_NS, float(k)))
        written.append((clock[0], float(k)))
        if k % 37 == 0:  # "kill" here: a copy of the directory as it is on disk now
            snap = tmp_path / f'snap{k}'
            shutil.copytree(tmp_path / 'bag', snap)
            with Reader(snap) as r:
                got = [STORES.deserialize_cdr(raw, c.msgtype).position[0]
                       for c, _, raw in r.messages()]
                # a topic enters the bag with its first message (and its offered QoS)
                count = r.topics[topic].msgcount if topic in r.topics else 0
            assert got == [v for _, v in written[: len(got)]]  # a whole prefix, intact
            lost = [c for c, v in written[len(got):]]
            assert not lost or clock[0] - lost[0] <= 0.5 + 1e-9  # only the last flush period
            assert count == len(got)  # metadata.yaml matches the data on disk
    w.close()
    with Reader(tmp_path / 'bag') as r:  # closed: indexed, everything there
        got = [STORES.deserialize_cdr(raw, c.msgtype).position[0] for c, _, raw in r.messages()]
    assert got == [v for _, v in written]
    with pytest.raises(BagError, match='exists already'):
        BagWriter(tmp_path / 'bag')
    with pytest.raises(BagError, match='not a topic of this bag'):
        BagWriter(tmp_path / 'other').write('/nope', 0, b'')


def test_truncated_mcap_is_refused_with_the_reason(tmp_path):
    _write_library_bag(tmp_path / 'bag', 'mcap', n=500)
    f = tmp_path / 'bag' / 'bag.mcap'
    f.write_bytes(f.read_bytes()[:-200])  # a recorder killed before it wrote the footer
    with pytest.raises(BagError, match='no footer: its recorder was killed'):
        analyze_bag(tmp_path / 'bag')
