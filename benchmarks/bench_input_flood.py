"""
Memory of the nodes under a flood of scheduled inputs stamped far ahead (goal: +10 MB at most).

The plant and the controller run as processes of their own (real time, the controller
balancing the plant); after a warm-up this process publishes ``--messages`` references and as
many disturbances, all valid but stamped an hour ahead, so none is ever due: without a bound on
the schedule every one would stay pending.  Reported per node: its RSS (``/proc/<pid>/status``)
before the flood and after it settled, and the drops it counted (its ``/diagnostics``).
``--idle S`` publishes nothing and waits S s instead: the nodes' own growth over as long a run
(the plant's statistics rings fill over their first 131 s), to compare with.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_input_flood.py --messages 300000
    PYTHONPATH=. .venv/bin/python benchmarks/bench_input_flood.py --idle 60
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time

from diagnostic_msgs.msg import DiagnosticArray
from flexbalance.nodes.messages import ns_to_stamp
from geometry_msgs.msg import WrenchStamped
import rclpy
from sensor_msgs.msg import JointState
from tools.ros_domain import lease_domain

NODES = {
    'controller': 'flexbalance.nodes.controller_node', 'plant': 'flexbalance.nodes.plant_node',
}
COUNTERS = {'controller': 'rejected_references', 'plant': 'rejected_disturbances'}


def rss_mb(pid: int) -> float:
    with open(f'/proc/{pid}/status') as fh:
        for line in fh:
            if line.startswith('VmRSS:'):
                return int(line.split()[1]) / 1024.0
    raise RuntimeError(f'no VmRSS for {pid}')


def settled_rss(node, procs, longest=60.0):
    """Spin until every node's RSS moved < 0.5 MB over 3 s (start-up done); return them."""
    end = time.monotonic() + longest
    last = {name: rss_mb(p.pid) for name, p in procs.items()}
    while True:
        spin_for(node, 3.0)
        now = {name: rss_mb(p.pid) for name, p in procs.items()}
        if all(abs(now[k] - last[k]) < 0.5 for k in now) or time.monotonic() > end:
            return now
        last = now


def start(module: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, '-m', module, '--ros-args', '-p', 'diagnostics_period:=0.5'],
        start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        env=dict(os.environ, PYTHONPATH=os.getcwd()),
    )


def spin_for(node, seconds):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.01)


def flood(node, n):
    ref_pub = node.create_publisher(JointState, 'reference', 1000)
    dist_pub = node.create_publisher(WrenchStamped, 'disturbance', 1000)
    spin_for(node, 1.0)
    far = time.time_ns() + 3600 * 10**9
    ref, dist = JointState(position=[0.01], velocity=[0.0]), WrenchStamped()
    dist.wrench.torque.x = 1.0
    start = time.monotonic()
    for k in range(n):
        ref.header.stamp = dist.header.stamp = ns_to_stamp(far + k)
        ref_pub.publish(ref)
        dist_pub.publish(dist)
        if k % 500 == 0:
            rclpy.spin_once(node, timeout_sec=0.0)
    return time.monotonic() - start


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--messages', type=int, default=300_000)
    parser.add_argument('--idle', type=float, default=0.0, help='wait this long, no flood (s)')
    args = parser.parse_args(argv)
    with lease_domain() as lease:
        os.environ['ROS_DOMAIN_ID'] = str(lease.domain_id)
        procs = {name: start(module) for name, module in NODES.items()}
        try:
            rclpy.init()
            node = rclpy.create_node('flood_driver')
            counts = {}

            def on_diag(msg):
                for status in msg.status:
                    values = {kv.key: kv.value for kv in status.values}
                    for name, key in COUNTERS.items():
                        if status.name == f'flexbalance/{name}' and key in values:
                            counts[name] = int(values[key])

            node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, 100)
            spin_for(node, 5.0)  # start, discovery, the loop running
            before = settled_rss(node, procs)
            if args.idle:
                spin_for(node, args.idle)
                seconds, args.messages = args.idle, 0
            else:
                seconds = flood(node, args.messages)
            spin_for(node, 5.0)  # the readers catch up, the diagnostics report
            after = {name: rss_mb(p.pid) for name, p in procs.items()}
            alive = {name: p.poll() is None for name, p in procs.items()}
        finally:
            for p in procs.values():
                if p.poll() is None:
                    os.killpg(p.pid, signal.SIGINT)
            for p in procs.values():
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    os.killpg(p.pid, signal.SIGKILL)
            rclpy.try_shutdown()
    print(json.dumps({
        'messages_per_topic': args.messages,
        'publish_s': round(seconds, 1),
        'rss_before_mb': {k: round(v, 1) for k, v in before.items()},
        'rss_growth_mb': {k: round(after[k] - before[k], 1) for k in before},
        'dropped_counted': counts,
        'alive': alive,
        'load': os.getloadavg(),
    }, indent=1))
    return 0 if all(alive.values()) and all(after[k] - before[k] <= 10.0 for k in before) else 1


if __name__ == '__main__':
    raise SystemExit(main())
