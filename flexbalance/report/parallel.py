"""
The report's process pools: one evaluates the scheme rows, one draws the figures.

Both use two worker processes by default (the machine has two cores), each with OpenBLAS on
one thread (:mod:`.blas`).  Workers report progress through a queue; a row whose evaluation
raises becomes an ``error`` entry instead of taking the report down.
"""

from __future__ import annotations

from concurrent.futures import as_completed, FIRST_COMPLETED, ProcessPoolExecutor, wait
import multiprocessing as mp
import queue as queue_mod
from typing import Callable, Optional

from .blas import one_blas_thread_for_good, single_threaded_blas
from ..analysis.performance import evaluate_scheme, EvaluationSettings

# The figure functions of report.figures, the slowest first, and their files.
FIGURE_JOBS = (
    ('plot_bode', 'bode'),
    ('plot_step_impulse', 'step_impulse'),
    ('plot_bode_grid', 'bode_grid'),
    ('plot_robustness', 'robustness'),
    ('plot_pole_map', 'poles'),
    ('plot_impulse_effort', 'impulse_effort'),
)

_QUEUE = None  # a worker's progress queue
_FIGURE_ROWS: list = []  # the rows the figure workers inherit when forked


def row_label(name, preset):
    """Return the row label ``name/preset`` (``name`` without a preset)."""
    return f'{name}/{preset}' if preset else name


def evaluate_safely(name, preset, settings, seed, plant, progress):
    """Return :func:`evaluate_scheme` of one row, or an ``error`` entry if it raises."""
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
            'label': row_label(name, preset),
            'error': f'{type(exc).__name__}: {exc}',
            'requirements_met': False,
        }


def _init_worker(queue):
    global _QUEUE
    _QUEUE = queue
    one_blas_thread_for_good()  # the worker process ends with the pool


def _run_row(index, name, preset, settings, seed, plant):
    def progress(fraction, stage):
        if _QUEUE is not None:
            _QUEUE.put((index, fraction, stage))

    return index, evaluate_safely(name, preset, settings, seed, plant, progress)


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
                results[i] = evaluate_safely(
                    name, preset, settings, seed, plant, lambda f, s, i=i: report(i, f, s)
                )
                report(i, 1.0, f'{row_label(name, preset)}: done')
        return results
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


def _draw_figure(fn_name, path):
    from . import figures  # matplotlib: imported by the processes that draw

    getattr(figures, fn_name)(_FIGURE_ROWS, path)
    return fn_name


def write_figures(rows, out_dir, files, tick, workers=2):
    """
    Draw the figures of ``rows`` into ``out_dir``; return ``{key: file name}`` of those drawn.

    ``files`` maps each figure key of :data:`FIGURE_JOBS` to its file name; ``tick(k, n)``
    is called after each figure.  With ``workers`` > 1 (and ``fork``) they are drawn in
    that many forked processes, which inherit the rows instead of receiving a pickled copy.
    """
    global _FIGURE_ROWS
    _FIGURE_ROWS = [r for r in rows if 'error' not in r]
    jobs = [(fn, files[key]) for fn, key in FIGURE_JOBS]
    if not any(r.get('identified') for r in _FIGURE_ROWS):
        # nothing identified (fast mode): the per-scheme comparison would only repeat bode.png
        jobs = [j for j in jobs if j[0] != 'plot_bode_grid']
    try:
        if workers > 1 and 'fork' in mp.get_all_start_methods():
            with ProcessPoolExecutor(
                max_workers=workers,
                mp_context=mp.get_context('fork'),
                initializer=one_blas_thread_for_good,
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
    return {k: v for k, v in files.items() if v in names}
