"""
The experiments in a recorded run: reference steps, disturbance pulses and sweeps.

Works on the inputs held on the IMU sample times (what was in force at each sample), so a
step is found at the first sample it applies to — the ``event_time`` of
:mod:`flexbalance.simulation.scenarios`.

* **step**: a change of φ_des followed by at least ``min_hold_s`` without another change;
* **impulse**: a disturbance that leaves zero and returns to it within ``max_pulse_s``, with at
  most ``max_pulse_changes`` value changes in between (a rectangular pulse has none);
* **sweep**: a run of at least ``sweep_min_changes`` changes, each within ``min_hold_s`` of
  the next (a chirp changes at every sample), in φ_des or in the disturbance;
* anything else (a ramp, a long constant push) is listed as ``unclassified`` and not measured.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import List, Optional, Sequence

import numpy as np

from ..units import check_fields, param


@dataclass(frozen=True)
class EventSettings:
    """Thresholds of the event finder."""

    min_hold_s: float = param(
        0.5, 's', 'a step holds this long; changes closer than this belong to one run', 0.0,
        exclusive_minimum=True,
    )
    max_pulse_s: float = param(
        0.5, 's', 'longest disturbance pulse measured as an impulse', 0.0, exclusive_minimum=True
    )
    max_pulse_changes: int = param(
        3, '', 'value changes allowed inside a pulse (a shaped pulse has a few)', 0
    )
    sweep_min_changes: int = param(50, '', 'changes that make a run a sweep', 1)

    def __post_init__(self):
        check_fields(self, ValueError)


@dataclass(frozen=True)
class Event:
    """
    One experiment to measure.

    kind : 'step' or 'impulse'
    time_s : first sample it applies to, s from the first IMU sample
    amplitude : step Δφ_des (rad) or the pulse's largest torque (N·m, signed)
    duration_s : pulse width (s); 0 for a step
    source : 'reference', 'disturbance' or 'given' (``--events``)
    """

    kind: str
    time_s: float
    amplitude: float = 0.0
    duration_s: float = 0.0
    source: str = 'given'


@dataclass(frozen=True)
class Sweep:
    """A run of many changes of ``signal`` ('reference' or 'disturbance'), start to end (s)."""

    signal: str
    start_s: float
    end_s: float
    changes: int


@dataclass
class FoundEvents:
    """Events (sorted by time), sweeps and unclassified change runs ``(signal, start, end)``."""

    events: List[Event] = field(default_factory=list)
    sweeps: List[Sweep] = field(default_factory=list)
    unclassified: List[tuple] = field(default_factory=list)


def _change_indices(values) -> np.ndarray:
    v = np.asarray(values, dtype=float)
    return np.nonzero(v[1:] != v[:-1])[0] + 1


def _runs(t, idx, gap_s):
    """Group change indices whose times are closer than ``gap_s`` into runs ``[(a, b), ...]``."""
    runs = []
    for k in idx:
        if runs and t[k] - t[runs[-1][1]] < gap_s:
            runs[-1][1] = k
            runs[-1][2] += 1
        else:
            runs.append([k, k, 1])
    return runs


def find_events(t, reference, disturbance, settings: EventSettings = EventSettings()):
    """
    Find the steps, impulses and sweeps in inputs sampled at ``t``.

    Parameters
    ----------
    t : ndarray, shape (N,)
        Sample times, s.
    reference : ndarray, shape (N,) or None
        φ_des in force at each sample, rad.
    disturbance : ndarray, shape (N,) or None
        Disturbance torque in force at each sample, N·m.
    settings : EventSettings
        The thresholds.

    Returns
    -------
    FoundEvents
        Events (sorted by time), sweeps, unclassified change runs.

    """
    t = np.asarray(t, dtype=float)
    out = FoundEvents()
    if reference is not None:
        ref = np.asarray(reference, dtype=float)
        for a, b, n in _runs(t, _change_indices(ref), settings.min_hold_s):
            if n >= settings.sweep_min_changes:
                out.sweeps.append(Sweep('reference', float(t[a]), float(t[b]), n))
            elif n == 1:
                jump = float(ref[a] - ref[a - 1])
                out.events.append(Event('step', float(t[a]), jump, 0.0, 'reference'))
            else:
                out.unclassified.append(('reference', float(t[a]), float(t[b])))
    if disturbance is not None:
        _disturbance_events(t, np.asarray(disturbance, dtype=float), settings, out)
    out.events.sort(key=lambda e: e.time_s)
    return out


def _disturbance_events(t, d, settings, out):
    nonzero = d != 0.0
    edges = np.diff(nonzero.astype(np.int8))
    starts = list(np.nonzero(edges == 1)[0] + 1)
    ends = list(np.nonzero(edges == -1)[0] + 1)
    if nonzero[0]:
        starts.insert(0, 0)
    if len(ends) < len(starts):
        ends.append(len(d))  # still on at the end of the record
    for a, b in zip(starts, ends):
        changes = int(np.count_nonzero(d[a + 1: b] != d[a: b - 1]))
        end_t = float(t[b]) if b < len(t) else float(t[-1])
        width = end_t - float(t[a])
        closed = b < len(d) and a > 0
        if changes >= settings.sweep_min_changes:
            out.sweeps.append(Sweep('disturbance', float(t[a]), end_t, changes))
        elif closed and width <= settings.max_pulse_s and changes <= settings.max_pulse_changes:
            peak = d[a:b][int(np.argmax(np.abs(d[a:b])))]
            out.events.append(Event('impulse', float(t[a]), float(peak), width, 'disturbance'))
        else:
            out.unclassified.append(('disturbance', float(t[a]), end_t))


def parse_given_events(text: Optional[str]) -> Optional[Sequence[Event]]:
    """
    Parse ``--events``: ``KIND@TIME[,KIND@TIME...]``, e.g. ``step@1.0,impulse@6.5``.

    TIME is seconds from the first IMU sample; KIND is ``step`` or ``impulse``.
    """
    if text is None:
        return None
    events = []
    for item in text.split(','):
        item = item.strip()
        if not item:
            continue
        kind, sep, when = item.partition('@')
        try:
            time_s = float(when)
        except ValueError:
            time_s = float('nan')
        if not sep or kind not in ('step', 'impulse') or not np.isfinite(time_s) or time_s < 0:
            raise ValueError(
                f'--events: expected KIND@TIME with KIND step or impulse and TIME ≥ 0 s, '
                f'got {item!r}'
            )
        if any(e.time_s == time_s for e in events):
            raise ValueError(f'--events: two events at {time_s} s; give each its own time')
        events.append(Event(kind, time_s))
    return sorted(events, key=lambda e: e.time_s)
