"""
The ``flexbalance`` command line: nine subcommands, each a thin shell over the pure core.

model, schemes, simulate, report, tune, analyze, identify, reindex, demo (``--help`` on each).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
import sys

import numpy as np

from .analysis import closed_loop, impulse_metrics, step_metrics
from .demo import run_demo
from .files import write_json_atomic
from .model import (
    INPUT_NAMES,
    linear_model,
    nominal_parameters,
    OUTPUT_NAMES,
    PlantParameters,
    STATE_NAMES,
)
from .model.parameters import load_ros_parameters
from .report.report import build_report
from .schemes import make_scheme, scheme_class, scheme_names, scheme_parameters_from_config
from .simulation import SCENARIOS, simulate, text_progress

IDENTIFY_TAIL_S = 0.5  # simulate --scenario identify: balance on after the excitation, s


# ---- helpers ------------------------------------------------------------------------------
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


# ---- model --------------------------------------------------------------------------------
def cmd_model(args):
    """Print the linear model (and the scheme's closed-loop poles if --scheme is given)."""
    plant = _plant(args)
    lm = linear_model(plant)
    ss = lm.to_statespace()
    poles = np.linalg.eigvals(lm.A)
    zeros = {f'{i}->{o}': ss[o, i].zeros().tolist() for i in INPUT_NAMES for o in OUTPUT_NAMES}
    data = {
        'states': STATE_NAMES,
        'inputs': INPUT_NAMES,
        'outputs': OUTPUT_NAMES,
        'A': lm.A.tolist(),
        'B': lm.B.tolist(),
        'C': lm.C.tolist(),
        'D': lm.D.tolist(),
        'poles': [[p.real, p.imag] for p in poles],
        'zeros': {k: [[complex(z).real, complex(z).imag] for z in v] for k, v in zeros.items()},
    }
    np.set_printoptions(precision=5, linewidth=150, suppress=False)
    print('flexible pendulum, linearised about upright (SPEC §1.4)')
    print('states :', ', '.join(STATE_NAMES))
    print('inputs :', ', '.join(INPUT_NAMES), '   outputs:', ', '.join(OUTPUT_NAMES))
    for name in 'ABCD':
        print(f'{name} =\n{getattr(lm, name)}')
    print('open-loop poles (rad/s):')
    for p in sorted(poles, key=lambda z: (abs(z), z.imag)):
        print(
            f'   {p.real:+11.4f} {p.imag:+11.4f}j   |p| = {abs(p):8.3f} rad/s = '
            f'{abs(p) / (2 * math.pi):7.3f} Hz'
        )
    for key in ('u->phi_m', 'd->phi_m'):
        zs = sorted((complex(*z) for z in data['zeros'][key]), key=abs)
        print(f'zeros {key}: ' + ', '.join(f'{z.real:+.3f}{z.imag:+.3f}j' for z in zs))
    if args.scheme:
        scheme = _scheme(args, plant)
        cl = closed_loop(scheme)
        eig = cl.eigenvalues
        data['closed_loop'] = {
            'scheme': scheme.name,
            'params': scheme.params.to_dict(),
            'eigenvalues_z': [[e.real, e.imag] for e in eig],
            'spectral_radius': cl.spectral_radius,
            'stable': cl.is_stable,
        }
        print(
            f'closed loop with {scheme.name}: spectral radius {cl.spectral_radius:.6f} '
            f'({"stable" if cl.is_stable else "UNSTABLE"})'
        )
    if args.json:
        _write_json(args.json, data)
        print(f'wrote {args.json}')
    return 0


# ---- schemes ------------------------------------------------------------------------------
def cmd_schemes(args):
    """List schemes with parameters, defaults, units, presets and their robustness."""
    from .report.tuning import load_tuning_results
    from .schemes.shipped import PRESETS_DIR

    shipped = load_tuning_results(PRESETS_DIR)
    for name in scheme_names():
        cls = scheme_class(name)
        margins = _preset_margins(name, cls, shipped.get(name), args.robustness)
        presets = ', '.join(
            f'{p}{" (default)" if p == cls.default_preset else ""}'
            f'{f" [s = {margins[p]}]" if p in margins else ""}' for p in cls.presets
        )
        print(f'{name}: {cls.description}')
        if presets:
            print(f'  presets: {presets}')
        defaults = cls.preset_parameters(cls.default_preset).to_dict()
        for pname, _default, unit, desc, lo, hi in cls.Parameters.describe():
            rng = ''
            if lo is not None or hi is not None:
                rng = f' [{"" if lo is None else lo} .. {"" if hi is None else hi}]'
            print(f'  {pname:28s} = {defaults[pname]!s:32s} {unit:12s}{desc}{rng}')
    if shipped or args.robustness:
        print('s = parametric margin: the plant box ±s·20 % (7 groups, jointly) in which a '
              'worst-case search finds no unstable plant (docs/TUNING.md)')
    return 0


def _preset_margins(name, cls, tuned, compute):
    """Preset → parametric margin text: computed, or from the shipped ``tune.json``."""
    from .tuning.joint import preset_robustness

    def text(pm):
        return f"{pm['scale']:.2f}" if pm['bounded'] else f"≥ {pm['scale']:.2f}"

    if compute:
        return {p: text(preset_robustness(name, p)['parametric_margin']) for p in cls.presets}
    out = {}
    if tuned:
        for preset, key in (('robust', 'joint_robustness'),
                            (tuned.get('baseline_preset'), 'baseline_joint_robustness')):
            pm = (tuned.get(key) or {}).get('parametric_margin')
            if preset in cls.presets and pm:
                out[preset] = text(pm)
    return out


# ---- simulate -----------------------------------------------------------------------------
def cmd_simulate(args):
    """Run one scheme through one scenario with the offline simulator."""
    plant = _plant(args)
    scheme = _scheme(args, plant)
    if args.scenario == 'identify':
        return _simulate_identify(args, plant, scheme)
    scenario = SCENARIOS[args.scenario](dt=plant.sample_period)
    res = simulate(
        plant,
        scheme,
        scenario,
        seed=args.seed,
        ideal_sensor=args.ideal_sensor,
        initial_tilt=math.radians(args.initial_tilt_deg),
        progress=None if args.quiet else text_progress(f'simulating {args.scenario}'),
    )
    phi_m = res.y_ideal[:, 0]
    figures = {
        'scheme': scheme.name,
        'preset': args.preset or scheme.default_preset,
        'params_file': args.params_file,
        'scenario': args.scenario,
        'seed': args.seed,
        'ideal_sensor': args.ideal_sensor,
        'params': scheme.params.to_dict(),
    }
    if args.scenario == 'step':
        m = step_metrics(
            res.t, phi_m, scenario.event_time, phi_m[0], phi_m[0] + scenario.amplitude
        )
        figures.update(m.as_dict())
    else:
        m = impulse_metrics(res.t, phi_m, res.u, scenario.event_time, plant.torque_max, phi_m[0])
        figures.update(m.as_dict())
    figures['realtime_factor'] = res.t[-1] / res.wall_time if res.wall_time > 0 else None
    for k, v in figures.items():
        if isinstance(v, float):
            print(f'{k:22s} {v:.4g}')
        elif k != 'params':
            print(f'{k:22s} {v}')
    if args.json:
        _write_json(args.json, {'figures': figures, 'series': res.as_dict()})
        print(f'wrote {args.json}')
    if args.bag:
        from .recording.messages import export_simulation

        counts = export_simulation(res, args.bag, plant, storage=args.bag_storage)
        print(f'wrote {args.bag} ({args.bag_storage}: {sum(counts.values())} messages)')
    if args.plot:
        from .report.figures import plot_time_series  # matplotlib: only when plotting

        plot_time_series(res, args.plot, title=f'{scheme.name}: {args.scenario}')
        print(f'wrote {args.plot}')
    return 0


def _simulate_identify(args, plant, scheme):
    """Run the identification experiment offline: the scheme balances, the excitation added."""
    from .simulation.excitation import Excitation, ExcitationSettings, ExcitedScheme

    settings = ExcitationSettings(
        enabled=True, signal=args.excitation_signal, rms_nm=args.excitation_rms_nm,
        duration_s=args.excitation_duration_s, seed=args.seed,
    )
    excitation = Excitation(settings, plant.torque_max, plant.sample_period)
    n = excitation.n_samples + int(round(IDENTIFY_TAIL_S / plant.sample_period))
    excited = ExcitedScheme(scheme, excitation, plant.torque_max)
    res = simulate(
        plant, excited, n_samples=n, seed=args.seed, ideal_sensor=args.ideal_sensor,
        progress=None if args.quiet else text_progress('simulating identify'),
    )
    torque = np.array([excitation.at(k) for k in range(n)])
    print(f'{"scheme":22s} {scheme.name}')
    print(f'{"excitation":22s} {settings.signal} {settings.f_min_hz:g}-{settings.f_max_hz:g} Hz, '
          f'{settings.rms_nm:g} N·m RMS, {settings.duration_s:g} s')
    print(f'{"max |phi_m| deg":22s} {math.degrees(np.max(np.abs(res.y_ideal[:, 0]))):.4g}')
    print(f'{"max |u| N·m":22s} {np.max(np.abs(res.u)):.4g}')
    if args.bag:
        from .recording.messages import export_simulation

        counts = export_simulation(res, args.bag, plant, storage=args.bag_storage,
                                   excitation=torque)
        print(f'wrote {args.bag} ({args.bag_storage}: {sum(counts.values())} messages)')
    if args.json:
        _write_json(args.json, {'series': res.as_dict(), 'excitation': torque.tolist()})
        print(f'wrote {args.json}')
    return 0


# ---- identify -------------------------------------------------------------------------------
def cmd_identify(args):
    """Estimate the plant from a closed-loop recording (docs/IDENTIFY.md)."""
    from .recording.identify import identify_bag, IdentifyOptions
    from .recording.run import TopicNames

    mounting = {'sign': args.imu_sign, 'up_axis': args.imu_up_axis,
                'remove_gravity': not args.keep_gravity}
    if args.imu_axis:
        mounting['axis'] = args.imu_axis
    topics = TopicNames(imu=args.imu, command=args.command, excitation=args.excitation,
                        required=frozenset({'imu', 'command'}))
    options = IdentifyOptions(topics=topics, plane=args.plane, mounting=mounting)
    summary = identify_bag(args.bag, args.out, _plant(args), options,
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
    from .recording.reindex import reindex_bag

    result = reindex_bag(args.bag)
    if result['original'] is None:
        print(f'{args.bag}: indexed already, nothing to do')
    else:
        print(f'reindexed {result["bag"]} ({sum(result["messages"].values())} messages); '
              f'the unindexed original is {result["original"]}')
    return 0


def _imu_mounting_arguments(p):
    # the conventions a recorded IMU stream is read with (the controller's own parameters)
    p.add_argument('--plane', choices=['frontal', 'sagittal'], default='frontal')
    p.add_argument('--imu-axis', choices=['x', 'y', 'z'], default=None,
                   help="IMU axis of the plane's rotation (default x frontal, y sagittal)")
    p.add_argument('--imu-sign', type=int, choices=[1, -1], default=1,
                   help='-1 if a positive model angle is a negative rotation about it')
    p.add_argument('--imu-up-axis', choices=['x', 'y', 'z'], default='z',
                   help='IMU axis along the torso')
    p.add_argument('--keep-gravity', action='store_true',
                   help='the IMU reports gravity-free acceleration (no gravity removal)')


def _bag_and_out_arguments(p):
    p.add_argument('bag', help='rosbag2 directory (metadata.yaml) or a .mcap / .db3 file')
    p.add_argument('--out', required=True, metavar='DIR', help='output directory')


def _add_identify_parser(sub):
    p = sub.add_parser(
        'identify', help='estimate the plant (plant.yaml) from a closed-loop recording'
    )
    _bag_and_out_arguments(p)
    p.add_argument('--imu', default='imu', metavar='TOPIC', help='IMU topic (sensor_msgs/Imu)')
    p.add_argument('--command', default='command', metavar='TOPIC',
                   help='commanded torque (geometry_msgs/WrenchStamped, excitation included)')
    p.add_argument('--excitation', default='excitation', metavar='TOPIC',
                   help='excitation torque topic (used when in the bag)')
    _imu_mounting_arguments(p)
    _add_plant_argument(p)
    p.add_argument('--no-figures', action='store_true', help='no identify.png')
    p.set_defaults(func=cmd_identify)


# ---- analyze (recorded runs) ----------------------------------------------------------------
_ANALYZE_TOPICS = ('imu', 'imu_ideal', 'command', 'reference', 'disturbance')


def cmd_analyze(args):
    """Measure a recorded run (rosbag2, MCAP or sqlite3): events, identification, spectrum."""
    from .recording.analyze import AnalysisOptions
    from .recording.events import parse_given_events
    from .recording.run import TopicNames
    from .recording.summary import write_analysis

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


# ---- report (analysis helper) ---------------------------------------------------------------
def cmd_report(args):
    """Run every scheme through every scenario and write report.md, results.json, figures."""
    from .tuning.joint import preset_robustness

    schemes = [s for s in args.schemes.split(',') if s.strip()] if args.schemes else None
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


# ---- tune ---------------------------------------------------------------------------------
def cmd_tune(args):
    """Tune one scheme against goals on the plant variants; write DIR/SCHEME.yaml and reports."""
    from .tuning import tune_to_directory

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
    )
    return 0 if result.feasible else 3


# ---- demo ---------------------------------------------------------------------------------
def cmd_demo(args):
    """Run the main job: the comparison report, then the default scheme over ROS 2 vs offline."""
    return run_demo(
        args.out,
        fast=args.fast,
        seed=args.seed,
        scheme=args.scheme,
        preset=args.preset,
        skip_ros=args.skip_ros,
    )


# ---- parser -------------------------------------------------------------------------------
def _add_simulate_parser(sub):
    """Add the ``simulate`` subcommand to the subparsers ``sub``."""
    p = sub.add_parser('simulate', help='closed-loop simulation of one scheme through a scenario')
    p.add_argument(
        '--scenario',
        choices=['step', 'impulse', 'identify'],
        default='step',
        help='step: φ_des +1° at 1 s; impulse: 280 N·m for 50 ms at 1 s (SPEC §3); '
        'identify: the scheme balances while the excitation is added (docs/IDENTIFY.md)',
    )
    p.add_argument('--excitation-signal', choices=['multisine', 'chirp'], default='multisine',
                   help='identify: excitation signal')
    p.add_argument('--excitation-rms-nm', type=float, default=3.0,
                   help='identify: excitation RMS, N·m')
    p.add_argument('--excitation-duration-s', type=float, default=60.0,
                   help='identify: excitation length, s')
    _add_scheme_arguments(p)
    _add_plant_argument(p)
    p.add_argument('--seed', type=int, default=0, help='IMU noise seed')
    p.add_argument('--ideal-sensor', action='store_true', help='no IMU noise or quantisation')
    p.add_argument('--initial-tilt-deg', type=float, default=0.0, help='initial angle, degrees')
    p.add_argument('--json', metavar='FILE', help='write figures and time series as JSON')
    p.add_argument('--plot', metavar='FILE.png', help='write a figure of the response')
    p.add_argument(
        '--bag',
        metavar='DIR',
        help='write the run as a rosbag2 bag (the topics the metrics node records)',
    )
    p.add_argument(
        '--bag-storage', choices=['mcap', 'sqlite3'], default='mcap', help='storage of --bag'
    )
    p.add_argument('--quiet', action='store_true', help='no progress display')
    p.add_argument(
        '--params-file',
        metavar='YAML',
        help='scheme parameters from a ROS parameter file (as `flexbalance tune` writes)',
    )
    p.set_defaults(func=cmd_simulate)


def _positive_int(text):
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected a whole number, got {text!r}') from None
    if value < 1:
        raise argparse.ArgumentTypeError(f'expected at least 1, got {value}')
    return value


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
                   help="compute every preset's parametric margin (about 10 s per preset; "
                   'default: the shipped figures of the robust and hand-tuned presets)')
    p.set_defaults(func=cmd_schemes)

    _add_simulate_parser(sub)
    _add_analyze_parser(sub)
    _add_identify_parser(sub)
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


if __name__ == '__main__':
    sys.exit(main())
