"""
Cost of the tuner: one candidate on the 11 plants (fast linear evaluation), and whole runs.

1. Per scheme, the fast evaluation of random candidates from its tuning box (design for the
   nominal plant, eleven closed loops, eigenvalues, G_d peaks, bandwidth, disk margins, step
   and impulse with the clip): median and 95th percentile of the wall time per candidate.
   Goal: ≤ 20 ms.
2. With ``--runs``: ``flexbalance tune SCHEME --fast`` and the full run for each scheme, wall
   time (goals ≤ 20 s and ≤ 120 s) and the result (worst first peak, preset → tuned).
3. With ``--box``: one plant of the joint box (the worst-case search's call) and a batch of 256
   (the Monte Carlo's), measured through validated parameter sets (``box_measures``) and from
   the group factors (``factor_measures``, what the box uses), side by side in one run (CPU
   per plant, the two results compared); then the joint robustness of each scheme's default
   (``preset_robustness``, CPU).

The machine is shared: the load average is printed with the figures.

Run:  PYTHONPATH=. .venv/bin/python benchmarks/bench_tuner.py [--candidates N] [--runs]
      [--fast-only] [--box] [--schemes a,b] [--out DIR]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

from flexbalance.model import nominal_parameters
from flexbalance.schemes import make_scheme, scheme_class
from flexbalance.tuning import ParameterSpace, PlantSet, tune_to_directory, variant_set
from flexbalance.tuning.evaluator import LinearEvaluator
from flexbalance.tuning.joint import (Box, box_measures, factor_measures, preset_robustness,
                                      unit_draws)
import numpy as np
from threadpoolctl import threadpool_limits

SCHEMES = [
    'pd_plus', 'pd_daf', 'pd_resonant', 'pd_notch', 'pd_notch_daf', 'roo_pd', 'kalman_pd',
    'kalman_lqr', 'pd_adaptive_notch',
]
GOAL_CANDIDATE_MS = 20.0
GOAL_RUN_S = 120.0
GOAL_ISSUE_RUN_S = 45.0  # the offline core's goal for a full run
GOAL_FAST_RUN_S = 20.0


def load():
    return ' '.join(f'{x:.2f}' for x in os.getloadavg())


def time_candidates(name, plants, n, seed=0):
    """Wall times (ms) of ``n`` random candidates of scheme ``name`` (design failures too)."""
    cls = scheme_class(name)
    space = ParameterSpace(cls.preset_parameters(cls.default_preset))
    evaluator = LinearEvaluator(cls, plants)
    rng = np.random.default_rng(seed)
    evaluator.measures(space.base)  # warm caches (plant discretisation, Hautus tests)
    out = []
    for _ in range(n):
        u = rng.random(space.dimension)
        t0 = time.perf_counter()
        try:
            evaluator.measures(space.parameters(u))
        except ValueError:
            pass  # a parameter set the scheme refuses costs its design attempt, timed too
        out.append(1e3 * (time.perf_counter() - t0))
    return np.array(out)


def time_box(name, repeats=(200, 3)):
    """CPU ms per plant, parameter sets → factors, for one plant and 256; equal results."""
    plant = nominal_parameters()
    box = Box(make_scheme(name, plant), plant)
    out = []
    for n, reps in zip((1, 256), repeats):
        unit = unit_draws(n, box.dimension, 1)
        factors = box.factors(unit)
        times = np.zeros(2)
        for r in range(reps + 1):  # the first round warms the caches, untimed
            c0 = time.process_time()
            slow = box_measures(box.controller, box.plants(unit), box.settings, False)
            c1 = time.process_time()
            fast = factor_measures(box.controller, plant, factors, box.settings, False)
            if r:
                times += (c1 - c0, time.process_time() - c1)
        equal = all(np.array_equal(slow[k], fast[k], equal_nan=True) for k in slow)
        out.append((n, 1e3 * times / (reps * n), equal))
    return out


def box_report(names):
    """Print :func:`time_box` and the joint robustness CPU time of each scheme."""
    print(f'\nthe joint box, CPU ms per plant: parameter sets → factors; load average {load()}')
    for name in names:
        for n, (slow, fast), equal in time_box(name):
            print(f'{name:22s} {n:4d} plant(s) {slow:7.3f} → {fast:7.3f} ms ({slow / fast:.2f}×)'
                  f'{"" if equal else "  RESULTS DIFFER"}', flush=True)
        c0 = time.process_time()
        preset_robustness(name)
        print(f'{name:22s} joint robustness {time.process_time() - c0:6.2f} s CPU', flush=True)
    print(f'load average {load()}')


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--candidates', type=int, default=200)
    parser.add_argument('--runs', action='store_true', help='also time whole tune runs')
    parser.add_argument('--fast-only', action='store_true', help='with --runs: only --fast')
    parser.add_argument('--box', action='store_true', help='only the joint box (item 3)')
    parser.add_argument('--schemes', default=','.join(SCHEMES))
    parser.add_argument('--out', default=None, help='keep the run outputs here')
    args = parser.parse_args(argv)
    names = [s for s in args.schemes.split(',') if s]
    if args.box:
        with threadpool_limits(limits=1, user_api='blas'):
            box_report(names)
        return 0
    plants = PlantSet.from_mapping(variant_set('spec', nominal_parameters()))
    print(f'one candidate on {len(plants)} plants (goal ≤ {GOAL_CANDIDATE_MS:g} ms); '
          f'load average {load()}')
    print(f'{"scheme":22s} {"median ms":>10s} {"p95 ms":>8s} {"max ms":>8s}  goal')
    with threadpool_limits(limits=1, user_api='blas'):
        for name in names:
            ms = time_candidates(name, plants, args.candidates)
            med, p95 = np.median(ms), np.percentile(ms, 95)
            ok = 'met' if p95 <= GOAL_CANDIDATE_MS else 'NOT met'
            print(f'{name:22s} {med:10.2f} {p95:8.2f} {ms.max():8.2f}  {ok}', flush=True)
    print(f'load average {load()}')
    if not args.runs:
        return 0
    base = args.out or tempfile.mkdtemp(prefix='bench_tuner_')
    print(f'\nwhole runs (goals: --fast ≤ {GOAL_FAST_RUN_S:g} s, full ≤ {GOAL_RUN_S:g} s and '
          f'≤ {GOAL_ISSUE_RUN_S:g} s; CPU time beside the wall time, for a shared machine), '
          f'outputs in {base}')
    for name in names:
        for fast in (True,) if args.fast_only else (True, False):
            t0, c0 = time.perf_counter(), time.process_time()
            result, _ = tune_to_directory(
                name, os.path.join(base, name + ('_fast' if fast else '')), fast=fast,
                progress=False, stream=open(os.devnull, 'w'),
            )
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            data = result.as_dict()
            goals = (GOAL_FAST_RUN_S,) if fast else (GOAL_RUN_S, GOAL_ISSUE_RUN_S)
            verdict = '/'.join('met' if wall <= g else 'NOT met' for g in goals)
            print(
                f'{name:22s} {"--fast" if fast else "full  "} {wall:6.1f} s, CPU {cpu:6.1f} s '
                f'({verdict}) feasible {result.feasible} '
                f'peak 1 {data["baseline_robust_peaks_db_max"][0]:.2f} → '
                f'{data["robust_peaks_db_max"][0]:.2f} dB  load {load()}',
                flush=True,
            )
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
