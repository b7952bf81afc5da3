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

from .topics import PLANE_TORQUE_AXIS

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
    try:
        w, x, y, z = (float(c) for c in orientation)
    except (TypeError, ValueError):
        raise ImuFrameError(
            f'orientation: expected 4 numbers (w, x, y, z), got {orientation!r}'
        ) from None
    n2 = w * w + x * x + y * y + z * z
    if not math.isfinite(n2):
        raise ImuFrameError(f'orientation: expected 4 finite numbers, got {(w, x, y, z)!r}')
    if n2 < 1e-18:
        raise ImuFrameError('orientation: quaternion of zero norm (orientation unknown)')
    omega = _finite3('angular_velocity', angular_velocity)
    f = _finite3('linear_acceleration', linear_acceleration)
    # world z in the sensor frame = third row of R(q) (q normalised: divide by |q|²)
    up_seen = (
        2.0 * (x * z - w * y) / n2,
        2.0 * (y * z + w * x) / n2,
        1.0 - 2.0 * (x * x + y * y) / n2,
    )
    phi = math.atan2(_dot(up_seen, mounting._lateral), _dot(up_seen, mounting._up))
    dphi = _dot(omega, mounting._rotation_axis)
    acc = _dot(f, mounting._tangential)
    if mounting.remove_gravity:
        acc += mounting.gravity * math.sin(phi)
    return np.array([phi, dphi, acc])


# ---- real drivers: field availability (REP 145), NED frames, mounting rotation ---------------
ORIENTATION_SOURCES = ('auto', 'message', 'estimate')
FRAME_CONVENTIONS = ('auto', 'enu', 'ned')
NED_SUFFIX = '_ned'
#: Counter names of the refusals :meth:`ImuDecoder.decode` raises (the controller cannot run).
REFUSALS = ('refused_no_rate', 'refused_no_orientation', 'refused_no_gravity')


class ImuRefusal(ImuFrameError):
    """The stream lacks what the controller needs (``kind``: one of :data:`REFUSALS`)."""

    def __init__(self, text: str, kind: str):
        super().__init__(text)
        self.kind = kind


def rpy_matrix(rpy) -> np.ndarray:
    """``R = Rz(yaw) Ry(pitch) Rx(roll)`` (URDF/tf2 ``rpy``, rad): child → parent coordinates."""
    r, p, y = (float(v) for v in rpy)
    cr, sr, cp, sp = math.cos(r), math.sin(r), math.cos(p), math.sin(p)
    cy, sy = math.cos(y), math.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


@dataclass(frozen=True)
class DecoderConfig:
    """
    The driver conventions the controller decodes (docs/NODES.md, "Connecting a real IMU").

    Attributes
    ----------
    orientation_source : {'auto', 'message', 'estimate'}
        Where ``φ_m`` comes from: the message's orientation (``message``: refuse samples without
        one), the package's tilt estimator (``estimate``, :mod:`flexbalance.estimation.tilt`),
        or the orientation when the message has one and the estimate otherwise (``auto``).
    frame_convention : {'auto', 'enu', 'ned'}
        ``ned``: orientation relative to north-east-down, vectors in a forward-right-down
        sensor frame; ``auto``: NED when ``header.frame_id`` ends in ``_ned`` (REP 103/145).
    mounting_rpy : (3,) rad
        Rotation of the IMU's (forward-left-up) frame in the torso frame whose axes
        ``imu.axis``/``imu.up_axis`` name: roll, pitch, yaw as in URDF.

    """

    orientation_source: str = 'auto'
    frame_convention: str = 'auto'
    mounting_rpy: tuple = (0.0, 0.0, 0.0)

    def __post_init__(self):
        if self.orientation_source not in ORIENTATION_SOURCES:
            raise ImuFrameError(
                f'orientation_source: expected one of {", ".join(ORIENTATION_SOURCES)}, got '
                f'{self.orientation_source!r}'
            )
        if self.frame_convention not in FRAME_CONVENTIONS:
            raise ImuFrameError(
                f'imu.frame_convention: expected one of {", ".join(FRAME_CONVENTIONS)}, got '
                f'{self.frame_convention!r}'
            )
        try:
            rpy = tuple(float(v) for v in self.mounting_rpy)
        except (TypeError, ValueError):
            raise ImuFrameError(
                f'imu.mounting_rpy: expected 3 angles (rad), got {self.mounting_rpy!r}'
            ) from None
        if len(rpy) != 3 or not all(math.isfinite(v) for v in rpy):
            raise ImuFrameError(f'imu.mounting_rpy: expected 3 finite angles (rad), got {rpy!r}')
        object.__setattr__(self, 'mounting_rpy', rpy)


class ImuSample(tuple):
    """
    One decoded message in the plane's terms: ``(phi, rate, acceleration, f_t, f_u)``.

    ``phi`` = φ_m (rad) from the orientation, NaN when it is not used; ``rate`` = φ̇_m (rad/s);
    ``acceleration`` = a_m (m/s²), NaN while it needs an angle that is not known yet; ``f_t``,
    ``f_u``: the specific force along the tangential and the up axis (m/s², as reported).
    """

    __slots__ = ()

    def __new__(cls, phi, rate, acceleration, f_t, f_u):
        return tuple.__new__(cls, (phi, rate, acceleration, f_t, f_u))

    phi = property(lambda self: self[0])
    rate = property(lambda self: self[1])
    acceleration = property(lambda self: self[2])
    f_t = property(lambda self: self[3])
    f_u = property(lambda self: self[4])

    @property
    def has_orientation(self) -> bool:
        return self[0] == self[0]  # not NaN


class ImuDecoder:
    """
    Decodes ``sensor_msgs/Imu`` fields as real drivers fill them into an :class:`ImuSample`.

    Per message: ``angular_velocity_covariance[0] = −1`` (no gyro) → :class:`ImuRefusal`;
    ``orientation_covariance[0] = −1`` → no orientation: with ``orientation_source`` 'message'
    an :class:`ImuRefusal`, otherwise ``phi`` = NaN for the tilt estimator (which needs gravity
    in ``linear_acceleration``: a refusal if the driver removed it).  A used orientation must
    be a unit quaternion within ``quaternion_tolerance``; NED frames are turned to ENU, then
    the mounting rotation is applied, then :class:`ImuMounting` as in :func:`decode` (for ENU,
    no rotation and an orientation, the very same arithmetic).

    Raises :class:`ImuFrameError` (``kind`` 'rejected_nonfinite' or 'rejected_quaternion') for
    a sample to reject.
    """

    def __init__(
        self,
        mounting: ImuMounting,
        config: DecoderConfig = DecoderConfig(),
        quaternion_tolerance: float = 0.01,
    ):
        self.mounting = mounting
        self.config = config
        self.tolerance = float(quaternion_tolerance)
        rpy = config.mounting_rpy
        self._rotation = None if not any(rpy) else rpy_matrix(rpy).tolist()
        self._source = config.orientation_source
        if self._source == 'estimate' and not mounting.remove_gravity:
            raise ImuFrameError(
                'orientation_source: estimate needs gravity in linear_acceleration, but '
                'imu.remove_gravity is false (the driver removed it): use the orientation'
            )

    def is_ned(self, frame_id: str) -> bool:
        """Whether a message on ``frame_id`` is decoded as NED (``frame_convention``)."""
        c = self.config.frame_convention
        return c == 'ned' or (c == 'auto' and frame_id.endswith(NED_SUFFIX))

    def _refuse_missing(self, has_orientation: bool):
        if not has_orientation and self._source == 'message':
            raise ImuRefusal(
                'the IMU publishes no orientation (orientation_covariance[0] = -1) and '
                'orientation_source is message: refusing rather than balancing on a constant '
                'angle; set orientation_source to estimate or auto',
                'refused_no_orientation',
            )
        if not has_orientation and not self.mounting.remove_gravity:
            raise ImuRefusal(
                'the IMU publishes no orientation and no gravity in linear_acceleration '
                '(imu.remove_gravity false): the tilt cannot be estimated',
                'refused_no_gravity',
            )

    def decode(
        self,
        orientation,
        angular_velocity,
        linear_acceleration,
        orientation_cov0=0.0,
        rate_cov0=0.0,
        frame_id='',
    ) -> ImuSample:
        """
        Decode one message's fields into an :class:`ImuSample`.

        The fields: quaternion ``(w, x, y, z)``, ω, f, the first element of the orientation
        and angular-velocity covariances, ``header.frame_id``.
        """
        if rate_cov0 == -1.0:
            raise ImuRefusal(
                'the IMU publishes no angular velocity (angular_velocity_covariance[0] = -1): '
                'the controller needs the gyro rate; refusing',
                'refused_no_rate',
            )
        has_q = orientation_cov0 != -1.0
        self._refuse_missing(has_q)
        omega = _finite3('angular_velocity', angular_velocity)
        f = _finite3('linear_acceleration', linear_acceleration)
        use_q = has_q and self._source != 'estimate'
        ned = self.is_ned(frame_id)
        up_seen = self._up_seen(orientation, ned) if use_q else None
        if ned:  # forward-right-down → forward-left-up
            omega = (omega[0], -omega[1], -omega[2])
            f = (f[0], -f[1], -f[2])
        if self._rotation is not None:
            R = self._rotation
            omega, f = _rotate(R, omega), _rotate(R, f)
            up_seen = None if up_seen is None else _rotate(R, up_seen)
        m = self.mounting
        rate = _dot(omega, m._rotation_axis)
        f_t, f_u = _dot(f, m._tangential), _dot(f, m._up)
        if up_seen is None:
            return ImuSample(math.nan, rate, math.nan if m.remove_gravity else f_t, f_t, f_u)
        phi = math.atan2(_dot(up_seen, m._lateral), _dot(up_seen, m._up))
        acc = f_t + m.gravity * math.sin(phi) if m.remove_gravity else f_t
        return ImuSample(phi, rate, acc, f_t, f_u)

    def _up_seen(self, orientation, ned):
        """World "up" in the (forward-left-up) sensor frame (NED if ``ned``) from a quaternion."""
        try:
            w, x, y, z = orientation
            w, x, y, z = float(w), float(x), float(y), float(z)
        except (TypeError, ValueError):
            raise ImuFrameError(
                f'orientation: expected 4 numbers (w, x, y, z), got {orientation!r}'
            ) from None
        n2 = w * w + x * x + y * y + z * z
        if not math.isfinite(n2):
            raise ImuFrameError(f'orientation: non-finite quaternion {(w, x, y, z)!r}')
        n = math.sqrt(n2)
        if abs(n - 1.0) > self.tolerance:
            raise ImuFrameError(
                f'orientation: quaternion norm {n:.6g} is not 1 (tolerance {self.tolerance:g})',
                kind='rejected_quaternion',
            )
        r3 = (
            2.0 * (x * z - w * y) / n2,
            2.0 * (y * z + w * x) / n2,
            1.0 - 2.0 * (x * x + y * y) / n2,
        )
        if ned:
            # third row of R = "down" in the forward-right-down frame → "up" forward-left-up
            return (-r3[0], r3[1], r3[2])
        return r3


def _rotate(R, v):
    return (
        R[0][0] * v[0] + R[0][1] * v[1] + R[0][2] * v[2],
        R[1][0] * v[0] + R[1][1] * v[1] + R[1][2] * v[2],
        R[2][0] * v[0] + R[2][1] * v[1] + R[2][2] * v[2],
    )
