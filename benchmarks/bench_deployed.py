"""
The deployed shape: the colcon-installed executables as separate processes, as ``ros2 run``.

Builds the package with colcon into a temporary install tree, then per configuration — each
run on its own leased ROS domain, each process in its own session:

* ``plant`` — the plant alone (``wait_for_controller`` false) and a subscriber in this process
  counting what arrives on ``imu`` (as ``ros2 topic hz`` does);
* ``two`` — ``sim`` (plant and metrics in one process) + ``controller``; if no ``sim``
  executable is installed, ``plant`` + ``controller`` (rate figures only: that shape has no
  metrics node) — the output says which shape was measured;
* ``three`` — ``plant`` + ``controller`` + ``metrics``.

For each loop configuration one rate run of ``--duration`` s (metrics node, if any, recording
only), then step and impulse runs driven by the metrics node for every scheme and run.  Printed
per configuration: IMU publish rate and period, samples lost, deadline misses, IMU stamp →
command latency median / p99, period jitter p99, CPU per process (``/proc``), stop time after
SIGINT; per scheme: T5 %, Δh, φi,max, φi,min measured (median over runs, errors counted)
next to the offline lockstep prediction (``flexbalance.simulation.simulate``, same scheme and
seed; in brackets its range over seeds 0–9, the spread the IMU noise alone gives) and how many
runs are within the goal tolerances of the same-seed prediction (T5 % 10 %, Δh 3 points,
φi 5 %).

    PYTHONPATH=. .venv/bin/python benchmarks/bench_deployed.py --quick
    PYTHONPATH=. .venv/bin/python benchmarks/bench_deployed.py --runs 10 --duration 60
"""

from __future__ import annotations

import argparse
import json
import math
import os
from pathlib import Path
import statistics
import sys
import tempfile
import threading
import time
from types import SimpleNamespace

from flexbalance.analysis.recorded import measures
from flexbalance.model.parameters import nominal_parameters
from flexbalance.nodes.controller_node import COST_KEYS, DIAGNOSTIC_NAME
from flexbalance.schemes import make_scheme
from flexbalance.schemes.registry import scheme_names
from flexbalance.simulation import impulse_scenario, simulate, step_scenario
import numpy as np
from tools.deployed import (
    colcon_build,
    cpu_times,
    DeployedError,
    install_from,
    machine_wakeup,
    realtime_params,
    run_loop,
    steal_pct,
)
from tools.ros_domain import lease_domain

REPO = Path(__file__).resolve().parent.parent
QUICK_SCHEMES = ('pd_plus', 'pd_notch_daf', 'kalman_lqr')
TOLERANCE = {  # measure → (kind, tolerance): relative (fraction) or absolute (points)
    'settling_time_s': ('rel', 0.10),
    'overshoot_pct': ('abs', 3.0),
    'impulse_max_deg': ('rel', 0.05),
    'impulse_min_deg': ('rel', 0.05),
}
SCENARIO_MEASURES = {
    'step': ('settling_time_s', 'overshoot_pct'),
    'impulse': ('impulse_max_deg', 'impulse_min_deg'),
}
EVENT_S = 1.0
SPREAD_SEEDS = range(10)  # the offline prediction's own spread over the IMU noise seed


def say(text=''):
    print(text, flush=True)


def log(text):
    print(text, file=sys.stderr, flush=True)


# ---- a `ros2 topic hz` in this process ------------------------------------------------------
class _Probe:
    """A node of this process on ``domain_id``, spun in a thread until :meth:`close`."""

    def __init__(self, domain_id, name):
        import rclpy
        from rclpy.context import Context

        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node(name, context=self.context)
        self.subscribe()
        try:
            from rclpy.experimental import EventsExecutor

            self.executor = EventsExecutor(context=self.context)
        except Exception:
            from rclpy.executors import SingleThreadedExecutor

            self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._stop = False
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self):
        while not self._stop and self.context.ok():
            self.executor.spin_once(timeout_sec=0.1)

    def close(self) -> dict:
        """Stop; return the figures of what arrived."""
        import rclpy

        self._stop = True
        self.thread.join(timeout=5)
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
        return self.figures()


class HzProbe(_Probe):
    """Subscribe ``imu``; record arrival instants and stamps (as ``ros2 topic hz``)."""

    def __init__(self, domain_id):
        self.arrivals, self.stamps = [], []
        super().__init__(domain_id, 'hz_probe')

    def subscribe(self):
        from flexbalance.nodes.messages import ImuReader
        from rclpy.qos import qos_profile_sensor_data
        from sensor_msgs.msg import Imu

        self._read = ImuReader().read  # raw subscription, as the controller takes it
        self.node.create_subscription(
            Imu, 'imu', self._on_imu, qos_profile_sensor_data, raw=True
        )

    def _on_imu(self, data):
        self.arrivals.append(time.monotonic_ns())
        sec, nanosec = self._read(data)[:2]
        self.stamps.append(sec * 1_000_000_000 + nanosec)

    def figures(self) -> dict:
        """Return rate and period figures of what arrived (the first second dropped)."""
        arr = np.array(self.arrivals, dtype=float)
        st = np.array(self.stamps, dtype=float)
        if len(arr) < 3:
            return {'received': len(arr)}
        keep = arr >= arr[0] + 1e9
        arr, st = arr[keep], st[keep]
        if len(arr) < 3:
            return {'received': len(self.arrivals)}
        return {
            'received': len(self.arrivals),
            'rate_hz': (len(arr) - 1) / ((arr[-1] - arr[0]) * 1e-9),
            'arrival_period_p99_us': float(np.percentile(np.diff(arr), 99) / 1e3),
            'stamp_period_p99_us': float(np.percentile(np.diff(st), 99) / 1e3),
            'stamp_period_max_us': float(np.max(np.diff(st)) / 1e3),
        }


class CallbackCostProbe(_Probe):
    """
    Subscribe ``/diagnostics``; collect the controller's IMU-callback cost per report.

    The deployed controller times its own callback (decode, checks, ``Scheme.step``, publish)
    and reports median / p99 / max of each ``diagnostics_period`` (0.5 s): these are the
    hot path's figures in the deployed shape, at its priority and affinity.
    """

    def __init__(self, domain_id):
        self.reports = []
        super().__init__(domain_id, 'callback_cost_probe')

    def subscribe(self):
        from diagnostic_msgs.msg import DiagnosticArray

        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics, 10)

    def _on_diagnostics(self, msg):
        for status in msg.status:
            if status.name != DIAGNOSTIC_NAME:
                continue
            values = {kv.key: kv.value for kv in status.values}
            try:
                row = [float(values[k]) for k in COST_KEYS]
            except (KeyError, ValueError):
                continue
            if all(math.isfinite(v) for v in row):
                self.reports.append(row)

    def figures(self) -> dict:
        """Return median over reports of their median and p99, the worst p99 and the max (µs)."""
        if len(self.reports) < 2:
            return {'reports': len(self.reports)}
        rows = np.array(self.reports[1:])  # the first report holds the start-up
        return {
            'reports': len(rows),
            'median_us': float(np.median(rows[:, 0])),
            'p99_us': float(np.median(rows[:, 1])),
            'p99_worst_us': float(np.max(rows[:, 1])),
            'max_us': float(np.max(rows[:, 2])),
        }


# ---- offline prediction ------------------------------------------------------------------------
_OFFLINE = {}


def offline(scheme, scenario, seed, observe):
    """Return the offline lockstep simulator's measures for the same scheme, scenario, seed."""
    key = (scheme, scenario, seed, observe)
    if key not in _OFFLINE:
        plant = nominal_parameters()
        make = step_scenario if scenario == 'step' else impulse_scenario
        kwargs = {'step_time': EVENT_S} if scenario == 'step' else {'start': EVENT_S}
        sc = make(dt=plant.sample_period, observe=observe, **kwargs)
        r = simulate(plant, make_scheme(scheme, plant), sc, seed=seed)
        every = np.ones(len(r.t), dtype=bool)  # the simulator has each stream's every sample
        series = {'t': r.t, 'y': r.y, 'y_ideal': r.y_ideal, 'u': r.u, 'ideal': every,
                  'measured': every}
        _OFFLINE[key] = measures(
            series, scenario, sc.event_time, sc.amplitude, plant.torque_max, 'ideal'
        )
    return _OFFLINE[key]


def within(measured, predicted, name) -> bool:
    kind, tol = TOLERANCE[name]
    if measured is None or predicted is None:
        return False
    if not (math.isfinite(measured) and math.isfinite(predicted)):
        return False
    if kind == 'abs':
        return abs(measured - predicted) <= tol
    return abs(measured - predicted) <= tol * abs(predicted)


# ---- one run ----------------------------------------------------------------------------------
def one_run(install, shape, params, workdir, until, timeout, used_domains, probe=None):
    """
    Run one configuration on a freshly leased domain.

    ``probe``, a :class:`_Probe` class, subscribes first; its figures go to ``run.probe``.
    """
    with lease_domain(avoid=used_domains) as lease:
        used_domains.add(lease.domain_id)
        listener = probe(lease.domain_id) if probe else None
        load0, cpu0 = os.getloadavg()[0], cpu_times()
        try:
            run = run_loop(install, shape, lease.domain_id, workdir, params, until, timeout)
        finally:
            figures = listener.close() if listener is not None else None
        run.load = (load0, os.getloadavg()[0])
        run.steal_pct = steal_pct(cpu0, cpu_times())
        run.probe = figures
        return run


def with_process_settings(params, args):
    """Return ``params`` with config/realtime.yaml's settings, at ``--realtime``'s priority."""
    if not args.realtime:
        return params
    shipped = realtime_params(args.realtime)
    return {node: dict(values, **shipped[node]) for node, values in params.items()}


def rate_run(install, config, shape, args, workdir, used):
    n = int(round(args.duration * 1000))
    params = {
        'plant': {'max_samples': n, 'wait_for_controller': config != 'plant', 'seed': 0},
        'controller': {'scheme': args.rate_scheme},
        'metrics': {
            'scenario': 'none', 'csv_file': '', 'exit_when_done': False,
            # 'csv' without a csv_file records nothing: the loop alone; --rate-record mcap
            'record_format': args.rate_record,
        },
    }
    return one_run(
        install, shape, with_process_settings(params, args), workdir, 'plant', args.duration + 60,
        used, probe=HzProbe if config == 'plant' else CallbackCostProbe,
    )


def scenario_run(install, shape, scheme, scenario, seed, args, workdir, used):
    params = {
        'plant': {'seed': seed, 'wait_for_controller': True},
        'controller': {'scheme': scheme},
        'metrics': {
            'scenario': scenario,
            'observe': args.observe,
            'step_time': EVENT_S,
            'impulse_start': EVENT_S,
            # the node's default recording, the MCAP bag, into the work directory
            'bag_path': str(workdir / f'bag-{scheme}-{scenario}-{seed}-{time.time_ns()}'),
            'discovery_timeout': 30.0,
        },
    }
    return one_run(
        install, shape, with_process_settings(params, args), workdir, 'report', args.observe + 90,
        used,
    )


# ---- tables -------------------------------------------------------------------------------------
def fmt(v, digits=1):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return '—'
    if isinstance(v, float):
        return f'{v:.{digits}f}'
    return str(v)


def rate_rows(name, run):
    p = run.plant or {}
    probe = run.probe or {}
    cpu = ', '.join(f'{n} {fmt(c, 0)}' for n, c in run.cpu_pct.items())
    machine = getattr(run, 'machine', None) or {}
    wake = ' – '.join(fmt((machine.get(k) or {}).get('p99_us'), 0) for k in ('before', 'after'))
    wake += f'; steal {fmt(getattr(run, "steal_pct", None))} %'
    rate = fmt(p.get('publish_rate_hz'), 1)
    if 'rate_hz' in probe:
        rate += f' (received {fmt(probe["rate_hz"], 1)})'
    cost = '—'
    if 'p99_us' in probe:
        cost = (
            f'{fmt(probe["median_us"], 0)} / {fmt(probe["p99_us"], 0)} '
            f'({fmt(probe["p99_worst_us"], 0)})'
        )
    answered = p.get('commands_answered', 0) > 0
    lost = f'{fmt(p.get("samples_lost"))} / {fmt(p.get("skipped"))}' if answered else '— / —'
    return (
        f'| {name} | {rate} | {fmt(p.get("period_p99_us"), 0)} | {lost} '
        f'| {fmt(p.get("deadline_misses")) if answered else "—"} '
        f'| {fmt(p.get("latency_median_us"), 0)} / {fmt(p.get("latency_p99_us"), 0)} '
        f'| {fmt(p.get("jitter_p99_us"), 0)} | {cpu} | {cost} '
        f'| {run.load[0]:.1f}–{run.load[1]:.1f} | {wake} |'
    )


RATE_HEAD = (
    '| configuration | IMU publish rate Hz | publish period p99 µs | lost / skipped '
    '| deadline misses | latency median / p99 µs | jitter p99 µs | CPU % of a core '
    '| controller callback median / p99 µs (worst 0.5 s p99) | load '
    '| machine: wake-up p99 µs before – after; CPU steal during |\n'
    '|---|---|---|---|---|---|---|---|---|---|---|'
)


def stop_line(config, runs):
    """Return the slowest SIGINT → exit per process over the scenario runs."""
    worst = {}
    for r in runs:
        for name, s in (r.get('stop_s') or {}).items():
            if s is not None:
                worst[name] = max(worst.get(name, 0.0), s)
    text = ', '.join(f'{n} {s:.2f} s' for n, s in sorted(worst.items()))
    return f'{config}: slowest stop after SIGINT over the runs: {text or "—"}'


def scheme_rows(config, results, observe):
    lines = []
    for (scheme, scenario), runs in results.items():
        keys = SCENARIO_MEASURES[scenario]
        ok = [r for r in runs if (r['report'] or {}).get('status') == 'ok']
        errors = [
            (r['report'] or {}).get('reason') or r.get('failure') or 'no report'
            for r in runs
            if r not in ok
        ]
        falls = sum('fell' in e for e in errors)
        cells = []
        for k in keys:
            meas = [r['report'][k] for r in ok if r['report'].get(k) is not None]
            pred = [offline(scheme, scenario, r['seed'], observe)[k] for r in runs]
            n_in = sum(
                within(r['report'].get(k), offline(scheme, scenario, r['seed'], observe)[k], k)
                for r in ok
            )
            med = statistics.median(meas) if meas else None
            spread = [offline(scheme, scenario, seed, observe)[k] for seed in SPREAD_SEEDS]
            cells.append(
                f'{fmt(med, 3)} / {fmt(statistics.median(pred), 3)} '
                f'({fmt(min(spread), 3)} – {fmt(max(spread), 3)}) | {n_in}/{len(runs)}'
            )
        lost = sum((r['plant'] or {}).get('samples_lost', 0) for r in runs)
        late = sum((r['plant'] or {}).get('deadline_misses', 0) for r in runs)
        lat = [(r['plant'] or {}).get('latency_p99_us') for r in runs]
        lat = max((v for v in lat if v is not None), default=None)
        machine = max((r.get('machine_p99_us') or 0.0 for r in runs), default=None)
        steal = max((r.get('steal_pct') or 0.0 for r in runs), default=None)
        lines.append(
            f'| {config} | {scheme} | {scenario} | {" | ".join(cells)} | {len(errors)} ({falls}) '
            f'| {lost} / {late} | {fmt(lat, 0)} | {fmt(machine, 0)}; {fmt(steal)} % |'
        )
    return lines


SCHEME_HEAD = (
    '| configuration | scheme | scenario | T5 % s or φi,max °: measured / offline (offline, '
    'seeds 0–9) | within | Δh % or φi,min °: measured / offline (offline, seeds 0–9) | within '
    '| errors (falls) | lost / deadline misses | latency p99 µs (worst run) '
    '| machine: wake-up p99 µs; CPU steal, worst run |\n'
    '|---|---|---|---|---|---|---|---|---|---|---|'
)


# ---- main ---------------------------------------------------------------------------------------
def measure_rate(install, config, shape, args, root, used, entry) -> str:
    """Run the rate run of a configuration; return its table row (figures into ``entry``)."""
    log(f'{config}: rate run, {args.duration:g} s ...')
    before = machine_wakeup(args.realtime)
    try:
        run = rate_run(install, config, shape, args, root / config / 'rate', used)
    except DeployedError as exc:
        entry['rate'] = {'failure': str(exc)}
        return f'| {config}: {shape} | failed: {str(exc).splitlines()[0]} |'
    run.machine = {'before': before, 'after': machine_wakeup(args.realtime)}
    entry['rate'] = {
        'plant': run.plant,
        'probe': run.probe,
        'cpu_pct': run.cpu_pct,
        'stop_s': run.stop_s,
        'load': run.load,
        'machine': run.machine,
        'steal_pct': run.steal_pct,
    }
    return rate_rows(f'{config}: {shape}', run)


def measure_schemes(install, config, shape, args, root, used) -> dict:
    """Run step and impulse for every scheme and run; return ``(scheme, scenario) → runs``."""
    results = {}
    for scheme in args.schemes.split(','):
        for scenario in args.scenarios.split(','):
            runs = results[(scheme, scenario)] = []
            machine = machine_wakeup(args.realtime, seconds=2.0)['p99_us']
            for seed in range(args.runs):
                log(f'{config}: {scheme} {scenario} run {seed + 1}/{args.runs} ...')
                wd = root / config / f'{scheme}_{scenario}_{seed}'
                try:
                    r = scenario_run(install, shape, scheme, scenario, seed, args, wd, used)
                    runs.append(
                        {
                            'seed': seed,
                            'report': r.report,
                            'plant': r.plant,
                            'cpu_pct': r.cpu_pct,
                            'stop_s': r.stop_s,
                            'load': r.load,
                            'machine_p99_us': machine,
                            'steal_pct': r.steal_pct,
                        }
                    )
                except DeployedError as exc:
                    runs.append({'seed': seed, 'report': None, 'plant': None, 'failure': str(exc)})
                    log(f'  failed: {exc}')
                report = runs[-1]['report']
                if report and report.get('status') != 'ok':
                    log(f'  error: {report.get("reason")}')
    return results


def shape_of(config, install):
    if config == 'plant':
        return 'plant', 'plant alone (1 process) + a subscriber in the benchmark'
    if config == 'three':
        return 'plant+controller+metrics', 'plant + controller + metrics (3 processes)'
    if install.executable('sim') is not None:
        return 'sim+controller', 'sim (plant + metrics) + controller (2 processes)'
    return (
        'plant+controller',
        'plant + controller (2 processes; no `sim` executable installed, so no metrics node '
        'and no scenario runs in this shape)',
    )


def parse(argv):
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--schemes', help='comma-separated (default: all ten)')
    ap.add_argument(
        '--runs', type=int, help='runs per scheme and scenario (default 10; 0: rate runs only)'
    )
    ap.add_argument('--duration', type=float, help='s of each rate run (default 60)')
    ap.add_argument('--observe', type=float, default=5.0, help='s observed after the event')
    ap.add_argument('--configs', default='plant,two,three', help='plant, two, three')
    ap.add_argument('--scenarios', default='step,impulse')
    ap.add_argument('--rate-scheme', default='pd_plus', help='scheme of the rate runs')
    ap.add_argument(
        '--rate-record', choices=['csv', 'mcap'], default='csv',
        help="the rate runs' metrics node: 'csv' (no file: records nothing) or 'mcap' (the bag)",
    )
    ap.add_argument(
        '--realtime', type=int, default=0, metavar='PRIORITY',
        help='config/realtime.yaml for every process at this SCHED_FIFO priority (controller '
        'on CPU 1, the rest on CPU 0, memory locked; 0: normal scheduling)',
    )
    ap.add_argument(
        '--quick', action='store_true', help=f'defaults {",".join(QUICK_SCHEMES)}, 1 run, 10 s'
    )
    ap.add_argument('--source', default=str(REPO), help='package source to build')
    ap.add_argument('--install', help='use this install prefix (<install>/flexbalance) instead')
    ap.add_argument('--json', help='write every figure to this JSON file')
    ap.add_argument('--workdir', help='keep params, logs and records here (default: temporary)')
    ap.add_argument(
        '--tables-from', nargs='+', metavar='JSON',
        help="only print the tables of past runs' --json files (their scheme runs merged)",
    )
    args = ap.parse_args(argv)
    quick = (','.join(QUICK_SCHEMES), 1, 10.0)
    full = (','.join(scheme_names()), 10, 60.0)
    for name, value in zip(('schemes', 'runs', 'duration'), quick if args.quick else full):
        if getattr(args, name) is None:
            setattr(args, name, value)
    return args


def tables_from(paths, observe) -> int:
    """Print the tables of past runs' JSON files (one rate row per file and configuration)."""
    rate_lines, results = [], {}
    for path in paths:
        out = json.loads(Path(path).read_text())
        for config, entry in out['configs'].items():
            say(f'{path}: {config}: {entry["description"]}')
            rate = entry.get('rate', {})
            if 'plant' in rate:
                run = SimpleNamespace(
                    plant=rate['plant'], probe=rate['probe'], cpu_pct=rate['cpu_pct'],
                    load=rate['load'], machine=rate.get('machine'),
                    steal_pct=rate.get('steal_pct'),
                )
                rate_lines.append(rate_rows(f'{config}: {entry["shape"]}', run))
            for key, runs in entry.get('scenarios', {}).items():
                results.setdefault(config, {}).setdefault(tuple(key.split('/')), []).extend(runs)
    say(RATE_HEAD)
    for line in rate_lines:
        say(line)
    say()
    say(SCHEME_HEAD)
    for config, config_results in results.items():
        for line in scheme_rows(config, config_results, observe):
            say(line)
    return 0


def main(argv=None):
    args = parse(argv)
    if args.tables_from:
        return tables_from(args.tables_from, args.observe)
    tmp = tempfile.TemporaryDirectory(prefix='bench_deployed_')
    root = Path(args.workdir or tmp.name)
    t0 = time.monotonic()
    if args.install:
        install = install_from(Path(args.install))
    else:
        log(f'colcon build of {args.source} ...')
        install = colcon_build(Path(args.source), root / 'colcon')
    used, out = set(), {'load_start': os.getloadavg(), 'configs': {}}
    rate_lines, scheme_lines, stop_lines = [], [], []
    for config in args.configs.split(','):
        shape, text = shape_of(config, install)
        say(f'{config}: {text}')
        entry = out['configs'][config] = {'shape': shape, 'description': text}
        rate_lines.append(measure_rate(install, config, shape, args, root, used, entry))
        if args.runs < 1 or ('metrics' not in shape and shape != 'sim+controller'):
            continue
        results = measure_schemes(install, config, shape, args, root, used)
        scheme_lines += scheme_rows(config, results, args.observe)
        stop_lines.append(stop_line(config, [r for runs in results.values() for r in runs]))
        entry['scenarios'] = {f'{k[0]}/{k[1]}': v for k, v in results.items()}
    say()
    say(RATE_HEAD)
    for line in rate_lines:
        say(line)
    if scheme_lines:
        say()
        say(SCHEME_HEAD)
        for line in scheme_lines:
            say(line)
    for line in stop_lines:
        say(line)
    out['load_end'] = os.getloadavg()
    out['wall_s'] = time.monotonic() - t0
    say()
    say(
        f'load average at start {out["load_start"][0]:.2f}, at the end {out["load_end"][0]:.2f}; '
        f'{out["wall_s"] / 60:.1f} min'
    )
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1, default=str))
    return 0


if __name__ == '__main__':
    sys.exit(main())
