"""
Decoding ``sensor_msgs/Imu`` as real drivers fill it (REP 145), pure math.

Field availability (no gyro, no orientation, gravity removed), NED frames and the
mounting rotation; the geometry (:func:`~flexbalance.imu.frames.decode`) is in
:mod:`flexbalance.imu.frames`.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from .frames import _dot, _finite3, _quaternion, _world_up, ImuFrameError, ImuMounting
from ..units import check_fields, param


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
    """The driver conventions the controller decodes (docs/NODES.md, "Connecting a real IMU")."""

    orientation_source: str = param(
        'auto',
        '',
        'where phi_m comes from: message (refuse IMUs without orientation), estimate (the tilt '
        'estimator), auto (the orientation if the message has one, else the estimate)',
        choices=ORIENTATION_SOURCES,
    )
    frame_convention: str = param(
        'auto',
        '',
        'ned = orientation w.r.t. north-east-down, vectors forward-right-down; enu = REP 103; '
        'auto = ned when header.frame_id ends in _ned',
        choices=FRAME_CONVENTIONS,
    )
    mounting_rpy: tuple = param(
        (0.0, 0.0, 0.0),
        'rad',
        'rotation of the IMU frame in the torso frame (roll, pitch, yaw as in URDF)',
    )

    def __post_init__(self):
        check_fields(self, ImuFrameError, decoder_prefix)


def decoder_prefix(name: str) -> str:
    """Return the ROS prefix of the decoder setting ``name``: '' for the source, else 'imu.'."""
    return '' if name == 'orientation_source' else 'imu.'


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
        w, x, y, z, n2 = _quaternion(orientation)
        n = math.sqrt(n2)
        if abs(n - 1.0) > self.tolerance:
            raise ImuFrameError(
                f'orientation: quaternion norm {n:.6g} is not 1 (tolerance {self.tolerance:g})',
                kind='rejected_quaternion',
            )
        r3 = _world_up(w, x, y, z, n2)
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
