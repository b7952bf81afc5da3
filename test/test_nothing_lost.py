"""
Nothing recorded is lost.

The metrics node's CSV survives SIGINT, SIGTERM (and SIGKILL) mid-run — complete up to the kill —
and report files are written atomically (a crash mid-write leaves the old file or the new one,
never half of one).
"""

import csv
import json
import os
from pathlib import Path
import signal
import subprocess
import sys
import time

import pytest

rclpy = pytest.importorskip('rclpy')

from flexbalance.imu.frames import encode, ImuMounting  # noqa: E402, I100
from flexbalance.nodes.messages import fill_imu_message, ns_to_stamp  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from sensor_msgs.msg import Imu  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
DT_NS = 1_000_000


def _rows(path):
    if not path.exists():
        return 0
    with open(path) as fh:
        return max(0, sum(1 for _ in fh) - 1)


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM, signal.SIGKILL])
def test_metrics_csv_is_complete_up_to_the_kill(tmp_path, sig):
    path = tmp_path / 'rec.csv'
    env = dict(os.environ, PYTHONPATH=str(REPO), PYTHONUNBUFFERED='1')
    proc = subprocess.Popen(
        [
            sys.executable,
            '-m',
            'flexbalance.nodes.metrics_node',
            '--ros-args',
            '-p',
            'scenario:=none',
            '-p',
            'exit_when_done:=false',
            '-p',
            f'csv_file:={path}',
            '-p',
            'record_format:=csv',
            '-p',
            "report_file:=''",
        ],
        env=env,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    ctx = Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node('lost_driver', context=ctx, start_parameter_services=False)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    try:
        pub = node.create_publisher(Imu, 'imu', 100)
        deadline = time.monotonic() + 60
        while pub.get_subscription_count() == 0:
            assert proc.poll() is None and time.monotonic() < deadline, (
                'metrics node did not start'
            )
            ex.spin_once(timeout_sec=0.01)
        mount = ImuMounting()
        sent = []
        k = 0

        def publish(k):
            msg = Imu()
            msg.header.stamp = ns_to_stamp(k * DT_NS)
            fill_imu_message(msg, encode([0.001 * k, 0.0, 0.0], mount))
            pub.publish(msg)
            sent.append(k * DT_NS)

        while _rows(path) == 0:  # discovery: until the first sample lands in the file
            k += 1
            publish(k)
            t = time.monotonic()
            while _rows(path) == 0 and time.monotonic() - t < 0.2:
                ex.spin_once(timeout_sec=0.002)
            assert time.monotonic() < deadline, 'nothing recorded'
        first = k
        while _rows(path) < 150:  # then one at a time, each confirmed in the file
            k += 1
            n = _rows(path)
            publish(k)
            t = time.monotonic()
            while _rows(path) == n and time.monotonic() - t < 2.0:
                ex.spin_once(timeout_sec=0.001)
            assert _rows(path) > n, f'sample {k} not recorded'
        confirmed = k
        for _ in range(50):  # keep publishing while the signal lands
            k += 1
            publish(k)
            if k == confirmed + 20:
                proc.send_signal(sig)
        out, _ = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    if sig != signal.SIGKILL:
        assert proc.returncode == 0, out[-2000:]  # a clean stop on SIGINT and SIGTERM
    text = path.read_text()
    assert text.endswith('\n')  # no half line
    rows = list(csv.DictReader(text.splitlines()))
    assert all(len(r) == 5 and r['kind'] == 'imu' for r in rows)
    stamps = [int(r['stamp_ns']) for r in rows]
    # every confirmed sample is there, each line whole, no gap after the first recorded one
    i0 = sent.index(stamps[0])
    assert i0 < first and stamps == sent[i0: i0 + len(stamps)]
    assert stamps[-1] >= confirmed * DT_NS
    phis = [float(r['v0']) for r in rows]
    assert phis == pytest.approx([s * 1e-9 for s in stamps], abs=1e-12)  # values intact


WRITER = r"""
import sys
from flexbalance.files import write_json_atomic
path = sys.argv[1]
big = {"values": list(range(100000))}
i = 0
while True:
    i += 1
    write_json_atomic(path, dict(big, version=i))
"""


@pytest.mark.slow
def test_report_file_written_atomically_survives_kills_mid_write(tmp_path):
    path = tmp_path / 'report.json'
    env = dict(os.environ, PYTHONPATH=str(REPO))
    from flexbalance.files import write_json_atomic

    write_json_atomic(path, {'values': list(range(100000)), 'version': 0})
    versions = []
    for trial in range(6):
        proc = subprocess.Popen(
            [sys.executable, '-c', WRITER, str(path)],
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )
        time.sleep(0.6 + 0.13 * trial)  # kill at varying points of a write
        proc.kill()
        proc.wait()
        data = json.loads(path.read_text())  # always a complete file
        assert data['values'][-1] == 99999 and len(data['values']) == 100000
        versions.append(data['version'])
    assert max(versions) >= 1  # new versions did land
    # the counterfactual: a plain write killed mid-way leaves a broken file (so the test can fail)
    plain = tmp_path / 'plain.json'
    code = WRITER.replace(
        'write_json_atomic(path, dict(big, version=i))',
        "open(path, 'w').write(__import__('json').dumps(dict(big, version=i)))",
    )
    write_json_atomic(plain, {'values': list(range(100000)), 'version': 0})
    broken = 0
    for trial in range(6):
        proc = subprocess.Popen(
            [sys.executable, '-c', code, str(plain)],
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
        )
        time.sleep(0.6 + 0.13 * trial)
        proc.kill()
        proc.wait()
        try:
            json.loads(plain.read_text())
        except ValueError:
            broken += 1
    assert broken >= 1
