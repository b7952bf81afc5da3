"""
Real-time 1 kHz loop benchmark: plant → controller → plant over DDS.

Configurations (each run in its own process and ROS domain):

* ``processes`` — plant and controller as separate processes (``python -m`` of the node modules,
  as ``ros2 run`` starts them), each spinning a SingleThreadedExecutor;
* ``single``    — both nodes in one process, ``rclpy.executors.SingleThreadedExecutor``;
* ``events``    — both nodes in one process, ``rclpy.experimental.EventsExecutor``.

The plant node measures on the steady clock: IMU publish period jitter ``|Δt − 1 ms|``,
IMU-to-command latency (publish of sample k → arrival of the command stamped k), deadline
misses (the command for the previous sample had not arrived at the next tick) and lost samples
(a missed command that never came).  CPU: per process from ``/proc/<pid>/stat`` over the
run (for the one-process configurations both nodes together).

Goal: nothing lost, latency p99 < 1 ms, jitter p99 < 200 µs.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_ros_loop.py --duration 60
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

REPO = Path(__file__).resolve().parent.parent
CLK_TCK = os.sysconf('SC_CLK_TCK')


def cpu_seconds(pid) -> float:
    """Return utime + stime of a process (s), from /proc."""
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def node_args(scheme, stats_file=None, samples=None, extra=()):
    args = ['--ros-args', '--log-level', 'warn']
    if stats_file:
        args += [
            '-p',
            f'stats_file:={stats_file}',
            '-p',
            f'max_samples:={samples}',
            '-p',
            'publish_ideal:=false',
        ]
    else:
        args += ['-p', f'scheme:={scheme}']
    return args + list(extra)


def run_processes(duration, scheme, domain):
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), PYTHONPATH=str(REPO))
    with tempfile.TemporaryDirectory() as tmp:
        stats = Path(tmp) / 'stats.json'
        samples = int(duration * 1000)
        ex = []
        ctrl = subprocess.Popen(
            [sys.executable, '-m', 'flexbalance.nodes.controller_node'] + ex + node_args(scheme),
            env=env,
            cwd=REPO,
        )
        plant = subprocess.Popen(
            [sys.executable, '-m', 'flexbalance.nodes.plant_node']
            + ex
            + node_args(scheme, stats, samples),
            env=env,
            cwd=REPO,
        )
        cpu = {'plant': [], 'controller': []}
        t_end = time.monotonic() + duration + 60
        while plant.poll() is None and time.monotonic() < t_end:
            now = time.monotonic()
            for name, proc in (('plant', plant), ('controller', ctrl)):
                try:
                    cpu[name].append((now, cpu_seconds(proc.pid)))
                except (FileNotFoundError, ProcessLookupError):
                    pass
            time.sleep(0.25)
        ctrl.send_signal(signal.SIGINT)
        for proc in (plant, ctrl):
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
        result = json.loads(stats.read_text())
    for name, series in cpu.items():
        # the steady part of the run: drop the first 2 s (imports, discovery) and the last 0.5 s
        steady = [(t, c) for t, c in series if t > series[0][0] + 2.0] if series else []
        if len(steady) > 2:
            result[f'cpu_{name}_pct'] = (
                100 * (steady[-2][1] - steady[0][1]) / (steady[-2][0] - steady[0][0])
            )
    return result


def run_inprocess(duration, scheme, executor_name):
    from flexbalance.nodes.controller_node import ControllerNode
    from flexbalance.nodes.plant_node import PlantNode
    import rclpy
    from rclpy.context import Context
    from rclpy.parameter import Parameter

    if executor_name == 'events':
        from rclpy.experimental import EventsExecutor as Executor
    else:
        from rclpy.executors import SingleThreadedExecutor as Executor
    ctx = Context()
    rclpy.init(context=ctx)
    plant = PlantNode(
        context=ctx,
        parameter_overrides=[
            Parameter('max_samples', value=int(duration * 1000)),
            Parameter('publish_ideal', value=False),
        ],
    )
    ctrl = ControllerNode(context=ctx, parameter_overrides=[Parameter('scheme', value=scheme)])
    ex = Executor(context=ctx)
    ex.add_node(plant)
    ex.add_node(ctrl)
    cpu0, t0 = cpu_seconds(os.getpid()), time.monotonic()
    try:
        ex.spin_until_future_complete(plant.finished, timeout_sec=duration + 60)
    finally:
        cpu1, t1 = cpu_seconds(os.getpid()), time.monotonic()
        result = plant.stats_summary()
        ex.shutdown(timeout_sec=1.0)
        plant.destroy_node()
        ctrl.destroy_node()
        rclpy.try_shutdown(context=ctx)
    result['cpu_process_pct'] = 100 * (cpu1 - cpu0) / (t1 - t0)
    return result


COLUMNS = [
    ('samples', 'samples', '{:.0f}'),
    ('samples_lost', 'lost', '{:.0f}'),
    ('deadline_misses', 'late', '{:.0f}'),
    ('jitter_median_us', 'jitter med µs', '{:.1f}'),
    ('jitter_p99_us', 'jitter p99 µs', '{:.1f}'),
    ('latency_median_us', 'lat med µs', '{:.1f}'),
    ('latency_p99_us', 'lat p99 µs', '{:.1f}'),
    ('latency_max_us', 'lat max µs', '{:.0f}'),
]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument(
        '--duration', type=float, default=60.0, help='seconds per configuration (default 60)'
    )
    ap.add_argument('--scheme', default='pd_plus', help='controller scheme (default pd_plus)')
    ap.add_argument(
        '--configs',
        default='processes,single,events',
        help='comma-separated: processes, single, events',
    )
    ap.add_argument('--json', help='also write the figures to this JSON file')
    ap.add_argument('--_inprocess', help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args._inprocess:
        print(json.dumps(run_inprocess(args.duration, args.scheme, args._inprocess)))
        return 0
    results = {}
    for i, config in enumerate(c.strip() for c in args.configs.split(',')):
        domain = 150 + (os.getpid() + i) % 80
        print(f'running {config} for {args.duration:g} s ...', file=sys.stderr, flush=True)
        if config == 'processes':
            results[config] = run_processes(args.duration, args.scheme, domain)
        elif config in ('single', 'events'):
            env = dict(os.environ, ROS_DOMAIN_ID=str(domain), PYTHONPATH=str(REPO))
            out = subprocess.run(
                [
                    sys.executable,
                    __file__,
                    '--duration',
                    str(args.duration),
                    '--scheme',
                    args.scheme,
                    '--_inprocess',
                    config,
                ],
                env=env,
                capture_output=True,
                text=True,
                timeout=args.duration + 120,
            )
            if out.returncode != 0:
                print(out.stderr, file=sys.stderr)
                continue
            results[config] = json.loads(out.stdout.strip().splitlines()[-1])
        else:
            raise SystemExit(f'unknown configuration {config!r}')
    head = f'{"configuration":<17}' + ''.join(f'{h:>15}' for _, h, _ in COLUMNS) + f'{"CPU %":>22}'
    print(f'1 kHz loop, scheme {args.scheme}, {args.duration:g} s per configuration')
    print(head)
    for config, r in results.items():
        cpu = (
            f'plant {r.get("cpu_plant_pct", float("nan")):.0f} / '
            f'ctrl {r.get("cpu_controller_pct", float("nan")):.0f}'
            if config.startswith('processes')
            else f'both {r.get("cpu_process_pct", float("nan")):.0f}'
        )
        print(
            f'{config:<17}'
            + ''.join(f'{fmt.format(r.get(k, float("nan"))):>15}' for k, _, fmt in COLUMNS)
            + f'{cpu:>22}'
        )
    ok = all(
        r.get('samples_lost', 1) == 0
        and r.get('latency_p99_us', 1e9) < 1000
        and r.get('jitter_p99_us', 1e9) < 200
        for r in results.values()
    )
    print(f'goal (no loss, latency p99 < 1 ms, jitter p99 < 200 µs): {"met" if ok else "NOT met"}')
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))
    return 0


if __name__ == '__main__':
    sys.exit(main())
