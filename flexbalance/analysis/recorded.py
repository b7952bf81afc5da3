"""
Recorded ROS topics → time series on the IMU samples → checked SPEC §4 report (pure).

What the ``metrics`` node records (``kind → [(stamp_ns, values...)]`` for the kinds of
:data:`KINDS`, also as a CSV, :func:`read_csv`) is aligned on the IMU samples
(:func:`aligned_series`), measured like the offline tools measure (:func:`measures`) and
checked before it counts (:func:`evaluate`, with :func:`~.run_checks.check_run`): a fall, a
scenario that never reached the loop, saturation for most of the window or missing samples
give ``"status": "error"`` with the reason and the measures null, never a number.
"""

from __future__ import annotations

import csv
from dataclasses import fields

import numpy as np

from .run_checks import check_run
from .time_domain import impulse_metrics, ImpulseMetrics, step_metrics, StepMetrics
from ..topics import align, phi_signal

KINDS = ('imu', 'imu_ideal', 'command', 'reference', 'disturbance')
CSV_HEADER = ['kind', 'stamp_ns', 'v0', 'v1', 'v2']
MEASURE_KEYS = {
    'step': tuple(f.name for f in fields(StepMetrics)),
    'impulse': tuple(f.name for f in fields(ImpulseMetrics)),
}


def aligned_series(records: dict) -> dict:
    """
    Put the recorded topics on the IMU sample times (stamps of ``imu`` or ``imu_ideal``).

    The records as :func:`flexbalance.topics.align` takes them (``grid='either'``: the
    best-effort ``imu`` may lose a sample the reliable ``imu_ideal`` has).

    Parameters
    ----------
    records : dict
        ``kind → list of (stamp_ns, values...)`` for the kinds of :data:`KINDS`, in arrival
        order.  Reference and disturbance stamps are the times they take effect.

    Returns
    -------
    dict
        ``stamp_ns`` (N,) int, ``t`` (N,) s from the first sample, ``y`` (N, 3) measured and
        ``y_ideal`` (N, 3) ideal ``(φ_m, φ̇_m, a_m)`` (NaN where not recorded), ``measured``
        and ``ideal`` (N,) bool where each was recorded, ``u`` (N,) command answering each
        sample (the held one if none answered), ``answered`` (N,) bool, ``reference``
        (N, 2), ``disturbance`` (N,).

    Raises
    ------
    ValueError
        If no IMU sample was recorded.

    """
    widths = {'imu': 3, 'imu_ideal': 3, 'command': 1, 'reference': 2, 'disturbance': 1}

    def stream(kind):
        rows = records.get(kind, [])
        stamps = np.array([r[0] for r in rows], dtype=np.int64)
        values = np.array([r[1: 1 + widths[kind]] for r in rows], dtype=float)
        return stamps, values.reshape(len(rows), widths[kind])

    a = align(
        stream('imu'),
        stream('imu_ideal'),
        command=stream('command'),
        reference=stream('reference'),
        disturbance=stream('disturbance'),
        grid='either',
    )
    keys = ('stamp_ns', 't', 'y', 'y_ideal', 'measured', 'ideal', 'u', 'answered', 'reference',
            'disturbance')
    return {k: getattr(a, k) for k in keys}


def _phi(series: dict, signal: str):
    """Return the φ_m column the measures use, its name and its samples (``phi_signal``)."""
    return phi_signal(
        series['y'], series['y_ideal'], series['ideal'], series['measured'], signal
    )


def measures(
    series: dict,
    scenario: str,
    event_time: float,
    amplitude: float,
    torque_max: float,
    signal: str = 'auto',
) -> dict:
    """
    Return the SPEC §4 measures of an aligned record (same calls as ``flexbalance simulate``).

    No check that the run is a result: :func:`evaluate` adds those.

    Parameters
    ----------
    series : dict
        From :func:`aligned_series`.
    scenario : {'step', 'impulse'}
        Which measures.
    event_time : float
        Step / impulse time after the first sample, s.
    amplitude : float
        Step size (rad) for 'step'; unused for 'impulse'.
    torque_max : float
        N·m, for the saturation time.
    signal : {'auto', 'ideal', 'measured'}
        Which φ_m: the ideal one (SPEC §4 time-domain measures) if it holds every sample
        ('auto', :func:`flexbalance.topics.phi_signal`).

    Returns
    -------
    dict
        ``scenario``, ``signal``, ``samples``, ``event_time_s`` and the measures.

    """
    phi, used, rows = _phi(series, signal)
    t, phi, u = series['t'][rows], phi[rows], series['u'][rows]
    out = {
        'scenario': scenario,
        'signal': used,
        'samples': int(len(t)),
        'event_time_s': event_time,
    }
    if scenario == 'step':
        out.update(step_metrics(t, phi, event_time, phi[0], phi[0] + amplitude).as_dict())
    elif scenario == 'impulse':
        out.update(impulse_metrics(t, phi, u, event_time, torque_max, phi[0]).as_dict())
    else:
        raise ValueError(f"scenario: expected 'step' or 'impulse', got {scenario!r}")
    return out


def error_result(scenario: str, reason: str, **extra) -> dict:
    """Return the report of a run that is no result: status, reason, the measures null."""
    out = {'status': 'error', 'reason': reason, 'scenario': scenario}
    out.update(dict.fromkeys(MEASURE_KEYS.get(scenario, ()), None))
    out.update(extra)
    return out


def evaluate(
    series: dict,
    scenario: str,
    event_time: float,
    end_time: float,
    amplitude: float,
    plant,
    signal: str = 'auto',
    delivered: bool = True,
    impulse_width: float = 0.05,
    problems=(),
) -> dict:
    """
    Return the checked report of a recorded run: the measures, or an error with its reason.

    Parameters
    ----------
    series : dict
        From :func:`aligned_series`, times from the scenario's start.
    scenario : {'step', 'impulse'}
        Which scenario was run.
    event_time, end_time : float
        Event and end of the window, s.
    amplitude : float
        Step size (rad) or pulse torque (N·m).
    plant : PlantParameters
        For the checks (fall angle, T_max, I_0, T_s).
    signal : {'auto', 'ideal', 'measured'}
        As :func:`measures`.
    delivered : bool
        False if the scenario's reference / disturbance did not reach its subscriber.
    impulse_width : float
        Pulse length, s.
    problems : iterable of str
        Reasons found by the caller (e.g. from the ROS graph); any makes the run an error.

    Returns
    -------
    dict
        ``status`` ('ok' or 'error'), ``reason`` (None when ok), the measures (None on an
        error), ``checks`` (:meth:`~flexbalance.analysis.run_checks.RunCheck.as_dict`).

    """
    phi, used, rows = _phi(series, signal)
    check = check_run(
        series['t'][rows],
        phi[rows],
        series['u'][rows],
        scenario,
        event_time,
        end_time,
        amplitude,
        plant,
        delivered=delivered,
        impulse_width=impulse_width,
    )
    reasons = list(problems) + list(check.reasons)
    if reasons:
        return error_result(
            scenario,
            '; '.join(reasons),
            signal=used,
            samples=check.samples,
            event_time_s=event_time,
            checks=check.as_dict(),
        )
    out = {'status': 'ok', 'reason': None}
    out.update(measures(series, scenario, event_time, amplitude, plant.torque_max, signal))
    out['checks'] = check.as_dict()
    return out


def read_csv(path) -> dict:
    """Return the records (as :func:`aligned_series` takes them) of a CSV the node wrote."""
    records = {k: [] for k in KINDS}
    with open(path, newline='') as fh:
        for row in csv.DictReader(fh):
            vals = [float(row[c]) for c in ('v0', 'v1', 'v2') if row[c] != '']
            records[row['kind']].append((int(row['stamp_ns']), *vals))
    return records
