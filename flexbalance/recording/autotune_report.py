"""
What ``flexbalance autotune`` writes besides the identification's files.

* ``controller.yaml`` — the controller node's parameter file: ``scheme``, the scheme's
  gains, ``plane`` and ``plant_config`` naming ``plant.yaml`` by absolute path (the gravity
  term and the model-based designs use the robot), so that ``ros2 run flexbalance controller
  --ros-args --params-file DIR/controller.yaml`` runs it from any working directory;
* ``autotune.json`` — :meth:`~flexbalance.recording.autotune.AutotuneResult.as_dict`;
* ``autotune.md`` and its figures: ``identify.png`` (measured vs model frequency response,
  from the identification), ``response.png`` (the predicted step and impulse on the identified
  plant, nonlinear simulator), ``box.png`` (the tuning box), ``schemes.png`` (why this scheme:
  worst first-mode peak over the box, tuned and default).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..files import write_atomic, write_json_atomic
from ..schemes.registry import scheme_class
from ..simulation import impulse_scenario, simulate, step_scenario
from ..tuning.linear_evaluation import impulse_size
from ..tuning.output import params_yaml, plant_config_parameters
from ..tuning.plant_box import BOX_FIELDS


def write_autotune(result, out: Path, options) -> dict:
    """Write ``controller.yaml``, ``autotune.json``, ``autotune.md`` and the figures."""
    paths = {name: out / name for name in (
        'controller.yaml', 'autotune.json', 'autotune.md', 'response.png', 'box.png',
        'schemes.png')}
    best = result.best
    header = (f'flexbalance autotune: {result.recommended} for the plant identified in '
              f'{out / "plant.yaml"} ({"verified" if result.verified else "goals missed"}).\n'
              f'ros2 run flexbalance controller --ros-args --params-file '
              f'{paths["controller.yaml"].resolve()}')
    node = {**plant_config_parameters(out / 'plant.yaml'), 'plane': result.plane}
    write_atomic(paths['controller.yaml'],
                 params_yaml(result.recommended, best.params, header, node))
    data = result.as_dict()
    data['files'] = {k: str(v.resolve()) for k, v in paths.items()}
    write_json_atomic(paths['autotune.json'], data)
    plot_response(result, paths['response.png'])
    plot_box(result.box.as_dict(), result.plant, paths['box.png'])
    plot_schemes(data, paths['schemes.png'])
    write_atomic(paths['autotune.md'], markdown(data, result))
    return {k: str(v) for k, v in paths.items()}


def _pyplot():
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    return plt


def plot_response(result, path):
    """Plot the recommended scheme's step and (robot-sized) impulse on the identified plant."""
    plt = _pyplot()
    plant = result.plant
    scheme = scheme_class(result.recommended)(plant, result.best.params)
    dt = plant.sample_period
    torque = result.goals.scenarios.get('impulse_torque_nm')
    runs = (('step', step_scenario(dt=dt)),
            ('impulse', impulse_scenario(dt=dt, **impulse_size(torque))))
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    for ax, (label, scenario) in zip(axes, runs):
        res = simulate(plant, scheme, scenario, seed=result.best.seed)
        ax.plot(res.t, np.degrees(res.y_ideal[:, 0]), lw=1.0)
        ax.set_title(f'{label} ({scenario.amplitude:.4g} '
                     f'{"°" if label == "step" else "N·m for 50 ms"})')
        ax.set_xlabel('t [s]')
        ax.set_ylabel('φ_m [°]')
        ax.grid(alpha=0.3)
    fig.suptitle(f'{result.recommended} on the identified plant (nonlinear, noisy IMU)')
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _box_rows(box: dict, plant):
    rows = []
    for name in BOX_FIELDS:
        entry = box[name]
        values = getattr(plant, name)
        values = list(values) if isinstance(values, tuple) else [values]
        lows = entry['low'] if isinstance(entry['low'], list) else [entry['low']]
        highs = entry['high'] if isinstance(entry['high'], list) else [entry['high']]
        sources = entry['source'] if isinstance(entry['source'], list) else [entry['source']]
        for i, (v, lo, hi, src) in enumerate(zip(values, lows, highs, sources)):
            label = name if len(values) == 1 else f'{name}[{i}]'
            rows.append((label, v, lo, hi, src))
    return rows


def plot_box(box: dict, plant, path):
    """Each entry's interval relative to the identified value (%), coloured by its source."""
    plt = _pyplot()
    rows = _box_rows(box, plant)
    colours = {'ci95': 'C0', 'floor': 'C2', 'prior': 'C3'}
    fig, ax = plt.subplots(figsize=(8, 0.32 * len(rows) + 1.2))
    for j, (label, v, lo, hi, src) in enumerate(rows):
        ax.plot([100 * (lo / v - 1), 100 * (hi / v - 1)], [j, j], lw=6, color=colours[src],
                solid_capstyle='butt')
    for src, colour in colours.items():
        ax.plot([], [], lw=6, color=colour, label=src)
    ax.set_yticks(range(len(rows)))
    ax.set_yticklabels([r[0] for r in rows], fontsize=8)
    ax.axvline(0, color='k', lw=0.8)
    ax.set_xscale('symlog', linthresh=5)
    ax.set_xlabel('interval relative to the identified value [%]')
    ax.legend(fontsize=8, loc='lower right')
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_schemes(data: dict, path):
    """Worst first-mode |G_d| peak over the box: each default, and each tuned scheme."""
    plt = _pyplot()
    names = sorted(data['defaults'])
    fig, ax = plt.subplots(figsize=(9, 3.8))
    x = np.arange(len(names))
    default = [data['defaults'][n].get('worst_peak_1_db') for n in names]
    tuned = [(data['schemes'].get(n) or {}).get('predicted', {}).get('worst_peak_1_db')
             for n in names]
    for offset, values, label in ((-0.2, default, 'default (designed on the identified plant)'),
                                  (0.2, tuned, 'autotuned')):
        shown = [(xi + offset, v) for xi, v in zip(x, values) if v is not None]
        if shown:
            ax.bar(*zip(*shown), width=0.4, label=label)
    for xi, n in zip(x, names):
        if not data['defaults'][n].get('safe'):
            ax.text(xi - 0.2, ax.get_ylim()[1], 'unsafe', rotation=90, va='top', ha='center',
                    fontsize=7, color='C3')
    ax.set_xticks(x)
    ax.set_xticklabels(names, rotation=30, ha='right', fontsize=8)
    ax.set_ylabel('worst |G_d| peak 1 over the box [dB]')
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, axis='y')
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _fmt(value, digits=4):
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return '—'
    if isinstance(value, bool):
        return 'yes' if value else 'no'
    return f'{value:.{digits}g}' if isinstance(value, float) else str(value)


def _scaling_text(data, result):
    torque = data['scenarios'].get('impulse_torque_nm')
    if torque is None:
        return "The scenarios are SPEC §3's (the goals file sets none)."
    spec = impulse_scenario().amplitude
    return (f'The impulse is sized for this robot: {torque:.4g} N·m for 50 ms gives it the '
            f"initial angular rate SPEC §3's {spec:g} N·m gives LOLA (torque ∝ I_0; I_0 = "
            f'{result.plant.inertia_joint:.4g} kg·m²). The step (1°), settling time, overshoot, '
            "impulse angle limits and bandwidth are limits on the motion and stay SPEC §4's. "
            f"Goals: `{data['goals_file']}`.")


def markdown(data: dict, result) -> str:
    """``autotune.md``: the recommendation and why, the goals, the box, the comparison."""
    p = data['predicted']
    state = ('**verified: every hard goal met, no plant of the box violates one.**'
             if data['verified'] else '**goals missed: ' + ', '.join(data['violated_goals'])
             + '.**')
    lines = [
        f"# flexbalance autotune: {data['scheme']}", '',
        f"Recommended scheme `{data['scheme']}` ({state}) Deploy it as it is: "
        '`ros2 run flexbalance controller --ros-args --params-file '
        f"{data['files']['controller.yaml']}` (it names `plant.yaml` as its `plant_config`).",
        '', f"Predicted on the identified plant: T5% {_fmt(p['settling_time_s'])} s, Δh "
        f"{_fmt(p['overshoot_pct'])} %; worst first-mode |G_d| peak over the box "
        f"{_fmt(p['worst_peak_1_db'])} dB. Wall time {data['wall_time_s']:.0f} s "
        f"(identification {_fmt(data['identify_wall_time_s'], 3)} s).", '',
        '## Goals for this robot', '', _scaling_text(data, result), '',
        '| goal | limit | value | met |', '|---|---|---|---|']
    for g in data['goals']:
        limit = g['objective'] if g['limit'] is None else f"{g['sense']} {g['limit']:g}"
        mark = ('✓' if g['met'] else '✗') if g['hard'] else 'soft'
        lines.append(f"| {g['name']} [{g['unit']}] | {limit} | {_fmt(g['value'])} | {mark} |")
    lines += ['', '## Why this scheme', '', '![schemes](schemes.png)', '',
              '| scheme | default safe on the box | default min disk margin | default worst '
              'peak 1 [dB] | tuned worst peak 1 [dB] | tuned verified |',
              '|---|---|---|---|---|---|']
    for name, d in sorted(data['defaults'].items()):
        t = data['schemes'].get(name)
        reason = '' if d.get('designable') else f" (not designable: {d['reason']})"
        unsafe = '' if d.get('safe') or not d.get('designable') else (
            f" — unstable on {d['unstable_draws']} of {d['draws']} draws"
            + (', and the worst case' if d['worst_case_unstable'] else ''))
        lines.append(f"| {name} | {_fmt(d.get('safe'))}{reason}{unsafe} | "
                     f"{_fmt(d.get('disk_margin_min'), 2)} | {_fmt(d.get('worst_peak_1_db'))} | "
                     f"{_fmt(t and t['predicted']['worst_peak_1_db'])} | "
                     f"{_fmt(t and t['verified'])} |")
    lines += ['', 'A default marked unsafe is not recommended on this robot; a default below the '
              'disk margin goal over the box misses a hard goal the tuned scheme meets.', '',
              '## The tuning box', '',
              "Per field the identification's ci95 with a floor for model error, prior-wide "
              'where a field is not identified (docs/TUNING.md).', '', '![box](box.png)', '',
              '| field | identified | low | high | from |', '|---|---|---|---|---|']
    for label, v, lo, hi, src in _box_rows(data['box'], result.plant):
        lines.append(f'| {label} | {v:.5g} | {lo:.5g} | {hi:.5g} | {src} |')
    lines += ['', '## Measured and model frequency response', '', '![identify](identify.png)',
              '', '## Predicted step and impulse', '', '![response](response.png)', '']
    return '\n'.join(lines)


__all__ = ['markdown', 'plot_box', 'plot_response', 'plot_schemes', 'write_autotune']
