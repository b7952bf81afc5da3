"""
Report section: each scheme's hand-tuned preset next to the result of ``flexbalance tune``.

The tuner's results are files (``<dir>/<scheme>/tune.json``, as ``flexbalance tune --out
<dir>/<scheme>`` writes them); the package ships the runs of ``make presets`` (the schemes'
``robust`` presets, :mod:`flexbalance.schemes.shipped`), so a checkout and an install read the
same files.  This module only reads and renders them: figures are the verified ones
(nonlinear simulator; peaks identified from sweeps unless the run was ``--fast``).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Dict, Optional

IMPROVEMENT_GOAL_DB = 2.0  # the tuner's goal: the worst first peak ≥ 2 dB below the hand preset


def default_tuning_dir(out_dir=None) -> Optional[Path]:
    """
    Return the directory of the tuner results, or None.

    ``<out_dir>/tuning`` if it exists, else the shipped presets' directory.
    """
    from ..schemes.shipped import PRESETS_DIR

    candidates = []
    if out_dir is not None:
        candidates.append(Path(out_dir) / 'tuning')
    candidates.append(PRESETS_DIR)
    return next((c for c in candidates if c.is_dir()), None)


def load_tuning_results(directory) -> Dict[str, dict]:
    """Read ``<directory>/*/tune.json``: scheme → content, in the registry's order."""
    if directory is None or not Path(directory).is_dir():
        return {}
    from ..schemes import scheme_names

    found = {}
    for path in sorted(Path(directory).glob('*/tune.json')):
        try:
            data = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError):
            continue  # a half-written or foreign file is not a result
        if isinstance(data, dict) and 'scheme' in data:
            data['_dir'] = path.parent.name
            found[data['scheme']] = data
    order = {name: i for i, name in enumerate(scheme_names())}
    return dict(sorted(found.items(), key=lambda kv: order.get(kv[0], len(order))))


def _db(v):
    return '—' if v is None or not math.isfinite(v) else f'{v:.2f}'


def _s(v):
    return '—' if v is None else f'{v:.2f}'


def _hard_missed(goals):
    return [g['name'] for g in goals if g['hard'] and not g['met']]


def tuning_section(results: Dict[str, dict], title: str = 'Tuner versus hand-tuned presets',
                   level: str = '##', base_path: str = 'tuning') -> str:
    """
    Markdown: per scheme, the preset and the tuned parameters on the same verified goals.

    Parameters
    ----------
    results : dict
        From :func:`load_tuning_results`.
    title, level : str
        The section heading and its level.
    base_path : str
        Link prefix of each scheme's ``tune.md``.

    """
    if not results:
        return ''
    lines = [
        f'{level} {title}\n',
        "Each row: the scheme's hand-tuned preset and the result of `flexbalance tune SCHEME` "
        '(the shipped `robust` preset; `make presets`) with the default goals '
        '(config/tune_goals.yaml: SPEC §4 on the nominal plant, stability and a disk margin on '
        'every plant as hard goals; the worst |G_d| peaks over the plants minimised) on the '
        'robust plant set (the ten ±20 % corners, joint draws over the ±20 % box of seven '
        'groups and the worst plants a worst-case search found), both verified on the '
        'nonlinear, noisy, saturating simulator. Peaks: worst over the stable plants of the '
        'set, dB; Δ1 = tuned − preset (negative: less vibration); s: parametric margin (the '
        'box ±s·20 % holds no unstable plant the search finds). Method: docs/TUNING.md.\n',
        '| scheme | preset | preset misses | tuned misses | worst peak 1 preset → tuned | Δ1 '
        '[dB] | peak 2 | peak 3 | unstable plants (preset / tuned) | s preset → tuned '
        '| evaluations | wall [s] | details |',
        '|---|---|---|---|---|---|---|---|---|---|---|---|---|',
    ]
    better = 0
    for name, d in results.items():
        before, after = d['baseline_robust_peaks_db_max'], d['robust_peaks_db_max']
        delta = (after[0] - before[0]) if None not in (after[0], before[0]) else None
        if delta is not None and delta <= -IMPROVEMENT_GOAL_DB:
            better += 1
        miss_b = ', '.join(_hard_missed(d['baseline_goals'])) or '—'
        miss_t = ', '.join(_hard_missed(d['goals'])) or '—'
        unstable = (f"{len(d.get('baseline_unstable_plants', []))} / "
                    f"{len(d.get('unstable_plants', []))}")
        lines.append(
            f"| {name} | {d.get('baseline_preset')} | {miss_b} | {miss_t} | "
            f'{_db(before[0])} → {_db(after[0])} | {_db(delta) if delta is not None else "—"} | '
            f'{_db(before[1])} → {_db(after[1])} | {_db(before[2])} → {_db(after[2])} | '
            f"{unstable} | {_s(d.get('baseline_parametric_margin'))} → "
            f"{_s(d.get('parametric_margin'))} | {d['evaluations']} | {d['wall_time_s']:.0f} | "
            f"[tune.md]({base_path}/{d.get('_dir', name)}/tune.md) |"
        )
    lines += [
        '',
        f'Worst first peak ≥ {IMPROVEMENT_GOAL_DB:g} dB below the preset: {better} of '
        f'{len(results)}.',
        '',
    ]
    return '\n'.join(lines)


def main(argv=None) -> int:
    """Write ``<dir>/README.md``: the section for the results under ``<dir>``."""
    import argparse

    from ..files import write_atomic

    parser = argparse.ArgumentParser(description='render the tuner-versus-presets table')
    parser.add_argument('directory', help='directory with <scheme>/tune.json results')
    parser.add_argument('--title', default='Tuner versus hand-tuned presets')
    args = parser.parse_args(argv)
    results = load_tuning_results(args.directory)
    if not results:
        print(f'{args.directory}: no <scheme>/tune.json found')
        return 1
    text = tuning_section(results, args.title, level='#', base_path='.')
    write_atomic(Path(args.directory) / 'README.md', text)
    print(f'wrote {Path(args.directory) / "README.md"} ({len(results)} schemes)')
    return 0


__all__ = ['default_tuning_dir', 'load_tuning_results', 'main', 'tuning_section']


if __name__ == '__main__':
    raise SystemExit(main())
