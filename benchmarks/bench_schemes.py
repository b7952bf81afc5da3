"""
Per-scheme cost of one controller step, ``Scheme.step``, on realistic noisy measurements.

For every registered scheme (default preset) the measurements of a noisy closed-loop run of
the nominal plant (PD+ nominal, 1° step at 0.5 s plus a 14 N·m·s impulse at 1.5 s) are
replayed through ``step`` and each call is timed with ``time.perf_counter_ns``.  Printed:
median and 99th percentile in µs, and both as a fraction of the 1 ms sample period.
Goal: p99 < 20 µs (2 % of the sample period).

Run:  PYTHONPATH=. .venv/bin/python benchmarks/bench_schemes.py [--steps N]
"""

from __future__ import annotations

import argparse
import gc
import time

from flexbalance.model.parameters import PlantParameters
from flexbalance.schemes import make_scheme, scheme_names
from flexbalance.simulation.simulator import simulate
import numpy as np

GOAL_P99_US = 20.0


def recorded_inputs(plant, n_steps, seed=3):
    """Noisy IMU measurements and references of a closed-loop run (n_steps samples)."""
    dt = plant.sample_period
    t = np.arange(n_steps) * dt
    reference = np.zeros((n_steps, 2))
    reference[t >= 0.5, 0] = np.radians(1.0)
    disturbance = np.where((t >= 1.5) & (t < 1.55), 280.0, 0.0)
    result = simulate(
        plant,
        make_scheme('pd_plus', plant, 'nominal'),
        n_samples=n_steps,
        reference=reference,
        disturbance=disturbance,
        seed=seed,
    )
    return result.y, reference


def time_steps(scheme, y, reference):
    """Per-call wall time (ns) of ``scheme.step`` over the recorded inputs."""
    n = len(y)
    out = np.empty(n, dtype=np.int64)
    ys = list(y)  # plain per-sample arrays, as the ROS node passes
    rs = list(reference)
    scheme.reset(ys[0], 0.0, rs[0])
    clock = time.perf_counter_ns
    step = scheme.step
    gc.disable()
    try:
        for k in range(n):
            t0 = clock()
            step(ys[k], rs[k])
            out[k] = clock() - t0
    finally:
        gc.enable()
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--steps', type=int, default=20000, help='timed steps per scheme (≥ 20000)')
    args = ap.parse_args(argv)
    plant = PlantParameters()
    y, reference = recorded_inputs(plant, args.steps)
    period_us = plant.sample_period * 1e6
    rows = []
    for name in scheme_names():
        scheme = make_scheme(name, plant)
        time_steps(scheme, y[:2000], reference[:2000])  # warm-up
        ns = time_steps(scheme, y, reference)
        med, p99 = np.percentile(ns, [50, 99]) / 1e3
        rows.append((name, scheme.core.n_states, med, p99))
    print(
        f'Scheme.step cost over {args.steps} steps (noisy measurements, sample period '
        f'{period_us:.0f} µs); goal p99 < {GOAL_P99_US:.0f} µs'
    )
    print(
        f'{"scheme":<22} {"states":>6} {"median µs":>10} {"p99 µs":>8} {"median/T_s":>11} '
        f'{"p99/T_s":>8}  goal'
    )
    for name, n, med, p99 in rows:
        print(
            f'{name:<22} {n:>6d} {med:>10.2f} {p99:>8.2f} {med / period_us:>11.4f} '
            f'{p99 / period_us:>8.4f}  {"ok" if p99 < GOAL_P99_US else "MISSED"}'
        )
    return rows


if __name__ == '__main__':
    main()
