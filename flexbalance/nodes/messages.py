"""
ROS message helpers shared by the nodes: stamps, the torque axis of a plane, Imu fields.

Plain attribute access on rclpy message objects; no node, no parameters.
"""

from __future__ import annotations

from builtin_interfaces.msg import Time

PLANE_TORQUE_AXIS = {'frontal': 'x', 'sagittal': 'y'}


def stamp_to_ns(stamp) -> int:
    """Return a builtin_interfaces/Time as integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(ns: int) -> Time:
    """Return integer nanoseconds as a builtin_interfaces/Time."""
    ns = int(ns)
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def set_torque(wrench_stamped, plane: str, value: float) -> None:
    """Put ``value`` (N·m) on the plane's axis of a WrenchStamped's torque."""
    setattr(wrench_stamped.wrench.torque, PLANE_TORQUE_AXIS[plane], float(value))


def get_torque(wrench_stamped, plane: str) -> float:
    """Return the torque (N·m) about the plane's axis of a WrenchStamped."""
    return float(getattr(wrench_stamped.wrench.torque, PLANE_TORQUE_AXIS[plane]))


def fill_imu_message(msg, imu_fields) -> None:
    """Copy :class:`~flexbalance.imu_frames.ImuFields` into a ``sensor_msgs/Imu``."""
    q = imu_fields.orientation
    msg.orientation.w, msg.orientation.x, msg.orientation.y, msg.orientation.z = (
        float(v) for v in q
    )
    w = imu_fields.angular_velocity
    msg.angular_velocity.x, msg.angular_velocity.y, msg.angular_velocity.z = (float(v) for v in w)
    f = imu_fields.linear_acceleration
    msg.linear_acceleration.x, msg.linear_acceleration.y, msg.linear_acceleration.z = (
        float(v) for v in f
    )
    msg.orientation_covariance = [float(v) for v in imu_fields.orientation_covariance]
    msg.angular_velocity_covariance = [float(v) for v in imu_fields.angular_velocity_covariance]
    msg.linear_acceleration_covariance = [
        float(v) for v in imu_fields.linear_acceleration_covariance
    ]


def imu_message_vectors(msg):
    """Return ``(q (w, x, y, z), ω, f)`` as tuples of floats from a ``sensor_msgs/Imu``."""
    o, w, a = msg.orientation, msg.angular_velocity, msg.linear_acceleration
    return (o.w, o.x, o.y, o.z), (w.x, w.y, w.z), (a.x, a.y, a.z)


__all__ = [
    'fill_imu_message',
    'get_torque',
    'imu_message_vectors',
    'ns_to_stamp',
    'PLANE_TORQUE_AXIS',
    'set_torque',
    'stamp_to_ns',
]
