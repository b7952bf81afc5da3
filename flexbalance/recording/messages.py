"""
The standard messages of a run, built from the core's signals (``rosbags`` types).

The conventions are the nodes' (docs/NODES.md): ``sensor_msgs/Imu`` per REP 145 through
:func:`flexbalance.imu.frames.encode`; command and disturbance as ``geometry_msgs/
WrenchStamped`` with the torque about the plane's axis; the reference as ``sensor_msgs/
JointState`` (``position[0]`` = φ_des, ``velocity[0]`` = φ̇_des) stamped with the time it
takes effect.  :func:`export_simulation` writes an offline run as the bag the metrics node
records of the same run.  They are read back with :mod:`flexbalance.topics` (fields, stamps
and the plane's axis, for rclpy and ``rosbags`` messages alike).
"""

from __future__ import annotations

import numpy as np

from .bag import BagWriter, IMU_TYPE, JOINT_STATE_TYPE, RUN_TOPICS, typestore, WRENCH_TYPE
from ..imu.frames import encode, ImuMounting
from ..topics import PLANE_TORQUE_AXIS

DEFAULT_IMU_FRAME = 'imu_link'
DEFAULT_COMMAND_FRAME = 'base_link'


def _header(ns: int, frame_id: str):
    types = typestore().types
    ns = int(ns)
    stamp = types['builtin_interfaces/msg/Time'](
        sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000
    )
    return types['std_msgs/msg/Header'](stamp=stamp, frame_id=frame_id)


def _vector3(v):
    x, y, z = (float(c) for c in v)
    return typestore().types['geometry_msgs/msg/Vector3'](x=x, y=y, z=z)


def imu_message(ns: int, fields, frame_id: str = DEFAULT_IMU_FRAME):
    """Build a ``sensor_msgs/Imu`` from :class:`~flexbalance.imu.frames.ImuFields`."""
    types = typestore().types
    w, x, y, z = (float(c) for c in fields.orientation)
    return types[IMU_TYPE](
        header=_header(ns, frame_id),
        orientation=types['geometry_msgs/msg/Quaternion'](x=x, y=y, z=z, w=w),
        orientation_covariance=np.asarray(fields.orientation_covariance, dtype=np.float64),
        angular_velocity=_vector3(fields.angular_velocity),
        angular_velocity_covariance=np.asarray(
            fields.angular_velocity_covariance, dtype=np.float64
        ),
        linear_acceleration=_vector3(fields.linear_acceleration),
        linear_acceleration_covariance=np.asarray(
            fields.linear_acceleration_covariance, dtype=np.float64
        ),
    )


def wrench_message(ns: int, plane: str, torque: float, frame_id: str = DEFAULT_COMMAND_FRAME):
    """Build a ``geometry_msgs/WrenchStamped`` with ``torque`` (N·m) about the plane's axis."""
    types = typestore().types
    t = [0.0, 0.0, 0.0]
    t['xyz'.index(PLANE_TORQUE_AXIS[plane])] = float(torque)
    return types[WRENCH_TYPE](
        header=_header(ns, frame_id),
        wrench=types['geometry_msgs/msg/Wrench'](force=_vector3((0, 0, 0)), torque=_vector3(t)),
    )


def reference_message(ns: int, phi_des: float, dphi_des: float = 0.0):
    """Build a ``sensor_msgs/JointState`` reference taking effect at stamp ``ns``."""
    return typestore().types[JOINT_STATE_TYPE](
        header=_header(ns, ''),
        name=['balance'],
        position=np.array([float(phi_des)]),
        velocity=np.array([float(dphi_des)]),
        effort=np.array([], dtype=np.float64),
    )


def _changes(values):
    """Return ``[(index, row)]`` where a signal changes (index 0 if it starts non-zero)."""
    v = np.asarray(values, dtype=float).reshape(len(values), -1)
    idx = [0] if np.any(v[0] != 0.0) else []
    idx += list(np.nonzero(np.any(v[1:] != v[:-1], axis=1))[0] + 1)
    return [(int(k), v[k]) for k in idx]


def export_simulation(
    result,
    path,
    plant,
    plane: str = 'frontal',
    mounting: ImuMounting | None = None,
    storage: str = 'mcap',
    start_ns: int = 0,
    excitation=None,
) -> dict:
    """
    Write an offline run as the bag the metrics node records of the same run.

    Sample ``k`` is stamped ``start_ns + k·T_s`` (as the lockstep plant does) and logged at its
    stamp (the simulator has no latency): ``imu`` (measured, with the plant's noise variances
    as covariances) and ``imu_ideal``, the ``command`` answering it (same stamp), and every
    change of ``reference`` and ``disturbance`` stamped with the sample it takes effect at.

    Parameters
    ----------
    result : SimulationResult
        One plant (no variant axis).
    path : path-like
        Bag directory to create.
    plant : PlantParameters
        For the sample period, the IMU mounting's length and gravity, the noise variances.
    plane : {'frontal', 'sagittal'}
        Balance plane: the torque axis and the default mounting.
    mounting : ImuMounting, optional
        Default: the plane's standard mounting with the plant's ``l`` and ``g``.
    storage : {'mcap', 'sqlite3'}
        Storage of the bag.
    start_ns : int
        Stamp of the first sample.
    excitation : array_like, optional
        The identification excitation added to each command (N·m): written on ``excitation``
        with the sample's stamp, as the controller node publishes it.

    Returns
    -------
    dict
        Messages written per topic.

    """
    if np.ndim(result.u) != 1:
        raise ValueError('export_simulation: one plant only (the result has a variant axis)')
    mounting = mounting or ImuMounting.for_plane(
        plane, length=plant.length, gravity=plant.gravity
    )
    dt_ns = int(round(plant.sample_period * 1e9))
    noise = (0.0, 0.0, 0.0) if plant.imu.ideal else tuple(plant.imu.noise_variance)
    stamps = start_ns + dt_ns * np.arange(len(result.t), dtype=np.int64)
    names = ('imu', 'imu_ideal', 'command', 'reference', 'disturbance')
    names += ('excitation',) if excitation is not None else ()
    topics = {f'/{k}': RUN_TOPICS[k] for k in names}
    ref_changes = dict(_changes(result.reference))
    dist_changes = dict(_changes(result.disturbance))
    with BagWriter(path, topics, storage=storage) as bag:
        for k, ns in enumerate(stamps.tolist()):
            if k in ref_changes:  # sent just before the sample it takes effect at
                r = ref_changes[k]
                bag.write_message('/reference', ns, reference_message(ns, r[0], r[1]))
            if k in dist_changes:
                d = float(dist_changes[k][0])
                bag.write_message('/disturbance', ns, wrench_message(ns, plane, d))
            measured = encode(result.y[k], mounting, noise)
            bag.write_message('/imu', ns, imu_message(ns, measured))
            ideal = encode(result.y_ideal[k], mounting)
            bag.write_message('/imu_ideal', ns, imu_message(ns, ideal))
            bag.write_message('/command', ns, wrench_message(ns, plane, float(result.u[k])))
            if excitation is not None:
                torque = float(excitation[k])
                bag.write_message('/excitation', ns, wrench_message(ns, plane, torque))
        return dict(bag.counts)
