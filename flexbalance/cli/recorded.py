"""``flexbalance identify``, ``autotune``, ``analyze`` and ``reindex``: recorded runs."""

from __future__ import annotations

import math
from pathlib import Path

from .common import (
    _add_plant_argument,
    _bag_and_out_arguments,
    _imu_mounting_arguments,
    _plant,
)


def _identify_options(args):
    """Return how the identification reads the bag: topics, plane, IMU mounting."""
    from ..recording.identify import IdentifyOptions
    from ..recording.run import TopicNames

    mounting = {'sign': args.imu_sign, 'up_axis': args.imu_up_axis,
                'remove_gravity': not args.keep_gravity}
    if args.imu_axis:
        mounting['axis'] = args.imu_axis
    topics = TopicNames(imu=args.imu, command=args.command, excitation=args.excitation,
                        required=frozenset({'imu', 'command'}))
    return IdentifyOptions(topics=topics, plane=args.plane, mounting=mounting)


def cmd_identify(args):
    """Estimate the plant from a closed-loop recording (docs/IDENTIFY.md)."""
    from ..recording.identify import identify_bag

    summary = identify_bag(args.bag, args.out, _plant(args), _identify_options(args),
                           figures=not args.no_figures)
    for name, entry in summary['parameters'].items():
        print(f'{name:24s} {entry["value"]}  ± {entry["ci95"]}')
    print(f'{"fixed (from the prior)":24s} {", ".join(summary["fixed"])}')
    print(f'{"method":24s} {summary["fit"]["method"]}')
    print(f'{"vaf_pct":24s} ' + ', '.join(
        f'{k} {v:.1f}' for k, v in summary['fit']['vaf_pct'].items()))
    for warning in summary['warnings']:
        print(f'warning: {warning}')
    print(f'{"wall_time_s":24s} {summary["wall_time_s"]:.1f}')
    out = Path(args.out)
    print(f'wrote {out / "plant.yaml"}, {out / "identify.json"}'
          + ('' if args.no_figures else f', {out / "identify.png"}'))
    return 0


def cmd_reindex(args):
    """Give an unindexed MCAP bag (a killed recorder's) its index; the original is kept."""
    from ..recording.reindex import reindex_bag

    result = reindex_bag(args.bag)
    if result['original'] is None:
        print(f'{args.bag}: indexed already, nothing to do')
    else:
        print(f'reindexed {result["bag"]} ({sum(result["messages"].values())} messages); '
              f'the unindexed original is {result["original"]}')
    return 0


def _recording_arguments(p):
    """Add the bag, the output directory, the topics, the IMU mounting and the prior."""
    _bag_and_out_arguments(p)
    p.add_argument('--imu', default='imu', metavar='TOPIC', help='IMU topic (sensor_msgs/Imu)')
    p.add_argument('--command', default='command', metavar='TOPIC',
                   help='commanded torque (geometry_msgs/WrenchStamped, excitation included)')
    p.add_argument('--excitation', default='excitation', metavar='TOPIC',
                   help='excitation torque topic (used when in the bag)')
    _imu_mounting_arguments(p)
    _add_plant_argument(p)


def _add_identify_parser(sub):
    p = sub.add_parser(
        'identify', help='estimate the plant (plant.yaml) from a closed-loop recording'
    )
    _recording_arguments(p)
    p.add_argument('--no-figures', action='store_true', help='no identify.png')
    p.set_defaults(func=cmd_identify)


def cmd_autotune(args):
    """Identify the robot, tune over the box from the data, verify; write DIR/controller.yaml."""
    from ..recording.autotune import autotune, AutotuneOptions, DEFAULT_SCHEMES

    schemes = tuple(s.strip() for s in (args.schemes or '').split(',') if s.strip())
    options = AutotuneOptions(
        identify=_identify_options(args), schemes=schemes or DEFAULT_SCHEMES,
        goals_path=args.goals, prior=_plant(args), fast=args.fast, seed=args.seed,
        progress=not args.quiet)
    result = autotune(args.bag, args.out, options)
    data = result.as_dict()
    for name, entry in data['schemes'].items():
        state = 'verified' if entry['verified'] else 'MISSED ' + ', '.join(
            entry['violated_goals'])
        print(f'{name:24s} {state}; worst peak 1 over the box '
              f'{_figure(entry["predicted"]["worst_peak_1_db"], 2)} dB')
    unsafe = [n for n, d in data['defaults'].items() if not d['safe']]
    if unsafe:
        print(f'{"defaults not safe here":24s} {", ".join(unsafe)}')
    p = data['predicted']
    print(f'{"recommended":24s} {data["scheme"]}: T5% {_figure(p["settling_time_s"], 3)} s, '
          f'overshoot {_figure(p["overshoot_pct"], 2)} %, '
          f'worst peak 1 {_figure(p["worst_peak_1_db"], 2)} dB')
    print(f'{"wall_time_s":24s} {data["wall_time_s"]:.1f}')
    print('wrote ' + ', '.join(result.paths[k] for k in ('controller.yaml', 'autotune.json',
                                                         'autotune.md')))
    return result.exit_code


def _add_autotune_parser(sub):
    p = sub.add_parser(
        'autotune', help='from a recording to a verified controller for the robot: identify, '
        'tune over the box from the data, verify (docs/IDENTIFY.md)'
    )
    _recording_arguments(p)
    p.add_argument('--schemes', default=None, metavar='A,B,...',
                   help='schemes to tune (default pd_notch)')
    p.add_argument('--goals', metavar='YAML', help='goals file (default config/tune_goals.yaml, '
                   'its impulse scaled to the robot)')
    p.add_argument('--fast', action='store_true', help='small budget, no sweeps in verification')
    p.add_argument('--seed', type=int, default=0, help='search and IMU-noise seed')
    p.add_argument('--quiet', action='store_true', help='no progress bar')
    p.set_defaults(func=cmd_autotune)


_ANALYZE_TOPICS = ('imu', 'imu_ideal', 'command', 'reference', 'disturbance')


def cmd_analyze(args):
    """Measure a recorded run (rosbag2, MCAP or sqlite3): events, identification, spectrum."""
    from ..recording.analyze import AnalysisOptions
    from ..recording.events import parse_given_events
    from ..recording.run import TopicNames
    from ..recording.summary import write_analysis

    given = {role: getattr(args, role) for role in _ANALYZE_TOPICS}
    names = TopicNames(
        **{role: v for role, v in given.items() if v is not None},
        required=frozenset({'imu'} | {role for role, v in given.items() if v is not None}),
    )
    mounting = {'sign': args.imu_sign, 'up_axis': args.imu_up_axis,
                'remove_gravity': not args.keep_gravity}
    if args.imu_axis:
        mounting['axis'] = args.imu_axis
    options = AnalysisOptions(
        topics=names,
        plane=args.plane,
        mounting=mounting,
        signal=args.signal,
        events=parse_given_events(args.events),
        step_rad=math.radians(args.step_deg),
        plant=_plant(args),
    )
    result = write_analysis(args.bag, args.out, options, figures=not args.no_figures)
    for ev in result['events']:
        shown = ('settling_time_s', 'overshoot_pct', 'impulse_max_deg', 'impulse_min_deg',
                 'effort_peak_nm')
        values = ', '.join(f'{k} {ev[k]:.4g}' for k in shown if ev[k] is not None)
        failed = '; '.join(sorted({f'{k}: {v}' for k, v in ev['failures'].items()}))
        print(f'{ev["kind"]:8s} at {ev["time_s"]:8.3f} s  {values}'
              + (f'  FAILED {failed}' if failed else ''))
    for item in result['not_measured']:
        print(f'not measured: {item["measure"]}: {item["reason"]}')
    if result['gaps']:
        print(f'gaps: {len(result["gaps"])} in the IMU stamps (see analysis.md)')
    print(f'wrote {Path(args.out) / "analysis.json"} and analysis.md')
    return 0


def _add_analyze_parser(sub):
    p = sub.add_parser(
        'analyze', help='measure a recorded run (rosbag2: MCAP or sqlite3) from sim or robot'
    )
    _bag_and_out_arguments(p)
    for role in _ANALYZE_TOPICS:
        p.add_argument(
            f'--{role.replace("_", "-")}',
            dest=role,
            metavar='TOPIC',
            default=None,
            help=f'topic of the {role} (default {role!r} or /{role}; given = required)',
        )
    _imu_mounting_arguments(p)
    p.add_argument('--signal', choices=['auto', 'ideal', 'measured'], default='auto',
                   help='φ_m for the measures: auto = imu_ideal if the bag has it')
    p.add_argument('--events', metavar='KIND@T,...', default=None,
                   help='measure these events instead of the ones found, e.g. step@1,impulse@6.5 '
                   '(T in s from the first IMU sample)')
    p.add_argument('--step-deg', type=float, default=1.0,
                   help='step size of a given step when the bag has no reference (deg)')
    _add_plant_argument(p)
    p.add_argument('--no-figures', action='store_true', help='JSON and Markdown only')
    p.set_defaults(func=cmd_analyze)


def _figure(value, decimals):
    """Return ``value`` with ``decimals`` decimals, or 'not measured' for None."""
    return 'not measured' if value is None else f'{value:.{decimals}f}'
