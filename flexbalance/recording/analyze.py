"""
``flexbalance analyze``: the measures of a recorded run, from the simulator or from a robot.

For each event (:mod:`.events`) the SPEC §4 measures are computed with the functions the
offline tools use (:func:`~flexbalance.analysis.time_domain.step_metrics`,
:func:`~flexbalance.analysis.time_domain.impulse_metrics`) on a window of the run:

* the window of event i runs from the record start (i = 0) or the midpoint between event i−1
  and event i, to event i+1 or the record end;
* the baseline (initial value of a step, zero of an impulse's extremes) is φ_m at the first
  sample of the window — for a single event, φ_m[0], as ``flexbalance simulate`` and the metrics
  node take it, so a simulated run gives the simulator's numbers;
* φ_m is the ideal one when the bag's ``imu_ideal`` holds every sample (``signal='auto'``),
  else the measured (:func:`flexbalance.topics.phi_signal`).

A measure that could not be taken is never a number: a fall (|φ_m| beyond
:data:`FALL_ANGLE_RAD` or not finite) or a step that has not settled by the end of its window
is a *failure* (``failures``), a measure without its data (no command topic, ...) is *not
measured* (``not_measured``); both say why.  A sweep gives the identified G_d or G_r with
coherence (:mod:`flexbalance.analysis.frequency_response`).  Every bag also gets what it holds
without events: message rates, gaps, the latency of the command after the IMU sample it
answers (both receive times), and the spectrum of a_m.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
from typing import Optional, Sequence

import numpy as np

from .events import Event, EventSettings, find_events
from .run import align, load_run, Samples, TopicNames
from ..analysis.frequency_response import (
    IdentificationSettings,
    identified_bandwidth,
    identified_peaks,
    low_coherence_bands,
    tfestimate,
)
from ..analysis.time_domain import impulse_metrics, step_metrics
from ..imu.frames import ImuMounting
from ..model import nominal_parameters
from ..topics import phi_signal

FALL_ANGLE_RAD = 1.0  # |φ_m| beyond this is a fall (as the design tools' screening takes it)
MEASURES = (
    'settling_time_s',
    'overshoot_pct',
    'impulse_max_deg',
    'impulse_min_deg',
    'effort_peak_nm',
    'effort_rms_nm',
    'saturation_time_s',
)
STEP_MEASURES = ('settling_time_s', 'overshoot_pct')
IMPULSE_MEASURES = ('impulse_max_deg', 'impulse_min_deg')
EFFORT_MEASURES = ('effort_peak_nm', 'effort_rms_nm', 'saturation_time_s')
IDENTIFICATION_F_MAX_HZ = 50.0  # identified responses are kept up to here
SWEEP_LEAD_S = 0.5  # quiet time before a sweep used as the resting output
SPECTRUM_SEGMENT_S = 4.0  # Welch segment of the a_m spectrum (0.25 Hz resolution)
CONTINUOUS_ROLES = ('imu', 'imu_ideal', 'command', 'diagnostics')  # streams with a rate


@dataclass(frozen=True)
class AnalysisOptions:
    """
    How to read and measure a bag.

    Attributes
    ----------
    topics : TopicNames
    plane : {'frontal', 'sagittal'}
    mounting : dict
        Extra :meth:`ImuMounting.for_plane` arguments (axis, sign, up_axis, remove_gravity).
    signal : {'auto', 'ideal', 'measured'}
    events : sequence of Event, optional
        Given events (``--events``) instead of the ones found in the bag.
    step_rad : float
        Step size of a given step when the bag has no reference, rad.
    plant : PlantParameters, optional
        T_max, l, g and the resonance bands (default: the nominal plant).
    event_settings : EventSettings

    """

    topics: TopicNames = TopicNames()
    plane: str = 'frontal'
    mounting: dict = field(default_factory=dict)
    signal: str = 'auto'
    events: Optional[Sequence[Event]] = None
    step_rad: float = math.radians(1.0)
    plant: object = None
    event_settings: EventSettings = EventSettings()


def _plant(options):
    return options.plant if options.plant is not None else nominal_parameters()


def _windows(t, events):
    """Return the ``(a, b)`` sample index range of each event's window (module docstring)."""
    out = []
    for i, ev in enumerate(events):
        start = t[0] if i == 0 else 0.5 * (events[i - 1].time_s + ev.time_s)
        a = int(np.searchsorted(t, start - 1e-12))
        b = len(t)
        if i < len(events) - 1:
            b = int(np.searchsorted(t, events[i + 1].time_s - 1e-12))
        out.append((a, b))
    return out


def measure_event(event: Event, t, phi, u, torque_max, has_command, gaps=()) -> dict:
    """
    Measure one event on its window ``t, phi, u`` (arrays of the window only).

    Returns a dict with ``kind``, ``time_s``, every name of :data:`MEASURES` (a number, or None
    with the reason in ``failures`` / ``not_measured``) and the window.
    """
    rec = {'kind': event.kind, 'time_s': event.time_s, 'source': event.source}
    rec.update(dict.fromkeys(MEASURES))
    rec.update(
        amplitude=event.amplitude,
        window_s=[float(t[0]), float(t[-1])] if len(t) else None,
        gaps_in_window=sum(1 for g in gaps if t[0] <= g['after_s'] <= t[-1]) if len(t) else 0,
        failures={},
        not_measured={},
    )
    own = STEP_MEASURES if event.kind == 'step' else IMPULSE_MEASURES
    wanted = own + EFFORT_MEASURES
    after = t >= event.time_s - 1e-12
    if not np.any(after):
        rec['failures'] = dict.fromkeys(wanted, 'no IMU sample after the event')
        return rec
    p_after = phi[after]
    if not np.all(np.isfinite(p_after)) or np.max(np.abs(p_after)) > FALL_ANGLE_RAD:
        k = int(np.argmax(~np.isfinite(p_after) | (np.abs(p_after) > FALL_ANGLE_RAD)))
        reason = (
            f'fall: |φ_m| passed {math.degrees(FALL_ANGLE_RAD):.0f}° at t = '
            f'{t[after][k]:.3f} s'
        )
        rec['failures'] = dict.fromkeys(wanted, reason)
        return rec
    baseline = float(phi[0])
    if event.kind == 'step':
        m = step_metrics(t, phi, event.time_s, baseline, baseline + event.amplitude)
        rec['overshoot_pct'] = m.overshoot_pct
        if math.isfinite(m.settling_time_s):
            rec['settling_time_s'] = m.settling_time_s
        else:
            rec['failures']['settling_time_s'] = (
                f'did not settle: still outside the band at the end of its window '
                f'(t = {t[-1]:.3f} s, {t[-1] - event.time_s:.3f} s after the step)'
            )
    if has_command:
        m = impulse_metrics(t, phi, u, event.time_s, torque_max, baseline)
        for name in EFFORT_MEASURES:
            rec[name] = getattr(m, name)
        if event.kind == 'impulse':
            rec['impulse_max_deg'], rec['impulse_min_deg'] = m.impulse_max_deg, m.impulse_min_deg
    else:
        rec['not_measured'] = dict.fromkeys(EFFORT_MEASURES, 'no command topic in the bag')
        if event.kind == 'impulse':  # the angle extremes do not need the command
            m = impulse_metrics(t, phi, np.zeros_like(phi), event.time_s, torque_max, baseline)
            rec['impulse_max_deg'], rec['impulse_min_deg'] = m.impulse_max_deg, m.impulse_min_deg
    return rec


def _given_events(events, samples: Samples, options, has_reference, has_disturbance):
    """Return the given events with their amplitude from the bag (step size: reference)."""
    out = []
    for ev in events:
        k = min(int(np.searchsorted(samples.t, ev.time_s - 1e-12)), len(samples.t) - 1)
        if ev.kind == 'step':
            jump = samples.reference[k, 0] - samples.reference[max(k - 1, 0), 0]
            amp = float(jump) if has_reference and jump != 0 else options.step_rad
        else:
            window = samples.disturbance[k:]
            amp = float(window[np.argmax(np.abs(window))]) if has_disturbance else 0.0
        out.append(Event(ev.kind, ev.time_s, amp, 0.0, 'given'))
    return out


def _identify(sweep, samples: Samples, phi, plant, next_event_s):
    """Identify G_r (reference sweep) or G_d (disturbance sweep) with coherence."""
    t, dt = samples.t, samples.dt
    a = int(np.searchsorted(t, sweep.start_s - SWEEP_LEAD_S - 1e-12))
    k0 = int(np.searchsorted(t, sweep.start_s - 1e-12))
    end_s = min(next_event_s, t[-1] + dt)
    b = int(np.searchsorted(t, end_s - 1e-12))
    x = samples.reference[a:b, 0] if sweep.signal == 'reference' else samples.disturbance[a:b]
    x = x - x[0]
    rest = np.mean(phi[a:k0]) if k0 > a else phi[a]
    y = phi[a:b] - rest
    span = (b - a) * dt
    defaults = IdentificationSettings()
    settings = IdentificationSettings(segment_s=min(defaults.segment_s, 0.5 * span))
    est = tfestimate(x, y, dt, settings)
    keep = est.frequency_hz <= IDENTIFICATION_F_MAX_HZ
    f_lo = 1.0 / settings.segment_s
    out = {
        'name': 'G_r' if sweep.signal == 'reference' else 'G_d',
        'input': sweep.signal,
        'window_s': [float(t[a]), float(t[b - 1])],
        'segment_s': settings.segment_s,
        'frequency_hz': est.frequency_hz[keep],
        'magnitude_db': est.magnitude_db[keep],
        'phase_deg': np.degrees(np.angle(est.response[keep])),
        'coherence': est.coherence[keep],
        'valid': est.valid[keep],
        'low_coherence_bands_hz': low_coherence_bands(est, (f_lo, IDENTIFICATION_F_MAX_HZ)),
    }
    if sweep.signal == 'reference':
        bw = identified_bandwidth(est)
        out['bandwidth_hz'] = bw if math.isfinite(bw) else None
    else:
        # a band the window is too short to resolve is left out
        out['resonance_peaks'] = [
            {'band_hz': list(band), 'frequency_hz': pk.frequency_hz,
             'magnitude_db': pk.magnitude_db, 'coherence': pk.coherence, 'valid': pk.valid}
            for band, pk in identified_peaks(est, plant, skip_unresolved=True)
        ]
    return out


def _spectrum(a_m, dt):
    """Return the Welch PSD of a_m ((m/s²)²/Hz) and its largest peaks above 1 Hz."""
    from scipy.signal import find_peaks, welch

    nperseg = min(len(a_m), int(round(SPECTRUM_SEGMENT_S / dt)))
    f, psd = welch(a_m - np.mean(a_m), fs=1.0 / dt, nperseg=nperseg)
    with np.errstate(divide='ignore'):
        db = 10 * np.log10(psd)
    idx, props = find_peaks(np.where(np.isfinite(db), db, -400.0), prominence=6.0)
    idx = [i for i in idx if f[i] >= 1.0]
    top = sorted(idx, key=lambda i: -db[i])[:5]
    return {
        'frequency_hz': f,
        'psd': psd,
        'rms_m_s2': float(np.std(a_m)),
        'peaks_hz': [float(f[i]) for i in sorted(top)],
        'peaks_db': [float(db[i]) for i in sorted(top)],
    }


def _rates_and_latency(run, samples: Samples):
    rates = {}
    for role in CONTINUOUS_ROLES:
        s = run.streams.get(role)
        if s is None or len(s.log_ns) < 2:
            continue
        span = (s.log_ns.max() - s.log_ns.min()) * 1e-9
        rates[role] = (len(s.log_ns) - 1) / span if span > 0 else None
    rates['imu_from_stamps'] = 1.0 / samples.dt if samples.dt > 0 else None
    cmd = run.streams.get('command')
    if cmd is None or not len(cmd.stamp_ns):
        return rates, None
    stamps, first = np.unique(cmd.stamp_ns, return_index=True)
    i = np.searchsorted(samples.stamp_ns, stamps)
    n = len(samples.stamp_ns)
    ok = (i < n) & (samples.stamp_ns[np.minimum(i, n - 1)] == stamps)
    lat = (cmd.log_ns[first][ok] - samples.log_ns[i[ok]]) * 1e-9
    latency = {
        'matched_commands': int(np.count_nonzero(ok)),
        'unanswered_samples': int(np.count_nonzero(~samples.answered)),
    }
    if len(lat):
        latency.update(
            median_s=float(np.median(lat)),
            p99_s=float(np.percentile(lat, 99)),
            max_s=float(np.max(lat)),
        )
    return rates, latency


def _mounting_record(mounting) -> dict:
    """Return the mounting the bag was decoded with, as ``analysis.json`` records it."""
    return {
        'axis': mounting.axis, 'sign': mounting.sign, 'up_axis': mounting.up_axis,
        'remove_gravity': mounting.remove_gravity, 'length_m': mounting.length,
        'gravity_m_s2': mounting.gravity,
    }


def analyze_bag(path, options: AnalysisOptions = AnalysisOptions()):
    """
    Analyse the run in the bag at ``path``.

    Returns
    -------
    (dict, dict)
        The analysis (what ``analysis.json`` holds; arrays as ndarrays) and the series the
        figures draw (``samples``, ``phi``, ``spectrum``).

    Raises
    ------
    BagError
        Unreadable bag, missing required topic, wrong message type, no IMU sample.

    """
    plant = _plant(options)
    mounting = ImuMounting.for_plane(
        options.plane, length=plant.length, gravity=plant.gravity, **options.mounting
    )
    run = load_run(path, options.topics, mounting, options.plane)
    samples = align(run)
    phi, signal, _ = phi_signal(
        samples.y, samples.y_ideal, samples.ideal, samples.measured, options.signal
    )
    has = {role: s is not None and len(s.stamp_ns) > 0 for role, s in run.streams.items()}
    found = find_events(
        samples.t,
        samples.reference[:, 0] if has['reference'] else None,
        samples.disturbance if has['disturbance'] else None,
        options.event_settings,
    )
    events = found.events
    if options.events is not None:
        events = _given_events(
            options.events, samples, options, has['reference'], has['disturbance']
        )
    records = [
        measure_event(
            ev, samples.t[a:b], phi[a:b], samples.u[a:b], plant.torque_max, has['command'],
            samples.gaps,
        )
        for ev, (a, b) in zip(events, _windows(samples.t, events))
    ]
    identification = []
    for sw in found.sweeps:
        nxt = min((e.time_s for e in events if e.time_s > sw.end_s), default=math.inf)
        identification.append(_identify(sw, samples, phi, plant, nxt))
    spectrum = _spectrum(samples.y[:, 2], samples.dt) if len(samples.t) > 16 else None
    rates, latency = _rates_and_latency(run, samples)
    result = {
        'bag': str(path),
        'topics': {n: {'type': t, 'messages': c} for n, (t, c) in sorted(run.topics.items())},
        'used_topics': run.used,
        'plane': options.plane,
        'mounting': _mounting_record(mounting),
        'signal': signal,
        'samples': int(len(samples.t)),
        'duration_s': float(samples.t[-1]) if len(samples.t) else 0.0,
        'sample_period_s': samples.dt,
        'rates_hz': rates,
        'gaps': samples.gaps,
        'duplicate_imu_stamps': samples.duplicates,
        'rejected_messages': {
            k: {'count': len(v), 'first': v[:3]} for k, v in run.rejected.items()
        },
        'latency': latency,
        'events': records,
        'sweeps': [vars(s) for s in found.sweeps],
        'identification': identification,
        'unclassified_changes': [
            {'signal': s, 'start_s': a, 'end_s': b} for s, a, b in found.unclassified
        ],
        'a_m_spectrum': None if spectrum is None else {
            k: spectrum[k] for k in ('rms_m_s2', 'peaks_hz', 'peaks_db')
        },
        'not_measured': _not_measured(run, events, found),
    }
    return result, {'samples': samples, 'phi': phi, 'spectrum': spectrum}


def _not_measured(run, events, found):
    """List what the bag could not give, and why."""
    out = []

    def why(role, what):
        s = run.streams.get(role)
        if s is None:
            return f'no {role} topic in the bag'
        if not len(s.stamp_ns):
            return f'the {role} topic {s.topic!r} holds no messages'
        return f'no {what} in {s.topic!r}'

    if not any(e.kind == 'step' for e in events):
        out.append({'measure': 'step response (settling_time_s, overshoot_pct)',
                    'reason': why('reference', 'reference step')})
    if not any(e.kind == 'impulse' for e in events):
        out.append({'measure': 'impulse response (impulse_max_deg, impulse_min_deg)',
                    'reason': why('disturbance', 'disturbance pulse')})
    cmd = run.streams.get('command')
    if cmd is None or not len(cmd.stamp_ns):
        out.append({'measure': 'effort and latency', 'reason': why('command', '')})
    if not found.sweeps:
        out.append({'measure': 'identified G_d / G_r',
                    'reason': 'no sweep (chirp) in the reference or the disturbance'})
    ideal = run.streams.get('imu_ideal')
    if ideal is None or not len(ideal.stamp_ns):
        out.append({'measure': 'ideal φ_m', 'reason': why('imu_ideal', '') + ': the measures '
                    'use the measured IMU (noise and quantisation included)'})
    return out
