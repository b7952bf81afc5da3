"""The serialised command and IMU buffers: their bytes are the messages rclpy would send."""

import math

import pytest

rclpy = pytest.importorskip('rclpy')

from builtin_interfaces.msg import Time  # noqa: E402, I100
from flexbalance.nodes.messages import (  # noqa: E402
    CommandReader,
    ImuReader,
    SerializedCommand,
    SerializedImu,
)
from geometry_msgs.msg import WrenchStamped  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from sensor_msgs.msg import Imu  # noqa: E402


@pytest.mark.parametrize('plane,axis', [('frontal', 'x'), ('sagittal', 'y')])
@pytest.mark.parametrize('frame_id', ['base_link', '', 'a_much_longer_frame_name_with_odd_len'])
def test_patched_bytes_equal_rclpy_serialisation(plane, axis, frame_id):
    encoder = SerializedCommand(frame_id, plane)
    for sec, nanosec, torque in [
        (0, 0, 0.0),
        (1797364756, 999_999_999, -120.0),
        (2**31 - 1, 1, 1e-300),
        (12, 345, math.pi),
    ]:
        expected = WrenchStamped()
        expected.header.stamp = Time(sec=sec, nanosec=nanosec)
        expected.header.frame_id = frame_id
        setattr(expected.wrench.torque, axis, torque)
        raw = encoder.encode(sec, nanosec, torque)
        assert _without_padding(raw, frame_id) == _without_padding(
            serialize_message(expected), frame_id
        )
        assert deserialize_message(raw, WrenchStamped) == expected


def _without_padding(raw: bytes, frame_id: str) -> bytes:
    """
    Return ``raw`` with the CDR alignment padding after ``header.frame_id`` zeroed.

    The serializer does not define the padding bytes' values (they can be uninitialised
    memory), so only the bytes that carry data are compared.
    """
    end = 4 + 4 + 4 + 4 + len(frame_id) + 1  # encapsulation, sec, nanosec, length, text + NUL
    pad = (-(end - 4)) % 8  # doubles align to 8 from the end of the encapsulation header
    return raw[:end] + bytes(pad) + raw[end + pad:]


@pytest.mark.parametrize('frame_id', ['imu_link', '', 'odd'])
def test_serialized_imu_equals_the_message_rclpy_would_send(frame_id):
    template = Imu()
    template.header.frame_id = frame_id
    template.orientation_covariance[0] = -1.0  # REP 145: orientation unknown
    template.angular_velocity_covariance[0] = 3e-6
    template.linear_acceleration_covariance[8] = 0.25
    encoder = SerializedImu(template)
    for stamp_ns, q, omega, f in [
        (0, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 9.81)),
        (1797364756_999_999_999, (0.5, -0.5, 0.5, -0.5), (1e-300, -2.0, math.pi), (1.0, 2.0, 3.0)),
    ]:
        expected = Imu()
        expected.header.frame_id = frame_id
        expected.header.stamp = Time(sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9)
        expected.orientation_covariance = template.orientation_covariance
        expected.angular_velocity_covariance = template.angular_velocity_covariance
        expected.linear_acceleration_covariance = template.linear_acceleration_covariance
        o, w, a = expected.orientation, expected.angular_velocity, expected.linear_acceleration
        o.w, o.x, o.y, o.z = q
        w.x, w.y, w.z = omega
        a.x, a.y, a.z = f
        assert deserialize_message(encoder.encode(stamp_ns, q, omega, f), Imu) == expected


def test_rclpy_serialisation_of_the_1khz_types_is_exact_cdr_for_rosbags():
    """The metrics node records imu and command re-serialised: rosbags must read them back."""
    from flexbalance.recording.bag import IMU_TYPE, typestore, WRENCH_TYPE

    store = typestore()
    imu = Imu()
    imu.header.frame_id = 'imu_link'
    imu.orientation.w, imu.angular_velocity.y, imu.linear_acceleration.z = 0.5, -2.0, 9.81
    wrench = WrenchStamped()
    wrench.header.frame_id = 'odd'
    wrench.wrench.torque.x = -12.5
    for msg, msgtype in ((imu, IMU_TYPE), (wrench, WRENCH_TYPE)):
        back = store.deserialize_cdr(serialize_message(msg), msgtype)  # its size check passes
        assert deserialize_message(bytes(store.serialize_cdr(back, msgtype)), type(msg)) == msg


def _random_imu(rng, frame_id):
    msg = Imu()
    msg.header.frame_id = frame_id
    msg.header.stamp = Time(sec=int(rng.integers(0, 2**31)), nanosec=int(rng.integers(0, 10**9)))
    o, w, a = msg.orientation, msg.angular_velocity, msg.linear_acceleration
    o.x, o.y, o.z, o.w, w.x, w.y, w.z, a.x, a.y, a.z = (float(v) for v in rng.normal(size=10))
    msg.orientation_covariance = [float(v) for v in rng.normal(size=9)]
    msg.angular_velocity_covariance = [float(v) for v in rng.normal(size=9)]
    msg.linear_acceleration_covariance = [float(v) for v in rng.normal(size=9)]
    return msg


FRAMES = ['imu_link', '', 'odd', 'a_much_longer_frame_name_with_odd_len', 'imu_ü_ned']


@pytest.mark.parametrize('frame_id', FRAMES)
def test_imu_reader_reads_what_rclpy_deserialises(frame_id):
    """The fields read from the bytes are those of rclpy's own deserialisation."""
    import numpy as np

    rng = np.random.default_rng(len(frame_id))
    reader = ImuReader()
    for _ in range(5):
        data = serialize_message(_random_imu(rng, frame_id))
        msg = deserialize_message(data, Imu)
        o, w, a = msg.orientation, msg.angular_velocity, msg.linear_acceleration
        expected = (
            msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id,
            (o.w, o.x, o.y, o.z), (w.x, w.y, w.z), (a.x, a.y, a.z),
            msg.orientation_covariance[0], msg.angular_velocity_covariance[0],
        )
        assert reader.sample(data) == expected
        # the zero padding DDS adds to a multiple of 4 bytes: rclpy ignores it, so does the reader
        assert reader.sample(data + bytes(4)) == expected


@pytest.mark.parametrize('plane,axis', [('frontal', 'x'), ('sagittal', 'y')])
@pytest.mark.parametrize('frame_id', FRAMES)
def test_command_reader_reads_the_plane_torque(plane, axis, frame_id):
    reader = CommandReader(plane)
    for sec, nanosec, torque in [(0, 0, 0.0), (2**31 - 1, 999_999_999, -120.0), (7, 1, 1e-300)]:
        msg = WrenchStamped()
        msg.header.stamp = Time(sec=sec, nanosec=nanosec)
        msg.header.frame_id = frame_id
        msg.wrench.force.x, msg.wrench.torque.z = 11.0, 13.0  # other fields: not read
        setattr(msg.wrench.torque, axis, torque)
        data = serialize_message(msg)
        assert reader.read(data) == (sec, nanosec, frame_id, torque)
        assert reader.read(data + bytes(4)) == (sec, nanosec, frame_id, torque)
        assert reader.read(SerializedCommand(frame_id, plane).encode(sec, nanosec, torque)) == (
            sec, nanosec, frame_id, torque,
        )
