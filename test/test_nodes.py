"""
The ROS nodes over real DDS: real rclpy nodes and message types, private contexts, no mocks.

Each in-process test builds its nodes in a private rclpy Context and spins an executor in
bounded loops (test/ros_harness.py).  ROS_DOMAIN_ID is leased per test module (conftest's
``ros_domain``) so suites running in parallel on this machine do not hear each other.
"""

import math
import os
import signal
import subprocess
import time

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402, I100
from flexbalance.analysis.time_domain import impulse_metrics, step_metrics  # noqa: E402
from flexbalance.imu.frames import encode, ImuMounting  # noqa: E402
from flexbalance.model.parameters import PlantParameters  # noqa: E402
from flexbalance.nodes.controller_node import ControllerNode  # noqa: E402
from flexbalance.nodes.inprocess import InProcessLoop  # noqa: E402
from flexbalance.nodes.messages import fill_imu_message, ns_to_stamp, set_torque  # noqa: E402
from flexbalance.nodes.metrics_node import (  # noqa: E402
    aligned_series,
    measures,
    MetricsNode,
    read_csv,
)
from flexbalance.schemes.registry import make_scheme, scheme_names  # noqa: E402
from flexbalance.simulation.scenarios import impulse_scenario, step_scenario  # noqa: E402
from flexbalance.simulation.simulator import simulate  # noqa: E402
from geometry_msgs.msg import WrenchStamped  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import Imu  # noqa: E402

PLANT = PlantParameters()
G, L = PLANT.gravity, PLANT.length
DT_NS = 1_000_000


# ---- helpers ------------------------------------------------------------------------------------
def imu_msg(y, stamp_ns, mounting=None):
    msg = Imu()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = 'imu_link'
    fill_imu_message(msg, encode(y, mounting or ImuMounting(length=L, gravity=G)))
    return msg


def rot(axis, angle):
    c, s = math.cos(angle), math.sin(angle)
    return {
        'x': np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
        'y': np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
        'z': np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]),
    }[axis]


# ---- closed loop over DDS vs the offline simulator ----------------------------------------------
def test_lockstep_loop_reproduces_offline_step_response():
    scheme = 'pd_notch_daf' if 'pd_notch_daf' in scheme_names() else 'pd_plus'
    scenario = step_scenario(observe=2.0)
    seed = 7
    with InProcessLoop(scheme, seed=seed, n_samples=scenario.n_samples) as loop:
        loop.schedule(scenario)
        loop.run_until(None)
        ros = loop.result()
        assert loop.plant.stats['resends'] <= 2  # the loop ran on first deliveries
        assert loop.controller.counts['rejected_samples'] == 0
    off = simulate(PLANT, make_scheme(scheme, PLANT), scenario, seed=seed)
    assert len(ros.t) == scenario.n_samples and np.all(np.isfinite(ros.u))
    m_ros = step_metrics(
        ros.t, ros.y_ideal[:, 0], 1.0, ros.y_ideal[0, 0], ros.y_ideal[0, 0] + scenario.amplitude
    )
    m_off = step_metrics(
        off.t, off.y_ideal[:, 0], 1.0, off.y_ideal[0, 0], off.y_ideal[0, 0] + scenario.amplitude
    )
    assert math.isfinite(m_off.settling_time_s)
    assert m_ros.settling_time_s == pytest.approx(m_off.settling_time_s, rel=0.02)
    assert abs(m_ros.overshoot_pct - m_off.overshoot_pct) < 0.5
    # sample by sample: identical up to the float64 rounding of the quaternion/trig round trip
    np.testing.assert_allclose(ros.t, off.t, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ros.u, off.u, rtol=0, atol=1e-6)
    np.testing.assert_allclose(ros.x, off.x, rtol=0, atol=1e-9)


def _dc_output(scheme, v):
    """
    Return a scheme's output at the steady state of its linearised core for input v held.

    No bumpless offset: what a swap without bumpless transfer would command.
    """
    A, B, C, D = scheme.linear_form()
    if len(A) == 0:
        return float(D @ v)
    return float((C @ np.linalg.solve(np.eye(len(A)) - A, B) + D) @ v)


def test_scheme_swap_through_parameter_service_is_bumpless():
    target = 'pd_notch_daf' if 'pd_notch_daf' in scheme_names() else None
    if target is None:
        pytest.skip('needs a second registered scheme')
    scenario = step_scenario(observe=0.5)
    swap_at = 1050  # 50 ms into the step transient: torque is large and changing
    with InProcessLoop('pd_plus', seed=3, n_samples=scenario.n_samples) as loop:
        loop.schedule(scenario)
        loop.run_until(swap_at)
        results = loop.set_parameters([Parameter('scheme', value=target)])
        assert results[0].successful, results[0].reason
        assert loop.controller.scheme.name == 'pd_plus'  # not swapped mid-computation
        loop.run_until(None)
        res = loop.result()
        assert loop.controller.scheme.name == target
        assert loop.controller.counts['swaps'] == 1
        assert loop.controller.get_parameter('scheme').value == target
    du = np.abs(np.diff(res.u))
    typical = du[swap_at - 20: swap_at - 1].max()  # step-to-step variation before the swap
    jump = du[swap_at - 1: swap_at + 2].max()  # u[swap-1] → u[swap], u[swap+1], u[swap+2]
    assert jump <= 2.0 * typical
    # without bumpless transfer the new scheme would have started far off: the test can fail
    v = np.concatenate([res.y[swap_at], res.reference[swap_at]])
    counterfactual = abs(_dc_output(make_scheme(target, PLANT), v) - res.u[swap_at - 1])
    assert counterfactual > 5.0 * (2.0 * typical)
    # the loop stays stable and tracks after the swap
    assert abs(res.y_ideal[-1, 0] - scenario.amplitude) < 0.3 * scenario.amplitude


def test_rejected_parameter_changes_leave_the_running_scheme_untouched():
    scenario = step_scenario(observe=0.5)
    with InProcessLoop('pd_plus', seed=5, n_samples=scenario.n_samples) as loop:
        loop.schedule(scenario)
        loop.run_until(1020)
        cases = [
            (
                [Parameter('scheme', value='no_such_scheme')],
                ['scheme', 'no_such_scheme', 'pd_plus'],
            ),
            ([Parameter('pd_plus.k_p', value=math.nan)], ['pd_plus.k_p']),
            ([Parameter('pd_plus.k_d', value=-10.0)], ['pd_plus.k_d']),
            # inactive schemes are validated too; arrays element by element and by length
            (
                [Parameter('pd_notch.notch_damping', value=[0.15, -0.8, 0.8])],
                ['pd_notch.notch_damping[1]'],
            ),
            ([Parameter('pd_notch.notch_omega', value=[60.0, 80.0])], ['pd_notch.notch_omega']),
            (
                [Parameter('kalman_lqr.output_weight', value=[math.nan, 0.0, 0.0])],
                ['kalman_lqr.output_weight[0]'],
            ),
        ]
        for params, words in cases:
            (result, *_rest) = loop.set_parameters(params)
            assert not result.successful
            for word in words:
                assert word in result.reason, (word, result.reason)
        assert loop.controller.get_parameter('pd_plus.k_p').value == 1250.0
        assert loop.controller.get_parameter('scheme').value == 'pd_plus'
        loop.run_until(None)
        res = loop.result()
        assert loop.controller.counts['swaps'] == 0
    off = simulate(PLANT, make_scheme('pd_plus', PLANT), scenario, seed=5)
    np.testing.assert_allclose(res.u, off.u, rtol=0, atol=1e-6)  # same commands as undisturbed


# ---- controller alone ---------------------------------------------------------------------------
def test_imu_timeout_engages_and_releases(harness):
    ctrl = harness.add(
        ControllerNode(
            context=harness.context,
            parameter_overrides=[
                Parameter('timeout', value=0.2),
                Parameter('diagnostics_period', value=0.05),
            ],
        )
    )
    imu_pub = harness.node.create_publisher(Imu, 'imu', 10)
    commands, diags = [], []
    harness.node.create_subscription(
        WrenchStamped,
        'command',
        lambda m: commands.append(
            (m.header.stamp.sec * 10**9 + m.header.stamp.nanosec, m.wrench.torque.x)
        ),
        100,
    )
    harness.node.create_subscription(
        DiagnosticArray, '/diagnostics', lambda m: diags.append(m.status[0]), 100
    )
    harness.spin_until(lambda: imu_pub.get_subscription_count() > 0)
    y = np.array([0.01, 0.0, 0.0])  # tilted, at rest: PD+ pushes back
    k = 0

    def feed(n):
        nonlocal k
        for _ in range(n):
            k += 1
            imu_pub.publish(imu_msg(y, k * DT_NS))
            harness.spin_until(lambda: commands and commands[-1][0] == k * DT_NS, 5.0)

    feed(150)
    assert commands[-1][1] < -10.0  # converging towards −K_P φ − m g l sin φ ≈ −17.9 N·m
    assert not ctrl.runtime.timed_out
    n_before, timeouts_before = len(commands), ctrl.counts['timeouts']
    harness.spin_for(0.6)  # no IMU data: timeout after 0.2 s
    assert ctrl.runtime.timed_out and ctrl.counts['timeouts'] == timeouts_before + 1
    silent = commands[n_before:]
    assert len(silent) >= 3 and all(u == 0.0 for _, u in silent)
    harness.spin_until(
        lambda: any(d.level == DiagnosticStatus.ERROR and 'timeout' in d.message for d in diags)
    )
    n_gap = len(commands)
    feed(150)
    resumed = [u for _, u in commands[n_gap:] if _ > 150 * DT_NS]
    assert not ctrl.runtime.timed_out
    assert resumed[0] == pytest.approx(0.0, abs=1e-9)  # restarts from the zero torque it sent
    assert np.max(np.abs(np.diff(resumed))) < 1.0  # no jump on resumption
    assert resumed[-1] < -10.0  # and the commands resume


def test_real_imu_message_sagittal_rotated_mount_is_decoded(harness):
    # sagittal plane, IMU turned 180° about z: positive pitch is a negative rotation about IMU y
    ctrl = harness.add(
        ControllerNode(
            context=harness.context,
            parameter_overrides=[
                Parameter('plane', value='sagittal'),
                Parameter('imu.sign', value=-1),
            ],
        )
    )
    assert ctrl.mounting.axis == 'y'
    imu_pub = harness.node.create_publisher(Imu, 'imu', 10)
    commands = []
    harness.node.create_subscription(WrenchStamped, 'command', lambda m: commands.append(m), 10)
    harness.spin_until(lambda: imu_pub.get_subscription_count() > 0)
    phi, dphi, ddphi = 0.04, -0.3, 1.8
    # kinematics: robot pitched by phi about its y; IMU at height l, mounted R_z(π)
    R_mount = rot('z', math.pi)
    R = rot('y', phi) @ R_mount
    e = np.array([0.0, 1.0, 0.0])
    up = rot('y', phi) @ np.array([0.0, 0.0, 1.0])
    tangential = np.cross(e, up)
    a_world = L * (ddphi * tangential - dphi**2 * up)
    f_sensor = R.T @ (a_world + np.array([0.0, 0.0, G]))
    w_sensor = R.T @ (dphi * e)
    # quaternion of R = R_y(φ) R_z(π): product of the two axis-angle quaternions
    qy = np.array([math.cos(phi / 2), 0, math.sin(phi / 2), 0])
    qz = np.array([0.0, 0, 0, 1])
    q = np.array(
        [
            qy[0] * qz[0] - qy[1:] @ qz[1:],
            *(qy[0] * qz[1:] + qz[0] * qy[1:] + np.cross(qy[1:], qz[1:])),
        ]
    )
    msg = Imu()
    msg.header.stamp = ns_to_stamp(DT_NS)
    msg.orientation.w, msg.orientation.x, msg.orientation.y, msg.orientation.z = q
    msg.angular_velocity.x, msg.angular_velocity.y, msg.angular_velocity.z = w_sensor
    msg.linear_acceleration.x, msg.linear_acceleration.y, msg.linear_acceleration.z = f_sensor
    imu_pub.publish(msg)
    harness.spin_until(lambda: len(commands) == 1)
    np.testing.assert_allclose(ctrl.safe.last_measurement, [phi, dphi, L * ddphi], atol=1e-12)
    assert commands[0].wrench.torque.x == 0.0 and math.isfinite(commands[0].wrench.torque.y)
    # a corrupted sample is rejected and counted, and produces no command
    bad = imu_msg([0.0, 0.0, 0.0], 2 * DT_NS)
    bad.angular_velocity.y = math.nan
    imu_pub.publish(bad)
    harness.spin_until(lambda: ctrl.counts['rejected_samples'] == 1)
    old = imu_msg([0.0, 0.0, 0.0], DT_NS // 2)  # older than the last accepted stamp
    imu_pub.publish(old)
    harness.spin_until(lambda: ctrl.counts['rejected_samples'] == 2)
    harness.spin_for(0.05)
    assert len(commands) == 1


# ---- metrics node -------------------------------------------------------------------------------
def test_metrics_node_measures_equal_offline_on_the_same_data(harness, tmp_path):
    scenario = impulse_scenario(observe=1.0)
    off = simulate(PLANT, make_scheme('pd_plus', PLANT, preset='aggressive'), scenario, seed=11)
    node = harness.add(
        MetricsNode(
            context=harness.context,
            parameter_overrides=[
                Parameter('scenario', value='impulse'),
                Parameter('drive', value=False),
                Parameter('observe', value=1.0),
                Parameter('csv_file', value=str(tmp_path / 'rec.csv')),
                Parameter('record_format', value='csv'),
                Parameter('report_file', value=str(tmp_path / 'report.json')),
            ],
        )
    )
    pubs = {name: harness.node.create_publisher(Imu, name, 100) for name in ('imu', 'imu_ideal')}
    cmd_pub = harness.node.create_publisher(WrenchStamped, 'command', 100)
    dist_pub = harness.node.create_publisher(WrenchStamped, 'disturbance', 100)
    for p in (*pubs.values(), cmd_pub, dist_pub):
        harness.spin_until(lambda p=p: p.get_subscription_count() > 0)
    for k, value in ((1000, scenario.amplitude), (1050, 0.0)):  # the pulse, scheduled by stamp
        w = WrenchStamped()
        w.header.stamp = ns_to_stamp(k * DT_NS)
        set_torque(w, 'frontal', value)
        dist_pub.publish(w)
    for k in range(scenario.n_samples):
        pubs['imu'].publish(imu_msg(off.y[k], k * DT_NS))
        pubs['imu_ideal'].publish(imu_msg(off.y_ideal[k], k * DT_NS))
        c = WrenchStamped()
        c.header.stamp = ns_to_stamp(k * DT_NS)
        set_torque(c, 'frontal', off.u[k])
        cmd_pub.publish(c)
        harness.spin_until(
            lambda: len(node.records['command']) > k and len(node.records['imu_ideal']) > k
        )
    harness.spin_until(node.finished.done, 5.0)
    expected = impulse_metrics(
        off.t, off.y_ideal[:, 0], off.u, scenario.event_time, PLANT.torque_max, off.y_ideal[0, 0]
    ).as_dict()
    got = node.result
    assert got['samples'] == scenario.n_samples and got['signal'] == 'ideal'
    for key, value in expected.items():
        assert got[key] == pytest.approx(value, rel=1e-9, abs=1e-9), key
    # the CSV written on the way gives the same measures, and the JSON report holds them
    series = aligned_series(read_csv(tmp_path / 'rec.csv'))
    np.testing.assert_allclose(series['disturbance'], off.disturbance)
    again = measures(series, 'impulse', scenario.event_time, scenario.amplitude, PLANT.torque_max)
    for key, value in expected.items():
        assert again[key] == pytest.approx(value, rel=1e-9, abs=1e-9), key
    import json

    report = json.loads((tmp_path / 'report.json').read_text())
    assert report['impulse_max_deg'] == pytest.approx(expected['impulse_max_deg'], rel=1e-12)


# ---- the installed executable, as `ros2 run flexbalance controller` starts it -------------------
def test_installed_controller_executable_publishes_commands(colcon_install, harness):
    exe = colcon_install.resolve_executable('controller')
    env = dict(colcon_install.env, ROS_DOMAIN_ID=os.environ['ROS_DOMAIN_ID'], PYTHONUNBUFFERED='1')
    proc = subprocess.Popen(
        [str(exe), '--ros-args', '-p', 'scheme:=pd_daf', '-r', 'imu:=/robot/imu'],
        env=env,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        imu_pub = harness.node.create_publisher(Imu, '/robot/imu', 10)
        commands = []
        harness.node.create_subscription(
            WrenchStamped, 'command', lambda m: commands.append(m), 10
        )
        deadline = time.monotonic() + 60.0
        k = 0
        while len(commands) < 5:
            assert proc.poll() is None, proc.stdout.read()
            assert time.monotonic() < deadline, 'no command from the installed controller'
            k += 1
            imu_pub.publish(imu_msg([0.01, 0.0, 0.0], k * DT_NS))
            harness.spin_for(0.01)
        stamps = {m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in commands}
        assert stamps <= {i * DT_NS for i in range(1, k + 1)}  # each answers one IMU stamp
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            out, _ = proc.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, _ = proc.communicate()
            pytest.fail(f'controller did not stop on SIGINT:\n{out}')
    assert proc.returncode == 0, out
    assert 'scheme pd_daf' in out
