"""
The report's process pools: one evaluates the rows, one their joint robustness and the figures.

Both use two worker processes by default (the machine has two cores), each with OpenBLAS on
one thread (:mod:`.blas`).  Workers report progress through a queue; a row whose evaluation
raises becomes an ``error`` entry instead of taking the report down.
"""

from __future__ import annotations

from concurrent.futures import as_completed, FIRST_COMPLETED, ProcessPoolExecutor, wait
import multiprocessing as mp
from pathlib import Path
import queue as queue_mod
from typing import Callable, Optional

from .blas import one_blas_thread_for_good, single_threaded_blas
from ..analysis.adaptive_robustness import robustness_figure
from ..analysis.performance import evaluate_scheme, EvaluationSettings
from ..schemes import scheme_class

# The figure functions of report.figures, the slowest first, and their files.
FIGURE_JOBS = (
    ('plot_bode_grid', 'bode_grid'),
    ('plot_bode', 'bode'),
    ('plot_robustness', 'robustness'),
    ('plot_step_impulse', 'step_impulse'),
    ('plot_impulse_effort', 'impulse_effort'),
    ('plot_pole_map', 'poles'),
)

ADAPTIVE_JOB = 'adaptive_robustness'  # the adaptive notch's comparison (analysis' figure)

_QUEUE = None  # a worker's progress queue
_FIGURE_ROWS: list = []  # the rows the figure workers inherit when forked
_ADAPTIVE = (None, None)  # the adaptive comparison they inherit, and its file name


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


def _slowest_first(item):
    """Order rows for the pool: the schemes that adapt online (the slowest rows) first."""
    index, (name, _) = item
    return not getattr(scheme_class(name), 'adapts_online', False), index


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

    Returns the results in the order of ``rows``; in the pool the slowest rows start first,
    so that the short ones fill its tail.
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
            for i, (name, preset) in sorted(enumerate(rows), key=_slowest_first)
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
    if fn_name == ADAPTIVE_JOB:
        robustness_figure(_ADAPTIVE[0], path)
        return fn_name
    from . import figures  # matplotlib: imported by the processes that draw

    getattr(figures, fn_name)(_FIGURE_ROWS, path)
    return fn_name


def _figure_jobs(rows, out_dir, files, adaptive_file):
    """Return the ``(function, path)`` of every figure of ``rows``, the slowest first."""
    jobs = [(fn, out_dir / files[key]) for fn, key in FIGURE_JOBS]
    if not any(r.get('identified') for r in rows):
        # nothing identified (fast mode): the per-scheme comparison would only repeat bode.png
        jobs = [j for j in jobs if j[0] != 'plot_bode_grid']
    if adaptive_file is not None:
        jobs.append((ADAPTIVE_JOB, out_dir / adaptive_file))
    return jobs


def joint_and_figures(rows, joint_jobs, out_dir, files, tick, workers=2, adaptive=None):
    """
    Run the joint robustness jobs and draw the figures of ``rows``, side by side.

    Parameters
    ----------
    rows : list of dict
        The evaluated rows (those with an ``error`` are not drawn).
    joint_jobs : list of tuple
        ``(function, *arguments)`` of each joint robustness to compute.
    out_dir : Path
        Where the figures go.
    files : dict
        Each figure key of :data:`FIGURE_JOBS` → its file name.
    tick : callable
        ``tick(k, n)`` after each of the ``n`` jobs, joint and figures.
    workers : int
        With more than one (and ``fork``), the jobs run in that many forked processes, which
        inherit the rows instead of receiving a pickled copy: the slowest figure first, then
        the joint jobs, then the other figures, so that the short ones fill the pool's tail.
    adaptive : tuple, optional
        ``(comparison, file name)``: the adaptive notch's comparison figure, drawn too.

    Returns
    -------
    tuple
        The joint jobs' results in their order, and ``{key: file name}`` of the figures drawn.

    """
    global _FIGURE_ROWS, _ADAPTIVE
    _FIGURE_ROWS = [r for r in rows if 'error' not in r]
    _ADAPTIVE = adaptive or (None, None)
    figures = _figure_jobs(_FIGURE_ROWS, Path(out_dir), files, _ADAPTIVE[1])
    n = len(joint_jobs) + len(figures)
    try:
        if workers > 1 and 'fork' in mp.get_all_start_methods():
            with ProcessPoolExecutor(
                max_workers=workers,
                mp_context=mp.get_context('fork'),
                initializer=one_blas_thread_for_good,
            ) as pool:
                futures = [pool.submit(_draw_figure, *job) for job in figures[:1]]
                joint = [pool.submit(*job) for job in joint_jobs]
                futures += joint + [pool.submit(_draw_figure, *job) for job in figures[1:]]
                for k, fut in enumerate(as_completed(futures)):
                    fut.result()
                    tick(k + 1, n)
                found = [f.result() for f in joint]
        else:
            found = []
            for k, job in enumerate(joint_jobs):
                found.append(job[0](*job[1:]))
                tick(k + 1, n)
            for k, job in enumerate(figures):
                _draw_figure(*job)
                tick(len(joint_jobs) + k + 1, n)
    finally:
        _FIGURE_ROWS, _ADAPTIVE = [], (None, None)
    names = {path.name for _, path in figures}
    return found, {k: v for k, v in files.items() if v in names}
