"""
The comparison report: every scheme through every scenario of SPEC §3, measured by §4.

:func:`build_report` evaluates each (scheme, preset) with
:func:`flexbalance.analysis.performance.evaluate_scheme` (two worker processes by default,
:mod:`.parallel`), then writes into the output directory, each file atomically:

* ``report.md`` — comparison tables for a control engineer (who wins what; :mod:`.markdown`);
* ``results.json`` — every measure, strict JSON (schema in docs/ANALYSIS.md);
* ``step_impulse.png``, ``bode.png``, ``bode_per_scheme.png``, ``robustness.png``,
  ``poles.png``, ``impulse_effort.png`` (:mod:`.figures`) and, in the full report with the
  adaptive notch, ``adaptive_robustness.png``.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
import time
from typing import Callable, Iterable, List, Optional, Sequence, Tuple

from .markdown import render_markdown
from .parallel import joint_and_figures, run_rows
from .progress import ProgressBar
from .tuning import default_tuning_dir, load_tuning_results
from ..analysis.adaptive_robustness import adaptive_comparison
from ..analysis.performance import BASELINE_LABEL, EvaluationSettings, versus_baseline
from ..analysis.requirements import requirements_table
from ..files import write_atomic, write_json_atomic
from ..schemes import scheme_class, scheme_names

FIGURES = {
    'step_impulse': 'step_impulse.png',
    'bode': 'bode.png',
    'bode_grid': 'bode_per_scheme.png',
    'robustness': 'robustness.png',
    'poles': 'poles.png',
    'impulse_effort': 'impulse_effort.png',
}
ADAPTIVE_FIGURE = 'adaptive_robustness.png'


# ---- which rows ---------------------------------------------------------------------------------
def scheme_rows(schemes: Optional[Iterable[str]] = None) -> List[Tuple[str, Optional[str]]]:
    """
    Return the (scheme, preset) pairs to evaluate, in registry order.

    ``schemes`` items are a scheme name (all its presets; a scheme without presets gives one
    row with preset None) or ``name/preset``.  ``None`` means every registered scheme.  The
    baseline ``pd_plus/aggressive`` is always included (the "versus aggressive PD+" columns
    need it from the same run).
    """
    def all_presets(name):
        cls = scheme_class(name)
        presets = list(cls.presets) or [cls.default_preset]
        if cls.default_preset is not None and cls.default_preset not in presets:
            presets.insert(0, cls.default_preset)
        return [(name, p) for p in presets]

    rows: List[Tuple[str, Optional[str]]] = []
    if schemes is None:
        for name in scheme_names():
            rows.extend(all_presets(name))
    else:
        for item in schemes:
            item = item.strip()
            if not item:
                continue
            if '/' in item:
                name, preset = item.split('/', 1)
                cls = scheme_class(name)
                if preset not in cls.presets:
                    raise ValueError(
                        f'schemes: {name} has no preset {preset!r}; valid: {sorted(cls.presets)}'
                    )
                rows.append((name, preset))
            else:
                rows.extend(all_presets(item))
    base = tuple(BASELINE_LABEL.split('/'))
    if base not in rows:
        rows.append(base)
    seen, out = set(), []
    for r in rows:
        if r not in seen:
            seen.add(r)
            out.append(r)
    return out


# ---- the report -------------------------------------------------------------------------------
def _joint_and_figures(evaluated, rows, joint, plant, adaptive, out_dir, bar, workers):
    """
    Add ``joint_robustness`` to every row that evaluated and draw the figures, in one pool.

    Return the figures written.  Without ``joint`` only the figures are drawn.
    """
    todo = [i for i, row in enumerate(evaluated) if 'error' not in row] if joint else []
    bar.update(0.92, 'joint robustness and figures' if todo else 'figures', force=True)
    found, written = joint_and_figures(
        evaluated,
        [(joint, rows[i][0], rows[i][1], plant) for i in todo],
        out_dir,
        FIGURES,
        lambda k, n: bar.update(0.92 + 0.07 * k / n, f'joint robustness, figures {k}/{n}',
                                force=True),
        workers=workers,
        adaptive=None if adaptive is None else (adaptive, ADAPTIVE_FIGURE),
    )
    for i, value in zip(todo, found):
        evaluated[i]['joint_robustness'] = value
    return written


def build_report(
    out_dir,
    schemes: Optional[Sequence[str]] = None,
    fast: bool = False,
    seed: int = 0,
    progress: bool = True,
    workers: int = 2,
    settings: Optional[EvaluationSettings] = None,
    plant=None,
    joint: Optional[Callable] = None,
) -> dict:
    """
    Evaluate the schemes and write ``report.md``, ``results.json`` and the figures.

    Parameters
    ----------
    out_dir : path
        Output directory (created if missing).
    schemes : sequence of str, optional
        Scheme names or ``name/preset`` items (default: every registered scheme and preset).
        ``pd_plus/aggressive`` is always added as the baseline.
    fast : bool
        Analytic frequency responses only (no sweeps or walking runs).
    seed : int
        IMU-noise seed.
    progress : bool
        Show a one-line progress bar on stderr.
    workers : int
        Worker processes (the machine has two cores).
    settings : EvaluationSettings, optional
        Overrides the scenario and identification settings (``fast`` still applies).
    plant : PlantParameters, optional
        Nominal plant (default nominal LOLA).
    joint : callable, optional
        ``joint(name, preset, plant) -> dict``: the joint robustness of one row (joint Monte
        Carlo, worst-case search, parametric margin over the ±20 % box; the command line
        passes :func:`flexbalance.tuning.joint.preset_robustness`).  Run for every row in
        ``workers`` processes; without it report §5 has no joint rows.

    Returns
    -------
    dict
        The content of ``results.json``.

    """
    t0 = time.perf_counter()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    settings = (settings or EvaluationSettings()).replace(fast=fast)
    rows = scheme_rows(schemes)
    bar = ProgressBar(enabled=progress)
    bar.update(0.0, f'{len(rows)} scheme rows, {"fast" if fast else "full"}', force=True)
    evaluated = run_rows(
        rows,
        settings,
        seed=seed,
        plant=plant,
        workers=workers,
        on_progress=lambda f, s: bar.update(0.92 * f, s),
    )
    # the adaptive scheme against the fixed notch and the best fixed scheme on the frequency
    # variants, from the rows above (the same adapted figures as the main table)
    adaptive = adaptive_comparison({r['label']: r for r in evaluated if 'error' not in r})
    written = _joint_and_figures(evaluated, rows, joint, plant, adaptive, out_dir, bar, workers)
    t_eval = time.perf_counter() - t0
    _compare_with_baseline(evaluated)
    results = _results(evaluated, settings, seed, t_eval, written, adaptive)
    _add_tuning_results(results, out_dir)
    results['meta']['wall_time_s'] = time.perf_counter() - t0
    write_json_atomic(out_dir / 'results.json', results)
    write_atomic(out_dir / 'report.md', render_markdown(results))
    results['meta']['wall_time_s'] = time.perf_counter() - t0
    bar.close(f'wrote {out_dir} in {results["meta"]["wall_time_s"]:.1f} s')
    return results


def _add_tuning_results(results, out_dir):
    """Add the stored `flexbalance tune` results (docs/TUNING.md), if any, to ``results``."""
    tuning_dir = default_tuning_dir(out_dir)
    if tuning_dir is not None and load_tuning_results(tuning_dir):
        results['tuning'] = {
            'dir': os.path.relpath(tuning_dir, out_dir),
            'schemes': load_tuning_results(tuning_dir),
        }


def _compare_with_baseline(evaluated):
    """Add ``versus_baseline`` to every row, if the baseline row ran."""
    baseline = next(
        (r for r in evaluated if r.get('label') == BASELINE_LABEL and 'error' not in r), None
    )
    for r in evaluated:
        if 'error' not in r and baseline is not None:
            r['versus_baseline'] = versus_baseline(r, baseline)
            r['at_least_as_good_as_baseline'] = all(
                v['at_least_as_good'] for v in r['versus_baseline'].values()
            )


def _results(evaluated, settings, seed, t_eval, figures, adaptive) -> dict:
    """Return the content of ``results.json`` (without the final wall time)."""
    results = {
        'meta': {
            'fast': settings.fast,
            'seed': seed,
            'baseline': BASELINE_LABEL,
            'rows': [r['label'] for r in evaluated],
            'settings': dataclasses.asdict(settings),
            'requirements': requirements_table(),
            'evaluation_wall_time_s': t_eval,
            'figures': figures,
        },
        'schemes': {
            r['label']: {k: v for k, v in r.items() if k != 'figure_data'} for r in evaluated
        },
    }
    if adaptive is not None:
        results['meta']['figures']['adaptive_robustness'] = ADAPTIVE_FIGURE
        results['adaptive_notch_robustness'] = adaptive
    return results
