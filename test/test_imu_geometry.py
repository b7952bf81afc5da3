"""IMU message encoding/decoding (flexbalance.imu.frames) against independent kinematics."""

import math

from flexbalance.imu.frames import (
    axis_angle_quaternion,
    decode,
    encode,
    ImuFrameError,
    ImuMounting,
    quaternion_to_matrix,
)
from kinematics import matrix_to_quaternion, rot  # test/ helper
import numpy as np
import pytest

G, L = 9.81, 0.9


def real_imu(plane, phi, dphi, ddphi, mount_yaw=0.0, world_yaw=0.0):
    """
    Return what a real IMU on the pendulum reports, from rigid-body kinematics.

    The robot rotates by ``phi`` about its x (frontal) or y (sagittal) axis; the IMU sits at
    height ``L`` on the torso, turned by ``mount_yaw`` about z relative to the robot; the IMU's
    world frame is turned by ``world_yaw`` about the vertical.  Returns (q, ω, f) in the
    sensor frame and the model's a_m = l·φ̈.
    """
    axis = {'frontal': 'x', 'sagittal': 'y'}[plane]
    R_robot = rot(axis, phi)  # robot → world
    R_mount = rot('z', mount_yaw)  # sensor → robot
    R = rot('z', -world_yaw) @ R_robot @ R_mount  # sensor → IMU world frame
    e = {'x': np.array([1.0, 0, 0]), 'y': np.array([0, 1.0, 0])}[axis]
    omega_world = dphi * e
    # position of the IMU in the world: p = L R_robot ẑ; differentiate twice analytically
    z = np.array([0, 0, 1.0])
    p_dot_dir = np.cross(e, R_robot @ z)  # d/dφ of R_robot ẑ
    a_world = L * (ddphi * p_dot_dir + dphi**2 * np.cross(e, p_dot_dir))
    f_world = a_world + np.array([0, 0, G])  # specific force = a − g_vec, g_vec = −G ẑ
    R_sw = R_robot @ R_mount  # sensor → robot-world (no world yaw)
    return matrix_to_quaternion(R), R_sw.T @ omega_world, R_sw.T @ f_world, L * ddphi


@pytest.mark.parametrize('plane,axis', [('frontal', 'x'), ('sagittal', 'y')])
@pytest.mark.parametrize('sign', [1, -1])
def test_round_trip(plane, axis, sign):
    m = ImuMounting.for_plane(plane, sign=sign, length=L, gravity=G)
    assert m.axis == axis
    for y in ([0.0, 0.0, 0.0], [0.02, -0.3, 1.7], [-0.4, 2.0, -5.0]):
        fields = encode(y, m, (1e-8, 2e-6, 3e-3))
        assert np.isclose(np.linalg.norm(fields.orientation), 1.0)
        np.testing.assert_allclose(
            decode(fields.orientation, fields.angular_velocity, fields.linear_acceleration, m),
            y,
            atol=1e-13,
        )


def test_standard_frontal_fields_follow_the_conventions():
    m = ImuMounting(length=L, gravity=G)
    phi, dphi, acc = 0.1, 0.5, 2.0
    f = encode([phi, dphi, acc], m, (4e-9, 1e-6, 2e-3))
    np.testing.assert_allclose(f.orientation, [math.cos(phi / 2), math.sin(phi / 2), 0, 0])
    np.testing.assert_allclose(f.angular_velocity, [dphi, 0, 0])
    # tangential direction −y: f·(−y) = a_m − g sin φ; along z: g cos φ − l φ̇²
    np.testing.assert_allclose(
        f.linear_acceleration, [0, -(acc - G * math.sin(phi)), G * math.cos(phi) - L * dphi**2]
    )
    cov_o, cov_a = (
        f.orientation_covariance.reshape(3, 3),
        f.linear_acceleration_covariance.reshape(3, 3),
    )
    assert cov_o[0, 0] == 4e-9 and cov_o.sum() == 4e-9
    assert cov_a[1, 1] == 2e-3 and cov_a.sum() == 2e-3
    assert f.angular_velocity_covariance.reshape(3, 3)[0, 0] == 1e-6


@pytest.mark.parametrize('plane', ['frontal', 'sagittal'])
@pytest.mark.parametrize('mount_yaw,sign', [(0.0, 1), (math.pi, -1)])
@pytest.mark.parametrize('world_yaw', [0.0, 1.1])
def test_decode_kinematic_specific_force(plane, mount_yaw, sign, world_yaw):
    m = ImuMounting.for_plane(plane, sign=sign, length=L, gravity=G)
    for phi, dphi, ddphi in ((0.03, -0.4, 2.5), (-0.2, 1.5, -7.0)):
        q, w, f, a_m = real_imu(plane, phi, dphi, ddphi, mount_yaw, world_yaw)
        np.testing.assert_allclose(decode(q, w, f, m), [phi, dphi, a_m], atol=1e-12)


def test_remove_gravity_off_returns_tangential_specific_force():
    m = ImuMounting(length=L, gravity=G, remove_gravity=False)
    q, w, f, a_m = real_imu('frontal', 0.1, 0.0, 1.0)
    assert decode(q, w, f, m)[2] == pytest.approx(a_m - G * math.sin(0.1), abs=1e-12)


def test_twist_formula_agrees_for_pure_rotation():
    for axis in 'xy':
        m = ImuMounting(axis=axis)
        q = axis_angle_quaternion(m.rotation_axis, 0.3)
        e = m.rotation_axis
        assert 2 * math.atan2(q[1:] @ e, q[0]) == pytest.approx(0.3)
        R = quaternion_to_matrix(q)
        np.testing.assert_allclose(R, rot(axis, 0.3), atol=1e-15)


@pytest.mark.parametrize(
    'bad',
    [
        {'orientation': (math.nan, 0, 0, 1)},
        {'orientation': (0, 0, 0, 0)},
        {'angular_velocity': (0, math.inf, 0)},
        {'linear_acceleration': (0, 0, math.nan)},
    ],
)
def test_decode_rejects_invalid_fields(bad):
    args = {
        'orientation': (1, 0, 0, 0),
        'angular_velocity': (0, 0, 0),
        'linear_acceleration': (0, 0, G),
    }
    args.update(bad)
    with pytest.raises(ImuFrameError, match=next(iter(bad))):
        decode(
            args['orientation'],
            args['angular_velocity'],
            args['linear_acceleration'],
            ImuMounting(),
        )


@pytest.mark.parametrize(
    'kwargs,field',
    [
        ({'axis': 'w'}, 'imu.axis'),
        ({'sign': 0}, 'imu.sign'),
        ({'axis': 'z', 'up_axis': 'z'}, 'imu.up_axis'),
        ({'length': -1.0}, 'length'),
    ],
)
def test_invalid_mounting(kwargs, field):
    with pytest.raises(ImuFrameError, match=field):
        ImuMounting(**kwargs)
