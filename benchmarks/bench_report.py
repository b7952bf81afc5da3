"""
Wall and CPU time of the comparison report as ``flexbalance report`` runs it, against the goals.

Goals (2-core machine): full report — every registered scheme and preset, every scenario,
11 plant variants, identified transfer functions, every row's joint robustness — under 120 s,
and the issue's ≤ 15 s; ``--fast`` (analytic frequency responses) under 10 s.  The full report
runs twice on one empty temporary result cache (``FLEXBALANCE_CACHE_DIR``): *cold* computes
every joint robustness, *warm* (the second run, the same inputs and code) takes them from the
cache; the two ``results.json`` must be equal number by number.  The fast report runs first,
on a cache of its own (its rows' joint robustness is the full report's).  All runs happen in
this one process, one after the other, into temporary directories, with the default two
workers; CPU time is this process's and its finished workers' (``os.times``).

Usage::

    PYTHONPATH=. .venv/bin/python benchmarks/bench_report.py [--schemes a,b] [--skip-full]
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import sys
import tempfile
import time

GOAL_FULL_S = 120.0
GOAL_ISSUE_S = 15.0
GOAL_FAST_S = 10.0


def _cpu():
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def _run(fast, schemes, workers):
    """Return (wall s, CPU s, rows, results.json) of one report as the command line makes it."""
    from flexbalance.report.report import build_report
    from flexbalance.tuning.joint import preset_robustness

    with tempfile.TemporaryDirectory(prefix='bench_report_') as out:
        start, cpu = time.perf_counter(), _cpu()
        results = build_report(out, schemes=schemes, fast=fast, progress=False, workers=workers,
                               joint=preset_robustness)
        wall, cpu = time.perf_counter() - start, _cpu() - cpu
        return wall, cpu, len(results['schemes']), json.loads((Path(out) / 'results.json')
                                                              .read_text())


def _line(name, wall, cpu, n, goal):
    verdict = 'met' if wall <= goal else 'MISSED'
    print(f'{name}: {wall:7.2f} s wall, {cpu:7.2f} s CPU for {n} scheme rows  -> '
          f'{wall / goal:5.2f} x the {goal:.0f} s goal ({verdict})')


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument('--schemes', default=None, help='comma-separated subset (default: all)')
    ap.add_argument('--workers', type=int, default=2)
    ap.add_argument('--skip-full', action='store_true', help='time --fast only')
    args = ap.parse_args(argv)
    schemes = args.schemes.split(',') if args.schemes else None
    t_import = time.perf_counter()
    import flexbalance.report.report  # noqa: F401  (imports are part of a CLI run)

    t_import = time.perf_counter() - t_import
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from compare_report import compare

    os.environ.pop('FLEXBALANCE_CACHE', None)
    with tempfile.TemporaryDirectory(prefix='bench_report_cache_') as cache_dir:
        os.environ['FLEXBALANCE_CACHE_DIR'] = cache_dir  # the fast rows' joint entries apart
        wall, cpu, n, _ = _run(True, schemes, args.workers)
        _line('fast report, cold', wall, cpu, n, GOAL_FAST_S)
    with tempfile.TemporaryDirectory(prefix='bench_report_cache_') as cache_dir:
        os.environ['FLEXBALANCE_CACHE_DIR'] = cache_dir
        if not args.skip_full:
            cold = _run(False, schemes, args.workers)
            _line('full report, cold', *cold[:3], GOAL_ISSUE_S)
            warm = _run(False, schemes, args.workers)
            _line('full report, warm', *warm[:3], GOAL_ISSUE_S)
            worst, where, bad = compare(warm[3], cold[3])
            print(f'warm against cold: max relative difference {worst:.3g}'
                  f'{" at " + "/".join(map(str, where)) if worst else ""}, '
                  f'{len(bad)} paths differ; cold / warm wall {cold[0] / warm[0]:5.1f}; '
                  f'cold {cold[0] / GOAL_FULL_S:4.2f} x the {GOAL_FULL_S:.0f} s goal')
    print(f'(module import before the runs: {t_import:.2f} s, not included above)')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
