"""
Per-sample cost of the online resonance tracker and of the self-tuning notch schemes.

Alongside the fixed schemes, on realistic inputs.

Inputs: a noisy closed-loop run (pd_notch) of the plant with all structural frequencies −20 %
(variant ``frequencies-20%``) and a 3 N·m RMS white disturbance torque, so the tracker finds a
peak, retunes the notches and locks the damping during the timed steps.  The schemes are
stepped *interleaved* (sample k of every scheme before sample k + 1 of any), so a load burst
on the shared machine hits all of them alike; each call is timed with
``time.perf_counter_ns``.  Printed per call: median, 99th percentile and maximum (µs), the
share of samples over the goal, p99 as a fraction of the 1 ms period and relative to
pd_notch's p99 (one run).  Goals: p99 < 20 µs; worst sample < 150 µs (the worst of the fixed
schemes in the same run shows what the machine itself adds).  Then the deterministic part:
the cost of every analysis/retune stage of pd_adaptive_notch (re-run in isolation, best of 5).

Run:  PYTHONPATH=. .venv/bin/python benchmarks/bench_estimator.py [--steps N]
"""

from __future__ import annotations

import argparse
import gc
import time

from flexbalance.analysis.robustness import plant_variants
from flexbalance.estimation import ResonanceTracker
from flexbalance.model.parameters import PlantParameters
from flexbalance.schemes import make_scheme
from flexbalance.simulation.simulator import simulate
import numpy as np

GOAL_P99_US = 20.0
GOAL_MAX_US = 150.0
SCHEMES = (
    'pd_plus',
    'pd_notch',
    'pd_notch_daf',
    'kalman_lqr',
    'pd_adaptive_notch',
    'pd_adaptive_notch_daf',
)


def recorded_inputs(plant, variant, n_steps, seed=3):
    rng = np.random.default_rng(seed)
    d = 3.0 * rng.standard_normal(n_steps)
    r = simulate(
        variant, make_scheme('pd_notch', plant), n_samples=n_steps, disturbance=d, seed=seed
    )
    return list(r.y)


def time_interleaved(calls, args):
    """``calls``: list of one-argument functions; returns (len(calls), len(args)) ns."""
    out = np.empty((len(calls), len(args)), dtype=np.int64)
    clock = time.perf_counter_ns
    gc.disable()
    try:
        for k, a in enumerate(args):
            for i, fn in enumerate(calls):
                t0 = clock()
                fn(a)
                out[i, k] = clock() - t0
    finally:
        gc.enable()
    return out


def _stage_costs(job):
    """Wall time (ns) of each stage of a sliced job (a generator), the last one included."""
    costs = []
    while True:
        t0 = time.perf_counter_ns()
        try:
            next(job)
        except StopIteration:
            costs.append(time.perf_counter_ns() - t0)
            return costs
        costs.append(time.perf_counter_ns() - t0)


def stage_costs(plant, ys, ref):
    """
    Best-of-5 cost (µs) of each stage kind of pd_adaptive_notch.

    Measured by re-running the stage's work in isolation on the state reached at the end of the
    run.
    """
    s = make_scheme('pd_adaptive_notch', plant)
    s.reset(ys[0], 0.0, ref)
    for y in ys:
        s.step(y, ref)
    tr = s.tracker
    out = {}

    def best(fn, n=5):
        ts = []
        for _ in range(n):
            t0 = time.perf_counter_ns()
            fn()
            ts.append(time.perf_counter_ns() - t0)
        return min(ts) / 1e3

    job_stages = [_stage_costs(tr._frame_job()) for _ in range(5)]
    n = min(len(c) for c in job_stages)
    for i in range(n):
        out[f'tracker frame stage {i + 1}'] = min(c[i] for c in job_stages) / 1e3
    retune = [
        _stage_costs(s._retune_job(s.notch_omegas * scale))
        for scale in (0.97, 1.0 / 0.97, 0.97, 1.0 / 0.97, 0.97)
    ]
    for i in range(len(retune[0])):
        out[f'retune stage {i + 1}'] = min(c[i] for c in retune) / 1e3
    out['step (no stage)'] = best(lambda: s.step(ys[-1], ref), 50)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        '--steps',
        type=int,
        default=40000,
        help='timed steps (≥ 30000: the tracker needs ≈ 10–35 s of samples to retune and lock)',
    )
    args = ap.parse_args(argv)
    plant = PlantParameters()
    variant = plant_variants(plant)['frequencies-20%']
    ys = recorded_inputs(plant, variant, args.steps)
    ref = np.zeros(2)
    tr = ResonanceTracker(np.asarray(plant.resonance_freqs_hz), plant.sample_period)

    def tracker_call(y):
        tr.update(float(y[2]))
        tr.work()

    names = ['tracker (update+work)'] + list(SCHEMES)
    calls = [tracker_call]
    schemes = {}
    for name in SCHEMES:
        s = make_scheme(name, plant)
        s.reset(ys[0], 0.0, ref)
        schemes[name] = s
        calls.append(lambda y, s=s: s.step(y, ref))
    ns = time_interleaved(calls, ys)
    rows = list(zip(names, ns))
    base_p99 = np.percentile(dict(rows)['pd_notch'], 99) / 1e3
    period_us = plant.sample_period * 1e6
    print(
        f'per-call cost over {args.steps} samples, interleaved (variant frequencies-20%, noisy IMU, '
        f'3 N·m RMS disturbance); goals p99 < {GOAL_P99_US:.0f} µs, max < {GOAL_MAX_US:.0f} µs'
    )
    print(
        f'{"call":<24} {"median µs":>10} {"p99 µs":>8} {"max µs":>8} {">20µs %":>8} {"p99/T_s":>8} '
        f'{"p99/pd_notch":>12}  goal'
    )
    for name, t in rows:
        med, p99 = np.percentile(t, [50, 99]) / 1e3
        mx = t.max() / 1e3
        over = 100.0 * np.mean(t > GOAL_P99_US * 1e3)
        ok = p99 < GOAL_P99_US and mx < GOAL_MAX_US
        print(
            f'{name:<24} {med:>10.2f} {p99:>8.2f} {mx:>8.1f} {over:>8.2f} {p99 / period_us:>8.4f} '
            f'{p99 / base_p99:>12.2f}  {"ok" if ok else "MISSED"}'
        )
    d = schemes['pd_adaptive_notch'].diagnostics()
    print(
        f'pd_adaptive_notch at the end: notch {np.round(d["notch_hz"], 3).tolist()} Hz, '
        f'locked {d["damping_locked"]}, true {variant.resonance_freqs_hz} Hz'
    )
    print(
        'stage costs of pd_adaptive_notch (best of 5, µs; one stage per sample, on top of the step):'
    )
    for k, v in stage_costs(plant, ys, ref).items():
        print(f'  {k:<26} {v:8.1f}')
    return rows


if __name__ == '__main__':
    main()
