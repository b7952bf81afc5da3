"""
The topic contract of the nodes and the recordings (pure: numpy, no ROS).

What a message on a run's topics means, stated once for the nodes (rclpy messages), the bag
reader (``rosbags`` messages) and the metrics node's records:

* stamps: a ``builtin_interfaces/Time`` (anything with ``sec`` and ``nanosec``) as integer
  nanoseconds, :func:`stamp_ns`;
* the balance plane's axis: the torque of a command or disturbance ``WrenchStamped`` is about
  :data:`PLANE_TORQUE_AXIS` of the plane (the IMU's standard rotation axis too),
  :func:`torque_about`; the fields of an Imu and a JointState reference,
  :func:`imu_vectors`, :func:`reference_values`;
* the schedule rule: a reference or disturbance takes effect at its stamp, stamp 0 at the
  first sample after the last one seen (:func:`effective_stamp`), held until the next change
  (:class:`Schedule` per sample in the nodes, :func:`held` on recorded arrays);
* the command answering a sample carries that sample's stamp and is held until the next one;
* :func:`align`: recorded topics on the IMU samples, and :func:`phi_signal`, which φ_m of the
  aligned streams the measures use.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass
from typing import Any, List, Tuple

import numpy as np

PLANE_TORQUE_AXIS = {'frontal': 'x', 'sagittal': 'y'}
NO_SAMPLE = -1  # the "last sample" stamp before any sample: stamp 0 then means from stamp 0 on
ANGLE_STREAMS = ('auto', 'ideal', 'measured')
# pending changes a Schedule holds at most: a scenario's few, with room for a streamed reference
SCHEDULE_CAPACITY = 1000


# ---- fields of a message (rclpy and rosbags messages alike: plain attribute access) ---------
def stamp_ns(stamp) -> int:
    """Return a ``builtin_interfaces/Time`` (``sec``, ``nanosec``) as integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def torque_about(wrench_stamped, plane: str) -> float:
    """Return the torque (N·m) about the plane's axis of a ``WrenchStamped``."""
    return float(getattr(wrench_stamped.wrench.torque, PLANE_TORQUE_AXIS[plane]))


def imu_vectors(msg):
    """Return ``(q (w, x, y, z), ω, f)`` of a ``sensor_msgs/Imu`` (``imu.frames.decode``'s)."""
    o, w, a = msg.orientation, msg.angular_velocity, msg.linear_acceleration
    return (o.w, o.x, o.y, o.z), (w.x, w.y, w.z), (a.x, a.y, a.z)


def reference_values(msg):
    """Return ``(φ_des, φ̇_des)`` (rad, rad/s) of a JointState reference, None without position."""
    return reference_from(msg.position, msg.velocity)


def reference_from(position, velocity):
    """Return ``(φ_des, φ̇_des)`` of JointState ``position``, ``velocity``; None if empty."""
    if not len(position):
        return None
    return float(position[0]), float(velocity[0]) if len(velocity) else 0.0


# ---- the schedule rule ------------------------------------------------------------------------
def effective_stamp(stamp, last_sample):
    """
    Return the stamp (ns) from which a scheduled value takes effect.

    A non-zero stamp is the time it takes effect; stamp 0 means "at the next sample": the first
    sample stamped after ``last_sample``, the stamp of the last IMU sample seen when the value
    arrived (:data:`NO_SAMPLE` before any).

    Parameters
    ----------
    stamp : int or ndarray of int
        The message's header stamp, ns.
    last_sample : int or ndarray of int
        Stamp of the last sample seen before the message, ns (broadcast against ``stamp``).

    Returns
    -------
    int or ndarray of int
        ``stamp`` where non-zero, else ``last_sample + 1``.

    """
    if np.ndim(stamp) == 0 and np.ndim(last_sample) == 0:
        return int(stamp) if stamp else int(last_sample) + 1
    stamp = np.asarray(stamp, dtype=np.int64)
    return np.where(stamp == 0, np.asarray(last_sample, dtype=np.int64) + 1, stamp)


class Schedule:
    """
    Values that take effect at a time stamp (ns), per sample: the reference, the disturbance.

    A change applies from the first sample stamped at or after its :func:`effective_stamp`
    (stamp 0: the sample after the last one asked for); changes with equal stamps apply in
    arrival order.  A scenario can so be sent ahead of time and is applied at exactly the
    sample it names, whatever the topic latency.

    At most ``capacity`` changes are pending: when one more comes, the change stamped latest is
    dropped (the new one if it is the latest), so a flood of changes stamped far ahead neither
    grows the memory nor displaces the changes due soonest.

    Parameters
    ----------
    initial : object
        The value in force before any scheduled change.
    capacity : int
        Largest number of pending changes.

    """

    def __init__(self, initial, capacity: int = SCHEDULE_CAPACITY):
        if capacity < 1:
            raise ValueError(f'capacity: must be ≥ 1, got {capacity}')
        self.value = initial
        self.capacity = capacity
        self._pending: List[Tuple[int, int, Any]] = []  # (stamp, arrival order, value), sorted
        self._count = 0
        self._next_stamp = None  # stamp of the first pending change (None: nothing pending)
        self._last_sample = NO_SAMPLE  # the stamp :meth:`at` was last asked for

    def add(self, stamp_ns: int, value) -> bool:
        """
        Schedule ``value`` from ``stamp_ns`` on (0: from the next sample).

        Returns False when the schedule was full and a change was dropped (the latest-stamped
        one: perhaps this one), True otherwise.
        """
        self._count += 1
        entry = (effective_stamp(stamp_ns, self._last_sample), self._count, value)
        bisect.insort(self._pending, entry, key=_order)
        kept = len(self._pending) <= self.capacity
        if not kept:
            self._pending.pop()
        self._next_stamp = self._pending[0][0]
        return kept

    def at(self, stamp_ns: int):
        """Return the value in force at ``stamp_ns``: every pending change stamped ≤ it applied."""
        self._last_sample = stamp_ns
        if self._next_stamp is None or stamp_ns < self._next_stamp:
            return self.value  # the per-sample case: nothing due, two comparisons
        pending = self._pending
        i = 0
        while i < len(pending) and pending[i][0] <= stamp_ns:
            i += 1
        self.value = pending[i - 1][2]
        del pending[:i]
        self._next_stamp = pending[0][0] if pending else None
        return self.value

    def __len__(self):
        return len(self._pending)


def _order(entry):
    return entry[0], entry[1]


def held(stamps, change_stamps, values, initial) -> np.ndarray:
    """
    Return the value in force at each of ``stamps``: the last change stamped at or before it.

    Parameters
    ----------
    stamps : (N,) array of int
        Sample stamps, ns, ascending.
    change_stamps : (M,) array of int
        Stamps from which the changes take effect, ns, any order; equal stamps apply in the
        given (arrival) order, so the last of them is in force.
    values : (M, K) array
        The changes.
    initial : sequence of K floats
        The value before the first change.

    Returns
    -------
    (N, K) ndarray

    """
    out = np.tile(np.asarray(initial, dtype=float), (len(stamps), 1))
    change_stamps = np.asarray(change_stamps, dtype=np.int64)
    if len(change_stamps):
        order = np.argsort(change_stamps, kind='stable')
        values = np.asarray(values, dtype=float).reshape(len(change_stamps), -1)[order]
        idx = np.searchsorted(change_stamps[order], stamps, side='right') - 1
        ok = idx >= 0
        out[ok] = values[idx[ok]]
    return out


# ---- recorded topics on the IMU samples -------------------------------------------------------
@dataclass
class Aligned:
    """
    Recorded topics on the IMU samples (:func:`align`).

    ``stamp_ns`` (N,) the sample stamps, ascending; ``t`` (N,) s from the first sample; ``y``,
    ``y_ideal`` (N, 3) measured and ideal ``(φ_m, φ̇_m, a_m)``, NaN where the stream has no
    sample, and ``measured``, ``ideal`` (N,) bool where it has one (a recorded value is never
    taken for a missing one); ``u`` (N,) the command in force (held); ``answered`` (N,) whether
    a command carries the sample's stamp; ``reference`` (N, 2); ``disturbance`` (N,);
    ``first`` (N,) the index of each sample's (first) message in the measured IMU stream, -1
    for a sample only the ideal stream has; ``duplicates`` repeated measured IMU stamps
    (dropped, first kept).
    """

    stamp_ns: np.ndarray
    t: np.ndarray
    y: np.ndarray
    y_ideal: np.ndarray
    measured: np.ndarray
    ideal: np.ndarray
    u: np.ndarray
    answered: np.ndarray
    reference: np.ndarray
    disturbance: np.ndarray
    first: np.ndarray
    duplicates: int


def _unique_first(stamps, values, width):
    """Return the sorted unique stamps, each's first index (arrival order) and values."""
    stamps = np.asarray(stamps, dtype=np.int64).reshape(-1)
    values = np.asarray(values, dtype=float).reshape(len(stamps), width)
    unique, first = np.unique(stamps, return_index=True)  # stable: the first arrival
    return unique, first, values[first]


def _place(grid, stamps, values, width):
    """Return ``(values on grid, mask)``: each stream row put at its stamp, NaN elsewhere."""
    n = len(grid)
    out = np.full((n, width), np.nan)
    mask = np.zeros(n, dtype=bool)
    i = np.searchsorted(grid, stamps)
    ok = (i < n) & (grid[np.minimum(i, n - 1)] == stamps)
    out[i[ok]] = values[ok]
    mask[i[ok]] = True
    return out, mask


def align(
    imu,
    imu_ideal=None,
    command=None,
    reference=None,
    disturbance=None,
    grid: str = 'imu',
) -> Aligned:
    """
    Put recorded topics on the IMU samples.

    Each stream is ``(stamps (M,) ns, values (M, K))`` in arrival order, or None when not
    recorded.  The samples are the measured IMU's stamps (``grid='imu'``) or those either IMU
    stream has (``'either'``: a best-effort measured stream may lose a sample the reliable
    ideal one has).  A repeated IMU stamp keeps its first message.  The command answering a
    sample carries its stamp and is held until the next; reference and disturbance are held
    from their effective stamps (:func:`effective_stamp`, applied by the caller).

    Parameters
    ----------
    imu, imu_ideal : (stamps, (M, 3) values) or None
        ``(φ_m, φ̇_m, a_m)`` per message.
    command, disturbance : (stamps, (M,) or (M, 1) values) or None
        N·m.
    reference : (stamps, (M, 2) values) or None
        ``(φ_des, φ̇_des)``.
    grid : {'imu', 'either'}
        Which stamps are samples.

    Returns
    -------
    Aligned

    Raises
    ------
    ValueError
        If there is no sample, or ``grid`` is unknown.

    """
    if grid not in ('imu', 'either'):
        raise ValueError(f"grid: expected 'imu' or 'either', got {grid!r}")
    empty = (np.zeros(0, dtype=np.int64), np.zeros((0, 3)))
    m_stamps, m_first, m_values = _unique_first(*(imu if imu is not None else empty), 3)
    i_stamps, _, i_values = _unique_first(*(imu_ideal if imu_ideal is not None else empty), 3)
    duplicates = 0 if imu is None else len(imu[0]) - len(m_stamps)
    stamps = m_stamps if grid == 'imu' else np.union1d(m_stamps, i_stamps)
    if not len(stamps):
        raise ValueError('align: no IMU samples recorded')
    n = len(stamps)
    y, measured = _place(stamps, m_stamps, m_values, 3)
    y_ideal, ideal = _place(stamps, i_stamps, i_values, 3)
    first = np.full(n, -1, dtype=np.int64)
    first[np.searchsorted(stamps, m_stamps)] = m_first

    def in_force(stream, width):
        if stream is None or not len(stream[0]):
            return np.zeros((n, width))
        return held(stamps, stream[0], stream[1], [0.0] * width)

    answered = np.zeros(n, dtype=bool)
    if command is not None and len(command[0]):
        answered = np.isin(stamps, np.asarray(command[0], dtype=np.int64))
    return Aligned(
        stamp_ns=stamps,
        t=(stamps - stamps[0]) * 1e-9,
        y=y,
        y_ideal=y_ideal,
        measured=measured,
        ideal=ideal,
        u=in_force(command, 1)[:, 0],
        answered=answered,
        reference=in_force(reference, 2),
        disturbance=in_force(disturbance, 1)[:, 0],
        first=first,
        duplicates=int(duplicates),
    )


def phi_signal(y, y_ideal, ideal, measured, signal: str = 'auto', rows=None):
    """
    Return the φ_m the measures use: ``(phi (N,), 'ideal' or 'measured', samples (N,) bool)``.

    The ideal stream is the truth where it exists, so 'auto' takes it when it holds every
    sample of the window (``rows``), else the measured one — never a mix, and never a stream
    with holes where the other has samples.  The choice looks at which samples a stream
    *has*, not at their values: a recorded non-finite φ_m is kept (the measures take it for a
    fall), never a reason to switch to the other stream, which could read a finite angle
    through the fall.  ``samples`` marks where the chosen stream has a sample: the others
    are missing samples (left out, counted by the run checks), not a fall.

    Parameters
    ----------
    y, y_ideal : (N, 3) arrays
        Measured and ideal ``(φ_m, φ̇_m, a_m)`` (:class:`Aligned`).
    ideal, measured : (N,) bool arrays
        Where each stream has a sample.
    signal : {'auto', 'ideal', 'measured'}
        'ideal' requires the ideal stream to hold every sample of the window.
    rows : (N,) bool array, optional
        The window's samples (default: all).

    Raises
    ------
    ValueError
        An unknown ``signal``, or 'ideal' when the ideal stream misses samples of the window.

    """
    if signal not in ANGLE_STREAMS:
        raise ValueError(f"signal: expected 'auto', 'ideal' or 'measured', got {signal!r}")
    ideal = np.asarray(ideal, dtype=bool)
    window = np.ones(len(ideal), dtype=bool) if rows is None else np.asarray(rows, dtype=bool)
    missing = int(np.count_nonzero(window & ~ideal))
    if signal == 'ideal' and missing:
        raise ValueError(
            f"signal 'ideal': imu_ideal misses {missing} of {np.count_nonzero(window)} samples"
        )
    use_ideal = signal == 'ideal' or (signal == 'auto' and not missing and bool(window.any()))
    if use_ideal:
        return np.asarray(y_ideal)[:, 0], 'ideal', ideal
    return np.asarray(y)[:, 0], 'measured', np.asarray(measured, dtype=bool)


__all__ = [
    'align',
    'Aligned',
    'effective_stamp',
    'held',
    'imu_vectors',
    'NO_SAMPLE',
    'phi_signal',
    'PLANE_TORQUE_AXIS',
    'reference_values',
    'Schedule',
    'ANGLE_STREAMS',
    'stamp_ns',
    'torque_about',
]
