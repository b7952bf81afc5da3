"""``DIR/analysis.json``, ``DIR/analysis.md`` and the figures of ``flexbalance analyze``."""

from __future__ import annotations

from pathlib import Path

from .analyze import AnalysisOptions, analyze_bag, MEASURES
from ..analysis.requirements import REQUIREMENTS
from ..files import write_atomic, write_json_atomic

_UNITS = {
    'settling_time_s': 's',
    'overshoot_pct': '%',
    'impulse_max_deg': '°',
    'impulse_min_deg': '°',
    'effort_peak_nm': 'N·m',
    'effort_rms_nm': 'N·m',
    'saturation_time_s': 's',
}


def write_analysis(bag, out_dir, options: AnalysisOptions = AnalysisOptions(), figures=True):
    """
    Analyse ``bag`` and write ``analysis.json``, ``analysis.md`` and PNG figures to ``out_dir``.

    Returns the analysis dict (as written to ``analysis.json``).
    """
    out = Path(out_dir)
    result, series = analyze_bag(bag, options)
    names = []
    if figures:
        from . import figures as fig

        samples, phi = series['samples'], series['phi']
        fig.plot_overview(samples, phi, result['signal'], out / 'overview.png', title=str(bag))
        names.append('overview.png')
        if result['events']:
            fig.plot_events(result['events'], samples, phi, out / 'events.png')
            names.append('events.png')
        if series['spectrum'] is not None:
            fig.plot_spectrum(series['spectrum'], out / 'spectrum.png')
            names.append('spectrum.png')
        if result['identification']:
            fig.plot_identification(result['identification'], out / 'identification.png')
            names.append('identification.png')
    result['figures'] = names
    write_json_atomic(out / 'analysis.json', result)
    write_atomic(out / 'analysis.md', markdown(result))
    return result


def _fmt(value, unit=''):
    if value is None:
        return '—'
    if isinstance(value, float):
        return f'{value:.4g}{(" " + unit) if unit else ""}'
    return str(value)


def _event_rows(events):
    head = '| # | kind | time [s] | ' + ' | '.join(MEASURES) + ' | SPEC §4 | notes |'
    rows = [head, '|' + '---|' * (len(MEASURES) + 5)]
    for i, ev in enumerate(events):
        cells = []
        for name in MEASURES:
            if name in ev['failures']:
                cells.append('**failed**')
            else:
                cells.append(_fmt(ev[name], _UNITS[name]))
        checks = [
            f'{name} {"met" if REQUIREMENTS[name].met(ev[name]) else "**not met**"}'
            for name in MEASURES
            if name in REQUIREMENTS and (ev[name] is not None or name in ev['failures'])
        ]
        notes = [f'{k}: {v}' for k, v in ev['failures'].items()]
        notes += [f'{k}: not measured ({v})' for k, v in ev['not_measured'].items()]
        if ev['gaps_in_window']:
            notes.append(f'{ev["gaps_in_window"]} gap(s) in the window')
        notes = sorted(set(notes))
        rows.append(
            f'| {i + 1} | {ev["kind"]} | {ev["time_s"]:.3f} | ' + ' | '.join(cells)
            + f' | {"; ".join(checks) or "—"} | {"; ".join(notes) or ""} |'
        )
    return rows


def _identification_lines(items):
    lines = []
    for it in items:
        lines.append(
            f'* **{it["name"]}** ({it["input"]} sweep, {it["window_s"][0]:.2f}–'
            f'{it["window_s"][1]:.2f} s, Welch segments {it["segment_s"]:.2f} s)'
        )
        if it['name'] == 'G_r':
            bw = it.get('bandwidth_hz')
            met = REQUIREMENTS['bandwidth_hz'].met(bw)
            lines.append(
                f'  * bandwidth ω_c: {_fmt(bw, "Hz")} (SPEC §4 {"met" if met else "not met"})'
                if bw is not None else '  * bandwidth ω_c: **failed** (|G_r| never falls 3 dB '
                'below its static value in the valid bins)'
            )
        for pk in it.get('resonance_peaks', []):
            lines.append(
                f'  * peak in {pk["band_hz"][0]:.1f}–{pk["band_hz"][1]:.1f} Hz: '
                f'{pk["magnitude_db"]:.2f} dB at {pk["frequency_hz"]:.2f} Hz '
                f'(coherence {pk["coherence"]:.2f}{"" if pk["valid"] else ", not valid"})'
            )
        bands = ', '.join(f'{a:.2f}–{b:.2f}' for a, b in it['low_coherence_bands_hz'])
        lines.append(f'  * low coherence (not valid): {bands or "none"} Hz')
    return lines


def markdown(result: dict) -> str:
    """Render the analysis as a Markdown document."""
    lines = [f'# Analysis of `{result["bag"]}`', '', '## Topics', '',
             '| topic | type | messages | used as |', '|---|---|---|---|']
    used = {v: k for k, v in result['used_topics'].items() if v}
    for name, info in result['topics'].items():
        lines.append(f'| `{name}` | {info["type"]} | {info["messages"]} | {used.get(name, "")} |')
    rates = ', '.join(f'{k} {_fmt(v, "Hz")}' for k, v in result['rates_hz'].items())
    lines += [
        '',
        '## Run',
        '',
        f'* {result["samples"]} IMU samples over {result["duration_s"]:.3f} s, sample period '
        f'{_fmt(result["sample_period_s"] * 1e3, "ms")}; measures on the {result["signal"]} φ_m; '
        f'plane {result["plane"]}, mounting {result["mounting"]}',
        f'* receive rates: {rates}',
        f'* gaps (stamp steps > 1.5 sample periods): {len(result["gaps"])}'
        + ''.join(
            f'; after {g["after_s"]:.3f} s, {g["missing_samples"]} missing'
            for g in result['gaps'][:10]
        ),
        f'* repeated IMU stamps (dropped): {result["duplicate_imu_stamps"]}',
    ]
    for role, rej in result['rejected_messages'].items():
        lines.append(f'* rejected {role} messages: {rej["count"]} (first: {rej["first"][0]})')
    lat = result['latency']
    if lat:
        lines.append(
            f'* command latency after its IMU sample (receive times): median '
            f'{_fmt(lat.get("median_s"), "s")}, 99 % {_fmt(lat.get("p99_s"), "s")}, max '
            f'{_fmt(lat.get("max_s"), "s")}; {lat["unanswered_samples"]} samples unanswered'
        )
    lines += ['', '## Events', '']
    if result['events']:
        lines += _event_rows(result['events'])
        lines += ['', 'A failed measure is never a number: the notes say why.']
    else:
        lines.append('No step or impulse in the bag.')
    if result['identification']:
        lines += ['', '## Identification (H1, coherence-checked)', '']
        lines += _identification_lines(result['identification'])
    spec = result['a_m_spectrum']
    if spec:
        peaks = ', '.join(f'{f:.2f} Hz ({d:.1f} dB)' for f, d in zip(spec['peaks_hz'],
                                                                     spec['peaks_db']))
        lines += ['', '## Vibration (a_m)', '',
                  f'* RMS {spec["rms_m_s2"]:.4g} m/s²; spectral peaks: {peaks or "none"}']
    if result['not_measured']:
        lines += ['', '## Not measured', '']
        lines += [f'* {n["measure"]}: {n["reason"]}' for n in result['not_measured']]
    if result.get('figures'):
        lines += ['', '## Figures', '']
        lines += [f'![{name}]({name})' for name in result['figures']]
    return '\n'.join(lines) + '\n'
