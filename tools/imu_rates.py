"""
The SPEC §4 measures of every default scheme at IMU rates 1000 to 200 Hz (a one-off study).

With the effect of the estimated tilt on each.

For each rate ``f`` the plant is the nominal one with ``sample_period = 1/f`` (the offline
simulator integrates it exactly between samples, the IMU samples at ``f``) and each scheme at
its default preset is designed at that rate (filters pre-warped there, models discretised
there), then measured by :func:`flexbalance.analysis.performance.evaluate_scheme` in fast mode
(time-domain measures simulated, bandwidth and resonance peaks from the linearised closed
loop).  The same scheme then runs the step and the impulse fed the tilt estimator's angle
(:class:`flexbalance.imu.tilt.TiltEstimatingScheme`) instead of the measured one — what
the controller node does for an IMU without orientation.

Run ``python -m tools.imu_rates [OUT_DIR]`` (default ``docs/report``): writes
``imu_rates.md`` and ``imu_rates.json``.
"""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor
import math
from pathlib import Path
import sys
import time
from typing import Optional, Sequence

from flexbalance.analysis.performance import evaluate_scheme, EvaluationSettings
from flexbalance.analysis.requirements import REQUIREMENTS
from flexbalance.analysis.time_domain import impulse_metrics, step_metrics
from flexbalance.files import write_atomic, write_json_atomic
from flexbalance.imu.tilt import TiltEstimatingScheme, TiltEstimator, TiltSettings
from flexbalance.model.parameters import nominal_parameters, PlantParameters
from flexbalance.schemes import make_scheme, scheme_class, scheme_names
from flexbalance.simulation import impulse_scenario, simulate, step_scenario
import numpy as np

RATES = (1000.0, 500.0, 400.0, 200.0)
TIME_MEASURES = ('settling_time_s', 'overshoot_pct', 'impulse_max_deg', 'impulse_min_deg')
MEASURES = TIME_MEASURES + ('bandwidth_hz',)


def plant_at(rate_hz: float, plant: Optional[PlantParameters] = None) -> PlantParameters:
    """Return the plant (nominal by default) sampled at ``rate_hz``."""
    return (plant or nominal_parameters()).replace(sample_period=1.0 / rate_hz)


def time_domain(plant: PlantParameters, make, seed: int = 0) -> dict:
    """
    Step and impulse measures (SPEC §4, on the ideal IMU angle) of ``make()``'s scheme.

    The seeds are :func:`evaluate_scheme`'s (step ``seed``, impulse ``seed + 1``).  A second
    entry ``tilt_error_rad`` gives the RMS and largest ``|φ̂ − φ_m|`` of a scheme that has an
    ``estimator`` over the step run, from 0.5 s on (after the estimator's start-up).
    """
    dt = plant.sample_period
    step = step_scenario(dt=dt)
    scheme = make()
    est = getattr(scheme, 'estimator', None)
    angles = []
    if est is not None:
        inner_step = scheme.step

        def step_and_record(y, r):
            u = inner_step(y, r)
            angles.append(est.angle)
            return u

        scheme.step = step_and_record
    res = simulate(plant, scheme, step, seed=seed)
    phi = res.y_ideal[:, 0]
    out = step_metrics(res.t, phi, step.event_time, phi[0], phi[0] + step.amplitude).as_dict()
    if est is not None:
        err = (np.array(angles) - phi)[res.t >= 0.5]
        out['tilt_error_rad'] = {
            'rms': float(np.sqrt(np.mean(err**2))),
            'max': float(np.max(np.abs(err))),
        }
    imp = impulse_scenario(dt=dt)
    res = simulate(plant, make(), imp, seed=seed + 1)
    phi = res.y_ideal[:, 0]
    im = impulse_metrics(res.t, phi, res.u, imp.event_time, plant.torque_max, phi[0])
    out.update(im.as_dict())
    return out


def rate_row(name: str, rate_hz: float, seed: int = 0, tilt: TiltSettings = TiltSettings()):
    """One scheme (default preset) at one rate: SPEC §4 measures, with true and estimated tilt."""
    plant = plant_at(rate_hz)
    preset = scheme_class(name).default_preset
    row = {'scheme': name, 'preset': preset, 'rate_hz': rate_hz}
    try:
        ev = evaluate_scheme(name, preset, plant, EvaluationSettings(fast=True), seed=seed)
    except Exception as exc:  # a scheme that cannot be designed at this rate: say why
        row['error'] = f'{type(exc).__name__}: {exc}'
        return row
    row['stable'] = ev['stable']
    row['measures'] = {k: ev.get(k) for k in MEASURES}
    row['requirements_met'] = {k: REQUIREMENTS[k].met(ev.get(k)) for k in MEASURES}
    row['all_met'] = all(row['requirements_met'].values())

    def estimated():
        est = TiltEstimator(tilt, plant.sample_period, plant.length, plant.gravity)
        return TiltEstimatingScheme(make_scheme(name, plant, preset), est)

    row['estimated'] = time_domain(plant, estimated, seed)
    row['true'] = time_domain(plant, lambda: make_scheme(name, plant, preset), seed)
    return row


def _job(args):
    return rate_row(*args)


def build(rates: Sequence[float] = RATES, schemes=None, workers: int = 2, seed: int = 0):
    """Every (scheme, rate) row; ``schemes`` defaults to every registered scheme."""
    jobs = [(n, r, seed) for n in (schemes or scheme_names()) for r in rates]
    start = time.perf_counter()
    if workers > 1:
        with ProcessPoolExecutor(workers) as pool:
            rows = list(pool.map(_job, jobs))
    else:
        rows = [_job(j) for j in jobs]
    return {
        'rates_hz': list(rates),
        'tilt_settings': {
            'time_constant': TiltSettings().time_constant,
            'bias_time_constant': TiltSettings().bias_time_constant,
        },
        'seed': seed,
        'wall_time_s': time.perf_counter() - start,
        'rows': rows,
    }


# ---- markdown -----------------------------------------------------------------------------------
def _f(v, fmt='{:.3g}'):
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return '—'
    if isinstance(v, float) and math.isinf(v):
        return '∞'
    return fmt.format(v)


def _miss(key, value):
    return '' if REQUIREMENTS[key].met(value) else ' ✗'


def _cell(row, key):
    if 'error' in row:
        return 'no design'
    v = row['measures'][key]
    return _f(v) + ('' if row['requirements_met'][key] else ' ✗')


def render_markdown(results: dict) -> str:
    """``imu_rates.md`` from :func:`build`'s result."""
    rates = results['rates_hz']
    by = {(r['scheme'], r['rate_hz']): r for r in results['rows']}
    names = list(dict.fromkeys(r['scheme'] for r in results['rows']))
    req = ', '.join(f'{k} {REQUIREMENTS[k].sense} {REQUIREMENTS[k].limit:g}' for k in MEASURES)
    lines = [
        '# Schemes at IMU rates 1000, 500, 400, 200 Hz',
        '',
        'Generated by `python -m tools.imu_rates` (tools/imu_rates.py).'
        ' Each default scheme designed at the rate (filters pre-warped there, models '
        'discretised there) on the nominal plant sampled at that rate; offline simulator, IMU '
        'noise on, seed ' + str(results['seed']) + '. Time-domain measures simulated, '
        'bandwidth ω_c from the linearised closed loop. ✗ = misses SPEC §4 (' + req + ').',
        '',
    ]
    for key, unit in (
        ('settling_time_s', 's'),
        ('overshoot_pct', '%'),
        ('impulse_max_deg', '°'),
        ('impulse_min_deg', '°'),
        ('bandwidth_hz', 'Hz'),
    ):
        lines += [f'### {key} [{unit}]', '']
        lines.append('| scheme | ' + ' | '.join(f'{r:g} Hz' for r in rates) + ' |')
        lines.append('|---|' + '---|' * len(rates))
        for n in names:
            lines.append(f'| {n} | ' + ' | '.join(_cell(by[(n, r)], key) for r in rates) + ' |')
        lines.append('')
    lines += ['### Schemes that miss SPEC §4, by rate', '']
    for r in rates:
        fails = []
        for n in names:
            row = by[(n, r)]
            if 'error' in row:
                fails.append(f'{n} (cannot be designed: {row["error"]})')
            elif not row['all_met']:
                missed = [k for k, ok in row['requirements_met'].items() if not ok]
                fails.append(f'{n} ({", ".join(missed)})')
        lines.append(f'- **{r:g} Hz**: ' + ('; '.join(fails) if fails else 'none'))
    ts = results['tilt_settings']
    lines += [
        '',
        '## True vs estimated tilt',
        '',
        'The same scheme fed the measured IMU angle (as an IMU with orientation gives it) or '
        "the tilt estimator's angle from gyro and accelerometer (an IMU without orientation, "
        f'`orientation_source: estimate`; τ = {ts["time_constant"]:g} s, '
        f'τ_b = {ts["bias_time_constant"]:g} s). Cells: true → estimated. Estimator error: '
        'RMS / largest |φ̂ − φ_m| over the step run after 0.5 s, in millidegrees.',
        '',
        '| scheme | rate | T5% [s] | Δh [%] | φi,max [°] | φi,min [°] | tilt error [m°] |',
        '|---|---|---|---|---|---|---|',
    ]
    for n in names:
        for r in rates:
            row = by[(n, r)]
            if 'error' in row:
                lines.append(f'| {n} | {r:g} | no design | | | | |')
                continue
            t, e = row['true'], row['estimated']
            cells = [
                f'{_f(t[k])}{_miss(k, t[k])} → {_f(e[k])}{_miss(k, e[k])}' for k in TIME_MEASURES
            ]
            err = e['tilt_error_rad']
            cells.append(
                f'{1e3 * math.degrees(err["rms"]):.1f} / {1e3 * math.degrees(err["max"]):.1f}'
            )
            lines.append(f'| {n} | {r:g} | ' + ' | '.join(cells) + ' |')
    lines += ['', '### Schemes that miss a time-domain requirement only with the estimated tilt']
    lines.append('')
    for r in rates:
        worse = []
        for n in names:
            row = by[(n, r)]
            if 'error' in row:
                continue
            new = [
                k
                for k in TIME_MEASURES
                if REQUIREMENTS[k].met(row['true'][k])
                and not REQUIREMENTS[k].met(row['estimated'][k])
            ]
            if new:
                worse.append(f'{n} ({", ".join(new)})')
        lines.append(f'- **{r:g} Hz**: ' + ('; '.join(worse) if worse else 'none'))
    lines += [
        '',
        "pd_plus runs its default preset `nominal` (LOLA's previous tuning), which misses SPEC "
        '§4 at every rate as in the main report: the requirements are set by its `aggressive` '
        'preset.',
        '',
        f'Wall time {results["wall_time_s"]:.0f} s (2 worker processes).',
        '',
    ]
    return '\n'.join(lines)


def main(argv=None):
    """Build the rate report into ``argv[0]`` (default docs/report)."""
    argv = sys.argv[1:] if argv is None else argv
    out = Path(argv[0] if argv else 'docs/report')
    results = build()
    write_json_atomic(out / 'imu_rates.json', results)
    write_atomic(out / 'imu_rates.md', render_markdown(results))
    print(f'wrote {out / "imu_rates.md"} ({results["wall_time_s"]:.0f} s)')


if __name__ == '__main__':
    main()
