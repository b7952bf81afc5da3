"""
Decoding what real IMU drivers publish (flexbalance.imu.decoder.ImuDecoder), against kinematics.

The expected messages are built here from rotation matrices and the rigid-body acceleration of
a point a distance l from the joint — independently of :func:`flexbalance.imu.frames.encode`.
"""

import math

from flexbalance.imu.decoder import DecoderConfig, ImuDecoder, ImuRefusal
from flexbalance.imu.frames import decode, encode, ImuFrameError, ImuMounting
from kinematics import matrix_to_quaternion, rot  # test/ helper
import numpy as np
import pytest

G, L = 9.81, 0.9
F_FLU_FRD = np.diag([1.0, -1.0, -1.0])  # forward-left-up ↔ forward-right-down
T_ENU_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # ENU → NED


def driver_message(phi, dphi, a_m, mount=np.eye(3), ned=False, gravity=True, world_yaw=0.3):
    """
    (q, ω, f) a driver publishes for the torso turned by ``phi`` about x (frontal plane).

    The IMU is turned by ``mount`` (sensor → torso) on the torso at height L; its world frame
    has an arbitrary heading ``world_yaw``; ``ned``: north-east-down orientation and
    forward-right-down vectors; ``gravity`` False: the driver removed gravity.
    """
    R_torso = rot('x', phi)  # torso → world
    e, z = np.array([1.0, 0, 0]), np.array([0, 0, 1.0])
    t_world = np.cross(e, R_torso @ z)  # direction of increasing angle at the IMU
    a_world = a_m * t_world - L * dphi**2 * (R_torso @ z)  # tangential + centripetal
    f_world = a_world + (G * z if gravity else 0.0)
    R_ws = rot('z', world_yaw) @ R_torso @ mount  # sensor → (headed) world
    R_s = R_torso @ mount  # sensor → level world (vectors do not depend on heading)
    omega, f = R_s.T @ (dphi * e), R_s.T @ f_world
    if ned:
        R_ws = T_ENU_NED @ R_ws @ F_FLU_FRD
        omega, f = F_FLU_FRD @ omega, F_FLU_FRD @ f
    return matrix_to_quaternion(R_ws), omega, f


MOUNT = ImuMounting(length=L, gravity=G)
Y = (0.03, -0.4, 2.5)  # φ_m [rad], φ̇_m [rad/s], a_m [m/s²]


def test_enu_with_orientation_is_the_plain_decode_bit_for_bit():
    f = encode(Y, MOUNT)
    s = ImuDecoder(MOUNT).decode(f.orientation, f.angular_velocity, f.linear_acceleration)
    plain = decode(f.orientation, f.angular_velocity, f.linear_acceleration, MOUNT)
    assert list(s[:3]) == list(plain)


@pytest.mark.parametrize('ned', [False, True])
@pytest.mark.parametrize(
    'rpy', [(0.0, 0.0, 0.0), (0.0, 0.0, math.pi / 2), (math.pi, 0.0, 0.0), (0.1, -0.2, 2.5)]
)
def test_frames_and_mounting_rotations_decode_to_the_truth(ned, rpy):
    from flexbalance.imu.decoder import rpy_matrix

    mount = rot('z', rpy[2]) @ rot('y', rpy[1]) @ rot('x', rpy[0])  # URDF rpy, independent
    np.testing.assert_allclose(rpy_matrix(rpy), mount, atol=1e-15)
    q, w, f = driver_message(*Y, mount=mount, ned=ned)
    frame = 'imu_link_ned' if ned else 'imu_link'
    dec = ImuDecoder(MOUNT, DecoderConfig(mounting_rpy=rpy))
    s = dec.decode(q, w, f, 0.01, 0.01, frame)
    np.testing.assert_allclose(s[:3], Y, atol=1e-12)
    # NED given explicitly works whatever the frame name; ENU forced on a NED stream does not
    forced = ImuDecoder(MOUNT, DecoderConfig('auto', 'ned' if ned else 'enu', rpy))
    np.testing.assert_allclose(forced.decode(q, w, f, 0.0, 0.0, 'imu')[:3], Y, atol=1e-12)
    if ned:
        wrong = ImuDecoder(MOUNT, DecoderConfig('auto', 'enu', rpy)).decode(q, w, f, 0, 0, frame)
        assert np.max(np.abs(np.array(wrong[:3]) - Y)) > 0.5  # (roll alone may agree)


def test_gravity_removed_by_the_driver():
    q, w, f = driver_message(*Y, gravity=False)
    removed = ImuMounting(length=L, gravity=G, remove_gravity=False)
    s = ImuDecoder(removed).decode(q, w, f)
    np.testing.assert_allclose(s[:3], Y, atol=1e-12)
    # without orientation there is no gravity to estimate the tilt from: refused, named
    with pytest.raises(ImuRefusal, match='no gravity') as exc:
        ImuDecoder(removed).decode(q, w, f, -1.0)
    assert exc.value.kind == 'refused_no_gravity'


@pytest.mark.parametrize('quaternion', [(0.0, 0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)])
def test_orientation_flagged_absent_is_never_used(quaternion):
    _, w, f = driver_message(*Y)
    # auto / estimate: the angle is left to the tilt estimator (NaN), the rest decoded
    for source in ('auto', 'estimate'):
        s = ImuDecoder(MOUNT, DecoderConfig(source)).decode(quaternion, w, f, -1.0)
        assert math.isnan(s.phi) and not s.has_orientation
        assert s.rate == pytest.approx(Y[1], abs=1e-12)
        # the accelerometer's view: f_t = a_m − g sin φ, f_u = g cos φ − l φ̇²
        assert s.f_t == pytest.approx(Y[2] - G * math.sin(Y[0]), abs=1e-12)
        assert s.f_u == pytest.approx(G * math.cos(Y[0]) - L * Y[1] ** 2, abs=1e-12)
    # message: refused loudly — an identity quaternion must not become φ = 0
    with pytest.raises(ImuRefusal, match='no orientation') as exc:
        ImuDecoder(MOUNT, DecoderConfig('message')).decode(quaternion, w, f, -1.0)
    assert exc.value.kind == 'refused_no_orientation'


def test_no_angular_velocity_is_refused_with_the_reason():
    q, w, f = driver_message(*Y)
    for source in ('auto', 'message', 'estimate'):
        with pytest.raises(ImuRefusal, match='no angular velocity') as exc:
            ImuDecoder(MOUNT, DecoderConfig(source)).decode(q, w, f, 0.0, -1.0)
        assert exc.value.kind == 'refused_no_rate'


def test_bad_fields_are_rejected_by_kind():
    q, w, f = driver_message(*Y)
    dec = ImuDecoder(MOUNT)
    with pytest.raises(ImuFrameError) as exc:
        dec.decode((0.0, 0.0, 0.0, 0.0), w, f)
    assert exc.value.kind == 'rejected_quaternion'
    with pytest.raises(ImuFrameError) as exc:
        dec.decode(q, (math.nan, 0.0, 0.0), f)
    assert exc.value.kind == 'rejected_nonfinite'
    # estimate mode does not look at the orientation at all
    s = ImuDecoder(MOUNT, DecoderConfig('estimate')).decode((0.0,) * 4, w, f)
    assert math.isnan(s.phi)


def test_config_errors_name_the_parameter():
    with pytest.raises(ImuFrameError, match='orientation_source'):
        DecoderConfig('gyro')
    with pytest.raises(ImuFrameError, match='frame_convention'):
        DecoderConfig(frame_convention='nwu')
    with pytest.raises(ImuFrameError, match='mounting_rpy'):
        DecoderConfig(mounting_rpy=(0.0, math.nan, 0.0))
    with pytest.raises(ImuFrameError, match='estimate needs gravity'):
        ImuDecoder(ImuMounting(remove_gravity=False), DecoderConfig('estimate'))
