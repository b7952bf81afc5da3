"""
Fault tolerance per scheme, OFFLINE: drop rate and latency at which each scheme fails.

Runs :func:`flexbalance.simulation.fault_runs.simulate_with_faults` — the nonlinear plant, the
seeded fault model the plant node uses and the controller node's safety layer
(:class:`flexbalance.safety.supervisor.SafeController`, gap filling on, timeout 0.1 s) and the
plant
node's command deadman (``--command-timeout``, the plant's default) — so the figures describe
the node loop (test_reliability_faults.py checks the lockstep nodes reproduce it to
1e-6 N·m).  Scenario: SPEC §3 impulse (280 N·m, 50 ms at 1 s), noisy IMU.

Criteria: *upright* = max |φ| below the static recovery limit asin(T_max / m g l) = 12.9°
(beyond it the actuator cannot hold the pendulum even at rest); *graceful* = upright with
max |φ| ≤ 2× the fault-free peak.  Reported per scheme: the largest random drop probability
and extra latency still upright / graceful (of the grid), and the fault-free peak; then the
peak under a bias step, a noise burst and a stuck sensor.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_fault_tolerance.py \
        [--observe 3] [--command-timeout S] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

from flexbalance.model.parameters import PlantParameters
from flexbalance.safety.checks import COMMAND_TIMEOUT
from flexbalance.schemes.registry import make_scheme, scheme_names
from flexbalance.simulation.fault_injection import FaultConfig
from flexbalance.simulation.fault_runs import fall_angle, simulate_with_faults
from flexbalance.simulation.scenarios import impulse_scenario

DROPS = [0.0, 0.1, 0.2, 0.3, 0.5, 0.7, 0.8, 0.9, 0.95, 0.98, 0.99, 0.995]
LATENCIES_MS = [0, 2, 5, 10, 15, 20, 30, 50, 80, 120, 160, 250, 400]
EXTRA = {
    'bias step 0.5° at 1.5 s': FaultConfig(bias_time=1.5, bias=(math.radians(0.5), 0.0, 0.0)),
    'noise burst ×30 σ 1 s': FaultConfig(
        noise_time=1.2, noise_duration=1.0, noise_std=(0.0023, 0.035, 1.2)
    ),
    'stuck 50 ms at 1.02 s': FaultConfig(stuck_time=1.02, stuck_duration=0.05),
    'bursts 20 samples, 1/s': FaultConfig(burst_probability=0.001, burst_length=20),
}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--observe', type=float, default=3.0)
    ap.add_argument('--schemes', nargs='*', default=None)
    ap.add_argument(
        '--command-timeout', type=float, default=COMMAND_TIMEOUT,
        help="s, the plant's command deadman (a large value: the command held for ever)",
    )
    ap.add_argument('--json', default='')
    args = ap.parse_args(argv)
    plant = PlantParameters()
    sc = impulse_scenario(observe=args.observe)
    limit = math.degrees(fall_angle(plant))
    out = {}
    t0 = time.perf_counter()
    for name in args.schemes or scheme_names():

        def run(cfg, seed=0):
            r = simulate_with_faults(
                plant, make_scheme(name, plant), sc, cfg, seed=1, fault_seed=seed,
                command_timeout=args.command_timeout,
            )
            return r.upright, math.degrees(r.max_abs_phi)

        ok0, peak0 = run(FaultConfig())
        row = {'peak_deg': round(peak0, 3), 'drops': {}, 'latency_ms': {}, 'extra': {}}
        for p in DROPS[1:]:
            row['drops'][p] = run(FaultConfig(drop_probability=p))
        for ms in LATENCIES_MS[1:]:
            row['latency_ms'][ms] = run(FaultConfig(latency=ms / 1000))
        for label, cfg in EXTRA.items():
            row['extra'][label] = run(cfg)

        def tolerated(results, graceful):
            best = 0
            for level, (ok, peak) in results.items():
                if ok and (not graceful or peak <= 2 * peak0):
                    best = level
                else:
                    break
            return best

        row['drop_upright'] = tolerated(row['drops'], False)
        row['drop_graceful'] = tolerated(row['drops'], True)
        row['latency_upright_ms'] = tolerated(row['latency_ms'], False)
        row['latency_graceful_ms'] = tolerated(row['latency_ms'], True)
        out[name] = row
        print(
            f'{name:24s} peak {peak0:5.2f}°  drops upright ≤ {row["drop_upright"]:.2f} graceful ≤ '
            f'{row["drop_graceful"]:.2f}   latency upright ≤ {row["latency_upright_ms"]} ms '
            'graceful ≤ '
            f'{row["latency_graceful_ms"]} ms   '
            + '  '.join(
                f'{k}: {"up" if v[0] else "FELL"} {v[1]:.2f}°' for k, v in row['extra'].items()
            ),
            flush=True,
        )
    print(
        f'(upright: max |phi| < {limit:.1f} deg; graceful: upright and ≤ 2× the fault-free peak; '
        f'grid drops {DROPS[1:]}, latencies {LATENCIES_MS[1:]} ms; '
        f'plant command timeout {args.command_timeout:g} s; '
        f'{time.perf_counter() - t0:.0f} s, '
        f'load average {os.getloadavg()[0]:.2f})'
    )
    if args.json:
        with open(args.json, 'w') as fh:
            json.dump(out, fh, indent=1, default=str)
    return 0


if __name__ == '__main__':
    sys.exit(main())
