#!/usr/bin/env python3
"""
Benchmark: identification accuracy on recordings the package did not make (docs/IDENTIFY.md).

Recordings from the independent robot model of the tests (test/independent_robot.py) — robots
X (inside LOLA's ±20 % box) and F (far outside), 60 s of a 3 N·m RMS excitation added to PD+,
SPEC IMU noise — with and without the deliberate mismatches (a fourth mode above the band, a
one-sample IMU delay, a 1.5° mount tilt, an actuator limit; and, which the model has no term
for, joint friction), identified with
and without the excitation topic.  Per case: the error of every field against the truth, the
number of the 16 ci95 that miss it, the fields reported not identified, refusals, wall time.

Goals (issue's table): mode-1 frequencies within 1 %, the others 3 %; dampings 25 % (mode 1) /
50 %; l 3 %, m 5 %, T_act 10 %, I_CoG 5 % (or its ci95 covers the truth and is ≤ 15 % wide);
at most 1 of 16 ci95 misses the truth; identify ≤ 30 s per 60 s record (the identification is
single-threaded: its CPU time is a quiet host's wall time).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
import sys
import time

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / 'test'))

from flexbalance.analysis.plant_identification import (  # noqa: E402
    IdentificationRefused,
    identify_plant,
)
from flexbalance.model import nominal_parameters  # noqa: E402
import independent_robot as robot_model  # noqa: E402

FIELDS = ('resonance_freqs_hz', 'resonance_damping', 'antiresonance_freqs_hz',
          'antiresonance_damping', 'length', 'mass', 'inertia_cog', 'actuator_time_constant')


def _goal(name, mode):
    if name.endswith('freqs_hz'):
        return 0.01 if mode == 0 else 0.03
    if name.endswith('damping'):
        return 0.25 if mode == 0 else 0.5
    return {'length': 0.03, 'mass': 0.05, 'inertia_cog': 0.05,
            'actuator_time_constant': 0.10}[name]


def judge(result, robot, mismatch) -> dict:
    """
    Return the errors, misses, goal failures and not-identified entries of one result.

    The actuator lag is judged against the effective one (the IMU delay not found included).
    """
    rows, misses, failed, missing = {}, [], [], []
    lag = robot_model.effective_actuator_time_constant(robot, mismatch,
                                                       result.fit['imu_delay_samples'])
    for name in FIELDS:
        row = result.parameters[name]
        per_mode = isinstance(row['value'], list)
        values = row['value'] if per_mode else [row['value']]
        cis = row['ci95'] if per_mode else [row['ci95']]
        oks = row['identified'] if per_mode else [row['identified']]
        truths = getattr(robot, name) if per_mode else [getattr(robot, name)]
        if name == 'actuator_time_constant':
            truths = [lag]
        for i, (v, c, ok, t) in enumerate(zip(values, cis, oks, truths)):
            entry = f'{name}[{i}]' if per_mode else name
            error = v / t - 1
            rows[entry] = 100 * error
            if not ok:
                missing.append(entry)
                continue
            covered = abs(v - t) <= c
            if not covered:
                misses.append(entry)
            met = abs(error) <= _goal(name, i if per_mode else None)
            if name == 'inertia_cog' and not met:
                met = covered and c / t <= 0.15
            if not met:
                failed.append(entry)
    return {'error_pct': rows, 'misses': misses, 'failed_goals': failed,
            'not_identified': missing}


def cases(quick: bool):
    """Yield ``(label, robot, mismatch, excitation signal)``."""
    robots = {'X': robot_model.ROBOT_X, 'F': robot_model.ROBOT_F}
    mismatches = {'none': robot_model.Mismatch(), 'model': robot_model.MODEL_MISMATCHES}
    if not quick:
        mismatches.update({
            'fourth mode': robot_model.Mismatch(fourth_mode=(38.0, 0.02, 42.0, 0.02)),
            'delay': robot_model.Mismatch(imu_delay_samples=1),
            'tilt': robot_model.Mismatch(mount_tilt_rad=0.026),
            'all + friction': robot_model.ALL_MISMATCHES,
        })
    for r, robot in robots.items():
        for m, mismatch in mismatches.items():
            yield f'{r} / {m}', robot, mismatch


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--seeds', type=int, default=1, help='noise seeds per case')
    parser.add_argument('--quick', action='store_true', help='mismatches none and all only')
    parser.add_argument('--json', type=Path, help='write every result here')
    args = parser.parse_args(argv)
    prior = nominal_parameters()
    out = []
    for label, robot, mismatch in cases(args.quick):
        for seed in range(1, args.seeds + 1):
            rec = robot_model.record(robot, mismatch, seed=seed,
                                     excitation=robot_model.ExcitationSignal(seed=seed))
            for topic in (True, False):
                started, cpu = time.perf_counter(), time.process_time()
                try:
                    result = identify_plant(rec.reported, rec.command, robot.sample_period,
                                            prior, rec.excitation if topic else None)
                except IdentificationRefused as exc:
                    row = {'refused': str(exc)}
                else:
                    row = judge(result, robot, mismatch)
                    row['delay_found'] = result.fit['imu_delay_samples']
                row.update(case=label, seed=seed, excitation_topic=topic,
                           wall_s=time.perf_counter() - started,
                           cpu_s=time.process_time() - cpu)
                out.append(row)
                print(f"{label:18s} seed {seed} topic {'yes' if topic else 'no ':3s} "
                      f"{row['wall_s']:5.1f} s ({row['cpu_s']:5.1f} s CPU)  " + (
                          f"REFUSED {row['refused'][:60]}" if 'refused' in row else
                          f"misses {len(row['misses'])}/16 {row['misses']}  failed "
                          f"{row['failed_goals']}  not identified {row['not_identified']}  delay "
                          f"{row['delay_found']}"),
                      flush=True)
    if args.json:
        args.json.write_text(json.dumps(out, indent=1))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
