"""
Fixed versus self-tuning notch on the ±20 % frequency variants (SPEC §4, issue 7).

Procedure, per variant of :func:`flexbalance.analysis.robustness.plant_variants` in
``FREQUENCY_VARIANTS`` (plus the nominal plant):

1. fixed notch (``pd_notch``, default preset, nominal design): analytic ``G_d`` peaks on the
   variant;
2. adaptive (``pd_adaptive_notch``): the noisy closed loop runs on the variant for ``duration``
   seconds with the IMU errors of SPEC §1.5 and a white disturbance torque of
   ``excitation_rms`` N·m (the broadband part of the walking-like scenario, SPEC §3: the IMU
   noise alone excites the modes too weakly — docs/ADAPTIVE_NOTCH.md); then
   ``closed_loop(scheme, variant)`` at the converged design (``linear_form()`` at the final
   estimate) gives the analytic peaks;
3. the same adaptive scheme with adaptation off (its nominal design) for reference.

Peaks are searched in :func:`~flexbalance.analysis.identification.resonance_bands` of the
variant, as in :func:`~flexbalance.analysis.robustness.analytic_robustness`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
from typing import Dict, List

import numpy as np

FREQUENCY_VARIANTS = ('frequencies-20%', 'frequencies+20%', 'first_pair-20%', 'first_pair+20%')


@dataclass
class AdaptiveRobustness:
    """
    Result of :func:`adaptive_robustness` (dB, Hz).

    Attributes
    ----------
    rows : list of dict, one per plant (``variant``, ``true_hz`` (3), ``estimate_hz`` (3),
        ``error_pct`` (3), ``locked``, ``fixed_db`` (3), ``adaptive_db`` (3),
        ``adaptation_off_db`` (3); NaN peaks for an unstable loop)
    fixed_max_db, adaptive_max_db : first-resonance maximum over the variants
    improvement_db : ``fixed_max_db − adaptive_max_db`` (requirement: ≥ 6 dB)
    nominal : dict scheme → SPEC §4 measures on the nominal plant (see :func:`nominal_measures`)

    """

    rows: List[dict]
    fixed_max_db: float
    adaptive_max_db: float
    improvement_db: float
    nominal: Dict[str, dict] = field(default_factory=dict)
    settings: dict = field(default_factory=dict)

    def as_dict(self):
        return {
            'rows': self.rows,
            'fixed_max_db': self.fixed_max_db,
            'adaptive_max_db': self.adaptive_max_db,
            'improvement_db': self.improvement_db,
            'nominal': self.nominal,
            'settings': self.settings,
        }

    def markdown(self) -> str:
        """Return the robustness table and the nominal table as Markdown."""
        out = [
            '| variant | true f₁ Hz | estimate f₁ Hz | error % | fixed pk1 dB | adaptive pk1 dB '
            '| adaptation off pk1 dB | fixed pk2/pk3 dB | adaptive pk2/pk3 dB |',
            '|---|---|---|---|---|---|---|---|---|',
        ]
        for r in self.rows:
            out.append(
                f'| {r["variant"]} | {r["true_hz"][0]:.3f} | {r["estimate_hz"][0]:.3f} | '
                f'{r["error_pct"][0]:+.2f} | {r["fixed_db"][0]:.2f} | {r["adaptive_db"][0]:.2f} | '
                f'{r["adaptation_off_db"][0]:.2f} | {r["fixed_db"][1]:.2f} / {r["fixed_db"][2]:.2f} | '
                f'{r["adaptive_db"][1]:.2f} / {r["adaptive_db"][2]:.2f} |'
            )
        out.append('')
        out.append(
            f'max first peak over the ±20 % frequency variants: fixed {self.fixed_max_db:.2f} dB, '
            f'adaptive {self.adaptive_max_db:.2f} dB, improvement {self.improvement_db:.2f} dB'
        )
        if self.nominal:
            out += [
                '',
                '| scheme (nominal plant) | T5 s | Δh % | φmin ° | φmax ° | ωc Hz | pk1 | pk2 | pk3 dB |',
                '|---|---|---|---|---|---|---|---|---|',
            ]
            for name, m in self.nominal.items():
                out.append(
                    f'| {name} | {m["settling_time_s"]:.3f} | {m["overshoot_pct"]:.1f} | '
                    f'{m["impulse_min_deg"]:.3f} | {m["impulse_max_deg"]:.3f} | '
                    f'{m["bandwidth_hz"]:.3f} | '
                    + ' | '.join(f'{v:.2f}' for v in m['peaks_db'])
                    + ' |'
                )
        return '\n'.join(out)


def _peaks_db(scheme, plant):
    from ..analysis.closed_loop import closed_loop
    from ..analysis.identification import analytic_peaks, resonance_bands

    cl = closed_loop(scheme, plant)
    if not cl.is_stable:
        return [math.nan] * 3
    return [p.magnitude_db for p in analytic_peaks(cl, resonance_bands(plant))]


def nominal_measures(make, plant) -> dict:
    """
    SPEC §4 measures of a fresh scheme from ``make()`` on ``plant``, as in docs/schemes_filters.md.

    Step and impulse from the nonlinear ideal-sensor simulation, ω_c and the peaks from the
    analytic closed loop.
    """
    from ..analysis.closed_loop import closed_loop
    from ..analysis.identification import analytic_bandwidth
    from ..analysis.time_domain import impulse_metrics, step_metrics
    from ..simulation.scenarios import impulse_scenario, step_scenario
    from ..simulation.simulator import simulate

    dt = plant.sample_period
    sc = step_scenario(dt=dt)
    r = simulate(plant, make(), sc, ideal_sensor=True)
    sm = step_metrics(r.t, r.y_ideal[:, 0], sc.event_time, 0.0, sc.amplitude)
    ic = impulse_scenario(dt=dt)
    r = simulate(plant, make(), ic, ideal_sensor=True)
    im = impulse_metrics(r.t, r.y_ideal[:, 0], r.u, ic.event_time, plant.torque_max)
    s = make()
    return {
        'settling_time_s': float(sm.settling_time_s),
        'overshoot_pct': float(sm.overshoot_pct),
        'impulse_min_deg': float(im.impulse_min_deg),
        'impulse_max_deg': float(im.impulse_max_deg),
        'bandwidth_hz': float(analytic_bandwidth(closed_loop(s, plant))),
        'peaks_db': [float(v) for v in _peaks_db(s, plant)],
    }


def adaptive_robustness(
    plant=None,
    duration=60.0,
    excitation_rms=3.0,
    seed=0,
    variants=FREQUENCY_VARIANTS,
    adaptive='pd_adaptive_notch',
    fixed='pd_notch',
    with_nominal=True,
) -> AdaptiveRobustness:
    """
    Run the comparison described in the module docstring.

    Parameters
    ----------
    plant : PlantParameters, optional
        Nominal plant (default: SPEC §1.6).
    duration : float
        Closed-loop run per variant, s (the tracker needs ≈ 10–25 s, docs/ADAPTIVE_NOTCH.md).
    excitation_rms : float
        RMS of the white disturbance torque, N·m.
    seed : int
        Seed of the IMU noise and of the disturbance.

    """
    from ..analysis.robustness import plant_variants
    from ..model.parameters import PlantParameters
    from ..schemes import make_scheme
    from ..simulation.simulator import simulate

    plant = plant or PlantParameters()
    allv = plant_variants(plant)
    names = ['nominal'] + [v for v in variants if v != 'nominal']
    plants = [allv[n] for n in names]
    n_samples = int(round(duration / plant.sample_period))
    rng = np.random.default_rng(seed)
    disturbance = excitation_rms * rng.standard_normal((n_samples, len(names)))
    scheme = make_scheme(adaptive, plant)
    simulate(plants, scheme, n_samples=n_samples, disturbance=disturbance, seed=seed)
    fixed_scheme = make_scheme(fixed, plant)
    off = make_scheme(adaptive, plant, overrides={'adaptation_enabled': False})
    rows = []
    for name, pv, clone in zip(names, plants, scheme.clones):
        true_hz = list(pv.resonance_freqs_hz)
        est = clone.tracker.frequencies_hz.tolist()
        rows.append(
            {
                'variant': name,
                'true_hz': true_hz,
                'estimate_hz': est,
                'notch_hz': (clone.notch_omegas / (2 * math.pi)).tolist(),
                'error_pct': [100 * (e / t - 1) for e, t in zip(est, true_hz)],
                'locked': bool(clone.diagnostics()['damping_locked']),
                'damping_gain': float(clone.damping_gain_in_use),
                'fixed_db': _peaks_db(fixed_scheme, pv),
                'adaptive_db': _peaks_db(clone, pv),
                'adaptation_off_db': _peaks_db(off, pv),
            }
        )
    var_rows = [r for r in rows if r['variant'] in variants]
    fixed_max = float(np.nanmax([r['fixed_db'][0] for r in var_rows]))
    adaptive_max = float(np.nanmax([r['adaptive_db'][0] for r in var_rows]))
    if any(math.isnan(r['adaptive_db'][0]) for r in var_rows):
        adaptive_max = math.inf  # an unstable variant fails the comparison outright
    nominal = {}
    if with_nominal:
        nominal[fixed] = nominal_measures(lambda: make_scheme(fixed, plant), plant)
        nominal[adaptive] = nominal_measures(lambda: make_scheme(adaptive, plant), plant)
    return AdaptiveRobustness(
        rows,
        fixed_max,
        adaptive_max,
        fixed_max - adaptive_max,
        nominal,
        {
            'duration_s': duration,
            'excitation_rms_Nm': excitation_rms,
            'seed': seed,
            'adaptive': adaptive,
            'fixed': fixed,
        },
    )


def robustness_figure(result: AdaptiveRobustness, path):
    """Bar chart of the first-resonance peak per variant: fixed, adaptive, adaptation off."""
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    names = [r['variant'] for r in result.rows]
    x = np.arange(len(names))
    fig, ax = plt.subplots(figsize=(8, 4))
    for k, (key, label) in enumerate(
        [
            ('fixed_db', result.settings.get('fixed', 'fixed')),
            ('adaptive_db', result.settings.get('adaptive', 'adaptive')),
            ('adaptation_off_db', 'adaptation off'),
        ]
    ):
        ax.bar(x + (k - 1) * 0.27, [r[key][0] for r in result.rows], 0.27, label=label)
    ax.axhline(
        result.fixed_max_db - 6.0,
        color='k',
        ls='--',
        lw=0.8,
        label='fixed max − 6 dB (requirement)',
    )
    ax.set_xticks(x, names, rotation=15)
    ax.set_ylabel('|G_d(jω_r,1)| dB')
    ax.set_ylim(
        min(r['adaptive_db'][0] for r in result.rows) - 5,
        max(r['fixed_db'][0] for r in result.rows) + 3,
    )
    ax.legend(fontsize=8)
    ax.set_title('First-resonance peak: fixed vs self-tuning notch (±20 % frequency variants)')
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
