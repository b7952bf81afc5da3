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
