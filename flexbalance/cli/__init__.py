"""
The ``flexbalance`` command line: ten subcommands, each a thin shell over the pure core.

model, schemes, simulate, report, tune, analyze, identify, autotune, reindex, demo.

``flexbalance <cmd> --help`` documents each.
One module per group of subcommands: :mod:`.model` (model, schemes, simulate),
:mod:`.recorded` (analyze, identify, autotune, reindex), :mod:`.tuning` (report, tune, demo);
:mod:`.common` holds the arguments they share.
"""

from __future__ import annotations

import argparse
import sys

from .common import _add_no_cache_argument, _add_plant_argument, parse_overrides
from .model import _add_simulate_parser, cmd_model, cmd_schemes
from .recorded import _add_analyze_parser, _add_autotune_parser, _add_identify_parser, cmd_reindex
from .tuning import _add_tune_parser, cmd_demo, cmd_report


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='flexbalance',
        description=(
            "Vibration-aware balance control of a flexible inverted pendulum (LOLA's upper body)."
        ),
    )
    sub = parser.add_subparsers(dest='command', required=True)

    p = sub.add_parser('model', help='print/write the linear model: A, B, C, D, poles and zeros')
    p.add_argument('--json', metavar='FILE', help='also write the model as JSON')
    _add_plant_argument(p)
    p.add_argument(
        '--scheme', default=None, help="also show this scheme's closed-loop eigenvalues"
    )
    p.add_argument('--preset', default=None, help='preset of --scheme')
    p.add_argument(
        '--set', action='append', metavar='KEY=VALUE', help='override a parameter of --scheme'
    )
    p.set_defaults(func=cmd_model)

    p = sub.add_parser(
        'schemes', help='list the control schemes, their parameters, units and presets'
    )
    p.add_argument('--robustness', action='store_true',
                   help="compute every preset's parametric margin (about 10 s per preset, "
                   'or from the result cache when computed before; default: the shipped '
                   'figures of the robust and hand-tuned presets)')
    p.set_defaults(func=cmd_schemes)

    _add_simulate_parser(sub)
    _add_analyze_parser(sub)
    _add_identify_parser(sub)
    _add_autotune_parser(sub)
    p = sub.add_parser('reindex', help='index an MCAP bag that a killed recorder left unindexed')
    p.add_argument('bag', help='rosbag2 directory with an .mcap file')
    p.set_defaults(func=cmd_reindex)

    # --- report (analysis helper) ---
    p = sub.add_parser('report', help='compare all schemes: report.md, results.json and figures')
    p.add_argument(
        '--schemes',
        default=None,
        metavar='A,B,...',
        help='comma-separated scheme names or name/preset (default: all registered '
        'schemes and presets; pd_plus/aggressive is always added as the baseline)',
    )
    p.add_argument(
        '--fast',
        action='store_true',
        help='analytic frequency responses only (no sweeps, no walking run)',
    )
    p.add_argument(
        '--out', default='report', metavar='DIR', help='output directory (default: report)'
    )
    p.add_argument('--seed', type=int, default=0, help='IMU noise seed')
    p.add_argument('--workers', type=int, default=2, help='worker processes (default 2)')
    _add_plant_argument(p)
    p.add_argument('--quiet', action='store_true', help='no progress bar')
    _add_no_cache_argument(p)
    p.set_defaults(func=cmd_report)
    _add_tune_parser(sub)

    p = sub.add_parser(
        'demo', help='the main job: comparison report + closed loop over ROS 2 vs offline'
    )
    p.add_argument('--out', default='out', metavar='DIR', help='output directory (default: out)')
    p.add_argument('--fast', action='store_true', help='analytic report only (no sweeps)')
    p.add_argument('--seed', type=int, default=0, help='IMU noise seed')
    p.add_argument(
        '--scheme',
        default=None,
        help='scheme for the ROS closed loop (default: `scheme` in config/controller.yaml)',
    )
    p.add_argument('--preset', default=None, help='preset of --scheme')
    p.add_argument('--skip-ros', action='store_true', help='offline report only (no rclpy needed)')
    _add_no_cache_argument(p)
    p.set_defaults(func=cmd_demo)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args) or 0
    except ValueError as exc:  # parameter and design errors carry their reason
        print(f'flexbalance: error: {exc}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print('flexbalance: interrupted', file=sys.stderr)
        return 130


__all__ = ['build_parser', 'main', 'parse_overrides']
