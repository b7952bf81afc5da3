"""Helpers the subcommands share: overrides, the plant and scheme arguments, the bag options."""

from __future__ import annotations

import argparse
import contextlib
from dataclasses import fields
import json

from .. import cache
from ..files import write_json_atomic
from ..imu.mounting import MountingSettings, parameter_prefix
from ..model import nominal_parameters, PlantParameters
from ..model.parameters import load_ros_parameters
from ..schemes import make_scheme, scheme_class, scheme_parameters_from_config


def _parse_value(text: str):
    """``1.5`` → float, ``[1,2,3]`` → list, ``true`` → bool, else the string."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def parse_overrides(items) -> dict:
    """``["k_p=2000", "notch_omega=[60,86,98]"]`` → ``{"k_p": 2000, ...}``."""
    out = {}
    for item in items or []:
        if '=' not in item:
            raise SystemExit(f'--set expects key=value, got {item!r}')
        key, value = item.split('=', 1)
        out[key.strip()] = _parse_value(value.strip())
    return out


def _plant(args):
    return (
        PlantParameters.from_yaml(args.plant_config)
        if getattr(args, 'plant_config', None)
        else nominal_parameters()
    )


def _scheme(args, plant):
    params_file = getattr(args, 'params_file', None)
    if params_file:
        if args.preset:
            raise SystemExit('--preset and --params-file exclude each other')
        section = load_ros_parameters(params_file, 'controller')
        if args.scheme not in section:
            raise SystemExit(
                f'{params_file} has no {args.scheme} section (its scheme is '
                f'{section.get("scheme")!r}); pass --scheme {section.get("scheme")}'
            )
        params = scheme_parameters_from_config(args.scheme, params_file)
        params = params.replace(**parse_overrides(args.set))
        return scheme_class(args.scheme)(plant, params)
    return make_scheme(args.scheme, plant, args.preset, parse_overrides(args.set))


def _write_json(path, data):
    write_json_atomic(path, data)


def _add_scheme_arguments(p):
    p.add_argument('--scheme', default='pd_plus', help='scheme name (see `flexbalance schemes`)')
    p.add_argument(
        '--preset', default=None, help='named gain set of the scheme (default: its default preset)'
    )
    p.add_argument(
        '--set',
        action='append',
        metavar='KEY=VALUE',
        help='override one scheme parameter; repeatable (lists as JSON: k=[1,2,3])',
    )


def _add_plant_argument(p):
    p.add_argument(
        '--plant-config',
        metavar='YAML',
        help='plant parameter file (default: nominal LOLA, config/plant.yaml)',
    )


def _add_no_cache_argument(p):
    p.add_argument(
        '--no-cache', action='store_true',
        help='compute the joint robustness of every row again instead of taking it from the '
        'result cache ($FLEXBALANCE_CACHE_DIR or ~/.cache/flexbalance; FLEXBALANCE_CACHE=off '
        'turns it off too)',
    )


def _cache_setting(args):
    """Return the context a command runs in: the result cache off with ``--no-cache``."""
    return cache.disabled() if getattr(args, 'no_cache', False) else contextlib.nullcontext()


def _positive_int(text):
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected a whole number, got {text!r}') from None
    if value < 1:
        raise argparse.ArgumentTypeError(f'expected at least 1, got {value}')
    return value


def _imu_mounting_arguments(p):
    # the conventions a recorded IMU stream is read with: the controller's own parameters
    # (MountingSettings), --plane for plane and --imu-<name> for imu.<name>
    for f in fields(MountingSettings):
        if isinstance(f.default, bool):
            continue
        flag = '--' + (parameter_prefix(f.name) + f.name).replace('.', '-').replace('_', '-')
        choices = [c for c in f.metadata['choices'] if c != '']
        p.add_argument(
            flag, choices=choices, type=type(f.default),
            default=f.default or None, help=f.metadata['description'].replace('%', '%%'),
        )
    p.add_argument('--keep-gravity', action='store_true',
                   help='the IMU reports gravity-free acceleration (imu.remove_gravity false)')


def _bag_and_out_arguments(p):
    p.add_argument('bag', help='rosbag2 directory (metadata.yaml) or a .mcap / .db3 file')
    p.add_argument('--out', required=True, metavar='DIR', help='output directory')
