"""
``report.md``: the comparison tables for a control engineer, rendered from ``results.json``.

One function per section; :func:`render_markdown` puts them together.  The renderer reads
only the ``results.json`` content, so a saved file can be re-rendered.
"""

from __future__ import annotations

import math

from .tuning import tuning_section
from ..analysis.adaptive_robustness import CONVERGENCE_TIME_S, EXCITATION_RMS
from ..analysis.performance import BANDWIDTH_AGREEMENT_REL, PEAK_AGREEMENT_DB
from ..analysis.requirements import REQUIREMENTS

ADAPTATION_RUN_TEXT = (
    f'{CONVERGENCE_TIME_S:g} s noisy closed loop with a {EXCITATION_RMS:g} N·m RMS white '
    'disturbance'
)


def render_markdown(results: dict) -> str:
    """Return ``report.md`` from the content of ``results.json``."""
    meta = results['meta']
    rows = list(results['schemes'].values())
    good = [r for r in rows if 'error' not in r]
    base = results['schemes'].get(meta['baseline'])
    fast = meta['fast']
    lines = _header(meta, fast)
    lines += _requirements_section(rows)
    lines += _baseline_section(meta, good, base)
    lines += _winners_section(good, base)
    lines += _identification_section(good, fast)
    lines += _robustness_section(good, fast)
    lines += _walking_section(good)
    lines += _adaptive_section(results)
    lines += _tuning_section(results)
    lines += _figures_section(meta)
    lines += _errors_section(rows)
    return '\n'.join(lines) + '\n'


def _header(meta, fast):
    """Return the lines of the title, the conditions and the requirements."""
    lines = []
    add = lines.append
    add('# flexbalance — comparison of balance-control schemes\n')
    sensor = 'ideal' if meta['settings']['ideal_sensor'] else 'noisy and quantised (SPEC §1.5)'
    mode = 'fast (analytic frequency responses)' if fast else 'full (identified from sweeps)'
    add(
        f'Plant: nominal LOLA, frontal plane (SPEC §1.6). IMU: {sensor}, '
        f'seed {meta["seed"]}. Mode: **{mode}**. '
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
    return lines


def _requirements_section(rows):
    """Return the lines of section 1, the requirements table."""
    lines = []
    add = lines.append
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
        f'than {PEAK_AGREEMENT_DB:g} dB (see §4); ‡ coherence at the peak below the threshold. '
        'An unstable scheme '
        'is not identified (its frequency-domain cells are empty).\n'
    )
    return lines


def _baseline_section(meta, good, base):
    """Return the lines of section 2, each scheme against the baseline (if it ran)."""
    lines = []
    add = lines.append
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
    return lines


def _winners_section(good, base):
    """Return the lines of section 3, the best stable scheme per measure."""
    lines = []
    add = lines.append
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
        vals = [(label, v) for label, v in vals if v is not None and math.isfinite(v)]
        if not vals:
            continue
        best = pick(v for _, v in vals)
        winners = [label for label, v in vals if abs(v - best) <= 1e-9 * max(1.0, abs(best))]
        add(
            f'| {name} | {", ".join(winners)} | {_f(best, "{:.4g}")} | '
            f'{_f(_get(base, key) if base else None, "{:.4g}")} |'
        )
    add('')
    return lines


def _identification_section(good, fast):
    """Return the lines of section 4, identified against analytic."""
    lines = []
    add = lines.append
    # 4. identified vs analytic
    add('## 4. Identified versus analytic\n')
    if fast:
        add('Fast mode: no identification was run; all frequency-domain values are analytic.\n')
    else:
        threshold = next((r.get('coherence_min') for r in good if r.get('coherence_min')), None)
        add(
            'Identified: H1 estimate from the sweeps on the measured IMU angle; coherence '
            f'threshold {_f(threshold, "{:g}")} '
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
        identified = r.get('identified')
        bandwidth = r.get('bandwidth_hz') if identified else None
        coherence = ', '.join(_f(c, '{:.2f}') for c in coh) or '—'
        add(
            f'| {r["label"]} | {_f(bandwidth, "{:.3f}")} | '
            f'{_f(r.get("bandwidth_hz_analytic"), "{:.3f}")} | '
            + ' | '.join(
                f'{_f(a if identified else None, "{:.1f}")} / {_f(b, "{:.1f}")}'
                for a, b in zip(pid, pan)
            )
            + f' | {coherence} | {_agree_text(r)} | {bands_s or "—"} |'
        )
    add('')
    if not fast:
        add(
            f'agree: identified within {100 * BANDWIDTH_AGREEMENT_REL:g} % (ω_c) and '
            f'{PEAK_AGREEMENT_DB:g} dB (peaks) of the analytic closed loop. '
            'Where not, the identification is the less trustworthy of the two: a peak narrower '
            'than the 0.05 Hz resolution (a nearly undamped mode rings longer than the chirp '
            'dwells), noise-driven low-frequency wander of the angle, or saturation during a '
            'sweep. "Analytic" is the scheme\'s linearisation (`Scheme.linear_form`); for a '
            'scheme that adapts while running it describes the initial state only, and the '
            'identified response is the one to believe.\n'
        )
    return lines


def _robustness_section(good, fast):
    """Return the lines of section 5, the plant variants."""
    lines = []
    add = lines.append
    # 5. robustness
    add('## 5. Robustness: ±20 % plant variants, nominal design\n')
    add(
        'Variants: all six structural frequencies; the first resonance/anti-resonance pair; all '
        'damping ratios; l; I_CoG — each −20 % and +20 % (plus nominal = 11 plants). Range '
        '[min, max] of the G_d peak near each resonance over the stable variants ('
        + (
            'analytic'
            if fast
            else 'identified from one vectorised sweep of all 11 plants; analytic max in brackets'
        )
        + ').\n'
    )
    add(
        '| scheme | peak 1 range [dB] | peak 2 range [dB] | peak 3 range [dB] '
        '| max 1 / 2 / 3 [dB] | unstable variants |'
    )
    add('|---|---|---|---|---|---|')
    for r in good:
        rng = r.get('robust_peaks_db_range') or [[None, None]] * 3
        mx = r.get('robust_peaks_db_max') or [None] * 3
        mxa = r.get('robust_peaks_db_max_analytic') or [None] * 3
        cells = [f'[{_f(a, "{:.1f}")}, {_f(b, "{:.1f}")}]' for a, b in rng]
        agree = ((r.get('identified_vs_analytic') or {}).get('robust_max_agree')) or [True] * 3
        frozen = r.get('robust_peaks_db_max_frozen')  # adaptive: adapted figure, frozen beside
        maxes = ' / '.join(
            f'{_f(m, "{:.1f}")}'
            + ('' if fast or frozen else f' ({_f(ma, "{:.1f}")})')
            + (f' [frozen {_f(mf, "{:.1f}")}]' if frozen else '')
            + ('' if ok else ' †')
            for m, ma, ok, mf in zip(mx, mxa, agree, frozen or mx)
        )
        unstable = ', '.join(r.get('unstable_variants') or []) or 'none'
        add(f'| {r["label"]} | ' + ' | '.join(cells) + f' | {maxes} | {unstable} |')
    add('')
    if not fast:
        add(
            f'† identified and analytic maximum differ by more than {PEAK_AGREEMENT_DB:g} dB: '
            "the worst variant's "
            'mode is nearly undamped, its peak narrower than the frequency resolution; the '
            'analytic value is the one to trust there.\n'
        )
    if any(r.get('robust_peaks_db_max_frozen') for r in good):
        add(
            'Schemes that adapt online (pd_adaptive_notch*): the adapted figures — analytic, at '
            "the design each variant's copy has reached after a "
            f'{ADAPTATION_RUN_TEXT}; [frozen …] is the initial design (§6b).\n'
        )
    lines += _joint_robustness_section(good)
    return lines


def _pct(d, key, fmt='{:.2f}'):
    return '/'.join(_f((d or {}).get(k), fmt) for k in ('p50', 'p95', 'worst'))


def _joint_robustness_section(good):
    """Return the lines of section 5b: joint Monte Carlo, worst-case search, parametric margin."""
    rows = [r for r in good if r.get('joint_robustness')]
    if not rows:
        return []
    first = rows[0]['joint_robustness']['monte_carlo']
    goals = rows[0]['joint_robustness']['goals']
    lines = [
        '### 5b. Joint variations: the ±20 % box of seven groups, worst case, parametric margin\n',
        'All structural frequencies, the first pair, the dampings, l, I_CoG, mass and the '
        'actuator time constant, each scaled by an independent uniform factor in ±'
        f"{100 * first['variation']:.0f} % ({first['draws']} seeded draws, seed "
        f"{first['seed']}), on the linear loop of the nominal design (adaptive schemes: their "
        'initial, frozen design). Disk margin α at the plant input (balanced); p95 is taken '
        'towards the worse side (5th percentile of α, 95th of the peaks). Worst case: a bounded '
        'local search (Powell) from the worst draws and the box vertices, minimising α (or '
        '1 − ρ once unstable). s: parametric margin, the largest scale of the box (±s·20 %) '
        'in which that search finds no unstable plant (bisection; "≥" where none was found '
        'up to the largest scale tried). Goals (docs/TUNING.md): 0 unstable, α ≥ '
        f"{goals['disk_margin']:g} on every draw, no unstable plant found, s ≥ "
        f"{goals['parametric_margin']:g}."
        '\n',
        '| scheme | unstable | α < goal | α p50/p95/worst | peak 1 p50/p95/worst [dB] '
        '| peak 2 / 3 worst [dB] | worst case α (1 − ρ if unstable) | s |',
        '|---|---|---|---|---|---|---|---|',
    ]
    for r in rows:
        j = r['joint_robustness']
        mc, wc, pm = j['monte_carlo'], j['worst_case'], j.get('parametric_margin') or {}
        scale = pm.get('scale')
        s_text = '—' if scale is None else (f'{scale:.2f}' if pm.get('bounded') else
                                            f'≥ {scale:.2f}')
        worst = f"{wc['merit']:.3f}" + (' **unstable**' if wc['unstable'] else '')
        lines.append(
            f"| {r['label']} | {mc['unstable']} ({100 * mc['unstable_fraction']:.1f} %) | "
            f"{mc['below_margin_goal']} | {_pct(mc['disk_margin'], 'disk_margin', '{:.3f}')} | "
            f"{_pct(mc['peak_1_db'], 'peak_1_db', '{:.1f}')} | "
            f"{_f(mc['peak_2_db']['worst'], '{:.1f}')} / {_f(mc['peak_3_db']['worst'], '{:.1f}')}"
            f' | {worst} | {s_text} |'
        )
    lines.append('')
    return lines


def _walking_section(good):
    """Return the lines of section 6, walking-like load and control effort."""
    lines = []
    add = lines.append
    # 6. walking and effort
    add('## 6. Walking-like load and control effort\n')
    add(
        'Walking-like: frontal sway torque at half the step frequency, alternating heel-strike '
        'pulses at each step and band-limited noise (docs/ANALYSIS.md); RMSE of each ideal IMU '
        'signal about its reference after the start-up transient. Impulse effort: request u '
        'during and after the 280 N·m × 50 ms impulse.\n'
    )
    add(
        '| scheme | walking RMSE φ_m [°] | RMSE φ̇_m [°/s] | RMSE a_m [m/s²] '
        '| walking u RMS [N·m] | impulse u peak [N·m] | impulse u RMS [N·m] | saturated [s] |'
    )
    add('|---|---|---|---|---|---|---|---|')
    for r in good:
        w = r.get('walking_rmse') or {}
        add(
            f'| {r["label"]} | {_f(w.get("phi_m_deg"), "{:.4f}")} | '
            f'{_f(w.get("dphi_m_deg_s"), "{:.3f}")} | '
            f'{_f(w.get("a_m_m_s2"), "{:.4f}")} | {_f(w.get("u_rms_nm"), "{:.2f}")} | '
            f'{_f(r.get("effort_peak_nm"), "{:.1f}")} | {_f(r.get("effort_rms_nm"), "{:.2f}")} | '
            f'{_f(r.get("saturation_time_s"), "{:.3f}")} |'
        )
    add('')
    return lines


def _tuning_section(results):
    """Return the lines of section 6c, the tuner's results against the hand-tuned presets."""
    tuned = results.get('tuning')
    if not tuned:
        return []
    return [
        tuning_section(
            tuned['schemes'], '6c. Tuner versus hand-tuned presets', base_path=tuned['dir']
        )
    ]


def _adaptive_section(results):
    """Return the lines of section 6b, the adaptive notch on the frequency variants."""
    lines = []
    add = lines.append
    adaptive = results.get('adaptive_notch_robustness')
    if adaptive:
        add('## 6b. Adaptive notch versus the fixed schemes on the ±20 % frequency variants\n')
        add(
            'The adaptive scheme keeps re-designing itself, so its robustness is measured at the '
            f'design it has reached on each variant after a {ADAPTATION_RUN_TEXT} (the same '
            'figures as §5); the fixed schemes keep their nominal design '
            '(docs/ADAPTIVE_NOTCH.md).\n'
        )
        add(adaptive['markdown'] + '\n')
    return lines


def _figures_section(meta):
    """Return the lines of section 7, the figures with captions."""
    lines = []
    add = lines.append
    add('## 7. Figures\n')
    captions = {
        'step_impulse': 'Step and impulse responses (ideal IMU angle and rate) with the '
        'requirement limits.',
        'bode': 'Bode magnitude of G_r and G_d: analytic lines, identified dots (valid bins '
        'only), resonance zoom and coherence.',
        'bode_grid': 'G_d of each scheme on its own: analytic line, identified dots, '
        'low-coherence bins grey.',
        'robustness': 'G_d peak range per resonance over the ±20 % plant variants (nominal '
        'marked).',
        'poles': 'Closed-loop eigenvalues in the z-plane, and a zoom near z = 1.',
        'impulse_effort': 'Torque request and delivered torque during the impulse.',
        'adaptive_robustness': 'First-resonance peak of the fixed schemes and of the adaptive '
        'notch (adapted and frozen) on each ±20 % frequency and first-pair variant.',
    }
    for key, fname in meta['figures'].items():
        add(f'![{captions.get(key, key)}]({fname})\n')
        add(f'*{captions.get(key, key)}*\n')
    return lines


def _errors_section(rows):
    """Return the lines of the rows whose evaluation failed."""
    lines = []
    add = lines.append
    errors = [r for r in rows if 'error' in r]
    if errors:
        add('## Errors\n')
        for r in errors:
            add(f'- {r["label"]}: {r["error"]}')
        add('')
    return lines


# ---- cell formatting -------------------------------------------------------------------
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
    req = REQUIREMENTS.get(key)
    return f'{req.symbol} [{req.unit}]' if req is not None else key
