"""
Per-sample cost of the self-tuning notch schemes and their estimators, beside the fixed schemes.

Inputs: a noisy closed-loop run of ``pd_adaptive_notch`` itself on the plant with all structural
frequencies −20 % (variant ``frequencies-20%``) and a 3 N·m RMS white disturbance torque; the
scheme is deterministic and its probe starts at reset, so replaying the recorded measurements
reproduces that run (its frame analyses, its confidence and its retunes) while every scheme is
timed.  The schemes are stepped *interleaved* (sample k of every scheme before sample k + 1 of
any), so a load burst on the shared machine hits all of them alike; each call is timed with
``time.perf_counter_ns``.  Printed per call: median, 99th percentile and maximum (µs), the share
of samples over the goal, p99 as a fraction of the 1 ms period and relative to pd_notch's p99
(one run).  Goals: p99 < 20 µs; worst sample < 150 µs (the worst of the fixed schemes in the same
run shows what the machine itself adds).  Then pd_adaptive_notch's samples by kind — plain, with
a stage of frame analysis, with a stage of retuning — median and maximum (µs).

Run:  PYTHONPATH=. .venv/bin/python benchmarks/bench_estimator.py [--steps N]
"""

from __future__ import annotations

import argparse
import gc
import time

from flexbalance.analysis.robustness import plant_variants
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
    """Measurements of a closed-loop run of pd_adaptive_notch on ``variant``."""
    rng = np.random.default_rng(seed)
    d = 3.0 * rng.standard_normal(n_steps)
    r = simulate(
        variant,
        make_scheme('pd_adaptive_notch', plant),
        n_samples=n_steps,
        disturbance=d,
        seed=seed,
    )
    return list(r.y), list(r.u)


def time_interleaved(calls, args):
    """Time ``calls`` (one-argument functions) on each of ``args``; (calls, args) ns."""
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


def sample_kinds(plant, ys, ref):
    """Step times (ns) of pd_adaptive_notch by kind: plain, analysis stage, retune stage."""
    s = make_scheme('pd_adaptive_notch', plant)
    s.reset(ys[0], 0.0, ref)
    tr, stages = s.tracker, []
    work = tr.work
    tr.work = lambda: stages.append(1) or work()  # count the analysis stages run
    kinds = {'plain': [], 'analysis stage': [], 'retune stage': []}
    clock = time.perf_counter_ns
    gc.disable()
    try:
        for y in ys:
            retune, before = s.retune_pending, len(stages)
            t0 = clock()
            s.step(y, ref)
            dt = clock() - t0
            analysis = len(stages) > before
            kind = 'analysis stage' if analysis else 'retune stage' if retune else 'plain'
            kinds[kind].append(dt)
    finally:
        gc.enable()
    return s, {k: np.asarray(v) for k, v in kinds.items()}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument(
        '--steps',
        type=int,
        default=30000,
        help='timed steps (≥ 20000: the modes are confident after ≈ 17 s and then retuned)',
    )
    args = ap.parse_args(argv)
    plant = PlantParameters()
    variant = plant_variants(plant)['frequencies-20%']
    ys, us = recorded_inputs(plant, variant, args.steps)
    ref = np.zeros(2)
    probe = make_scheme('pd_adaptive_notch', plant).tracker  # its own estimator, fed alone
    pairs = list(zip(ys, us))

    def probe_call(yu):
        if probe.push(-float(yu[0][2]), float(yu[1])):
            probe.work()

    names = ['probe tracker'] + list(SCHEMES)
    calls = [probe_call]
    schemes = {}
    for name in SCHEMES:
        s = make_scheme(name, plant)
        s.reset(ys[0], 0.0, ref)
        schemes[name] = s
        calls.append(lambda yu, s=s: s.step(yu[0], ref))
    ns = time_interleaved(calls, pairs)
    rows = list(zip(names, ns))
    base_p99 = np.percentile(dict(rows)['pd_notch'], 99) / 1e3
    period_us = plant.sample_period * 1e6
    print(
        f'per-call cost over {args.steps} samples, interleaved (variant frequencies-20%, noisy '
        f'IMU, 3 N·m RMS disturbance); goals p99 < {GOAL_P99_US:.0f} µs, '
        f'max < {GOAL_MAX_US:.0f} µs'
    )
    print(
        f'{"call":<24} {"median µs":>10} {"p99 µs":>8} {"max µs":>8} {">20µs %":>8} '
        f'{"p99/T_s":>8} {"p99/pd_notch":>12}  goal'
    )
    for name, t in rows:
        med, p99 = np.percentile(t, [50, 99]) / 1e3
        mx = t.max() / 1e3
        over = 100.0 * np.mean(t > GOAL_P99_US * 1e3)
        ok = p99 < GOAL_P99_US and mx < GOAL_MAX_US
        print(
            f'{name:<24} {med:>10.2f} {p99:>8.2f} {mx:>8.1f} {over:>8.2f} '
            f'{p99 / period_us:>8.4f} {p99 / base_p99:>12.2f}  {"ok" if ok else "MISSED"}'
        )
    d = schemes['pd_adaptive_notch'].diagnostics()
    print(
        f'pd_adaptive_notch at the end: notch {np.round(d["notch_hz"], 3).tolist()} Hz, '
        f'confident {d["confident"]}, true {variant.resonance_freqs_hz} Hz'
    )
    _, kinds = sample_kinds(plant, ys, ref)
    print('pd_adaptive_notch samples by kind (one run, µs):')
    for k, t in kinds.items():
        if len(t):
            print(
                f'  {k:<16} {len(t):>7} samples  median {np.median(t) / 1e3:7.2f}  '
                f'max {t.max() / 1e3:7.1f}'
            )
    return rows


if __name__ == '__main__':
    main()
