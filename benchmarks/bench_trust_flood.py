"""
The real-time loop while another participant floods its input: the trusted loop's rate kept.

Plant and controller run as processes (``python -m`` of the node modules, as ``ros2 run`` starts
them, each on its default executor) in a leased ROS domain, at 1 kHz in real time for
``--duration`` s.  In the ``imu`` and ``command`` runs a third process (``tools/imu_flood.py``)
publishes a plausible sample — a 5° tilt on ``imu``, +100 N·m on ``command`` — as fast as it
can or at each of the ``--rate`` s, from ``--flood-start`` s on, for ``--flood`` s.  The
``none`` run is the same loop with nobody else, side by side.  From the plant's statistics:
samples answered (goal ≥ 95 % of the trusted samples), lost, late, the largest true tilt
(goal < 2°); the flood's rate (goal ≥ 20 kHz); CPU per process.  The sources are named, as a
deployment should (``imu_source``, ``command_source``): first seen, a flood that starts
before the loop's own writers would be the trusted one.  docs/RELIABILITY.md "Trust model",
docs/BENCHMARKS.md.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_trust_flood.py --rate 20000,0 [--realtime]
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
sys.path.insert(0, str(REPO / 'tools'))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_ros_loop import cpu_seconds  # noqa: E402
from flexbalance.nodes.source_take import TAKE_ENVIRONMENT  # noqa: E402, I100
from ros_domain import lease_domain  # noqa: E402


def run(flood_topic, duration, flood_start, flood_seconds, scheme, take, realtime, rate=0.0):
    """Run plant + controller (+ the flood); return the plant's statistics and the flood's."""
    with lease_domain() as lease, tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ, ROS_DOMAIN_ID=str(lease.domain_id), PYTHONPATH=str(REPO))
        env[TAKE_ENVIRONMENT] = take
        shipped = ['--params-file', str(REPO / 'config' / 'realtime.yaml')] if realtime else []
        stats = Path(tmp) / 'stats.json'
        common = {'env': env, 'cwd': REPO, 'start_new_session': True}
        ctrl = subprocess.Popen(
            [sys.executable, '-m', 'flexbalance.nodes.controller_node', '--ros-args', *shipped,
             '--log-level', 'error', '-p', f'scheme:={scheme}', '-p', 'imu_source:=plant'],
            **common,
        )
        plant = subprocess.Popen(
            [sys.executable, '-m', 'flexbalance.nodes.plant_node', '--ros-args', *shipped,
             '--log-level', 'error', '-p', f'stats_file:={stats}',
             '-p', f'max_samples:={int(duration * 1000)}', '-p', 'command_source:=/controller'],
            **common,
        )
        flood, cpu = None, {}
        try:
            start = time.monotonic()
            while plant.poll() is None and time.monotonic() < start + duration + 60:
                if flood_topic and flood is None and time.monotonic() > start + flood_start:
                    flood = subprocess.Popen(
                        [sys.executable, str(REPO / 'tools' / 'imu_flood.py'), '--topic',
                         flood_topic, '--seconds', str(flood_seconds), '--rate', str(rate)],
                        stdout=subprocess.PIPE, text=True, **common,
                    )
                    cpu0 = {n: cpu_seconds(p.pid) for n, p in (('plant', plant), ('ctrl', ctrl))}
                    t0 = time.monotonic()
                if flood is not None and not cpu and flood.poll() is not None:
                    dt = time.monotonic() - t0
                    cpu = {
                        f'cpu_{n}_pct': 100 * (cpu_seconds(p.pid) - cpu0[n]) / dt
                        for n, p in (('plant', plant), ('ctrl', ctrl))
                    }
                time.sleep(0.05)
            result = json.loads(stats.read_text())
        finally:
            for proc in (plant, ctrl, flood):
                if proc is not None and proc.poll() is None:
                    os.killpg(proc.pid, signal.SIGINT)
            for proc in (plant, ctrl, flood):
                if proc is not None:
                    try:
                        proc.wait(timeout=10)
                    except subprocess.TimeoutExpired:
                        os.killpg(proc.pid, signal.SIGKILL)
        if flood is not None:
            out = flood.stdout.read().strip().splitlines()
            result.update(json.loads(out[-1]) if out else {'rate_hz': float('nan')})
        result.update(cpu)
    return result


def main(argv=None) -> int:
    """Run the configurations; print a table (and JSON with ``--json``)."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--duration', type=float, default=10.0, help='s of loop per run')
    ap.add_argument('--flood', type=float, default=5.0, help='s of flood')
    ap.add_argument('--flood-start', type=float, default=3.0, help='s after the start')
    ap.add_argument('--runs', default='none,imu,command')
    ap.add_argument('--scheme', default='pd_plus')
    ap.add_argument('--take', default='thread,executor',
                    help='where the trusted inputs are taken: thread (the compiled fast path), '
                    "executor (every sample on the executor's thread), side by side")
    ap.add_argument('--realtime', action='store_true',
                    help='plant and controller with config/realtime.yaml (SCHED_FIFO, a core '
                    'each)')
    ap.add_argument('--rate', default='0',
                    help="the flood's rates in Hz, side by side, e.g. 20000,0; 0 = as fast as "
                    'the flooder can')
    ap.add_argument('--json')
    args = ap.parse_args(argv)
    results = {}
    for take in args.take.split(','):
        for name in args.runs.split(','):
            for rate in [0.0] if name == 'none' else map(float, args.rate.split(',')):
                label = f'{name} ({take})' + (f' at {rate / 1e3:g} kHz' if rate else '')
                print(f'running {label} ...', file=sys.stderr, flush=True)
                results[label] = run(
                    None if name == 'none' else name, args.duration, args.flood_start,
                    args.flood, args.scheme, take, args.realtime, rate,
                )
    print(f'load (uptime): {os.getloadavg()[0]:.2f}; realtime.yaml: {args.realtime}')
    print('| flood | rate kHz | samples | answered % | lost | late | max |φ| ° | CPU plant % '
          '| CPU controller % |')
    print('|---|---|---|---|---|---|---|---|---|')
    for name, r in results.items():
        # of the samples from the first answered one on (the start-up is not the flood's)
        since_first = r.get('samples', 0) - (r.get('first_answered_sample') or 0)
        answered = 100.0 * r.get('commands_answered', 0) / max(since_first, 1)
        print(
            f"| {name} | {r.get('rate_hz', 0) / 1e3:.1f} | {r.get('samples')} | "
            f"{answered:.2f} | {r.get('samples_lost')} | {r.get('deadline_misses')} | "
            f"{r.get('max_abs_phi_deg', float('nan')):.3f} | "
            f"{r.get('cpu_plant_pct', float('nan')):.0f} | "
            f"{r.get('cpu_ctrl_pct', float('nan')):.0f} |"
        )
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
