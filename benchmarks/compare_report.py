"""
Compare a fresh comparison report (or a given results.json) with a reference results.json.

The fresh report is the command line's (every row's joint robustness included), computed
without the result cache unless ``--cache``.

Every number of the two files is compared by relative difference ``|a − b| / max(|a|, |b|)``
(0 where both are 0); strings, booleans, None and the structure must be equal.  Wall times
(``meta.evaluation_wall_time_s``, ``meta.wall_time_s``) are skipped.  Prints the largest
relative difference and where it is, and exits 1 if it is above ``--rtol`` or anything else
differs.

Usage::

    PYTHONPATH=. .venv/bin/python benchmarks/compare_report.py              # full report
    PYTHONPATH=. .venv/bin/python benchmarks/compare_report.py --fast --reference FAST.json
    PYTHONPATH=. .venv/bin/python benchmarks/compare_report.py --results NEW.json
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
from pathlib import Path
import sys
import tempfile

from flexbalance import cache
from flexbalance.report.report import build_report
from flexbalance.tuning.joint import preset_robustness

SKIPPED = {('meta', 'evaluation_wall_time_s'), ('meta', 'wall_time_s')}
DEFAULT_REFERENCE = Path(__file__).resolve().parent.parent / 'docs' / 'report' / 'results.json'


def compare(new, ref, path=()):
    """
    Return ``(max_relative_difference, where, mismatches)`` of two JSON documents.

    ``mismatches`` lists the paths whose structure, type or non-numeric value differ.
    """
    if path in SKIPPED:
        return 0.0, path, []
    numbers = (int, float)
    if isinstance(new, bool) or isinstance(ref, bool) or new is None or ref is None:
        return 0.0, path, [] if new == ref else [path]
    if isinstance(new, numbers) and isinstance(ref, numbers):
        scale = max(abs(new), abs(ref))
        rel = 0.0 if new == ref else abs(new - ref) / scale
        return (rel if math.isfinite(rel) else math.inf), path, []
    if isinstance(new, dict) and isinstance(ref, dict):
        if list(new) != list(ref):
            return 0.0, path, [path + ('<keys>',)]
        items = [(k, new[k], ref[k]) for k in new]
    elif isinstance(new, list) and isinstance(ref, list):
        if len(new) != len(ref):
            return 0.0, path, [path + ('<length>',)]
        items = list(zip(range(len(new)), new, ref))
    else:
        return 0.0, path, [] if new == ref else [path]
    worst, where, bad = 0.0, path, []
    for key, a, b in items:
        rel, at, mismatches = compare(a, b, path + (key,))
        bad += mismatches
        if rel > worst:
            worst, where = rel, at
    return worst, where, bad


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument('--reference', type=Path, default=DEFAULT_REFERENCE)
    ap.add_argument('--results', type=Path, help='compare this file instead of a fresh run')
    ap.add_argument('--fast', action='store_true', help='run the fast report')
    ap.add_argument('--workers', type=int, default=2)
    ap.add_argument('--rtol', type=float, default=1e-9)
    ap.add_argument('--cache', action='store_true',
                    help="take the joint robustness from the user's result cache (default: "
                    'compute every number)')
    args = ap.parse_args(argv)
    ref = json.loads(args.reference.read_text())
    if args.results is not None:
        new = json.loads(args.results.read_text())
    else:
        context = contextlib.nullcontext() if args.cache else cache.disabled()
        with tempfile.TemporaryDirectory(prefix='compare_report_') as out, context:
            build_report(out, fast=args.fast, workers=args.workers, progress=False,
                         joint=preset_robustness)
            new = json.loads((Path(out) / 'results.json').read_text())
    worst, where, bad = compare(new, ref)
    print(f'max relative difference {worst:.3g} at {"/".join(map(str, where))}')
    for p in bad[:20]:
        print('differs: ' + '/'.join(map(str, p)))
    if len(bad) > 20:
        print(f'... {len(bad)} paths differ')
    return 0 if worst <= args.rtol and not bad else 1


if __name__ == '__main__':
    sys.exit(main())
