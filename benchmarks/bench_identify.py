#!/usr/bin/env python3
"""
Benchmark: wall time of ``flexbalance identify`` on a 60 s recording (docs/IDENTIFY.md).

Records the identification experiment offline (``simulate --scenario identify --bag``: PD+
balancing the nominal plant, a 3 N·m RMS multisine for 60 s at 1 kHz, SPEC IMU noise), then
times ``identify`` on that bag: reading and decoding the bag, the identification, the outputs
(plant.yaml, identify.json, identify.png).  Each run is a fresh process-free call of the CLI.

Goal: ≤ 60 s for a 60 s bag on this machine.
"""

from __future__ import annotations

import argparse
from pathlib import Path
import tempfile
import time


def main(argv=None) -> int:
    from flexbalance.cli import main as cli

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--runs', type=int, default=3, help='timed identify runs')
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / 'bag'
        if cli(['simulate', '--scenario', 'identify', '--bag', str(bag), '--quiet']) != 0:
            return 1
        times = []
        for i in range(args.runs):
            start = time.perf_counter()
            if cli(['identify', str(bag), '--out', str(Path(tmp) / f'out{i}')]) != 0:
                return 1
            times.append(time.perf_counter() - start)
    print(f'identify on a 60 s bag: wall s per run {", ".join(f"{t:.1f}" for t in times)}; '
          f'median {sorted(times)[len(times) // 2]:.1f} s (goal ≤ 60 s)')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
