"""
Wall time of the comparison report, full and ``--fast``, against the goals.

Goals (2-core machine): full report — every registered scheme and preset, every scenario,
11 plant variants, identified transfer functions — under 120 s; ``--fast`` (analytic
frequency responses) under 10 s.  Both runs happen in this one process, one after the other,
into temporary directories, with the default two workers.

Usage::

    PYTHONPATH=. .venv/bin/python benchmarks/bench_report.py [--schemes a,b] [--skip-full]
"""

from __future__ import annotations

import argparse
import tempfile
import time

GOAL_FULL_S = 120.0
GOAL_FAST_S = 10.0


def _run(fast, schemes, workers):
    from flexbalance.report.report import build_report

    with tempfile.TemporaryDirectory(prefix='bench_report_') as out:
        start = time.perf_counter()
        results = build_report(out, schemes=schemes, fast=fast, progress=False, workers=workers)
        return time.perf_counter() - start, len(results['schemes'])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--schemes', default=None, help='comma-separated subset (default: all)')
    ap.add_argument('--workers', type=int, default=2)
    ap.add_argument('--skip-full', action='store_true', help='time --fast only')
    args = ap.parse_args(argv)
    schemes = args.schemes.split(',') if args.schemes else None

    t_import = time.perf_counter()
    import flexbalance.report.report  # noqa: F401  (imports are part of a CLI run; report them)

    t_import = time.perf_counter() - t_import

    t_fast, n = _run(True, schemes, args.workers)
    print(
        f'fast report : {t_fast:7.2f} s for {n} scheme rows  -> {t_fast / GOAL_FAST_S:5.2f} x the '
        f'{GOAL_FAST_S:.0f} s goal ({"met" if t_fast <= GOAL_FAST_S else "MISSED"})'
    )
    if not args.skip_full:
        t_full, n = _run(False, schemes, args.workers)
        print(
            f'full report : {t_full:7.2f} s for {n} scheme rows  '
            f'-> {t_full / GOAL_FULL_S:5.2f} x the '
            f'{GOAL_FULL_S:.0f} s goal ({"met" if t_full <= GOAL_FULL_S else "MISSED"})'
        )
        print(f'full / fast : {t_full / t_fast:5.1f}')
    print(f'(module import before the runs: {t_import:.2f} s, not included above)')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
