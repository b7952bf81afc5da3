"""Figures of ``flexbalance analyze`` (PNG, matplotlib's Agg backend via report.figures)."""

from __future__ import annotations

import numpy as np

from ..report.figures import finish_time_series, plt, save_figure

MAX_EVENT_PANELS = 6
MAX_POINTS = 20000  # overview lines are decimated to about this many points


def _decimate(n):
    return slice(None, None, max(1, n // MAX_POINTS))


def plot_overview(samples, phi, signal, path, title=''):
    """Plot φ_m, φ_des, command and disturbance over the whole run."""
    s = _decimate(len(samples.t))
    t = samples.t[s]
    fig, axes = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
    ax = axes[0]
    if signal == 'ideal':
        ax.plot(t, np.degrees(samples.y[s, 0]), lw=0.5, color='0.65', label='φ_m measured')
    ax.plot(t, np.degrees(phi[s]), lw=1.0, label=f'φ_m {signal}')
    ax.plot(t, np.degrees(samples.reference[s, 0]), lw=1.0, ls=':', color='k', label='φ_des')
    ax.set_ylabel('angle [deg]')
    ax.legend(loc='best', fontsize=8)
    axes[1].plot(t, samples.u[s], lw=0.8, label='command u')
    if np.any(samples.disturbance):
        axes[1].plot(t, samples.disturbance[s], lw=0.8, color='k', ls=':', label='disturbance d')
    finish_time_series(fig, axes, 'torque [N·m]', title, path)


def plot_events(records, samples, phi, path):
    """Plot φ_m and the command in each event's window (up to :data:`MAX_EVENT_PANELS`)."""
    shown = [r for r in records if r['window_s'] is not None][:MAX_EVENT_PANELS]
    fig, axes = plt.subplots(len(shown), 1, figsize=(9, 2.6 * len(shown)), squeeze=False)
    for ax, rec in zip(axes[:, 0], shown):
        a = int(np.searchsorted(samples.t, rec['window_s'][0] - 1e-12))
        b = int(np.searchsorted(samples.t, rec['window_s'][1] + 1e-12))
        t = samples.t[a:b]
        ax.plot(t, np.degrees(phi[a:b]), lw=1.0, label='φ_m')
        if rec['kind'] == 'step':
            ax.plot(t, np.degrees(samples.reference[a:b, 0]), lw=1.0, ls=':', color='k',
                    label='φ_des')
        ax.axvline(rec['time_s'], color='0.5', lw=0.8)
        ax.set_ylabel('angle [deg]')
        ax.grid(True, alpha=0.3)
        ax2 = ax.twinx()
        ax2.plot(t, samples.u[a:b], lw=0.6, color='tab:red', alpha=0.6, label='u')
        ax2.set_ylabel('u [N·m]', color='tab:red')
        text = ', '.join(
            f'{k} {rec[k]:.4g}' for k in ('settling_time_s', 'overshoot_pct', 'impulse_max_deg',
                                          'impulse_min_deg') if rec[k] is not None
        )
        failed = sorted(set(rec['failures'].values()))
        ax.set_title(f'{rec["kind"]} at {rec["time_s"]:.3f} s: {text}'
                     + (f' — FAILED: {failed[0]}' if failed else ''), fontsize=9)
        ax.legend(loc='upper right', fontsize=8)
    axes[-1, 0].set_xlabel('time [s]')
    save_figure(fig, path)


def plot_spectrum(spectrum, path):
    """Plot the Welch PSD of a_m with its largest peaks marked."""
    fig, ax = plt.subplots(figsize=(8, 3.8))
    f, psd = spectrum['frequency_hz'], spectrum['psd']
    keep = f > 0
    ax.semilogy(f[keep], psd[keep], lw=0.8)
    for fp in spectrum['peaks_hz']:
        ax.axvline(fp, color='tab:red', lw=0.6, ls='--')
    ax.set_xlim(0, min(f[-1], 60.0))
    ax.set_xlabel('frequency [Hz]')
    ax.set_ylabel('PSD of a_m [(m/s²)²/Hz]')
    ax.set_title('vibration spectrum of a_m (measured IMU)')
    ax.grid(True, which='both', alpha=0.3)
    save_figure(fig, path)


def plot_identification(identified, path):
    """Plot the identified magnitude (valid bins bold) and coherence of each response."""
    fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for item in identified:
        f, m, v = item['frequency_hz'], item['magnitude_db'], item['valid']
        sel = f > 0
        line, = axes[0].semilogx(f[sel], np.where(v[sel], m[sel], np.nan), lw=1.2,
                                 label=f'{item["name"]} (valid)')
        axes[0].semilogx(f[sel], m[sel], lw=0.5, alpha=0.4, color=line.get_color())
        axes[1].semilogx(f[sel], item['coherence'][sel], lw=0.8, color=line.get_color(),
                         label=item['name'])
    axes[0].set_ylabel('|G| [dB]')
    axes[0].legend(loc='best', fontsize=8)
    axes[1].set_ylabel('coherence γ²')
    axes[1].set_xlabel('frequency [Hz]')
    axes[1].set_ylim(0, 1.05)
    for a in axes:
        a.grid(True, which='both', alpha=0.3)
    save_figure(fig, path)


def plot_plant_identification(result, dt, path, window_s=2.0):
    """
    Plot the identified plant: measured and model responses, coherence, a time-domain fit.

    ``result`` is an :class:`~flexbalance.analysis.plant_identification.IdentificationResult`.
    """
    r = result.responses
    labels = ('phi_m [rad/(N·m)]', 'dphi_m [rad/(s·N·m)]', 'a_m [m/(s²·N·m)]')
    fig, axes = plt.subplots(3, 2, figsize=(12, 9))
    for i, label in enumerate(labels):
        ax = axes[i, 0]
        ax.semilogx(r.frequency_hz, 20 * np.log10(np.abs(r.response[:, i])), lw=0.5,
                    alpha=0.6, label='measured')
        ax.semilogx(r.frequency_hz, 20 * np.log10(np.sqrt(r.variance[:, i])), lw=0.5,
                    alpha=0.6, label='measured σ')
        ax.semilogx(r.frequency_hz, 20 * np.log10(np.abs(result.model_response[:, i])),
                    lw=1.2, label='identified model')
        ax.set_ylabel(f'|G| {label} [dB]')
        ax.grid(True, which='both', alpha=0.3)
    axes[0, 0].legend(loc='best', fontsize=8)
    axes[2, 0].set_xlabel('frequency [Hz]')
    ax = axes[0, 1]
    for i, name in enumerate(('phi_m', 'dphi_m', 'a_m')):
        ax.semilogx(r.frequency_hz, r.coherence[:, i], lw=0.6, label=name)
    ax.semilogx(r.frequency_hz, r.input_coherence, lw=0.6, label='u')
    ax.set_ylabel('coherence γ²')
    ax.set_ylim(0, 1.05)
    ax.legend(loc='best', fontsize=8)
    ax.grid(True, which='both', alpha=0.3)
    meas, pred = result.time_fit['measured'], result.time_fit['predicted']
    n = len(meas)
    a = n // 2
    b = min(n, a + int(round(window_s / dt)))
    t = np.arange(a, b) * dt
    vaf = result.fit['vaf_pct']
    for ax, i, name in ((axes[1, 1], 0, 'phi_m'), (axes[2, 1], 2, 'a_m')):
        ax.plot(t, meas[a:b, i], lw=0.6, label='measured (band-passed)')
        ax.plot(t, pred[a:b, i], lw=1.0, label='model · u')
        ax.set_ylabel(f'{name} (VAF {vaf[name]:.1f} %)')
        ax.grid(True, alpha=0.3)
    axes[1, 1].legend(loc='best', fontsize=8)
    axes[2, 1].set_xlabel('time [s]')
    save_figure(fig, path)
