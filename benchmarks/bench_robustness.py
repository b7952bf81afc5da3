"""
Cost of the joint robustness of one scheme: Monte Carlo, worst-case search, parametric margin.

Per scheme (default preset, nominal LOLA): the joint Monte Carlo of 2000 draws over the
±20 % box of seven groups, the worst-case search from its worst draws, and the parametric
margin by bisection (:func:`flexbalance.tuning.joint.robustness_summary`, as report §5b and
``tune.json`` run it), wall time of each part and in total, and the process CPU time (what the
wall time is on an idle core).  Goal: ≤ 30 s per scheme.

The machine is shared: the load average is printed with the figures.

Run:  PYTHONPATH=. .venv/bin/python benchmarks/bench_robustness.py [--schemes a,b] [--draws N]
"""

from __future__ import annotations

import argparse
import os
import time

from flexbalance.model import nominal_parameters
from flexbalance.schemes import scheme_class, scheme_names
from flexbalance.tuning.joint import Box, joint_monte_carlo, parametric_margin, worst_case_search
from threadpoolctl import threadpool_limits

GOAL_S = 30.0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--schemes', default='kalman_pd', help='comma-separated, or "all"')
    parser.add_argument('--draws', type=int, default=2000)
    args = parser.parse_args(argv)
    names = scheme_names() if args.schemes == 'all' else args.schemes.split(',')
    plant = nominal_parameters()
    print(f'load average {os.getloadavg()[0]:.1f}; {args.draws} joint draws, 7 groups, ±20 %')
    print('| scheme | Monte Carlo [s] | worst case [s] | margin [s] | total [s] | unstable | '
          'worst α | s | CPU [s] | goal ≤ 30 s |')
    print('|---|---|---|---|---|---|---|---|---|---|')
    worst_total = 0.0
    with threadpool_limits(limits=1, user_api='blas'):
        for name in names:
            cls = scheme_class(name)
            c0, t0 = time.process_time(), time.perf_counter()
            box = Box(cls(plant, cls.preset_parameters(cls.default_preset)), plant)
            mc = joint_monte_carlo(box, args.draws)
            t1 = time.perf_counter()
            wc = worst_case_search(box, samples=mc)
            t2 = time.perf_counter()
            pm = parametric_margin(box)
            t3 = time.perf_counter()
            total, cpu = t3 - t0, time.process_time() - c0
            worst_total = max(worst_total, total)
            summary = mc.summary()
            print(f'| {name} | {t1 - t0:.1f} | {t2 - t1:.1f} | {t3 - t2:.1f} | {total:.1f} | '
                  f"{summary['unstable']} | {wc.merit:.3f} | {pm.scale:.2f} | {cpu:.1f} | "
                  f"{'met' if total <= GOAL_S else 'MISSED'} |", flush=True)
    print(f'load average {os.getloadavg()[0]:.1f}; slowest {worst_total:.1f} s')
    return 0 if worst_total <= GOAL_S else 1


if __name__ == '__main__':
    raise SystemExit(main())
