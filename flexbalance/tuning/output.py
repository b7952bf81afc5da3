"""
What ``flexbalance tune`` writes: parameter file, ``tune.json``, ``tune.md``, plot.

``<out>/<scheme>.yaml`` has the layout of ``config/controller.yaml``::

    controller:
      ros__parameters:
        scheme: <scheme>
        plant_config: <absolute path>   # when tuned for a plant file: the robot, not LOLA
        <scheme>:
          <field>: <value>        # every field of the scheme; numbers as doubles

so ``ros2 run flexbalance controller --ros-args --params-file <out>/<scheme>.yaml`` starts the
tuned scheme, and ``flexbalance simulate --scheme <scheme> --params-file <out>/<scheme>.yaml``
simulates it.  Without ``plant_config`` the node designs for (and compensates the gravity of)
the installed config/plant.yaml, LOLA: a file tuned for another robot names its plant file.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .goals import INFEASIBLE_OFFSET
from ..files import write_atomic, write_json_atomic

CONTROLLER_NODE = 'controller'


def ros_value(value):
    """Return a value as the controller node declares it (numbers → float, tuples → lists)."""
    if isinstance(value, bool):
        return value
    if isinstance(value, (list, tuple)):
        return [float(v) for v in value]
    if isinstance(value, (int, float, np.integer, np.floating)):
        return float(value)
    return value


def params_yaml(scheme: str, params, header: str = '', node_parameters=None) -> str:
    """
    Return the text of the ROS parameter file for ``params`` of ``scheme``.

    ``node_parameters``: further controller parameters written before the scheme's section
    (``plant_config``, ``plane``).
    """
    import yaml

    section = {k: ros_value(v) for k, v in params.to_dict().items()}
    node = {'scheme': scheme, **(node_parameters or {}), scheme: section}
    doc = {CONTROLLER_NODE: {'ros__parameters': node}}
    text = yaml.safe_dump(doc, default_flow_style=None, sort_keys=False, width=99)
    lines = ''.join(f'# {line}\n' for line in header.splitlines())
    return lines + text


def plant_config_parameters(plant_config) -> dict:
    """``{plant_config: absolute path}`` of a plant file (empty for None: LOLA's)."""
    return {} if plant_config is None else {'plant_config': str(Path(plant_config).resolve())}


def write_outputs(result, out_dir, plant_config=None) -> dict:
    """
    Write all four files for a :class:`~flexbalance.tuning.tuner.TuneResult`.

    ``plant_config``: the plant file the scheme was tuned for; the parameter file names it by
    absolute path, so that the node designs for that robot from any working directory.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    data = result.as_dict()
    header = (
        f'flexbalance tune {result.scheme}: tuned parameters (seed {result.seed}, goals '
        f'{result.goal_source or "given in Python"}, '
        f'{"feasible" if result.feasible else "INFEASIBLE: " + ", ".join(result.violated)}).\n'
        f'ros2 run flexbalance controller --ros-args --params-file {result.scheme}.yaml'
    )
    paths = {
        'params': out / f'{result.scheme}.yaml',
        'json': out / 'tune.json',
        'markdown': out / 'tune.md',
        'plot': out / 'convergence.png',
    }
    write_atomic(paths['params'], params_yaml(result.scheme, result.params, header,
                                              plant_config_parameters(plant_config)))
    write_json_atomic(paths['json'], data)
    convergence_plot(data, paths['plot'])
    write_atomic(paths['markdown'], markdown(data, paths['plot'].name))
    return paths


def _fmt(value, unit=''):
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return '—'
    if isinstance(value, bool):
        return 'yes' if value else 'no'
    text = f'{value:.4g}' if isinstance(value, float) else str(value)
    return f'{text} {unit}'.strip()


def _limit_text(goal):
    if goal['limit'] is None:
        return goal['objective']
    return f"{goal['sense']} {goal['limit']:g}"


def markdown(data: dict, plot_name: str = 'convergence.png') -> str:
    """``tune.md``: before/after table of the goals and parameters, and the convergence plot."""
    scheme = data['scheme']
    lines = [
        f'# flexbalance tune {scheme}',
        '',
        f"Verified on the nonlinear, noisy, saturating simulator ({data['verification']} "
        f"verification; plants: {', '.join(data['plants'])}). "
        f"{data['evaluations']} candidate evaluations, {data['wall_time_s']:.1f} s, seed "
        f"{data['seed']}. Goals: `{data['goals_file'] or 'default'}`.",
        '',
        ('**Result: every hard goal met.**' if data['feasible'] else
         '**Result: INFEASIBLE — violated hard goal(s): '
         + ', '.join(data['violated_goals']) + '.**'),
        '',
        f"| goal | kind | limit | hand-tuned preset `{data['baseline_preset']}` | tuner | |",
        '|---|---|---|---|---|---|',
    ]
    for g, b in zip(data['goals'], data['baseline_goals']):
        where = 'nominal' if g['over'] == 'nominal' else 'worst plant'
        kind = f"{'hard' if g['hard'] else 'soft'}, {where}"
        mark = ('✓' if g['met'] else '✗ missed') if g['hard'] else ''
        lines.append(
            f"| {g['name']} [{g['unit']}] | {kind} | {_limit_text(g)} | "
            f"{_fmt(b['value'])}{' ✗' if b['hard'] and not b['met'] else ''} | "
            f"{_fmt(g['value'])} | {mark} |"
        )
    tuned = data['params']
    base = data['baseline_params']
    lines += ['', '| \\|G_d\\| peak, worst over the stable plants [dB] | preset | tuner |',
              '|---|---|---|']
    for i, (b, t) in enumerate(zip(data['baseline_robust_peaks_db_max'],
                                   data['robust_peaks_db_max'])):
        lines.append(f'| resonance {i + 1} | {_fmt(b)} | {_fmt(t)} |')
    if data['baseline_unstable_plants'] or data['unstable_plants']:
        lines += ['', f"Unstable plants: preset {data['baseline_unstable_plants'] or 'none'}, "
                  f"tuned {data['unstable_plants'] or 'none'} (their peaks are left out)."]
    lines += ['', '| parameter | preset | tuner | search box |', '|---|---|---|---|']
    boxes = {}
    for c in data['tuned_parameters']:
        field, _, index = c['name'].partition('[')
        text = f"[{c['lower']:g}, {c['upper']:g}] {c['scale']}"
        entry = boxes.setdefault(field, {})
        entry.setdefault(text, []).append(index.rstrip(']'))
    boxes = {
        k: ['; '.join(f"{'[' + ','.join(i) + '] ' if i != [''] else ''}{t}"
                      for t, i in v.items())]
        for k, v in boxes.items()
    }
    for key in tuned:
        if key in boxes or tuned[key] != base[key]:
            lines.append(f'| {key} | {_short(base[key])} | {_short(tuned[key])} | '
                         f"{'; '.join(boxes.get(key, ['fixed']))} |")
    lines += ['', f'![convergence]({plot_name})', '']
    return '\n'.join(lines)


def _short(value):
    if isinstance(value, list):
        return '[' + ', '.join(f'{v:.4g}' for v in value) + ']'
    if isinstance(value, float):
        return f'{value:.5g}'
    return str(value)


def convergence_plot(data: dict, path):
    """Best score so far over the evaluations, stages marked; infeasible points shaded."""
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    hist = data['history']
    scores = np.asarray(hist['scores'], dtype=float)
    best = np.minimum.accumulate(scores)
    feasible = np.asarray(hist['feasible'], dtype=bool)
    x = np.arange(1, len(best) + 1)
    fig, ax = plt.subplots(figsize=(7.5, 4.0))
    ok = feasible & np.isfinite(scores)
    ax.plot(x[ok], scores[ok], '.', ms=2, color='0.7', label='feasible candidates')
    shown = best < INFEASIBLE_OFFSET
    ax.plot(x[shown], best[shown], '-', color='C0', lw=2, label='best so far')
    for name, start in hist['stages']:
        ax.axvline(start + 0.5, color='C3', lw=0.8, ls='--')
        ax.text(start + 1, 1.0, f' {name}', transform=ax.get_xaxis_transform(), va='top',
                fontsize=8, color='C3')
    if np.any(shown):
        lo, hi = np.min(best[shown]), np.max(best[shown])
        span = max(hi - lo, 1e-3)
        ax.set_ylim(lo - 0.1 * span, hi + 0.3 * span)
    first = int(np.argmax(shown)) + 1 if np.any(shown) else None
    if first and first > 1:
        ax.axvspan(0, first, color='C1', alpha=0.1, label='no feasible point yet')
    ax.set_xlabel('evaluation')
    ax.set_ylabel('soft objective (weighted worst peaks, dB)')
    ax.set_title(f"flexbalance tune {data['scheme']}")
    ax.legend(loc='lower left', fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


__all__ = ['convergence_plot', 'markdown', 'params_yaml', 'plant_config_parameters', 'ros_value',
           'write_outputs']
