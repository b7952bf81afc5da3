"""The serialised command buffer: the bytes it publishes are the WrenchStamped rclpy would send."""

import math

import pytest

rclpy = pytest.importorskip('rclpy')

from builtin_interfaces.msg import Time  # noqa: E402, I100
from flexbalance.nodes.messages import SerializedCommand  # noqa: E402
from geometry_msgs.msg import WrenchStamped  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402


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
        assert raw == serialize_message(expected)
        assert deserialize_message(raw, WrenchStamped) == expected
