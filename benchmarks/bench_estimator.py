"""Per-sample cost of the online resonance tracker and of the self-tuning notch schemes,
alongside the fixed schemes, on realistic inputs.

Inputs: a noisy closed-loop run (pd_notch) of the plant with all structural frequencies −20 %
(variant ``frequencies-20%``) and a 3 N·m RMS white disturbance torque, so the tracker finds a
peak, retunes the notches and locks the damping during the timed steps.  Each call is timed
with ``time.perf_counter_ns``; printed: median, 99th percentile and maximum (µs), p99 as a
fraction of the 1 ms sample period and relative to pd_notch's p99 (one run).  Goal: p99 < 20 µs.

Run:  PYTHONPATH=. .venv/bin/python benchmarks/bench_estimator.py [--steps N]
"""

from __future__ import annotations

import argparse
import gc
import time

import numpy as np

from flexbalance.analysis.robustness import plant_variants
from flexbalance.estimation import ResonanceTracker
from flexbalance.model.parameters import PlantParameters
from flexbalance.schemes import make_scheme
from flexbalance.simulation.simulator import simulate

GOAL_P99_US = 20.0


def recorded_inputs(plant, variant, n_steps, seed=3):
    rng = np.random.default_rng(seed)
    d = 3.0 * rng.standard_normal(n_steps)
    r = simulate(variant, make_scheme("pd_notch", plant), n_samples=n_steps, disturbance=d, seed=seed)
    return [row for row in r.y]


def time_calls(fn, args):
    out = np.empty(len(args), dtype=np.int64)
    clock = time.perf_counter_ns
    gc.disable()
    try:
        for k, a in enumerate(args):
            t0 = clock()
            fn(a)
            out[k] = clock() - t0
    finally:
        gc.enable()
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=40000, help="timed steps (≥ 30000: the tracker "
                    "needs ≈ 10–25 s of samples to retune)")
    args = ap.parse_args(argv)
    plant = PlantParameters()
    variant = plant_variants(plant)["frequencies-20%"]
    ys = recorded_inputs(plant, variant, args.steps)
    ref = np.zeros(2)
    rows = []
    tr = ResonanceTracker(np.asarray(plant.resonance_freqs_hz), plant.sample_period)

    def tracker_call(y):
        tr.update(float(y[2]))
        tr.work()

    rows.append(("tracker (update+work)", time_calls(tracker_call, ys)))
    for name in ("pd_plus", "pd_notch", "pd_notch_daf", "kalman_lqr", "pd_adaptive_notch",
                 "pd_adaptive_notch_daf"):
        s = make_scheme(name, plant)
        s.reset(ys[0], 0.0, ref)
        rows.append((name, time_calls(lambda y, s=s: s.step(y, ref), ys)))
        if name == "pd_adaptive_notch":
            adaptive = s
    base = dict(rows)["pd_notch"]
    base_p99 = np.percentile(base, 99) / 1e3
    period_us = plant.sample_period * 1e6
    print(f"per-call cost over {args.steps} samples (variant frequencies-20%, noisy IMU, 3 N·m RMS "
          f"disturbance); goal p99 < {GOAL_P99_US:.0f} µs")
    print(f"{'call':<24} {'median µs':>10} {'p99 µs':>8} {'max µs':>8} {'p99/T_s':>8} "
          f"{'p99/pd_notch':>12}  goal")
    for name, ns in rows:
        med, p99 = np.percentile(ns, [50, 99]) / 1e3
        mx = ns.max() / 1e3
        print(f"{name:<24} {med:>10.2f} {p99:>8.2f} {mx:>8.1f} {p99 / period_us:>8.4f} "
              f"{p99 / base_p99:>12.2f}  {'ok' if p99 < GOAL_P99_US else 'MISSED'}")
    d = adaptive.diagnostics()
    print(f"pd_adaptive_notch at the end: notch {np.round(d['notch_hz'], 3).tolist()} Hz, "
          f"locked {d['damping_locked']}, true {variant.resonance_freqs_hz} Hz")
    return rows


if __name__ == "__main__":
    main()
