"""
Robustness of the self-tuning schemes after convergence (SPEC §4.3, §6.5).

A scheme that re-designs itself while running (``adapts_online``: pd_adaptive_notch*) is not
judged at its initial ("frozen") design: on every plant variant its noisy closed loop runs for
``CONVERGENCE_TIME_S`` with the IMU errors of SPEC §1.5 and a white disturbance torque of
``EXCITATION_RMS`` (the broadband part of the walking-like scenario), each variant with its
own copy of the scheme; then the analytic ``G_d`` peaks of the linear loop at the design it has
reached (``linear_form()``) are its *adapted* robustness figures.

* :func:`adapted_robust_peaks` — that run and the peaks, per variant;
* :func:`apply_adapted_robustness` — puts them into a result of
  :func:`~flexbalance.analysis.performance.evaluate_scheme` (the main robustness columns then
  hold the adapted figures, the frozen ones stay beside them under ``*_frozen``);
* :func:`adaptive_comparison` — the adaptive scheme against the fixed notch and the best fixed
  scheme (pd_notch_daf/tuned) on the ±20 % frequency and first-pair variants, built from the
  evaluated rows, so that it and the main table show the same figures;
* :func:`robustness_figure` — its bar chart.
"""

from __future__ import annotations

import copy
import math
from typing import Dict, List, Optional

import numpy as np

from .closed_loop import closed_loop
from .frequency_response import analytic_peaks, resonance_bands
from .robustness import summarise
from ..simulation.simulator import simulate

CONVERGENCE_TIME_S = 30.0  # stated: every mode within 2 % of its resonance, or marked
# unconfirmed with a wide notch, after this time (tests: test/test_adaptive_notch.py)
EXCITATION_RMS = 3.0  # N·m, white disturbance torque during the convergence run
SEED_OFFSET = 5  # the convergence run's seed is the evaluation seed plus this (0–4 are taken)
FREQUENCY_VARIANTS = ('frequencies-20%', 'frequencies+20%', 'first_pair-20%', 'first_pair+20%')
FIXED_LABEL = 'pd_notch/tuned'
BEST_FIXED_LABEL = 'pd_notch_daf/tuned'  # the best fixed scheme on those variants
ADAPTIVE_LABEL = 'pd_adaptive_notch/tuned'


def _peaks_db(scheme, plant) -> List[float]:
    cl = closed_loop(scheme, plant)
    if not cl.is_stable:
        return [math.nan] * 3
    return [p.magnitude_db for p in analytic_peaks(cl, resonance_bands(plant))]


def adapted_robust_peaks(
    scheme,
    variants: Dict[str, object],
    seed: int = 0,
    duration: float = CONVERGENCE_TIME_S,
    excitation_rms: float = EXCITATION_RMS,
) -> dict:
    """
    Run ``scheme`` (a fresh adaptive scheme) on every variant and measure it where it ends.

    Parameters
    ----------
    scheme : Scheme
        Adaptive scheme at its initial design (it runs a batch: one copy per variant).
    variants : dict
        Variant name → PlantParameters.
    seed : int
        Seed of the IMU noise and of the disturbance.
    duration : float
        Convergence run, s.
    excitation_rms : float
        RMS of the white disturbance torque, N·m.

    Returns
    -------
    dict
        ``summary`` (RobustnessSummary of the adapted peaks, dB), ``states`` (variant →
        ``estimates_hz``, ``confident``, ``wide``, ``notch_hz``, ``true_hz``, ``error_pct``)
        and ``settings``.

    """
    names = list(variants)
    plants = [variants[n] for n in names]
    n_samples = int(round(duration / plants[0].sample_period))
    rng = np.random.default_rng(seed)
    disturbance = excitation_rms * rng.standard_normal((n_samples, len(names)))
    simulate(plants, scheme, n_samples=n_samples, disturbance=disturbance, seed=seed)
    peaks, unstable, states = {}, [], {}
    for name, plant, clone in zip(names, plants, scheme.clones):
        peaks[name] = _peaks_db(clone, plant)
        if any(math.isnan(v) for v in peaks[name]):
            unstable.append(name)
        d = clone.diagnostics()
        true_hz = [float(f) for f in plant.resonance_freqs_hz]
        states[name] = {
            'true_hz': true_hz,
            'estimates_hz': d['estimates_hz'],
            'error_pct': [100 * (e / t - 1) for e, t in zip(d['estimates_hz'], true_hz)],
            'confident': d['confident'],
            'wide': d['wide'],
            'notch_hz': d['notch_hz'],
        }
    return {
        'summary': summarise(peaks, unstable),
        'states': states,
        'settings': {'duration_s': duration, 'excitation_rms_Nm': excitation_rms, 'seed': seed},
    }


def apply_adapted_robustness(out: dict, scheme, variants, seed: int) -> None:
    """
    Give an :func:`evaluate_scheme` result of an adaptive scheme its adapted robustness.

    The robustness entries (``robust_peaks_db*``, analytic and main) become the adapted figures;
    the frozen (initial design) ones move to ``robust_peaks_db_frozen``,
    ``robust_peaks_db_range_frozen``, ``robust_peaks_db_max_frozen`` and
    ``unstable_variants_frozen``; a sweep-identified maximum (of a scheme adapting during the
    sweep) is kept as ``robust_peaks_db_max_sweep``; ``robust_adaptation`` holds the run's
    settings and each variant's final estimates.  Schemes without ``adapts_online``: no change.
    """
    if not getattr(scheme, 'adapts_online', False):
        return
    res = adapted_robust_peaks(copy.deepcopy(scheme), variants, seed=seed + SEED_OFFSET)
    rob = res['summary']
    out['robust_peaks_db_frozen'] = out['robust_peaks_db_analytic']
    out['robust_peaks_db_range_frozen'] = out['robust_peaks_db_range_analytic']
    out['robust_peaks_db_max_frozen'] = out['robust_peaks_db_max_analytic']
    out['unstable_variants_frozen'] = out['unstable_variants']
    if out.get('identified'):
        out['robust_peaks_db_max_sweep'] = out['robust_peaks_db_max']
        (out.get('identified_vs_analytic') or {}).pop('robust_max_agree', None)
    for suffix in ('', '_analytic'):
        out['robust_peaks_db' + suffix] = rob.peaks_db
        out['robust_peaks_db_range' + suffix] = [list(r) for r in rob.range_db]
        out['robust_peaks_db_max' + suffix] = rob.max_db
    out['unstable_variants'] = rob.unstable
    out['robust_adaptation'] = dict(res['settings'], states=res['states'])


def _worst(rows, key, variants):
    vals = [(rows.get(key) or {}).get(v) for v in variants]
    if any(v is None for v in vals):
        return None
    return [float(np.max([v[i] for v in vals])) for i in range(3)]


def adaptive_comparison(
    rows: Dict[str, dict],
    adaptive: str = ADAPTIVE_LABEL,
    fixed: str = FIXED_LABEL,
    best_fixed: str = BEST_FIXED_LABEL,
    variants=FREQUENCY_VARIANTS,
) -> Optional[dict]:
    """
    Compare the adapted scheme with the fixed ones on ``variants``, from evaluated rows.

    ``rows``: label → :func:`evaluate_scheme` result (the adaptive one after
    :func:`apply_adapted_robustness`).  Returns None if a row is missing, else a dict with
    ``rows`` (per variant), ``worst`` (per scheme, the three worst peaks over the variants),
    ``first_peak_margin_db`` (best fixed − adapted worst first peak), ``markdown`` and
    ``settings``.
    """
    if not all(k in rows for k in (adaptive, fixed, best_fixed)):
        return None
    a, fx, bf = rows[adaptive], rows[fixed], rows[best_fixed]
    if 'robust_adaptation' not in a:
        return None
    states = a['robust_adaptation']['states']
    table = []
    for v in variants:
        st = states[v]
        table.append(
            {
                'variant': v,
                'true_hz': st['true_hz'],
                'estimate_hz': st['estimates_hz'],
                'error_pct': st['error_pct'],
                'confident': st['confident'],
                'wide': st['wide'],
                'fixed_db': fx['robust_peaks_db_analytic'][v],
                'best_fixed_db': bf['robust_peaks_db_analytic'][v],
                'adapted_db': a['robust_peaks_db'][v],
                'frozen_db': a['robust_peaks_db_frozen'][v],
            }
        )
    worst = {
        'fixed': _worst(fx, 'robust_peaks_db_analytic', variants),
        'best_fixed': _worst(bf, 'robust_peaks_db_analytic', variants),
        'adapted': _worst(a, 'robust_peaks_db', variants),
        'frozen': _worst(a, 'robust_peaks_db_frozen', variants),
    }
    result = {
        'rows': table,
        'worst': worst,
        'first_peak_margin_db': worst['best_fixed'][0] - worst['adapted'][0],
        'labels': {'adaptive': adaptive, 'fixed': fixed, 'best_fixed': best_fixed},
        'settings': {k: v for k, v in a['robust_adaptation'].items() if k != 'states'},
    }
    result['markdown'] = _comparison_markdown(result)
    return result


def _comparison_markdown(c: dict) -> str:
    lab = c['labels']

    def pk(v):
        return ' / '.join(f'{x:.2f}' for x in v)

    out = [
        f'| variant | true f Hz | estimate f Hz (✓ confident, w wide notch) | error % | '
        f'{lab["fixed"]} pk1/2/3 dB | {lab["best_fixed"]} pk1/2/3 dB | '
        f'adapted pk1/2/3 dB | frozen pk1/2/3 dB |',
        '|---|---|---|---|---|---|---|---|',
    ]
    for r in c['rows']:
        est = ', '.join(
            f'{e:.2f}{"✓" if ok else ""}{"w" if w else ""}'
            for e, ok, w in zip(r['estimate_hz'], r['confident'], r['wide'])
        )
        out.append(
            f'| {r["variant"]} | {", ".join(f"{t:.2f}" for t in r["true_hz"])} | {est} | '
            f'{", ".join(f"{e:+.2f}" for e in r["error_pct"])} | {pk(r["fixed_db"])} | '
            f'{pk(r["best_fixed_db"])} | {pk(r["adapted_db"])} | {pk(r["frozen_db"])} |'
        )
    w = c['worst']
    out += [
        '',
        f'worst over these variants, pk1/2/3 dB: {lab["fixed"]} {pk(w["fixed"])}; '
        f'{lab["best_fixed"]} {pk(w["best_fixed"])}; adapted {pk(w["adapted"])}; '
        f'frozen {pk(w["frozen"])}.  First peak: adapted {c["first_peak_margin_db"]:.2f} dB below '
        f'the best fixed scheme (requirement ≥ 6 dB).',
    ]
    return '\n'.join(out)


def robustness_figure(comparison: dict, path):
    """Bar chart of the first peak per variant: fixed, best fixed, adapted, frozen."""
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    rows = comparison['rows']
    x = np.arange(len(rows))
    lab = comparison['labels']
    series = [
        ('fixed_db', lab['fixed']),
        ('best_fixed_db', lab['best_fixed']),
        ('adapted_db', f'{lab["adaptive"]} adapted'),
        ('frozen_db', f'{lab["adaptive"]} frozen'),
    ]
    vals = [r[key][0] for r in rows for key, _ in series]
    floor = min(vals) - 5  # bars rise from here (lower is better)
    fig, ax = plt.subplots(figsize=(8, 4))
    for k, (key, label) in enumerate(series):
        heights = [r[key][0] - floor for r in rows]
        ax.bar(x + (k - 1.5) * 0.2, heights, 0.2, bottom=floor, label=label)
    ax.axhline(
        comparison['worst']['best_fixed'][0] - 6.0,
        color='k',
        ls='--',
        lw=0.8,
        label='best fixed worst − 6 dB (requirement)',
    )
    ax.set_xticks(x, [r['variant'] for r in rows], rotation=15)
    ax.set_ylabel('|G_d(jω_r,1)| dB')
    ax.set_ylim(floor, max(vals) + 8)
    ax.legend(fontsize=7, loc='upper center', ncol=3)
    ax.set_title('First-resonance peak: fixed schemes vs the self-tuning notch')
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
