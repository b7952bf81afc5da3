"""
The two-process loop (plant + controller, as ``ros2 run`` starts them) on each executor.

Per configuration (``--executors``, default ``events`` and ``single_threaded``, used by both
processes; ``--realtime-priority P`` adds events with SCHED_FIFO priority P) the plant and the
controller run as two processes (``python -m`` of the node modules, each in its own session,
in a leased ROS domain) for ``--duration`` seconds once the loop runs, then each is stopped
with SIGTERM.  The plant
measures on the steady clock (its stats file): samples, samples unanswered (lost), deadline
misses, late commands, IMU publish → command latency (median / p99), publish-period jitter.
This script adds the CPU of each process (``/proc/<pid>/stat`` over the run), the controller's
own figures from its ``/diagnostics`` (IMU rate received, callback cost median / p99 per
report; the medians over the reports are printed) and how long each process takes to stop
after SIGTERM (the plant writes its statistics then).

Goals (docs/BENCHMARKS.md, quiet machine): 0 samples lost, latency p99 < 1 ms, callback p99
< 60 µs, CPU < 35 % of a core per process.

Run:  PYTHONPATH=. .venv/bin/python benchmarks/bench_controller_executor.py [--duration 60]
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import signal
import subprocess
import sys
import tempfile
import time

from diagnostic_msgs.msg import DiagnosticArray
from flexbalance.nodes.controller_node import DIAGNOSTIC_NAME
import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from tools.ros_domain import lease_domain

REPO = Path(__file__).resolve().parent.parent
CLK_TCK = os.sysconf('SC_CLK_TCK')


def cpu_seconds(pid) -> float:
    """Return utime + stime of a process, s (from /proc)."""
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def start(module, env, *ros_args):
    """Start ``python -m module --ros-args ...`` in its own session."""
    return subprocess.Popen(
        [sys.executable, '-m', module, '--ros-args', '--log-level', 'warn', *ros_args],
        env=env,
        cwd=REPO,
        stdin=subprocess.DEVNULL,
        start_new_session=True,
    )


def stop(proc, sig=signal.SIGINT, timeout=10.0) -> float:
    """Signal the process group; return the seconds it took to exit (SIGKILL after timeout)."""
    if proc.poll() is not None:
        return 0.0
    sent = time.monotonic()
    os.killpg(proc.pid, sig)
    try:
        proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        return float('inf')
    return time.monotonic() - sent


class DiagnosticsMonitor:
    """Collect the controller's diagnostics values in this process (own context)."""

    def __init__(self, domain_id):
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node('bench_monitor', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.reports = []
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, 10)

    def _on_diag(self, msg):
        for status in msg.status:
            if status.name == DIAGNOSTIC_NAME:
                self.reports.append({kv.key: kv.value for kv in status.values})

    def spin_for(self, seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.05)

    def median(self, key):
        values = [float(r[key]) for r in self.reports if r.get(key, 'nan') != 'nan']
        values = [v for v in values if v > 0]
        return float(np.median(values)) if values else float('nan')

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def run(executor, duration, scheme, domain, extra=()):
    """Run one configuration; return its figures."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), PYTHONPATH=str(REPO))
    monitor = DiagnosticsMonitor(domain)
    with tempfile.TemporaryDirectory() as tmp:
        stats = Path(tmp) / 'stats.json'
        common = ['-p', f'executor:={executor}', *extra]
        ctrl = start(
            'flexbalance.nodes.controller_node', env, '-p', f'scheme:={scheme}',
            '-p', 'diagnostics_period:=1.0', *common,
        )
        plant = start(
            'flexbalance.nodes.plant_node', env, '-p', f'stats_file:={stats}',
            '-p', 'publish_ideal:=false', *common,
        )
        out = {}
        try:
            deadline = time.monotonic() + 90
            while not monitor.reports and time.monotonic() < deadline:
                monitor.spin_for(0.5)  # until the loop runs (the controller reports)
            monitor.reports.clear()
            cpu0, t0 = (cpu_seconds(plant.pid), cpu_seconds(ctrl.pid)), time.monotonic()
            monitor.spin_for(duration)
            cpu1, t1 = (cpu_seconds(plant.pid), cpu_seconds(ctrl.pid)), time.monotonic()
            out['cpu_plant_pct'] = 100 * (cpu1[0] - cpu0[0]) / (t1 - t0)
            out['cpu_controller_pct'] = 100 * (cpu1[1] - cpu0[1]) / (t1 - t0)
            out['plant_stop_s'] = stop(plant, signal.SIGTERM)  # it writes its stats file
            monitor.spin_for(0.5)
            out['controller_stop_s'] = stop(ctrl, signal.SIGTERM)
        finally:
            for proc in (plant, ctrl):
                stop(proc, signal.SIGKILL, 5.0)
            monitor.close()
        if stats.exists():
            out.update(json.loads(stats.read_text()))
    out['imu_rate_hz'] = monitor.median('imu_rate_hz')
    out['callback_median_us'] = monitor.median('compute_time_median_us')
    out['callback_p99_us'] = monitor.median('compute_time_p99_us')
    last = monitor.reports[-1] if monitor.reports else {}
    for key in ('rejected_samples', 'late_samples', 'gap_samples_filled', 'timeouts'):
        out[f'controller_{key}'] = int(last[key]) if key in last else None
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument('--duration', type=float, default=60.0, help='s per configuration')
    ap.add_argument('--scheme', default='pd_plus')
    ap.add_argument('--executors', nargs='*', default=['events', 'single_threaded'])
    ap.add_argument(
        '--realtime-priority', type=int, default=0,
        help='also run the events configuration with realtime.priority (SCHED_FIFO) at this',
    )
    args = ap.parse_args(argv)
    configs = [(e, e, ()) for e in args.executors]
    if args.realtime_priority:
        configs.append(
            (f'events+fifo{args.realtime_priority}', 'events',
             ('-p', f'realtime.priority:={args.realtime_priority}'))
        )
    rows = []
    load = [os.getloadavg()[0]]
    with lease_domain() as lease:
        for label, executor, extra in configs:
            rows.append(
                (label, run(executor, args.duration, args.scheme, lease.domain_id, extra))
            )
            load.append(os.getloadavg()[0])
    print(
        f'plant + controller as two processes, scheme {args.scheme}, {args.duration:.0f} s each; '
        f'load average {min(load):.2f}–{max(load):.2f}'
    )
    cols = [
        ('samples', 'samples', 'd'),
        ('lost', 'samples_lost', 'd'),
        ('misses', 'deadline_misses', 'd'),
        ('late', 'late_commands', 'd'),
        ('IMU Hz', 'imu_rate_hz', '.1f'),
        ('lat med µs', 'latency_median_us', '.0f'),
        ('lat p99 µs', 'latency_p99_us', '.0f'),
        ('jit p99 µs', 'jitter_p99_us', '.0f'),
        ('cb med µs', 'callback_median_us', '.1f'),
        ('cb p99 µs', 'callback_p99_us', '.1f'),
        ('CPU plant %', 'cpu_plant_pct', '.0f'),
        ('CPU ctrl %', 'cpu_controller_pct', '.0f'),
        ('ctl rejected', 'controller_rejected_samples', 'd'),
        ('ctl gap fill', 'controller_gap_samples_filled', 'd'),
        ('ctl timeouts', 'controller_timeouts', 'd'),
        ('stop plant s', 'plant_stop_s', '.2f'),
        ('stop ctrl s', 'controller_stop_s', '.2f'),
    ]
    print(f'{"executor":<16}' + ''.join(f'{c[0]:>13}' for c in cols))
    for executor, out in rows:
        cells = []
        for _, key, fmt in cols:
            v = out.get(key)
            cells.append(f'{v:>13{fmt}}' if isinstance(v, (int, float)) else f'{"-":>13}')
        print(f'{executor:<16}' + ''.join(cells))
    return rows


if __name__ == '__main__':
    main()
