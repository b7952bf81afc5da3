"""``flexbalance model``, ``schemes`` and ``simulate``: the model, the schemes, one run."""

from __future__ import annotations

from dataclasses import fields
import math

import numpy as np

from .common import _add_plant_argument, _add_scheme_arguments, _plant, _scheme, _write_json
from ..analysis import closed_loop, impulse_metrics, step_metrics
from ..model import linear_model, OUTPUT_NAMES, PLANT_INPUT_NAMES, STATE_NAMES
from ..schemes import scheme_class, scheme_names
from ..simulation import ImuMismatch, SCENARIOS, simulate_mismatched, text_progress
from ..simulation.excitation import ExcitationSettings

IDENTIFY_TAIL_S = 0.5  # simulate --scenario identify: balance on after the excitation, s


def cmd_model(args):
    """Print the linear model (and the scheme's closed-loop poles if --scheme is given)."""
    plant = _plant(args)
    lm = linear_model(plant)
    ss = lm.to_statespace()
    poles = np.linalg.eigvals(lm.A)
    zeros = {
        f'{i}->{o}': ss[o, i].zeros().tolist() for i in PLANT_INPUT_NAMES for o in OUTPUT_NAMES
    }
    data = {
        'states': STATE_NAMES,
        'inputs': PLANT_INPUT_NAMES,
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
    print('inputs :', ', '.join(PLANT_INPUT_NAMES), '   outputs:', ', '.join(OUTPUT_NAMES))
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


def cmd_schemes(args):
    """List schemes with parameters, defaults, units, presets and their robustness."""
    from ..report.tuning import load_tuning_results
    from ..schemes.shipped import PRESETS_DIR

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
    from ..tuning.joint import preset_robustness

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


def cmd_simulate(args):
    """Run one scheme through one scenario with the offline simulator."""
    plant = _plant(args)
    scheme = _scheme(args, plant)
    if args.scenario == 'identify':
        return _simulate_identify(args, plant, scheme)
    scenario = SCENARIOS[args.scenario](dt=plant.sample_period)
    res = simulate_mismatched(
        plant,
        scheme,
        _mismatch(args),
        scenario=scenario,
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
        'imu_mismatch': vars(_mismatch(args)),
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
        elif k not in ('params', 'imu_mismatch'):
            print(f'{k:22s} {v}')
    if args.json:
        _write_json(args.json, {'figures': figures, 'series': res.as_dict()})
        print(f'wrote {args.json}')
    if args.bag:
        from ..recording.messages import export_simulation

        counts = export_simulation(res, args.bag, plant, storage=args.bag_storage)
        print(f'wrote {args.bag} ({args.bag_storage}: {sum(counts.values())} messages)')
    if args.plot:
        from ..report.figures import plot_time_series  # matplotlib: only when plotting

        plot_time_series(res, args.plot, title=f'{scheme.name}: {args.scenario}')
        print(f'wrote {args.plot}')
    return 0


def _simulate_identify(args, plant, scheme):
    """Run the identification experiment offline: the scheme balances, the excitation added."""
    from ..simulation.excitation import Excitation, ExcitedScheme

    settings = ExcitationSettings(
        enabled=True, signal=args.excitation_signal, rms_nm=args.excitation_rms_nm,
        duration_s=args.excitation_duration_s, f_max_hz=args.excitation_f_max_hz, seed=args.seed,
    )
    excitation = Excitation(settings, plant.torque_max, plant.sample_period)
    n = excitation.n_samples + int(round(IDENTIFY_TAIL_S / plant.sample_period))
    excited = ExcitedScheme(scheme, excitation, plant.torque_max)
    mismatch = _mismatch(args)
    res = simulate_mismatched(
        plant, excited, mismatch, n_samples=n, seed=args.seed,
        ideal_sensor=args.ideal_sensor,
        progress=None if args.quiet else text_progress('simulating identify'),
    )
    torque = np.array([excitation.at(k) for k in range(n)])
    print(f'{"scheme":22s} {scheme.name}')
    print(f'{"excitation":22s} {settings.signal} {settings.f_min_hz:g}-{settings.f_max_hz:g} Hz, '
          f'{settings.rms_nm:g} N·m RMS, {settings.duration_s:g} s')
    if mismatch.active:
        values = ', '.join(f'{k} {v:g}' for k, v in vars(mismatch).items())
        print(f'{"imu mismatch":22s} {values}')
    print(f'{"max |phi_m| deg":22s} {math.degrees(np.max(np.abs(res.y_ideal[:, 0]))):.4g}')
    print(f'{"max |u| N·m":22s} {np.max(np.abs(res.u)):.4g}')
    if args.bag:
        from ..recording.messages import export_simulation

        counts = export_simulation(res, args.bag, plant, storage=args.bag_storage,
                                   excitation=torque)
        print(f'wrote {args.bag} ({args.bag_storage}: {sum(counts.values())} messages)')
    if args.json:
        _write_json(args.json, {'series': res.as_dict(), 'excitation': torque.tolist()})
        print(f'wrote {args.json}')
    return 0


def _mismatch(args) -> ImuMismatch:
    """Return the IMU mismatch of the ``--imu-*`` options (none by default)."""
    return ImuMismatch(**{f.name: getattr(args, f'imu_{f.name}') for f in fields(ImuMismatch)})


def _add_mismatch_arguments(p):
    # one option per field of ImuMismatch, its unit and range from the field
    for f in fields(ImuMismatch):
        md = f.metadata
        unit = f' {md["unit"]}' if md['unit'] else ''
        p.add_argument(
            f'--imu-{f.name.replace("_", "-")}', type=int if f.type == 'int' else float,
            default=f.default, metavar=f.name.split('_')[-1].upper(),
            help=f'rehearsal: {md["description"]}{unit}, {md["min"]}..{md["max"]} '
            f'(default {f.default}; docs/IDENTIFY.md)',
        )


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
    p.add_argument('--excitation-f-max-hz', type=float, default=ExcitationSettings.f_max_hz,
                   help='identify: highest excited frequency, Hz')
    _add_scheme_arguments(p)
    _add_plant_argument(p)
    p.add_argument('--seed', type=int, default=0, help='IMU noise seed')
    p.add_argument('--ideal-sensor', action='store_true', help='no IMU noise or quantisation')
    p.add_argument('--initial-tilt-deg', type=float, default=0.0, help='initial angle, degrees')
    _add_mismatch_arguments(p)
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
