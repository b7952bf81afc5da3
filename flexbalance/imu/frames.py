"""
The IMU's view of the pendulum as a ROS ``sensor_msgs/Imu`` carries it (REP 103 / REP 145).

Pure math, no ROS imports: :func:`encode` turns the model's IMU signals
``(φ_m [rad], φ̇_m [rad/s], a_m [m/s²])`` into the fields of an Imu message and :func:`decode`
recovers them, for a configurable mounting (:class:`ImuMounting`).

Conventions
-----------
IMU frame (REP 103): x forward, y left, z up along the torso (from the joint towards the IMU).
The plane's rotation axis in the IMU frame is ``e`` (``axis``: x = roll = frontal plane, y =
pitch = sagittal plane) and the sign ``s`` (``sign``) says whether a positive model angle is a
positive (+1) or negative (−1) rotation about ``e`` (−1 for an IMU turned 180° about z).  With
``ε = s·e`` the effective axis and ``u`` the IMU axis along the torso (``up_axis``, default z):

* orientation: the sensor frame rotated by ``φ_m`` about ``ε`` from upright; for the standard
  mounting (e = x, s = +1) the quaternion is ``(w, x, y, z) = (cos φ/2, sin φ/2, 0, 0)``.
* angular velocity: ``ω = φ̇_m ε``.
* the tangential direction of increasing angle at the IMU (a distance ``l`` from the joint) is
  ``t = ε × u`` (−y for the frontal plane, +x for the sagittal plane).
* linear acceleration is the specific force ``f = a − g_world`` in the sensor frame (what an
  accelerometer measures, gravity included, REP 145):

      f·t = a_m − g sin φ_m          f·u = g cos φ_m − l φ̇_m²          f·ε = 0

Decoding
--------
The angle is taken from the direction of "up" seen in the sensor frame, ``z_s = Rᵀ ẑ`` (R the
orientation), as ``φ_m = atan2(z_s · (u × ε), z_s · u)``.  For a pure rotation about ``ε`` this
equals the twist angle ``2 atan2(q_vec·ε, q_w)``, but unlike the twist it does not depend on the
heading of the IMU's world frame (a 6-axis IMU's yaw is arbitrary and drifts, and some drivers
report the mounting rotation at upright).  Then ``φ̇_m = ω·ε`` and, gravity removed,
``a_m = f·t + g sin φ_m`` (``remove_gravity=False`` returns ``f·t`` unchanged, for an IMU that
already reports gravity-free acceleration).
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from ..topics import PLANE_TORQUE_AXIS

AXES = {
    'x': np.array([1.0, 0.0, 0.0]),
    'y': np.array([0.0, 1.0, 0.0]),
    'z': np.array([0.0, 0.0, 1.0]),
}


class ImuFrameError(ValueError):
    """
    An invalid mounting or IMU message content (the message names the field).

    ``kind`` names the controller's counter of a rejected sample (``rejected_nonfinite``,
    ``rejected_quaternion``, or one of :data:`REFUSALS`).
    """

    def __init__(self, text: str = '', kind: str = 'rejected_nonfinite'):
        super().__init__(text)
        self.kind = kind


@dataclass(frozen=True)
class ImuMounting:
    """
    How the IMU sits on the pendulum.

    Attributes
    ----------
    axis : {'x', 'y', 'z'}
        IMU axis the plane's rotation is about (x frontal/roll, y sagittal/pitch).
    sign : {+1, −1}
        +1 if a positive model angle is a positive rotation about ``axis``.
    length : float
        Distance joint → IMU, m (the model's ``l``), for the centripetal term.
    gravity : float
        g, m/s².
    remove_gravity : bool
        Decode ``a_m = f·t + g sin φ_m`` (True) or ``a_m = f·t`` (False).
    up_axis : {'x', 'y', 'z'}
        IMU axis pointing along the torso, away from the joint; must differ from ``axis``.

    """

    axis: str = 'x'
    sign: int = 1
    length: float = 0.9
    gravity: float = 9.81
    remove_gravity: bool = True
    up_axis: str = 'z'

    def __post_init__(self):
        if self.axis not in AXES:
            raise ImuFrameError(f"imu.axis: expected one of 'x', 'y', 'z', got {self.axis!r}")
        if self.up_axis not in AXES:
            raise ImuFrameError(
                f"imu.up_axis: expected one of 'x', 'y', 'z', got {self.up_axis!r}"
            )
        if self.up_axis == self.axis:
            raise ImuFrameError(f'imu.up_axis: must differ from imu.axis ({self.axis!r})')
        if self.sign not in (1, -1):
            raise ImuFrameError(f'imu.sign: expected +1 or -1, got {self.sign!r}')
        for name in ('length', 'gravity'):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ImuFrameError(f'{name}: expected a positive finite number, got {v!r}')
        object.__setattr__(self, 'sign', int(self.sign))
        # plain-float copies of the frame vectors: encode/decode run at 1 kHz in the nodes
        for name in ('rotation_axis', 'up', 'tangential', 'lateral'):
            object.__setattr__(self, f'_{name}', tuple(float(v) for v in getattr(self, name)))

    @classmethod
    def for_plane(cls, plane: str, **kwargs) -> 'ImuMounting':
        """Return the standard mounting for ``plane`` ('frontal' → axis x, 'sagittal' → axis y)."""
        if plane not in PLANE_TORQUE_AXIS:
            raise ImuFrameError(f"plane: expected 'frontal' or 'sagittal', got {plane!r}")
        kwargs.setdefault('axis', PLANE_TORQUE_AXIS[plane])
        return cls(**kwargs)

    @property
    def rotation_axis(self) -> np.ndarray:
        """``ε = s·e``, the unit vector (IMU frame) a positive model angle rotates about."""
        return self.sign * AXES[self.axis]

    @property
    def up(self) -> np.ndarray:
        """``u``, the IMU axis along the torso."""
        return AXES[self.up_axis]

    @property
    def tangential(self) -> np.ndarray:
        """``t = ε × u``, direction of increasing angle at the IMU (IMU frame)."""
        return np.cross(self.rotation_axis, self.up)

    @property
    def lateral(self) -> np.ndarray:
        """``u × ε`` (= −t): the "up" seen in the sensor frame is ``cos φ u + sin φ (u × ε)``."""
        return np.cross(self.up, self.rotation_axis)


def axis_angle_quaternion(axis, angle) -> np.ndarray:
    """Return the unit quaternion ``(w, x, y, z)`` of a rotation by ``angle`` about ``axis``."""
    a = np.asarray(axis, dtype=float)
    return np.concatenate([[math.cos(0.5 * angle)], math.sin(0.5 * angle) * a])


def quaternion_to_matrix(q) -> np.ndarray:
    """
    Rotation matrix (sensor → world) of quaternion ``(w, x, y, z)``; normalised first.

    Raises
    ------
    ImuFrameError
        If ``q`` is not 4 finite numbers of non-zero norm.

    """
    q = np.asarray(q, dtype=float)
    if q.shape != (4,) or not np.all(np.isfinite(q)):
        raise ImuFrameError(f'orientation: expected 4 finite numbers (w, x, y, z), got {q!r}')
    n = float(np.linalg.norm(q))
    if n < 1e-9:
        raise ImuFrameError('orientation: quaternion of zero norm (orientation unknown)')
    w, x, y, z = q / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


@dataclass(frozen=True)
class ImuFields:
    """
    The numeric content of a ``sensor_msgs/Imu``.

    orientation : (4,) quaternion ``(w, x, y, z)``
    angular_velocity : (3,) rad/s, sensor frame
    linear_acceleration : (3,) m/s², specific force in the sensor frame
    orientation_covariance, angular_velocity_covariance, linear_acceleration_covariance :
        (9,) row-major 3×3 covariances (rad², (rad/s)², (m/s²)²)
    """

    orientation: np.ndarray
    angular_velocity: np.ndarray
    linear_acceleration: np.ndarray
    orientation_covariance: np.ndarray
    angular_velocity_covariance: np.ndarray
    linear_acceleration_covariance: np.ndarray


def _covariance_along(direction, variance) -> np.ndarray:
    d = np.abs(np.asarray(direction, dtype=float))
    return (np.outer(d, d) * float(variance)).ravel()


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _finite3(name, v):
    try:
        x, y, z = v
        x, y, z = float(x), float(y), float(z)
    except (TypeError, ValueError):
        raise ImuFrameError(f'{name}: expected 3 numbers, got {v!r}') from None
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
        raise ImuFrameError(f'{name}: expected 3 finite numbers, got {(x, y, z)!r}')
    return x, y, z


def _quaternion(orientation):
    """Return ``(w, x, y, z, |q|²)`` of a quaternion of 4 finite numbers (else ImuFrameError)."""
    try:
        w, x, y, z = (float(c) for c in orientation)
    except (TypeError, ValueError):
        raise ImuFrameError(
            f'orientation: expected 4 numbers (w, x, y, z), got {orientation!r}'
        ) from None
    n2 = w * w + x * x + y * y + z * z
    if not math.isfinite(n2):
        raise ImuFrameError(f'orientation: non-finite quaternion {(w, x, y, z)!r}')
    return w, x, y, z, n2


def _world_up(w, x, y, z, n2):
    """World z in the sensor frame: the third row of R(q), q normalised (divided by ``n2``)."""
    return (
        2.0 * (x * z - w * y) / n2,
        2.0 * (y * z + w * x) / n2,
        1.0 - 2.0 * (x * x + y * y) / n2,
    )


def encode_vectors(phi: float, dphi: float, acc: float, mounting: ImuMounting):
    """
    Return the quaternion, angular velocity and specific force an IMU reports, as plain floats.

    The hot-path form of :func:`encode` (no arrays, no covariances, no checks): ``phi`` [rad],
    ``dphi`` [rad/s], ``acc`` [m/s²] are the model's IMU signals ``(φ_m, φ̇_m, a_m)``.

    Returns
    -------
    tuple
        ``((w, x, y, z), (ω_x, ω_y, ω_z) [rad/s], (f_x, f_y, f_z) [m/s²])``.

    """
    eps, up, t = mounting._rotation_axis, mounting._up, mounting._tangential
    s = math.sin(0.5 * phi)
    q = (math.cos(0.5 * phi), s * eps[0], s * eps[1], s * eps[2])
    omega = (dphi * eps[0], dphi * eps[1], dphi * eps[2])
    f_t = acc - mounting.gravity * math.sin(phi)
    f_u = mounting.gravity * math.cos(phi) - mounting.length * dphi * dphi
    f = (f_t * t[0] + f_u * up[0], f_t * t[1] + f_u * up[1], f_t * t[2] + f_u * up[2])
    return q, omega, f


def encode(measurement, mounting: ImuMounting, noise_variance=(0.0, 0.0, 0.0)) -> ImuFields:
    """
    Return the Imu fields an IMU mounted as ``mounting`` reports for the model's signals.

    Parameters
    ----------
    measurement : array_like, shape (3,)
        ``(φ_m [rad], φ̇_m [rad/s], a_m [m/s²])``.
    mounting : ImuMounting
        How the IMU sits on the pendulum.
    noise_variance : array_like, shape (3,)
        Variances of the three signals; they fill the covariances along the plane's axes
        (orientation about ``e``, angular velocity about ``e``, acceleration along ``t``).

    Returns
    -------
    ImuFields
        The message's numeric content.

    """
    y = np.asarray(measurement, dtype=float)
    if y.shape != (3,):
        raise ImuFrameError(f'measurement: expected shape (3,), got {y.shape}')
    q, omega, f = encode_vectors(*y.tolist(), mounting)
    var = np.asarray(noise_variance, dtype=float)
    if var.shape != (3,):
        raise ImuFrameError(f'noise_variance: expected shape (3,), got {var.shape}')
    e = AXES[mounting.axis]
    t = mounting._tangential
    return ImuFields(
        np.array(q),
        np.array(omega),
        np.array(f),
        _covariance_along(e, var[0]),
        _covariance_along(e, var[1]),
        _covariance_along(t, var[2]),
    )


def decode(
    orientation, angular_velocity, linear_acceleration, mounting: ImuMounting
) -> np.ndarray:
    """
    Return the model's IMU signals from the fields of an Imu message.

    Parameters
    ----------
    orientation : array_like, shape (4,)
        Quaternion ``(w, x, y, z)``, sensor → world (need not be normalised).
    angular_velocity : array_like, shape (3,)
        rad/s, sensor frame.
    linear_acceleration : array_like, shape (3,)
        Specific force, m/s², sensor frame.
    mounting : ImuMounting
        How the IMU sits on the pendulum.

    Returns
    -------
    ndarray, shape (3,)
        ``(φ_m [rad], φ̇_m [rad/s], a_m [m/s²])``.

    Raises
    ------
    ImuFrameError
        On non-finite numbers or a degenerate quaternion (the caller rejects the sample).

    """
    w, x, y, z, n2 = _quaternion(orientation)
    if n2 < 1e-18:
        raise ImuFrameError('orientation: quaternion of zero norm (orientation unknown)')
    omega = _finite3('angular_velocity', angular_velocity)
    f = _finite3('linear_acceleration', linear_acceleration)
    up_seen = _world_up(w, x, y, z, n2)
    phi = math.atan2(_dot(up_seen, mounting._lateral), _dot(up_seen, mounting._up))
    dphi = _dot(omega, mounting._rotation_axis)
    acc = _dot(f, mounting._tangential)
    if mounting.remove_gravity:
        acc += mounting.gravity * math.sin(phi)
    return np.array([phi, dphi, acc])
