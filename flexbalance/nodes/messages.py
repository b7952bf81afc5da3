"""
ROS message helpers shared by the nodes: stamps, the torque axis of a plane, Imu fields.

Plain attribute access on rclpy message objects; no node, no parameters.
:class:`SerializedCommand` keeps the controller's command serialised, so the hot path patches
eight bytes of stamp and eight of torque instead of converting a message object per sample.
"""

from __future__ import annotations

import struct

from builtin_interfaces.msg import Time
from geometry_msgs.msg import WrenchStamped
from rclpy.serialization import deserialize_message, serialize_message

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


class SerializedCommand:
    """
    A ``geometry_msgs/WrenchStamped`` command kept as its serialised (CDR) bytes.

    Per sample only the stamp (``sec``, ``nanosec``) and the torque about the plane's axis
    change; they are written into a buffer made by rclpy's own serializer at construction,
    at offsets found there by serialising marker values, and the result is checked by
    deserialising it.  ``Publisher.publish`` takes the bytes as they are (``publish_raw``):
    no Python → C message conversion per sample, the costliest step of the publish.

    Parameters
    ----------
    frame_id : str
        ``header.frame_id``.
    plane : {'frontal', 'sagittal'}
        Whose torque axis carries the command.

    Raises
    ------
    ValueError
        If the layout cannot be found or does not round-trip (then publish message objects).

    """

    _STAMP = struct.Struct('<iI')
    _TORQUE = struct.Struct('<d')

    def __init__(self, frame_id: str, plane: str):
        self.axis = PLANE_TORQUE_AXIS[plane]
        template = WrenchStamped()
        template.header.frame_id = frame_id
        self._buffer = bytearray(serialize_message(template))
        if self._buffer[:2] != b'\x00\x01':  # CDR little-endian encapsulation
            raise ValueError('command: serialised WrenchStamped is not little-endian CDR')
        sec, nanosec, torque = 0x5EC0_1D, 0x0A_05EC, -1234.5678125  # distinct byte patterns
        probe = WrenchStamped()
        probe.header.frame_id = frame_id
        probe.header.stamp = Time(sec=sec, nanosec=nanosec)
        setattr(probe.wrench.torque, self.axis, torque)
        raw = serialize_message(probe)
        self._stamp_at = _unique_offset(raw, self._STAMP.pack(sec, nanosec))
        self._torque_at = _unique_offset(raw, self._TORQUE.pack(torque))
        check = deserialize_message(self.encode(sec, nanosec, torque), WrenchStamped)
        if check != probe:
            raise ValueError('command: patched WrenchStamped bytes do not round-trip')

    def encode(self, sec: int, nanosec: int, torque: float) -> bytes:
        """Return the serialised command stamped ``sec``/``nanosec`` with ``torque`` (N·m)."""
        buffer = self._buffer
        self._STAMP.pack_into(buffer, self._stamp_at, sec, nanosec)
        self._TORQUE.pack_into(buffer, self._torque_at, torque)
        return bytes(buffer)


def _unique_offset(raw: bytes, pattern: bytes) -> int:
    at = raw.find(pattern)
    if at < 0 or raw.find(pattern, at + 1) >= 0:
        raise ValueError('command: cannot locate a field in the serialised WrenchStamped')
    return at


__all__ = [
    'fill_imu_message',
    'get_torque',
    'imu_message_vectors',
    'ns_to_stamp',
    'PLANE_TORQUE_AXIS',
    'SerializedCommand',
    'set_torque',
    'stamp_to_ns',
]
