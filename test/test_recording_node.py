"""
The metrics node's bag: analysed like the offline simulator, and whole after SIGKILL.

* A lockstep run over DDS (plant + controller in process, scenario scheduled by stamp) recorded
  by the metrics node and analysed by ``flexbalance analyze`` gives the offline simulator's
  measures for the same scheme and seed to 1e-9.
* The metrics node in its own process, killed with SIGKILL (or stopped with SIGTERM) while
  recording: its bag opens in the ``rosbags`` reader, every message in it intact, none missing
  that was received before the node's last periodic flush.
"""

import os
from pathlib import Path
import signal
import struct
import subprocess
import sys
import time

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')
pytestmark = pytest.mark.slow  # lockstep runs over DDS and killed recorder processes

from flexbalance.analysis import impulse_metrics, step_metrics  # noqa: E402, I100
from flexbalance.model import nominal_parameters  # noqa: E402
from flexbalance.nodes.inprocess import InProcessLoop  # noqa: E402
from flexbalance.nodes.messages import ns_to_stamp  # noqa: E402
from flexbalance.nodes.metrics_node import MetricsNode  # noqa: E402
from flexbalance.recording.analyze import analyze_bag  # noqa: E402
from flexbalance.recording.bag import typestore  # noqa: E402
from flexbalance.schemes import make_scheme  # noqa: E402
from flexbalance.simulation import impulse_scenario, simulate, step_scenario  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from rosbags.rosbag2 import Reader  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
import yaml  # noqa: E402

P = nominal_parameters()
REPO = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize('kind', ['step', 'impulse'])
def test_metrics_node_bag_analysed_equals_the_offline_simulator(tmp_path, kind):
    seed = 4
    sc = step_scenario(observe=2.0) if kind == 'step' else impulse_scenario(observe=2.0)
    bag = tmp_path / 'run'
    with InProcessLoop('pd_plus', seed=seed, n_samples=sc.n_samples) as loop:
        metrics = MetricsNode(
            context=loop.context,
            parameter_overrides=[
                Parameter('scenario', value='none'),
                Parameter('drive', value=False),
                Parameter('exit_when_done', value=False),
                Parameter('bag_path', value=str(bag)),
                Parameter('report_file', value=''),
            ],
        )
        loop.executor.add_node(metrics)
        try:
            loop.spin_until(  # the recorder must hear the scenario (volatile topics)
                lambda: loop.reference_pub.get_subscription_count() >= 2
                and loop.disturbance_pub.get_subscription_count() >= 2,
                20.0,
                'the metrics node',
            )
            loop.schedule(sc)
            loop.run_until(None)
            loop.spin_until(
                lambda: min(metrics.bag.counts[f'/{k}'] for k in ('imu', 'imu_ideal', 'command'))
                >= sc.n_samples,
                20.0,
                'the last samples to reach the recorder',
            )
            resends = loop.plant.stats['resends']
        finally:
            loop.executor.remove_node(metrics)
            metrics.destroy_node()  # closes the bag
    with Reader(bag) as reader:  # the library alone pairs metadata.yaml with the storage
        offered = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
        assert sum(1 for _ in reader.messages()) == reader.message_count > 3 * sc.n_samples
    (command_qos,) = offered['/command']  # the controller's one publisher, as it offers it
    assert (command_qos.reliability.name, command_qos.durability.name) == ('RELIABLE', 'VOLATILE')
    result, series = analyze_bag(bag)
    off = simulate(P, make_scheme('pd_plus', P), sc, seed=seed)
    samples = series['samples']
    # every sample arrived: the bag's series is the simulator's
    np.testing.assert_allclose(samples.t, off.t, rtol=0, atol=1e-12)
    np.testing.assert_allclose(samples.y_ideal, off.y_ideal, rtol=0, atol=1e-9)
    np.testing.assert_allclose(samples.y, off.y, rtol=0, atol=1e-9)
    np.testing.assert_allclose(samples.u, off.u, rtol=0, atol=1e-9)
    (ev,) = result['events']
    assert ev['kind'] == kind and ev['time_s'] == pytest.approx(sc.event_time, abs=1e-12)
    phi = off.y_ideal[:, 0]  # the measures as `flexbalance simulate` takes them
    expected = impulse_metrics(off.t, phi, off.u, sc.event_time, P.torque_max, phi[0]).as_dict()
    if kind == 'step':
        expected.update(
            step_metrics(off.t, phi, sc.event_time, phi[0], phi[0] + sc.amplitude).as_dict()
        )
        del expected['impulse_max_deg'], expected['impulse_min_deg']
    for name, value in expected.items():
        assert ev[name] == pytest.approx(value, rel=0, abs=1e-9), name
    assert ev['failures'] == {}
    # a lockstep resend (a command late under load) is the one legitimate repeated stamp
    assert result['gaps'] == [] and result['duplicate_imu_stamps'] == resends


def _metadata_count(bag, topic):
    try:
        meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    except (OSError, TypeError, KeyError, yaml.YAMLError):
        return 0
    return next(
        (t['message_count'] for t in meta['topics_with_message_count']
         if t['topic_metadata']['name'] == topic), 0)


@pytest.mark.parametrize('sig', [signal.SIGKILL, signal.SIGTERM])
def test_metrics_node_bag_is_whole_after_a_kill(tmp_path, sig):
    bag = tmp_path / 'run'
    env = dict(os.environ, PYTHONPATH=str(REPO), PYTHONUNBUFFERED='1')
    proc = subprocess.Popen(
        [sys.executable, '-m', 'flexbalance.nodes.metrics_node', '--ros-args',
         '-p', 'scenario:=none', '-p', 'exit_when_done:=false', '-p', f'bag_path:={bag}',
         '-p', "report_file:=''"],
        env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        text=True, start_new_session=True,
    )
    ctx = Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node('bag_driver', context=ctx, start_parameter_services=False)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                     history=HistoryPolicy.KEEP_LAST)
    sent = []
    try:
        pub = node.create_publisher(JointState, 'reference', qos)
        deadline = time.monotonic() + 60
        while pub.get_subscription_count() < 2:  # the node's typed and raw subscriptions
            assert proc.poll() is None and time.monotonic() < deadline, 'metrics did not start'
            ex.spin_once(timeout_sec=0.01)

        def publish(k):
            msg = JointState(name=['balance'], position=[k * 1e-3], velocity=[0.0])
            msg.header.stamp = ns_to_stamp(k * 1_000_000)
            pub.publish(msg)
            sent.append(k)

        for k in range(1, 401):  # phase 1: published, then left to the periodic flush
            publish(k)
            ex.spin_once(timeout_sec=0.001)
        waited = time.monotonic()
        while _metadata_count(bag, '/reference') < 400:  # on disk with the node still running
            assert proc.poll() is None and time.monotonic() < deadline, 'phase 1 not flushed'
            ex.spin_once(timeout_sec=0.01)
        print(f'phase 1 on disk {time.monotonic() - waited:.3f} s after the last publish')
        for k in range(401, 601):  # phase 2: the signal lands while messages keep coming
            publish(k)
            if k == 500:
                os.killpg(proc.pid, sig)
        out, _ = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    if sig != signal.SIGKILL:
        assert proc.returncode == 0, out[-2000:]
    store = typestore()
    with Reader(bag) as reader:  # the library's own reader, no repair
        got = [
            (stamp, store.deserialize_cdr(raw, c.msgtype))
            for c, stamp, raw in reader.messages()
            if c.topic == '/reference'
        ]
        (reference,) = [c for c in reader.connections if c.topic == '/reference']
    # the offered profiles of both publishers: this driver's and the metrics node's own
    assert sorted(q.durability.name for q in reference.ext.offered_qos_profiles) == [
        'TRANSIENT_LOCAL', 'VOLATILE']
    ks = [round(m.position[0] * 1e3) for _, m in got]
    assert ks == sent[: len(ks)]  # a whole prefix of what was sent, in order
    assert len(ks) >= 400  # nothing received before the last flush is lost
    for k, (_, m) in zip(ks, got):  # each message intact
        assert m.header.stamp.sec * 10**9 + m.header.stamp.nanosec == k * 1_000_000
        assert list(m.name) == ['balance'] and m.position[0] == k * 1e-3
    (mcap,) = bag.glob('*.mcap')
    summary_start = struct.unpack('<Q', mcap.read_bytes()[-28:-20])[0]
    # a clean stop (SIGTERM) writes the index; after SIGKILL the provisional footer has none
    assert (summary_start != 0) == (sig == signal.SIGTERM)
