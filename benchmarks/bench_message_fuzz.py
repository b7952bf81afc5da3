#!/usr/bin/env python3
"""
Benchmark: the raw readers against rclpy on a million fuzzed messages (docs/BENCHMARKS.md).

The generator of ``test/test_message_fuzz.py`` without its systematic part: 500 000 random
messages and mutations per reader (ImuReader, CommandReader of either plane), each compared
with ``rclpy.serialization.deserialize_message`` field by field, floats bit for bit.  The test
suite runs the cases the fuzz must cover and a few thousand random ones; this is the long run
that looks for what they missed.  Goal: 0 differences.  Prints the counts and the cases per
second.
"""

from __future__ import annotations

import argparse
from pathlib import Path
import sys
import time

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / 'test'))

import test_message_fuzz as fuzz  # noqa: E402


def main(argv=None) -> int:
    """Run the fuzz; exit code 1 on any difference from rclpy."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--cases', type=int, default=500_000, help='random cases per reader')
    parser.add_argument('--seed', type=int, default=2024)
    args = parser.parse_args(argv)
    failed = False
    for run in (fuzz.run_imu, fuzz.run_command):
        start = time.perf_counter()
        with pytest.MonkeyPatch.context() as monkeypatch:
            try:
                result = run(args.seed, args.cases, monkeypatch, systematic=False)
            except AssertionError as exc:
                print(f'{run.__name__}: FAILED: {exc}')
                failed = True
                continue
        wall = time.perf_counter() - start
        print(f'{run.__name__}: {result.cases} cases in {wall:.1f} s '
              f'({result.cases / wall:.0f} cases/s), {result.differences} differences')
    return 1 if failed else 0


if __name__ == '__main__':
    sys.exit(main())
