"""Figures (PNG, matplotlib with the non-interactive Agg backend)."""

from __future__ import annotations

import io

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..analysis.requirements import REQUIREMENTS  # noqa: E402
from ..files import write_atomic  # noqa: E402


def save_figure(fig, path, dpi=110):
    """Save a figure as PNG atomically and close it."""
    buf = io.BytesIO()
    fig.savefig(buf, format='png', dpi=dpi, bbox_inches='tight')
    plt.close(fig)
    write_atomic(path, buf.getvalue())


def finish_time_series(fig, axes, last_ylabel, title, path):
    """Label the last (time) panel of stacked time series, grid all, add the title, save."""
    axes[-1].set_ylabel(last_ylabel)
    axes[-1].set_xlabel('time [s]')
    axes[-1].legend(loc='best', fontsize=8)
    for a in axes:
        a.grid(True, alpha=0.3)
    fig.suptitle(title)
    save_figure(fig, path)


def plot_time_series(result, path, title=''):
    """Angle (ideal and measured IMU, rigid), rate, acceleration and torque of one run."""
    t = result.t
    fig, axes = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
    ax = axes[0]
    ax.plot(t, np.degrees(result.y[..., 0]), lw=0.6, color='0.6', label='φ_m measured')
    ax.plot(t, np.degrees(result.y_ideal[..., 0]), lw=1.2, label='φ_m ideal')
    ax.plot(t, np.degrees(result.phi), lw=1.0, ls='--', label='φ rigid')
    ax.plot(t, np.degrees(result.reference[:, 0]), lw=1.0, color='k', ls=':', label='φ_des')
    ax.set_ylabel('angle [deg]')
    ax.legend(loc='best', fontsize=8)
    axes[1].plot(t, np.degrees(result.y[..., 1]), lw=0.6, color='0.6', label='measured')
    axes[1].plot(t, np.degrees(result.y_ideal[..., 1]), lw=1.0, label='ideal')
    axes[1].set_ylabel('rate [deg/s]')
    axes[1].legend(loc='best', fontsize=8)
    axes[2].plot(t, result.y[..., 2], lw=0.6, color='0.6', label='measured')
    axes[2].plot(t, result.y_ideal[..., 2], lw=1.0, label='ideal')
    axes[2].set_ylabel('a_m [m/s²]')
    axes[2].legend(loc='best', fontsize=8)
    axes[3].plot(t, result.u, lw=1.0, label='u requested')
    axes[3].plot(t, result.tau, lw=1.0, label='τ delivered')
    if np.any(result.disturbance):
        axes[3].plot(t, result.disturbance, lw=1.0, color='k', ls=':', label='d')
    finish_time_series(fig, axes, 'torque [N·m]', title, path)


# ---- comparison-report figures (analysis helper) ---------------------------------------------
# Each takes the list of per-scheme results of flexbalance.analysis.performance.evaluate_scheme
# (with keep_series=True) and writes one PNG.  Schemes keep one colour in every figure.

_BASELINE = 'pd_plus/aggressive'


def _colours(rows):
    """One hue per scheme (tab10, registry order), the baseline black."""
    cmap = plt.get_cmap('tab10')
    schemes = []
    for r in rows:
        name = r.get('scheme', r['label'].split('/')[0])
        if name not in schemes:
            schemes.append(name)
    out = {}
    for r in rows:
        name = r.get('scheme', r['label'].split('/')[0])
        out[r['label']] = 'k' if r['label'] == _BASELINE else cmap(schemes.index(name) % 10)
    return out


def _styles(rows):
    """Line style per row: presets of one scheme differ in dash pattern; baseline dashed."""
    seen = {}
    out = {}
    patterns = ['-', '--', ':', '-.']
    for r in rows:
        name = r.get('scheme', r['label'].split('/')[0])
        k = seen.get(name, 0)
        seen[name] = k + 1
        if r['label'] == _BASELINE:
            out[r['label']] = {'ls': '--', 'lw': 1.8}
        else:
            out[r['label']] = {'ls': patterns[k % len(patterns)], 'lw': 1.2}
    return out


def _style(label, styles=None):
    if styles is not None and label in styles:
        return styles[label]
    return {'ls': '--', 'lw': 1.8} if label == _BASELINE else {'ls': '-', 'lw': 1.2}


def _outside_legend(fig, ax, ncol=1):
    """One legend for the figure, right of the axes (15 schemes do not fit inside)."""
    handles, labels = ax.get_legend_handles_labels()
    fig.legend(
        handles,
        labels,
        loc='center left',
        bbox_to_anchor=(1.0, 0.5),
        fontsize=8,
        ncol=ncol,
        frameon=False,
    )


def _with_data(rows, key):
    return [r for r in rows if r.get('figure_data', {}).get(key) is not None]


def _limit_label(name):
    """Return the legend label of a requirement's limit line, e.g. ``T_5% limit 1 s``."""
    req = REQUIREMENTS[name]
    return f'{req.symbol} limit {req.limit_text()}'


def plot_step_impulse(rows, path):
    """
    Step (φ_des +1°) and impulse responses of every scheme.

    Ideal IMU angle and rate, with the ±5 % settling band and the impulse limits of SPEC §4.
    """
    rows = _with_data(rows, 'step')
    col = _colours(rows)
    sty = _styles(rows)
    fig, axes = plt.subplots(2, 2, figsize=(13, 8.5), sharex='col')
    for r in rows:
        fd = r['figure_data']
        s, i = fd['step'], fd['impulse']
        kw = dict(color=col[r['label']], label=r['label'], **_style(r['label'], sty))
        ts = s['t'] - s['event_time']
        ti = i['t'] - i['event_time']
        axes[0, 0].plot(ts, np.degrees(s['y'][:, 0]), **kw)
        axes[1, 0].plot(ts, np.degrees(s['y'][:, 1]), **kw)
        axes[0, 1].plot(ti, np.degrees(i['y'][:, 0]), **kw)
        axes[1, 1].plot(ti, np.degrees(i['y'][:, 1]), **kw)
    if rows:
        step_deg = np.degrees(rows[0]['figure_data']['step']['amplitude'])
        for lvl in (0.95, 1.05):
            axes[0, 0].axhline(lvl * step_deg, color='0.5', lw=0.8, ls=':')
        red = {'color': 'r', 'lw': 0.8}
        t_5 = REQUIREMENTS['settling_time_s'].limit
        peak = (1.0 + REQUIREMENTS['overshoot_pct'].limit / 100.0) * step_deg
        axes[0, 0].axvline(t_5, ls=':', label=_limit_label('settling_time_s'), **red)
        axes[0, 0].axhline(peak, ls='-.', label=_limit_label('overshoot_pct'), **red)
        for name, ls in (('impulse_max_deg', '-.'), ('impulse_min_deg', ':')):
            limit = REQUIREMENTS[name].limit
            axes[0, 1].axhline(limit, ls=ls, label=_limit_label(name), **red)
    axes[0, 0].set_title('step φ_des +1°: IMU angle φ_m (ideal)')
    axes[0, 1].set_title('impulse 280 N·m × 50 ms: IMU angle φ_m (ideal)')
    axes[1, 0].set_title('step: IMU rate φ̇_m')
    axes[1, 1].set_title('impulse: IMU rate φ̇_m')
    axes[0, 0].set_ylabel('angle [deg]')
    axes[0, 1].set_ylabel('angle [deg]')
    axes[1, 0].set_ylabel('rate [deg/s]')
    axes[1, 1].set_ylabel('rate [deg/s]')
    axes[1, 0].set_xlabel('time after the step [s]')
    axes[1, 1].set_xlabel('time after the impulse start [s]')
    for a in axes.ravel():
        a.grid(True, alpha=0.3)
        a.set_xlim(-0.2, 3.0)
    axes[0, 0].legend(
        fontsize=7,
        loc='lower right',
        handles=[h for h, l in zip(*axes[0, 0].get_legend_handles_labels()) if 'limit' in l],
    )
    axes[0, 1].legend(
        fontsize=7,
        loc='upper right',
        handles=[h for h, l in zip(*axes[0, 1].get_legend_handles_labels()) if 'limit' in l],
    )
    handles, labels = axes[1, 0].get_legend_handles_labels()
    fig.tight_layout()
    fig.legend(
        handles, labels, loc='center left', bbox_to_anchor=(1.0, 0.5), fontsize=8, frameon=False
    )
    save_figure(fig, path)


def _db(x):
    with np.errstate(divide='ignore'):
        return 20.0 * np.log10(np.abs(x))


def plot_bode(rows, path, f_range=(0.1, 30.0)):
    """
    Bode magnitude of G_r (φ_des → φ_m) and G_d (d → φ_m).

    Analytic (lines) and identified (dots at bins with coherence above the threshold; low-coherence
    bins are not drawn), a zoom on the resonances, and the coherence.
    """
    rows = _with_data(rows, 'analytic')
    col = _colours(rows)
    sty = _styles(rows)
    fig, axes = plt.subplots(4, 1, figsize=(11, 15))
    for r in rows:
        fd = r['figure_data']
        a = fd['analytic']
        c = col[r['label']]
        st = _style(r['label'], sty)
        axes[0].semilogx(a['f'], _db(a['G_r']), color=c, label=r['label'], **st)
        axes[1].semilogx(a['f'], _db(a['G_d']), color=c, label=r['label'], **st)
        axes[2].plot(a['f'], _db(a['G_d']), color=c, label=r['label'], **st)
        ident = fd.get('identified')
        if ident is not None:
            f = ident['f']
            for ax, key in ((axes[0], 'G_r'), (axes[1], 'G_d'), (axes[2], 'G_d')):
                ok = ident[f'{key}_valid']
                ax.plot(
                    f[ok],
                    _db(ident[key][ok]),
                    'o',
                    ms=2.6,
                    mfc='none',
                    mew=0.7,
                    color=c,
                    alpha=0.8,
                )
            axes[3].semilogx(f, ident['G_d_coherence'], color=c, lw=0.8)
            axes[3].semilogx(f, ident['G_r_coherence'], color=c, lw=0.8, ls=':')
    axes[0].axhline(-3.0, color='0.4', lw=0.8, ls=':', label='−3 dB')
    limit = REQUIREMENTS['bandwidth_hz'].limit
    axes[0].axvline(limit, color='r', lw=0.8, ls='-.', label=_limit_label('bandwidth_hz'))
    axes[0].set_title('G_r: reference φ_des → IMU angle φ_m   (lines analytic, dots identified)')
    axes[0].set_ylabel('|G_r| [dB]')
    axes[0].set_ylim(-80, 15)
    axes[1].set_title('G_d: disturbance torque d → IMU angle φ_m')
    axes[1].set_ylabel('|G_d| [dB rad/(N·m)]')
    axes[1].set_ylim(-150, -50)
    axes[2].set_title('G_d near the structural resonances')
    axes[2].set_ylabel('|G_d| [dB rad/(N·m)]')
    axes[2].set_xlim(8.0, 18.0)
    axes[2].set_ylim(-135, -70)
    axes[3].set_title('coherence of the identification (solid G_d, dotted G_r)')
    axes[3].set_ylabel('γ²')
    axes[3].set_ylim(0, 1.05)
    coh_min = next((r.get('coherence_min') for r in rows if r.get('coherence_min')), None)
    if coh_min:
        axes[3].axhline(coh_min, color='r', lw=0.8, ls='-.', label=f'threshold {coh_min}')
        axes[3].legend(fontsize=7, loc='lower left')
    for ax in (axes[0], axes[1], axes[3]):
        ax.set_xlim(*f_range)
    for ax in axes:
        ax.grid(True, which='both', alpha=0.3)
        ax.set_xlabel('frequency [Hz]')
    axes[0].legend(
        fontsize=7,
        loc='lower left',
        handles=[
            h for h, l in zip(*axes[0].get_legend_handles_labels()) if l.startswith(('−3', 'ω_c'))
        ],
    )
    fig.tight_layout()
    handles, labels = axes[1].get_legend_handles_labels()
    fig.legend(
        handles, labels, loc='upper left', bbox_to_anchor=(1.0, 0.97), fontsize=8, frameon=False
    )
    save_figure(fig, path)


def plot_robustness(rows, path):
    """
    Draw the G_d peak range of each resonance over the ±20 % plant variants.

    Per resonance a bar from the smallest to the largest peak (identified, thick — or analytic
    in fast mode; analytic, thin), the nominal plant marked; schemes with unstable variants
    are flagged.
    """
    rows = [r for r in rows if r.get('robust_peaks_db')]
    col = _colours(rows)
    fig, axes = plt.subplots(1, 3, figsize=(14, 0.5 * max(len(rows), 3) + 1.9), sharey=True)
    labels = [
        r['label'] + ('  (unstable variants!)' if r.get('unstable_variants') else '') for r in rows
    ]
    y = np.arange(len(rows))[::-1]
    any_identified = any(r.get('identified') for r in rows)

    def finite(pair):
        return pair is not None and None not in pair and bool(np.isfinite(pair).all())

    for i, ax in enumerate(axes):
        for yk, r in zip(y, rows):
            c = col[r['label']]
            rng = (r.get('robust_peaks_db_range') or [None] * 3)[i]
            rng_a = (r.get('robust_peaks_db_range_analytic') or [None] * 3)[i]
            identified = bool(r.get('identified'))
            if finite(rng):
                ax.plot(
                    rng,
                    [yk + (0.1 if identified else 0.0)] * 2,
                    color=c,
                    lw=7,
                    solid_capstyle='butt',
                    alpha=0.85,
                )
            if identified and finite(rng_a):
                ax.plot(rng_a, [yk - 0.2] * 2, color=c, lw=1.5)
            nom = (r.get('resonance_peaks_db') or [None] * 3)[i]
            if nom is not None and np.isfinite(nom):
                ax.plot(
                    [nom],
                    [yk + (0.1 if identified else 0.0)],
                    'o',
                    color='w',
                    mec='k',
                    ms=6,
                    zorder=3,
                )
        ax.set_title(f'resonance {i + 1}: |G_d| peak over ±20 % variants', fontsize=10)
        ax.set_xlabel('peak |G_d| [dB rad/(N·m)]')
        ax.grid(True, axis='x', alpha=0.3)
        ax.set_ylim(-0.7, len(rows) - 0.3)
    axes[0].set_yticks(y)
    axes[0].set_yticklabels(labels, fontsize=8)
    for lab in axes[0].get_yticklabels():
        if 'unstable' in lab.get_text():
            lab.set_color('r')
    handles = [
        plt.Line2D(
            [],
            [],
            color='0.3',
            lw=7,
            label='identified range' if any_identified else 'analytic range (fast mode)',
        )
    ]
    if any_identified:
        handles.append(plt.Line2D([], [], color='0.3', lw=1.5, label='analytic range'))
    handles.append(
        plt.Line2D([], [], marker='o', color='w', mec='k', ls='none', label='nominal plant')
    )
    fig.legend(
        handles=handles,
        loc='lower center',
        ncol=len(handles),
        fontsize=8,
        bbox_to_anchor=(0.5, -0.02),
    )
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    save_figure(fig, path)


def plot_pole_map(rows, path):
    """
    Closed-loop eigenvalues in the z-plane with the unit circle.

    And a zoom near z = 1 (where the balance, actuator and structural modes of a 1 kHz loop live).
    """
    rows = [r for r in rows if r.get('eigenvalues_z')]
    col = _colours(rows)
    fig, axes = plt.subplots(1, 2, figsize=(14, 6.5))
    th = np.linspace(0, 2 * np.pi, 721)
    for ax in axes:
        ax.plot(np.cos(th), np.sin(th), color='0.5', lw=0.8)
        ax.axhline(0, color='0.8', lw=0.5)
        ax.axvline(0, color='0.8', lw=0.5)
    markers = 'xo+sd^v<>p*h'
    for k, r in enumerate(rows):
        ev = np.asarray(r['eigenvalues_z'], dtype=float).reshape(-1, 2)
        c = col[r['label']]
        m = markers[k % len(markers)]
        kw = {'color': c, 'ms': 6, 'mfc': 'none' if m in 'osd^v<>ph' else c, 'ls': 'none'}
        axes[0].plot(ev[:, 0], ev[:, 1], m, label=r['label'], **kw)
        axes[1].plot(ev[:, 0], ev[:, 1], m, **kw)
    axes[0].set_aspect('equal')
    axes[0].set_xlim(-1.15, 1.15)
    axes[0].set_ylim(-1.15, 1.15)
    axes[0].set_title('closed-loop eigenvalues (z-plane, T_s = 1 ms)')
    axes[1].set_xlim(0.88, 1.01)
    axes[1].set_ylim(-0.11, 0.11)
    axes[1].set_aspect('equal')
    axes[1].set_title('zoom near z = 1 (structural modes at angle ω T_s ≈ 0.06–0.1 rad)')
    for ax in axes:
        ax.set_xlabel('Re z')
        ax.set_ylabel('Im z')
        ax.grid(True, alpha=0.3)
    fig.tight_layout()
    _outside_legend(fig, axes[0])
    save_figure(fig, path)


def plot_impulse_effort(rows, path):
    """
    Torque request u and delivered torque τ during the impulse, every scheme.

    With the actuator limit T_max.
    """
    rows = _with_data(rows, 'impulse')
    col = _colours(rows)
    sty = _styles(rows)
    fig, axes = plt.subplots(2, 1, figsize=(11, 8), sharex=True)
    tmax = None
    for r in rows:
        i = r['figure_data']['impulse']
        t = i['t'] - i['event_time']
        kw = dict(color=col[r['label']], label=r['label'], **_style(r['label'], sty))
        axes[0].plot(t, i['u'], **kw)
        axes[1].plot(t, i['tau'], **kw)
        tmax = i['torque_max']
    if rows:
        d = rows[0]['figure_data']['impulse']
        t = d['t'] - d['event_time']
        on = t[np.abs(np.asarray(d['d'])) > 0]
        if on.size:
            for ax in axes:
                ax.axvspan(
                    on[0],
                    on[-1],
                    color='0.85',
                    zorder=0,
                    label=f'disturbance {np.max(np.abs(d["d"])):.0f} N·m',
                )
    if tmax:
        for ax in axes:
            ax.axhline(tmax, color='r', lw=0.8, ls='-.')
            ax.axhline(-tmax, color='r', lw=0.8, ls='-.', label='±T_max')
            ax.set_ylim(-1.25 * tmax, 1.25 * tmax)
    axes[0].set_title('control effort during the impulse: request u (clipped at ±T_max)')
    axes[1].set_title('delivered actuator torque τ (after the lag T_act)')
    axes[0].set_ylabel('u [N·m]')
    axes[1].set_ylabel('τ [N·m]')
    axes[1].set_xlabel('time after the impulse start [s]')
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.set_xlim(-0.1, 2.0)
    fig.tight_layout()
    _outside_legend(fig, axes[0])
    save_figure(fig, path)


def plot_bode_grid(rows, path):
    """
    One panel per scheme.

    |G_d| analytic (line) against identified (dots at valid bins, grey crosses at low-coherence
    bins), so each identification can be checked on its own.
    """
    rows = _with_data(rows, 'analytic')
    col = _colours(rows)
    n = max(len(rows), 1)
    ncol = 4 if n > 6 else min(n, 3)
    nrow = int(np.ceil(n / ncol))
    fig, axes = plt.subplots(
        nrow, ncol, figsize=(4.2 * ncol, 2.9 * nrow), sharex=True, sharey=True, squeeze=False
    )
    for ax, r in zip(axes.ravel(), rows):
        fd = r['figure_data']
        a = fd['analytic']
        ax.semilogx(a['f'], _db(a['G_d']), color=col[r['label']], lw=1.0, label='analytic')
        ident = fd.get('identified')
        if ident is not None:
            f, ok = ident['f'], ident['G_d_valid']
            ax.plot(
                f[ok],
                _db(ident['G_d'][ok]),
                'o',
                ms=2.0,
                mfc='none',
                mew=0.6,
                color='k',
                label='identified',
            )
            ax.plot(
                f[~ok],
                _db(ident['G_d'][~ok]),
                'x',
                ms=2.0,
                mew=0.5,
                color='0.7',
                label='low coherence',
            )
        agree = r.get('identified_vs_analytic') or {}
        flag = ''
        if agree and not (
            all(agree.get('peaks_agree', [True])) and agree.get('bandwidth_agrees', True)
        ):
            flag = '  ⚠ disagrees'
        ax.set_title(r['label'] + flag, fontsize=9, color='r' if flag else 'k')
        ax.grid(True, which='both', alpha=0.3)
        ax.set_xlim(0.1, 30)
        ax.set_ylim(-140, -50)
    for ax in axes.ravel()[len(rows):]:
        ax.set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel('frequency [Hz]')
    for ax in axes[:, 0]:
        ax.set_ylabel('|G_d| [dB]')
    axes[0, 0].legend(fontsize=7, loc='lower left')
    fig.suptitle('G_d = φ_m/d per scheme: analytic closed loop versus H1 identification', y=1.0)
    fig.tight_layout()
    save_figure(fig, path)
