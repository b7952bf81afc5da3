"""
A recorded run read from a bag and put on the IMU sample times.

:func:`load_run` reads the topics of a run (any subset but the IMU) and decodes the IMU with
the controller's own decoder (:func:`flexbalance.imu.frames.decode`); :func:`align` puts
everything on the IMU samples the way the nodes apply it (:func:`flexbalance.topics.align`):
the command answering a sample carries that sample's stamp and is held until the next one; a
reference or disturbance takes effect at its stamp (stamp 0: from the sample after the last one
logged before it, :func:`flexbalance.topics.effective_stamp`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, List, Optional

import numpy as np

from .bag import (
    bag_topics,
    BagError,
    DIAGNOSTICS_TYPE,
    IMU_TYPE,
    JOINT_STATE_TYPE,
    open_bag,
    read_messages,
    resolve_topic,
    WRENCH_TYPE,
)
from ..imu.frames import decode, ImuFrameError, ImuMounting
from ..topics import (
    align as align_samples,
    effective_stamp,
    imu_vectors,
    NO_SAMPLE,
    reference_values,
    stamp_ns,
    torque_about,
)

ROLE_TYPES = {
    'imu': IMU_TYPE,
    'imu_ideal': IMU_TYPE,
    'command': WRENCH_TYPE,
    'reference': JOINT_STATE_TYPE,
    'disturbance': WRENCH_TYPE,
    'diagnostics': DIAGNOSTICS_TYPE,
    'excitation': WRENCH_TYPE,
}
GAP_FACTOR = 1.5  # a stamp step longer than this many sample periods is a gap


@dataclass(frozen=True)
class TopicNames:
    """
    The bag topic of each role; ``required`` roles must be present (the user named them).

    A name matches with or without the leading slash (``imu`` finds ``/imu``).
    """

    imu: str = 'imu'
    imu_ideal: str = 'imu_ideal'
    command: str = 'command'
    reference: str = 'reference'
    disturbance: str = 'disturbance'
    diagnostics: str = '/diagnostics'
    excitation: str = 'excitation'
    required: frozenset = frozenset({'imu'})


@dataclass
class Stream:
    """Messages of one topic: header stamps and log (receive) times in ns, and values."""

    topic: str
    stamp_ns: np.ndarray
    log_ns: np.ndarray
    values: np.ndarray


@dataclass
class Run:
    """What a bag holds for a run: its topics, the topic used per role, and the streams."""

    path: str
    topics: Dict[str, tuple]
    used: Dict[str, Optional[str]]
    streams: Dict[str, Optional[Stream]]
    rejected: Dict[str, List[str]] = field(default_factory=dict)


def _stream(topic, rows, width):
    stamps = np.array([r[0] for r in rows], dtype=np.int64)
    logs = np.array([r[1] for r in rows], dtype=np.int64)
    values = np.array([r[2:] for r in rows], dtype=float).reshape(len(rows), width)
    return Stream(topic, stamps, logs, values)


def load_run(path, names: TopicNames, mounting: ImuMounting, plane: str) -> Run:
    """
    Read the run's topics from the bag at ``path``.

    Raises
    ------
    BagError
        The bag cannot be read, a required topic is missing (the message lists the bag's
        topics), a topic has the wrong type (the message names it), or no IMU sample decodes.

    """
    reader = open_bag(path)
    try:
        topics = bag_topics(reader)
        used = {
            role: resolve_topic(
                topics, getattr(names, role), ROLE_TYPES[role], role in names.required, role
            )
            for role in ROLE_TYPES
        }
        streams, rejected = {}, {}
        for role, topic in used.items():
            if topic is None:
                streams[role] = None
                continue
            rows, bad = [], []
            for log_ns, msg in read_messages(reader, topic):
                row = _row(role, msg, mounting, plane)
                if isinstance(row, str):
                    bad.append(row)
                else:
                    rows.append((stamp_ns(msg.header.stamp), log_ns) + row)
            width = {'imu': 3, 'imu_ideal': 3, 'reference': 2, 'diagnostics': 0}.get(role, 1)
            streams[role] = _stream(topic, rows, width)
            if bad:
                rejected[role] = bad
    finally:
        reader.close()
    if not len(streams['imu'].stamp_ns):
        reason = f'; rejected: {rejected["imu"][0]}' if 'imu' in rejected else ''
        raise BagError(f'{path}: the IMU topic {used["imu"]!r} holds no usable sample{reason}')
    return Run(str(path), topics, used, streams, rejected)


def _row(role, msg, mounting, plane):
    """Return the values of one message, or a string saying why it was rejected."""
    if role in ('imu', 'imu_ideal'):
        try:
            return tuple(decode(*imu_vectors(msg), mounting))
        except ImuFrameError as exc:
            return f'stamp {stamp_ns(msg.header.stamp)} ns: {exc}'
    if role == 'reference':
        values = reference_values(msg)
        if values is None:
            return f'stamp {stamp_ns(msg.header.stamp)} ns: no position'
        return values
    if role == 'diagnostics':
        return ()
    return (torque_about(msg, plane),)


@dataclass
class Samples:
    """
    A run on its IMU samples.

    ``t`` (s) from the first sample; ``y``/``y_ideal`` (N, 3) ``(φ_m, φ̇_m, a_m)``, NaN where
    not recorded; ``u`` the command in force (held), ``answered`` whether a command carries the
    sample's stamp; ``reference`` (N, 2); ``disturbance`` (N,); ``dt`` the median sample
    period; ``gaps`` the stamp steps longer than ``GAP_FACTOR·dt``; ``duplicates`` repeated
    IMU stamps (dropped, first kept); ``measured``, ``ideal`` where each stream has a sample
    (:class:`flexbalance.topics.Aligned`).
    """

    stamp_ns: np.ndarray
    t: np.ndarray
    log_ns: np.ndarray
    y: np.ndarray
    y_ideal: np.ndarray
    u: np.ndarray
    answered: np.ndarray
    reference: np.ndarray
    disturbance: np.ndarray
    dt: float
    gaps: list
    duplicates: int
    measured: np.ndarray
    ideal: np.ndarray


def _effective(stream: Stream, imu_stamps_by_log, imu_log):
    """Return when scheduled values take effect: stamp 0 after the last IMU sample logged."""
    idx = np.searchsorted(imu_log, stream.log_ns, side='right') - 1
    last = np.where(idx >= 0, imu_stamps_by_log[np.maximum(idx, 0)], NO_SAMPLE)
    return effective_stamp(stream.stamp_ns, last)


def align(run: Run) -> Samples:
    """Put the run's streams on its IMU samples (see the module docstring)."""
    imu = run.streams['imu']
    by_log = np.argsort(imu.log_ns, kind='stable')
    imu_log = imu.log_ns[by_log]
    imu_stamps_by_log = np.maximum.accumulate(imu.stamp_ns[by_log])

    def stream(role, scheduled=False):
        s = run.streams.get(role)
        if s is None or not len(s.stamp_ns):
            return None
        stamps = _effective(s, imu_stamps_by_log, imu_log) if scheduled else s.stamp_ns
        return stamps, s.values

    a = align_samples(
        (imu.stamp_ns, imu.values),
        stream('imu_ideal'),
        stream('command'),
        stream('reference', scheduled=True),
        stream('disturbance', scheduled=True),
    )
    stamps = a.stamp_ns
    n = len(stamps)
    dt = float(np.median(np.diff(stamps))) * 1e-9 if n > 1 else float('nan')
    gaps = []
    if n > 1:
        steps = np.diff(stamps) * 1e-9
        for k in np.nonzero(steps > GAP_FACTOR * dt)[0]:
            gaps.append(
                {
                    'after_s': float((stamps[k] - stamps[0]) * 1e-9),
                    'duration_s': float(steps[k]),
                    'missing_samples': int(round(steps[k] / dt)) - 1,
                }
            )
    return Samples(
        stamp_ns=stamps,
        t=a.t,
        log_ns=imu.log_ns[a.first],
        y=a.y,
        y_ideal=a.y_ideal,
        u=a.u,
        answered=a.answered,
        reference=a.reference,
        disturbance=a.disturbance,
        dt=dt,
        gaps=gaps,
        duplicates=a.duplicates,
        measured=a.measured,
        ideal=a.ideal,
    )
