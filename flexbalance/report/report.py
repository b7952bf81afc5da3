"""
The comparison report: every scheme through every scenario of SPEC §3, measured by §4.

:func:`build_report` evaluates each (scheme, preset) with
:func:`flexbalance.analysis.performance.evaluate_scheme` (two worker processes by default),
then writes into the output directory, each file atomically:

* ``report.md`` — comparison tables for a control engineer (who wins what);
* ``results.json`` — every measure, strict JSON (schema in docs/ANALYSIS.md);
* ``step_impulse.png``, ``bode.png``, ``bode_per_scheme.png``, ``robustness.png``,
  ``poles.png``, ``impulse_effort.png``.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
import sys
import time
from typing import Callable, Iterable, List, Optional, Sequence, Tuple

from .files import write_atomic, write_json_atomic
from .tuning import default_tuning_dir, load_tuning_results, tuning_section
from ..analysis.performance import (
    BASELINE_LABEL,
    evaluate_scheme,
    EvaluationSettings,
    REQUIREMENTS,
    versus_baseline,
)

FIGURES = {
    'step_impulse': 'step_impulse.png',
    'bode': 'bode.png',
    'bode_grid': 'bode_per_scheme.png',
    'robustness': 'robustness.png',
    'poles': 'poles.png',
    'impulse_effort': 'impulse_effort.png',
}


# ---- which rows ---------------------------------------------------------------------------------
def scheme_rows(schemes: Optional[Iterable[str]] = None) -> List[Tuple[str, Optional[str]]]:
    """
    The (scheme, preset) pairs to evaluate, in registry order.

    ``schemes`` items are a scheme name (all its presets; a scheme without presets gives one
    row with preset None) or ``name/preset``.  ``None`` means every registered scheme.  The
    baseline ``pd_plus/aggressive`` is always included (the "versus aggressive PD+" columns
    need it from the same run).
    """
    from ..schemes import scheme_class, scheme_names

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


def _label(name, preset):
    return f'{name}/{preset}' if preset else name


# ---- progress bar -------------------------------------------------------------------------------
class ProgressBar:
    """One line on ``stream`` (stderr) redrawn in place: bar, percent, elapsed time, stage."""

    def __init__(self, stream=None, width=28, enabled=True):
        self.stream = stream or sys.stderr
        self.width = width
        self.enabled = enabled
        self.start = time.perf_counter()
        self._last = 0.0
        self._shown = 0

    def update(self, fraction, text='', force=False):
        if not self.enabled:
            return
        now = time.perf_counter()
        if not force and now - self._last < 0.1:
            return
        self._last = now
        fraction = min(max(fraction, 0.0), 1.0)
        filled = int(round(self.width * fraction))
        line = (
            f'[{"#" * filled}{"." * (self.width - filled)}] {100 * fraction:5.1f} % '
            f'{now - self.start:6.1f} s  {text}'
        )[:110]
        pad = max(0, self._shown - len(line))
        self.stream.write('\r' + line + ' ' * pad)
        self.stream.flush()
        self._shown = len(line)

    def close(self, text='done'):
        if self.enabled:
            self.update(1.0, text, force=True)
            self.stream.write('\n')
            self.stream.flush()


# ---- running the rows -----------------------------------------------------------------------------
_QUEUE = None

_BLAS_SET = (
    'scipy_openblas_set_num_threads64_',
    'scipy_openblas_set_num_threads',
    'openblas_set_num_threads64_',
    'openblas_set_num_threads',
)
_BLAS_GET = (
    'scipy_openblas_get_num_threads64_',
    'scipy_openblas_get_num_threads',
    'openblas_get_num_threads64_',
    'openblas_get_num_threads',
)


def _openblas_libraries():
    """
    (library, setter, getter) of each OpenBLAS loaded in this process (numpy's and scipy's
    wheels bundle their own), found through /proc/self/maps; empty where that does not exist.
    """
    import ctypes

    try:
        with open('/proc/self/maps') as fh:
            paths = sorted(
                {
                    line.split()[-1]
                    for line in fh
                    if 'openblas' in line.lower() and line.split()[-1].startswith('/')
                }
            )
    except OSError:
        return []
    out = []
    for path in paths:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        setter = next((getattr(lib, n) for n in _BLAS_SET if hasattr(lib, n)), None)
        getter = next((getattr(lib, n) for n in _BLAS_GET if hasattr(lib, n)), None)
        if setter is not None and getter is not None:
            out.append((lib, setter, getter))
    return out


class single_threaded_blas:
    """
    Context manager: OpenBLAS on one thread, the previous thread counts restored on exit.

    The matrices here are at most ~30×30: BLAS threads only add overhead, and with two worker
    processes on two cores their spinning made the report three times slower (measured:
    fast report 30.7 s → 9.4 s of evaluation with one BLAS thread).
    """

    def __enter__(self):
        import ctypes

        self._saved = []
        for _lib, setter, getter in _openblas_libraries():
            try:
                self._saved.append((setter, int(getter())))
                setter(ctypes.c_int(1))
            except Exception:  # an unexpected OpenBLAS build: leave it as it is
                pass
        return self

    def __exit__(self, *exc):
        import ctypes

        for setter, n in self._saved:
            try:
                setter(ctypes.c_int(n))
            except Exception:
                pass
        return False


def _init_worker(queue):
    global _QUEUE
    _QUEUE = queue
    single_threaded_blas().__enter__()  # the worker process ends with the pool


def _run_row(index, name, preset, settings, seed, plant):
    def progress(fraction, stage):
        if _QUEUE is not None:
            _QUEUE.put((index, fraction, stage))

    return index, _evaluate_safely(name, preset, settings, seed, plant, progress)


def _evaluate_safely(name, preset, settings, seed, plant, progress):
    try:
        return evaluate_scheme(
            name,
            preset,
            plant=plant,
            settings=settings,
            seed=seed,
            progress=progress,
            keep_series=True,
        )
    except Exception as exc:  # a broken scheme must not take the whole report down
        return {
            'scheme': name,
            'preset': preset,
            'label': _label(name, preset),
            'error': f'{type(exc).__name__}: {exc}',
            'requirements_met': False,
        }


def run_rows(
    rows,
    settings: EvaluationSettings,
    seed=0,
    plant=None,
    workers=2,
    on_progress: Optional[Callable[[float, str], None]] = None,
) -> list:
    """
    Evaluate every (scheme, preset) of ``rows``; ``workers`` > 1 uses that many processes.

    Returns the results in the order of ``rows``.
    """
    n = len(rows)
    fractions = [0.0] * n
    results: list = [None] * n

    def report(i, frac, stage):
        fractions[i] = frac
        if on_progress is not None:
            on_progress(sum(fractions) / n, stage)

    if workers <= 1 or n == 1:
        with single_threaded_blas():
            for i, (name, preset) in enumerate(rows):
                results[i] = _evaluate_safely(
                    name, preset, settings, seed, plant, lambda f, s, i=i: report(i, f, s)
                )
                report(i, 1.0, f'{_label(name, preset)}: done')
        return results

    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    import multiprocessing as mp
    import queue as queue_mod

    ctx = mp.get_context('fork' if 'fork' in mp.get_all_start_methods() else 'spawn')
    q = ctx.Queue()
    with ProcessPoolExecutor(
        max_workers=min(workers, n), mp_context=ctx, initializer=_init_worker, initargs=(q,)
    ) as pool:
        pending = {
            pool.submit(_run_row, i, name, preset, settings, seed, plant)
            for i, (name, preset) in enumerate(rows)
        }
        while pending:
            done, pending = wait(pending, timeout=0.1, return_when=FIRST_COMPLETED)
            while True:
                try:
                    i, frac, stage = q.get_nowait()
                except queue_mod.Empty:
                    break
                report(i, frac, stage)
            for fut in done:
                i, res = fut.result()
                results[i] = res
                report(i, 1.0, f'{res["label"]}: done')
    return results


# ---- the report -------------------------------------------------------------------------------
def build_report(
    out_dir,
    schemes: Optional[Sequence[str]] = None,
    fast: bool = False,
    seed: int = 0,
    progress: bool = True,
    workers: int = 2,
    settings: Optional[EvaluationSettings] = None,
    plant=None,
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
    t_eval = time.perf_counter() - t0

    baseline = next(
        (r for r in evaluated if r.get('label') == BASELINE_LABEL and 'error' not in r), None
    )
    for r in evaluated:
        if 'error' not in r and baseline is not None:
            r['versus_baseline'] = versus_baseline(r, baseline)
            r['at_least_as_good_as_baseline'] = all(
                v['at_least_as_good'] for v in r['versus_baseline'].values()
            )

    adaptive = None
    if not fast and any(name == 'pd_adaptive_notch' for name, _ in rows):
        # the adaptive scheme retunes per plant: compare it with the fixed notch after it has
        # converged on each ±20 % frequency variant (docs/ADAPTIVE_NOTCH.md)
        from ..estimation.robustness_adaptive import adaptive_robustness, robustness_figure

        bar.update(0.90, 'adaptive notch on the frequency variants', force=True)
        adaptive = adaptive_robustness(plant=plant, seed=seed)
        robustness_figure(adaptive, out_dir / 'adaptive_robustness.png')

    bar.update(0.93, 'figures', force=True)
    written = _write_figures(
        evaluated,
        out_dir,
        lambda k, n: bar.update(0.93 + 0.06 * k / n, f'figures {k}/{n}', force=True),
        workers=workers,
    )
    results = {
        'meta': {
            'fast': fast,
            'seed': seed,
            'baseline': BASELINE_LABEL,
            'rows': [r['label'] for r in evaluated],
            'settings': _settings_dict(settings),
            'requirements': {k: {'op': op, 'limit': lim} for k, (op, lim) in REQUIREMENTS.items()},
            'evaluation_wall_time_s': t_eval,
            'figures': written,
        },
        'schemes': {
            r['label']: {k: v for k, v in r.items() if k != 'figure_data'} for r in evaluated
        },
    }
    if adaptive is not None:
        results['meta']['figures']['adaptive_robustness'] = 'adaptive_robustness.png'
        results['adaptive_notch_robustness'] = dict(
            adaptive.as_dict(), markdown=adaptive.markdown()
        )
    tuning_dir = default_tuning_dir(out_dir)  # `flexbalance tune` results, docs/TUNING.md
    if tuning_dir is not None and load_tuning_results(tuning_dir):
        results['tuning'] = {
            'dir': os.path.relpath(tuning_dir, out_dir),
            'schemes': load_tuning_results(tuning_dir),
        }
    results['meta']['wall_time_s'] = time.perf_counter() - t0
    write_json_atomic(out_dir / 'results.json', results)
    write_atomic(out_dir / 'report.md', render_markdown(results))
    results['meta']['wall_time_s'] = time.perf_counter() - t0
    bar.close(f'wrote {out_dir} in {results["meta"]["wall_time_s"]:.1f} s')
    return results


def _settings_dict(settings: EvaluationSettings) -> dict:
    import dataclasses

    return dataclasses.asdict(settings)


_FIGURE_ROWS: list = []


def _blas_one_thread():
    single_threaded_blas().__enter__()


def _draw_figure(fn_name, path):
    from . import figures

    getattr(figures, fn_name)(_FIGURE_ROWS, path)
    return fn_name


def _write_figures(rows, out_dir, tick, workers=2):
    """
    Draw the figures.

    In ``workers`` forked processes when there are several (they inherit the rows instead of
    receiving a pickled copy).
    """
    global _FIGURE_ROWS
    import multiprocessing as mp

    _FIGURE_ROWS = [r for r in rows if 'error' not in r]
    jobs = [  # the slowest first
        ('plot_bode', FIGURES['bode']),
        ('plot_step_impulse', FIGURES['step_impulse']),
        ('plot_bode_grid', FIGURES['bode_grid']),
        ('plot_robustness', FIGURES['robustness']),
        ('plot_pole_map', FIGURES['poles']),
        ('plot_impulse_effort', FIGURES['impulse_effort']),
    ]
    if not any(r.get('identified') for r in _FIGURE_ROWS):
        # nothing identified (fast mode): the per-scheme comparison would only repeat bode.png
        jobs = [j for j in jobs if j[0] != 'plot_bode_grid']
    try:
        if workers > 1 and 'fork' in mp.get_all_start_methods():
            from concurrent.futures import as_completed, ProcessPoolExecutor

            with ProcessPoolExecutor(
                max_workers=workers,
                mp_context=mp.get_context('fork'),
                initializer=_blas_one_thread,
            ) as pool:
                futures = [pool.submit(_draw_figure, fn, out_dir / name) for fn, name in jobs]
                for k, fut in enumerate(as_completed(futures)):
                    fut.result()
                    tick(k + 1, len(jobs))
        else:
            for k, (fn, name) in enumerate(jobs):
                _draw_figure(fn, out_dir / name)
                tick(k + 1, len(jobs))
    finally:
        _FIGURE_ROWS = []
    names = {name for _, name in jobs}
    return {k: v for k, v in FIGURES.items() if v in names}


# ---- markdown -----------------------------------------------------------------------------------
def _f(v, fmt='{:.3g}', none='—'):
    if v is None:
        return none
    if isinstance(v, float) and math.isinf(v):
        return '∞'
    if isinstance(v, float) and math.isnan(v):
        return none
    return fmt.format(v)


def _mark(ok):
    return '✓' if ok else '✗'


def render_markdown(results: dict) -> str:
    """``report.md`` from the content of ``results.json``."""
    meta = results['meta']
    rows = list(results['schemes'].values())
    good = [r for r in rows if 'error' not in r]
    base = results['schemes'].get(meta['baseline'])
    fast = meta['fast']
    L = []
    add = L.append
    add('# flexbalance — comparison of balance-control schemes\n')
    add(
        f'Plant: nominal LOLA, frontal plane (SPEC §1.6). IMU: '
        f'{"ideal" if meta["settings"]["ideal_sensor"] else "noisy and quantised (SPEC §1.5)"}, '
        f'seed {meta["seed"]}. Mode: **{"fast (analytic frequency responses)" if fast else "full (identified from sweeps)"}**. '
        f'Wall time {meta["wall_time_s"]:.1f} s.\n'
    )
    add(
        'Time-domain measures on the ideal IMU angle φ_m; ω_c and the resonance peaks of G_d '
        + (
            'from the analytic linearised closed loop (fast mode).'
            if fast
            else 'identified with the H1 estimator from the sweeps (measured φ_m), cross-checked '
            'against the analytic closed loop below.'
        )
        + ' Methods and settings: docs/ANALYSIS.md.\n'
    )
    req = meta['requirements']
    add(
        'Requirements (SPEC §4): '
        + ', '.join(f'{_measure_name(k)} {v["op"]} {v["limit"]:g}' for k, v in req.items())
        + '.\n'
    )

    # 1. main table
    add('## 1. Requirements\n')
    add(
        '| scheme | stable | T_5% [s] | Δh [%] | φ_i,max [°] | φ_i,min [°] | ω_c [Hz] | '
        '\\|G_d\\| peak 1 [dB] | peak 2 [dB] | peak 3 [dB] | all met |'
    )
    add('|---|---|---|---|---|---|---|---|---|---|---|')
    for r in rows:
        if 'error' in r:
            add(f'| {r["label"]} | error: {r["error"]} |  |  |  |  |  |  |  |  | ✗ |')
            continue
        rq = r['requirements']
        cells = []
        for key, fmt in (
            ('settling_time_s', '{:.3f}'),
            ('overshoot_pct', '{:.1f}'),
            ('impulse_max_deg', '{:.3f}'),
            ('impulse_min_deg', '{:.3f}'),
            ('bandwidth_hz', '{:.3f}'),
        ):
            cells.append(f'{_f(r.get(key), fmt)} {_mark(rq[key]["met"])}')
        peaks = r.get('resonance_peaks_db') or [None] * 3
        cells += [_f(p, '{:.1f}') + _peak_flags(r, i) for i, p in enumerate(peaks)]
        add(
            f'| {r["label"]} | {"yes" if r["stable"] else "**NO**"} | '
            + ' | '.join(cells)
            + f' | **{"yes" if r["requirements_met"] else "no"}** |'
        )
    add('')
    add(
        '✓/✗: requirement met or not. † identified peak differs from the analytic one by more '
        'than 1.5 dB (see §4); ‡ coherence at the peak below the threshold. An unstable scheme '
        'is not identified (its frequency-domain cells are empty).\n'
    )

    # 2. versus baseline
    if base is not None and 'error' not in base:
        add(f'## 2. Versus aggressive PD+ ({meta["baseline"]}) measured in the same run\n')
        add(
            'Difference to the baseline (scheme − baseline); ✓ = at least as good. '
            'Peaks: negative dB = less vibration.\n'
        )
        add(
            '| scheme | ΔT_5% [s] | ΔΔh [%-pts] | Δφ_i,max [°] | Δφ_i,min [°] | Δω_c [Hz] | '
            'Δpeak 1 [dB] | Δpeak 2 [dB] | Δpeak 3 [dB] | as good everywhere |'
        )
        add('|---|---|---|---|---|---|---|---|---|---|')
        keys = [
            'settling_time_s',
            'overshoot_pct',
            'impulse_max_deg',
            'impulse_min_deg',
            'bandwidth_hz',
            'resonance_peak_1_db',
            'resonance_peak_2_db',
            'resonance_peak_3_db',
        ]
        for r in good:
            vb = r.get('versus_baseline') or {}
            cells = []
            for k in keys:
                e = vb.get(k)
                cells.append(
                    '—'
                    if e is None
                    else f'{_f(e["difference"], "{:+.3g}")} {_mark(e["at_least_as_good"])}'
                )
            add(
                f'| {r["label"]} | '
                + ' | '.join(cells)
                + f' | {"**yes**" if r.get("at_least_as_good_as_baseline") else "no"} |'
            )
        add('')

    # 3. who wins what
    add('## 3. Who wins what\n')
    add('Best stable scheme per measure (ties listed).\n')
    add('| measure | best | value | baseline |')
    add('|---|---|---|---|')
    stable_rows = [r for r in good if r['stable']]
    criteria = [
        ('settling_time_s', 'T_5% [s]', min),
        ('overshoot_pct', 'Δh [%]', min),
        ('impulse_max_deg', 'φ_i,max [°]', min),
        ('impulse_min_deg', 'φ_i,min [°] (closest to 0)', max),
        ('bandwidth_hz', 'ω_c [Hz]', max),
    ]
    for i in range(3):
        criteria.append((('resonance_peaks_db', i), f'\\|G_d\\| peak {i + 1} [dB]', min))
        criteria.append((('robust_peaks_db_max', i), f'robust max peak {i + 1} [dB]', min))
    criteria += [
        (('walking_rmse', 'phi_m_deg'), 'walking RMSE φ_m [°]', min),
        (('walking_rmse', 'a_m_m_s2'), 'walking RMSE a_m [m/s²]', min),
        ('effort_rms_nm', 'impulse effort RMS [N·m]', min),
    ]
    for key, name, pick in criteria:
        vals = [(r['label'], _get(r, key)) for r in stable_rows]
        vals = [(l, v) for l, v in vals if v is not None and math.isfinite(v)]
        if not vals:
            continue
        best = pick(v for _, v in vals)
        winners = [l for l, v in vals if abs(v - best) <= 1e-9 * max(1.0, abs(best))]
        add(
            f'| {name} | {", ".join(winners)} | {_f(best, "{:.4g}")} | '
            f'{_f(_get(base, key) if base else None, "{:.4g}")} |'
        )
    add('')

    # 4. identified vs analytic
    add('## 4. Identified versus analytic\n')
    if fast:
        add('Fast mode: no identification was run; all frequency-domain values are analytic.\n')
    else:
        add(
            f'Identified: H1 estimate from the sweeps on the measured IMU angle; coherence threshold '
            f'{_f(next((r.get("coherence_min") for r in good if r.get("coherence_min")), None), "{:g}")} '
            '(bins below it are masked in the figures and listed here).\n'
        )
    add(
        '| scheme | ω_c id [Hz] | ω_c analytic [Hz] | peak 1 id / an [dB] | peak 2 id / an [dB] | '
        'peak 3 id / an [dB] | γ² at peaks | agree | low-coherence bands of G_d [Hz] |'
    )
    add('|---|---|---|---|---|---|---|---|---|')
    for r in good:
        pid = r.get('resonance_peaks_db') or [None] * 3
        pan = r.get('resonance_peaks_db_analytic') or [None] * 3
        coh = r.get('resonance_peaks_coherence') or []
        bands = (r.get('low_coherence_bands_hz') or {}).get('G_d') or []
        bands_s = ', '.join(f'{a:.2f}–{b:.2f}' if b > a else f'{a:.2f}' for a, b in bands[:8])
        if len(bands) > 8:
            bands_s += f', … ({len(bands)} ranges)'
        add(
            f'| {r["label"]} | {_f(r.get("bandwidth_hz") if r.get("identified") else None, "{:.3f}")} | '
            f'{_f(r.get("bandwidth_hz_analytic"), "{:.3f}")} | '
            + ' | '.join(
                f'{_f(a if r.get("identified") else None, "{:.1f}")} / {_f(b, "{:.1f}")}'
                for a, b in zip(pid, pan)
            )
            + f' | {", ".join(_f(c, "{:.2f}") for c in coh) or "—"} | {_agree_text(r)} | {bands_s or "—"} |'
        )
    add('')
    if not fast:
        add(
            'agree: identified within 5 % (ω_c) and 1.5 dB (peaks) of the analytic closed loop. '
            'Where not, the identification is the less trustworthy of the two: a peak narrower '
            'than the 0.05 Hz resolution (a nearly undamped mode rings longer than the chirp '
            'dwells), noise-driven low-frequency wander of the angle, or saturation during a '
            'sweep. "Analytic" is the scheme\'s linearisation (`Scheme.linear_form`); for a '
            'scheme that adapts while running it describes the initial state only, and the '
            'identified response is the one to believe.\n'
        )

    # 5. robustness
    add('## 5. Robustness: ±20 % plant variants, nominal design\n')
    add(
        'Variants: all six structural frequencies; the first resonance/anti-resonance pair; all '
        'damping ratios; l; I_CoG — each −20 % and +20 % (plus nominal = 11 plants). Range '
        '[min, max] of the G_d peak near each resonance over the stable variants '
        f'({"analytic" if fast else "identified from one vectorised sweep of all 11 plants; analytic max in brackets"}).\n'
    )
    add(
        '| scheme | peak 1 range [dB] | peak 2 range [dB] | peak 3 range [dB] | max 1 / 2 / 3 [dB] | unstable variants |'
    )
    add('|---|---|---|---|---|---|')
    for r in good:
        rng = r.get('robust_peaks_db_range') or [[None, None]] * 3
        mx = r.get('robust_peaks_db_max') or [None] * 3
        mxa = r.get('robust_peaks_db_max_analytic') or [None] * 3
        cells = [f'[{_f(a, "{:.1f}")}, {_f(b, "{:.1f}")}]' for a, b in rng]
        agree = ((r.get('identified_vs_analytic') or {}).get('robust_max_agree')) or [True] * 3
        maxes = ' / '.join(
            f'{_f(m, "{:.1f}")}'
            + ('' if fast else f' ({_f(ma, "{:.1f}")})')
            + ('' if ok else ' †')
            for m, ma, ok in zip(mx, mxa, agree)
        )
        unstable = ', '.join(r.get('unstable_variants') or []) or 'none'
        add(f'| {r["label"]} | ' + ' | '.join(cells) + f' | {maxes} | {unstable} |')
    add('')
    if not fast:
        add(
            "† identified and analytic maximum differ by more than 1.5 dB: the worst variant's "
            'mode is nearly undamped, its peak narrower than the frequency resolution; the '
            'analytic value is the one to trust there.\n'
        )

    # 6. walking and effort
    add('## 6. Walking-like load and control effort\n')
    add(
        'Walking-like: frontal sway torque at half the step frequency, alternating heel-strike '
        'pulses at each step and band-limited noise (docs/ANALYSIS.md); RMSE of each ideal IMU '
        'signal about its reference after the start-up transient. Impulse effort: request u '
        'during and after the 280 N·m × 50 ms impulse.\n'
    )
    add(
        '| scheme | walking RMSE φ_m [°] | RMSE φ̇_m [°/s] | RMSE a_m [m/s²] | walking u RMS [N·m] | '
        'impulse u peak [N·m] | impulse u RMS [N·m] | saturated [s] |'
    )
    add('|---|---|---|---|---|---|---|---|')
    for r in good:
        w = r.get('walking_rmse') or {}
        add(
            f'| {r["label"]} | {_f(w.get("phi_m_deg"), "{:.4f}")} | {_f(w.get("dphi_m_deg_s"), "{:.3f}")} | '
            f'{_f(w.get("a_m_m_s2"), "{:.4f}")} | {_f(w.get("u_rms_nm"), "{:.2f}")} | '
            f'{_f(r.get("effort_peak_nm"), "{:.1f}")} | {_f(r.get("effort_rms_nm"), "{:.2f}")} | '
            f'{_f(r.get("saturation_time_s"), "{:.3f}")} |'
        )
    add('')

    adaptive = results.get('adaptive_notch_robustness')
    if adaptive:
        add('## 6b. Adaptive notch versus fixed notch on the ±20 % frequency variants\n')
        add(
            'The adaptive scheme keeps re-designing itself, so its robustness is measured after it '
            'has converged on each variant (60 s noisy closed loop with a 3 N·m RMS broadband '
            'disturbance), from its linear form at the converged estimate; the fixed notch keeps '
            'its nominal design (docs/ADAPTIVE_NOTCH.md).\n'
        )
        add(adaptive['markdown'] + '\n')
    if results.get('tuning'):
        tuned = results['tuning']
        add(tuning_section(tuned['schemes'], '6c. Tuner versus hand-tuned presets',
                           base_path=tuned['dir']))
    add('## 7. Figures\n')
    captions = {
        'step_impulse': 'Step and impulse responses (ideal IMU angle and rate) with the requirement limits.',
        'bode': 'Bode magnitude of G_r and G_d: analytic lines, identified dots (valid bins only), resonance zoom and coherence.',
        'bode_grid': 'G_d of each scheme on its own: analytic line, identified dots, low-coherence bins grey.',
        'robustness': 'G_d peak range per resonance over the ±20 % plant variants (nominal marked).',
        'poles': 'Closed-loop eigenvalues in the z-plane, and a zoom near z = 1.',
        'impulse_effort': 'Torque request and delivered torque during the impulse.',
        'adaptive_robustness': 'First-resonance peak of the fixed and the adaptive notch on each '
        '±20 % frequency variant, after the adaptive one has converged.',
    }
    for key, fname in meta['figures'].items():
        add(f'![{captions.get(key, key)}]({fname})\n')
        add(f'*{captions.get(key, key)}*\n')
    errors = [r for r in rows if 'error' in r]
    if errors:
        add('## Errors\n')
        for r in errors:
            add(f'- {r["label"]}: {r["error"]}')
        add('')
    return '\n'.join(L) + '\n'


def _peak_flags(r, i):
    if not r.get('identified'):
        return ''
    flags = ''
    agree = (r.get('identified_vs_analytic') or {}).get('peaks_agree')
    if agree is not None and not agree[i]:
        flags += ' †'
    valid = r.get('resonance_peaks_valid')
    if valid is not None and not valid[i]:
        flags += ' ‡'
    return flags


def _agree_text(r):
    a = r.get('identified_vs_analytic')
    if not a:
        return '—'
    bad = []
    if not a['bandwidth_agrees']:
        d = a['bandwidth_relative_difference']
        bad.append(f'ω_c {_f(None if d is None else 100 * d, "{:+.1f}")} %')
    for i, (ok, d) in enumerate(zip(a['peaks_agree'], a['peaks_db_difference'])):
        if not ok:
            bad.append(f'peak {i + 1} {_f(d, "{:+.1f}")} dB')
    return '✓' if not bad else '⚠ ' + ', '.join(bad)


def _get(r, key):
    if r is None:
        return None
    if isinstance(key, tuple):
        v = r.get(key[0])
        if v is None:
            return None
        v = v[key[1]] if isinstance(v, list) else v.get(key[1])
        return v
    return r.get(key)


def _measure_name(key):
    return {
        'settling_time_s': 'T_5% [s]',
        'overshoot_pct': 'Δh [%]',
        'impulse_min_deg': 'φ_i,min [°]',
        'impulse_max_deg': 'φ_i,max [°]',
        'bandwidth_hz': 'ω_c [Hz]',
    }.get(key, key)
