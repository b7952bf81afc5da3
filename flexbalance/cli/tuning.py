"""``flexbalance report``, ``tune`` and ``demo``: the comparison, the tuner, the main job."""

from __future__ import annotations

from pathlib import Path

from .common import _add_plant_argument, _cache_setting, _plant, _positive_int
from ..demo import run_demo
from ..report.report import build_report


def cmd_report(args):
    """Run every scheme through every scenario and write report.md, results.json, figures."""
    from ..tuning.joint import preset_robustness

    schemes = [s for s in args.schemes.split(',') if s.strip()] if args.schemes else None
    with _cache_setting(args):
        results = build_report(
            args.out,
            schemes=schemes,
            fast=args.fast,
            seed=args.seed,
            progress=not args.quiet,
            workers=args.workers,
            plant=_plant(args) if args.plant_config else None,
            joint=preset_robustness,
        )
    rows = results['schemes']
    met = [k for k, r in rows.items() if r.get('requirements_met')]
    print(
        f'wrote {Path(args.out) / "report.md"}, results.json and '
        f'{len(results["meta"]["figures"])} figures ({len(rows)} scheme rows, '
        f'{results["meta"]["wall_time_s"]:.1f} s)'
    )
    print('requirements met by: ' + (', '.join(met) if met else 'none'))
    return 0


def cmd_tune(args):
    """Tune one scheme against goals on the plant variants; write DIR/SCHEME.yaml and reports."""
    from ..tuning import tune_to_directory

    result, _ = tune_to_directory(
        args.scheme,
        args.out,
        goals_path=args.goals,
        variants=args.variants,
        plant=_plant(args) if args.plant_config else None,
        fast=args.fast,
        seed=args.seed,
        evaluations=args.evaluations,
        progress=not args.quiet,
        joint_draws=args.joint_draws,
        plant_config=args.plant_config,
    )
    return 0 if result.feasible else 3


def _add_tune_parser(sub):
    """Add the ``tune`` subcommand (docs/TUNING.md) to the subparsers ``sub``."""
    p = sub.add_parser(
        'tune', help='tune a scheme against goals over plant variants (robust, fixed structure)'
    )
    p.add_argument('scheme', help='scheme name (see `flexbalance schemes`)')
    p.add_argument('--goals', metavar='YAML', help='goals file (default config/tune_goals.yaml)')
    p.add_argument(
        '--variants',
        default='robust',
        metavar='SET',
        help='plants: robust (default: the ±20 %% box of 7 groups, joint draws grown by the '
        'worst plants a worst-case search finds), spec (nominal + the ten one-at-a-time '
        '±20 %% variants), nominal, random:N[:SPREAD], joint:N[:SPREAD] (joint draws over the '
        '7 groups), or a YAML file of variants',
    )
    p.add_argument('--fast', action='store_true', help='small budget, no sweeps in verification')
    p.add_argument('--seed', type=int, default=0, help='search and IMU-noise seed')
    p.add_argument('--evaluations', type=int, default=None, help='global search budget')
    p.add_argument('--joint-draws', type=_positive_int, default=2000, metavar='N',
                   help='joint draws of the box robustness in tune.json (default 2000)')
    p.add_argument('--out', required=True, metavar='DIR', help='output directory')
    _add_plant_argument(p)
    p.add_argument('--quiet', action='store_true', help='no progress bar')
    p.set_defaults(func=cmd_tune)


def cmd_demo(args):
    """Run the main job: the comparison report, then the default scheme over ROS 2 vs offline."""
    with _cache_setting(args):
        return run_demo(
            args.out,
            fast=args.fast,
            seed=args.seed,
            scheme=args.scheme,
            preset=args.preset,
            skip_ros=args.skip_ros,
        )
