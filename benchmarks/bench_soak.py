"""
Soak: a long real-time closed loop over DDS with scheme swaps and injected faults.

Plant, controller and metrics (CSV recorder) nodes in one process (rclpy EventsExecutor when
available: the only executor that keeps up with 1 kHz in Python, docs/NODES.md), real-time
mode.  During the run:

* a scheme swap through ``/controller/set_parameters`` every ``--swap-every`` s, cycling over
  every registered scheme;
* plant faults: random IMU drops (``--drop``), drop bursts (20 samples, one per ~10 s), a noise
  burst, a stuck sensor and a small bias step;
* every ``--corrupt-every`` s the running scheme's state is set non-finite (an internal fault
  the controller must detect and reset).

Reported: samples run, commands lost (never came back), samples dropped by the fault model,
CSV rows written vs messages, swaps requested/done, state faults detected, worst torque jump
at a swap and overall, RSS at 30 s and at the end (growth), load average.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_soak.py --duration 600
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time

os.environ.setdefault('ROS_DOMAIN_ID', str(200 + os.getpid() % 30))

from flexbalance.nodes.inprocess import InProcessLoop  # noqa: E402
from flexbalance.nodes.metrics_node import MetricsNode  # noqa: E402
from flexbalance.schemes.registry import scheme_names  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402


def rss_mb() -> float:
    with open('/proc/self/status') as fh:
        for line in fh:
            if line.startswith('VmRSS:'):
                return int(line.split()[1]) / 1024.0
    return math.nan


class JumpRecorder:
    """Duck-typed plant recorder keeping O(1) memory: the applied command's jumps."""

    def __init__(self):
        self.last_u = None
        self.k_last = -1
        self.max_jump = 0.0
        self.max_jump_at = -1
        self.fault_windows = []
        self.max_jump_no_fault = 0.0
        self.swap_windows = []  # [start_k, end_k]
        self.max_swap_jump = 0.0
        self.max_abs_phi = 0.0
        self.nonfinite = 0
        self.n = 0

    def sample(self, k, stamp_ns, x, y_ideal, y, d):
        self.n = k + 1
        phi = abs(float(x[1]))
        if math.isfinite(phi):
            self.max_abs_phi = max(self.max_abs_phi, phi)

    def command(self, k, u):
        u = float(u)
        if not math.isfinite(u):
            self.nonfinite += 1
            return
        if self.last_u is not None:
            jump = abs(u - self.last_u)
            if jump > self.max_jump:
                self.max_jump, self.max_jump_at = jump, k
            if not any(a <= k <= b for a, b in self.fault_windows):
                self.max_jump_no_fault = max(self.max_jump_no_fault, jump)
            for start, end in self.swap_windows[-2:]:
                if start <= k <= end:
                    self.max_swap_jump = max(self.max_swap_jump, jump)
        self.last_u = u


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--duration', type=float, default=600.0, help='s of real time (default 600)')
    ap.add_argument('--swap-every', type=float, default=3.0, help='s between scheme swaps')
    ap.add_argument(
        '--corrupt-every', type=float, default=50.0, help='s between state corruptions'
    )
    ap.add_argument('--drop', type=float, default=0.002, help='random IMU drop probability')
    ap.add_argument('--json', default='', help='also write the figures here')
    args = ap.parse_args(argv)

    try:
        from rclpy.experimental import EventsExecutor as executor_class
    except ImportError:  # pragma: no cover
        from rclpy.executors import SingleThreadedExecutor as executor_class
    n = int(round(args.duration * 1000))
    d = args.duration
    # time-window faults start 1 s after a swap, so swap jumps and fault effects stay apart
    at = lambda f: round(f * d / args.swap_every) * args.swap_every + 1.0  # noqa: E731
    faults = {
        'faults.drop_probability': args.drop,
        'faults.burst_probability': 1e-4,
        'faults.burst_length': 20,
        'faults.noise_time': at(0.25),
        'faults.noise_duration': 1.0,
        'faults.noise_std': [0.002, 0.02, 0.5],
        'faults.stuck_time': at(0.5),
        'faults.stuck_duration': 0.05,
        'faults.bias_time': at(0.75),
        'faults.bias': [0.002, 0.0, 0.0],
        'faults.seed': 1,
    }
    names = scheme_names()
    tmp = tempfile.mkdtemp(prefix='flexbalance_soak_')
    csv_path = os.path.join(tmp, 'soak.csv')
    loop = InProcessLoop(
        'pd_plus',
        seed=0,
        n_samples=n,
        lockstep=False,
        plant_parameters=faults,
        executor_class=executor_class,
    )
    rec = JumpRecorder()
    rec.fault_windows = [
        (int(faults['faults.noise_time'] * 1000), int((faults['faults.noise_time'] + 1.3) * 1000)),
        (int(faults['faults.stuck_time'] * 1000), int((faults['faults.stuck_time'] + 0.3) * 1000)),
        (int(faults['faults.bias_time'] * 1000), int((faults['faults.bias_time'] + 0.3) * 1000)),
    ]
    loop.plant.loop.recorder = rec
    metrics = MetricsNode(
        context=loop.context,
        parameter_overrides=[
            Parameter('scenario', value='none'),
            Parameter('drive', value=False),
            Parameter('exit_when_done', value=False),
            Parameter('csv_file', value=csv_path),
            Parameter('record_format', value='csv'),
            Parameter('report_file', value=''),
        ],
    )
    loop.executor.add_node(metrics)
    swaps_requested = swaps_rejected = corruptions = 0
    rss_start = None
    t_start = time.monotonic()
    try:
        loop.plant.loop.hold_at = None
        loop.spin_until(lambda: loop.plant.loop.k >= 0, 20.0, 'the first sample')
        next_swap, next_corrupt, i = args.swap_every, args.corrupt_every + args.swap_every / 2, 0
        next_rss, rss_series = 0.0, []
        while not loop.plant.finished.done():
            t = loop.plant.loop.k / 1000.0
            if rss_start is None and t >= min(30.0, 0.2 * d):
                rss_start = rss_mb()
            if t >= next_rss:
                rss_series.append((round(t), round(rss_mb(), 1)))
                print(
                    f't = {t:6.0f} s  RSS {rss_series[-1][1]:.1f} MB  '
                    f'swaps {loop.controller.counts["swaps"]}',
                    file=sys.stderr,
                    flush=True,
                )
                next_rss += max(10.0, d / 20)
            if t >= next_swap:
                i += 1
                name = names[i % len(names)]
                k = loop.plant.loop.k
                res = loop.set_parameters([Parameter('scheme', value=name)])
                swaps_requested += 1
                swaps_rejected += 0 if res[0].successful else 1
                rec.swap_windows.append([k, loop.plant.loop.k + 20])
                next_swap += args.swap_every
            if t >= next_corrupt:
                scheme = loop.controller.scheme
                if getattr(scheme, '_z', None) is not None and scheme.state.size:
                    scheme._z[0] = math.nan
                    corruptions += 1
                next_corrupt += args.corrupt_every
            loop.executor.spin_once(timeout_sec=0.01)
            if time.monotonic() - t_start > 3 * d + 60:
                raise RuntimeError('soak: the loop did not finish in 3× its duration')
        wall = time.monotonic() - t_start
        stats = loop.plant.stats_summary()
        counts = dict(loop.controller.counts)
        rss_end = rss_mb()
        loop.executor.remove_node(metrics)
        metrics.destroy_node()
        with open(csv_path) as fh:
            rows = sum(1 for _ in fh) - 1
        out = {
            'duration_s': d,
            'wall_s': round(wall, 1),
            'samples': stats['samples'],
            'commands_lost': stats['samples_lost'],
            'not_published_by_faults': stats['not_published'],
            'deadline_misses': stats['deadline_misses'],
            'late_commands': stats['late_commands'],
            'csv_rows': rows,
            'csv_rows_expected_min': int(stats['samples'] - stats['not_published']),
            'metrics_counts': metrics.counts,
            'swaps_requested': swaps_requested,
            'swaps_rejected': swaps_rejected,
            'swaps_done': counts['swaps'],
            'state_corruptions': corruptions,
            'state_faults_detected': counts['state_faults'],
            'fallbacks': counts['fallbacks'],
            'rejected_samples': counts['rejected_samples'],
            'gap_samples_filled': counts['gap_samples_filled'],
            'gap_restarts': counts['gap_restarts'],
            'timeouts': counts['timeouts'],
            'late_samples': counts['late_samples'],
            'nonfinite_commands_applied': rec.nonfinite,
            'worst_jump_at_swap_nm': round(rec.max_swap_jump, 3),
            'worst_jump_overall_nm': round(rec.max_jump, 3),
            'worst_jump_overall_at_s': rec.max_jump_at / 1000,
            'worst_jump_outside_fault_windows_nm': round(rec.max_jump_no_fault, 3),
            'max_abs_phi_deg': round(math.degrees(rec.max_abs_phi), 3),
            'rss_at_start_mb': round(rss_start or math.nan, 1),
            'rss_end_mb': round(rss_end, 1),
            'rss_growth_mb': round(rss_end - (rss_start or math.nan), 1),
            'latency_p99_us': stats.get('latency_p99_us'),
            'jitter_p99_us': stats.get('jitter_p99_us'),
            'rss_series_mb': rss_series,
            'loadavg': os.getloadavg(),
            'executor': executor_class.__name__,
        }
    finally:
        loop.close()
    print(json.dumps(out, indent=1))
    goal = (
        out['commands_lost'] == 0
        and out['rss_growth_mb'] < 10.0
        and out['nonfinite_commands_applied'] == 0
    )
    print(f'goal (no command lost, no crash, RSS growth < 10 MB): {"met" if goal else "NOT met"}')
    if args.json:
        with open(args.json, 'w') as fh:
            json.dump(out, fh, indent=1)
    return 0


if __name__ == '__main__':
    sys.exit(main())
