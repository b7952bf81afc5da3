"""
ROS message helpers shared by the nodes: stamps, the torque axis of a plane, Imu fields.

Plain attribute access on rclpy message objects; no node, no parameters.
:class:`SerializedCommand` and :class:`SerializedImu` keep the controller's command and the
plant's IMU message serialised, so the hot paths patch a few bytes instead of converting a
message object per sample (:class:`PatchedMessage`).
"""

from __future__ import annotations

import struct

from builtin_interfaces.msg import Time
from geometry_msgs.msg import WrenchStamped
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import Imu

PLANE_TORQUE_AXIS = {'frontal': 'x', 'sagittal': 'y'}


class UndecodableMessage(ValueError):
    """Bytes from a raw subscription that are not a message of the expected type."""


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


class PatchedMessage:
    """
    A ROS message kept as its serialised (CDR) bytes, some fields patched in place per use.

    The bytes are made by rclpy's own serializer from ``template``; the fields' offsets are
    found by serialising ``probe`` (``template`` with distinct marker values in those fields)
    and checked by deserialising the patched bytes, which must equal ``probe``.  Publishing
    the bytes (``Publisher.publish`` takes them as they are) skips the Python → C message
    conversion per sample, the costliest step of a publish.

    Parameters
    ----------
    template, probe : ROS message
        Same type; ``probe`` holds ``fields``' values where ``template`` may hold anything.
    fields : mapping
        Name → (``struct.Struct``, values in ``probe``): each name patched with one struct.

    Raises
    ------
    ValueError
        If a field cannot be located or the bytes do not round-trip (then publish objects).

    """

    def __init__(self, template, probe, fields):
        self._buffer = bytearray(serialize_message(template))
        if self._buffer[:2] != b'\x00\x01':  # CDR little-endian encapsulation
            raise ValueError(f'{type(template).__name__}: not serialised as little-endian CDR')
        offsets = field_offsets(probe, fields)
        self._fields = {name: (st, offsets[name]) for name, (st, _) in fields.items()}
        for name, (_, values) in fields.items():
            self.patch(name, *values)
        if deserialize_message(bytes(self._buffer), type(probe)) != probe:
            raise ValueError(f'{type(probe).__name__}: patched bytes do not round-trip')

    def patch(self, name: str, *values) -> None:
        """Write ``values`` into field ``name``."""
        st, at = self._fields[name]
        st.pack_into(self._buffer, at, *values)

    def packers(self):
        """Return ``name → (pack_into, offset)`` for hot paths that patch without a lookup."""
        return {name: (st.pack_into, at) for name, (st, at) in self._fields.items()}

    @property
    def buffer(self) -> bytearray:
        """Return the bytes, patched in place (copy with ``bytes()`` before the next patch)."""
        return self._buffer


def field_offsets(probe, fields) -> dict:
    """
    Return ``name → byte offset`` of ``fields`` in ``probe``'s serialised bytes.

    ``fields`` maps a name to ``(struct.Struct, values)``, the values ``probe`` holds there
    (distinct markers: each packed pattern must occur exactly once).

    Raises
    ------
    ValueError
        If a field's pattern is not found exactly once.

    """
    raw = serialize_message(probe)
    return {
        name: _unique_offset(raw, st.pack(*values), type(probe).__name__)
        for name, (st, values) in fields.items()
    }


_STAMP = struct.Struct('<iI')
_MARK_STAMP = (0x5EC0_1D, 0x0A_05EC)  # distinct byte patterns
_CDR_LE = b'\x00\x01'  # encapsulation: plain CDR, little endian
_STRING_LENGTH_AT = 12  # encapsulation (4) + header.stamp (8): header.frame_id's length (uint32)
_STRING_LENGTH = struct.Struct('<I')
_STRING_AT = _STRING_LENGTH_AT + _STRING_LENGTH.size  # header.frame_id's text
_TORQUE = struct.Struct('<d')


class _Layout:
    """
    Where a message's fields lie in its bytes, for one length of ``header.frame_id``.

    One ``struct.Struct`` reads every field in one call (pad bytes between them), and the
    message's serialised length is kept to recognise bytes in this layout.
    """

    def __init__(self, probe, fields):
        offsets = field_offsets(probe, fields)
        order = sorted(fields, key=offsets.get)
        fmt, at = '<', offsets[order[0]]
        self.start = at
        for name in order:
            fmt += f'{offsets[name] - at}x' if offsets[name] > at else ''
            code = fields[name][0].format.lstrip('<')
            fmt += code
            at = offsets[name] + fields[name][0].size
        self.reader = struct.Struct(fmt)
        self.order = order
        self.size = len(serialize_message(probe))


class SerializedReader:
    """
    Read fields of a serialised message (a raw subscription's bytes) without a message object.

    Converting a ``sensor_msgs/Imu`` to a Python object is the most expensive step a typed
    subscription takes per message; these fields are read from the bytes directly (the cost of
    both: docs/NODES.md, "The hot path").  The offsets depend on the
    length of ``header.frame_id`` only; for each length they are found once by serialising a
    probe with marker values (:func:`field_offsets`), as :class:`PatchedMessage` does.  Bytes
    in any other layout (big-endian, a length that does not match) are deserialised by rclpy
    and read from the message, so every valid message is read.

    Subclasses give ``msg_type``, ``_probe(frame_id)`` → ``(probe, fields)`` and
    ``_from_message(msg)`` → the same tuple :meth:`read` returns.
    """

    msg_type = None

    def __init__(self):
        self._layouts = {}
        self._frame = (b'', '')  # the last frame id, bytes → str (decoded once per change)

    def read(self, data: bytes) -> tuple:
        """Return ``(sec, nanosec, frame_id, *fields)`` of the serialised message ``data``."""
        if len(data) >= _STRING_AT and data[:2] == _CDR_LE:
            (length,) = _STRING_LENGTH.unpack_from(data, _STRING_LENGTH_AT)
            layout = self._layouts.get(length)
            if layout is None and 0 < length < 4096:
                layout = self._layouts[length] = self._layout(length)
            if layout is not None and len(data) == layout.size:
                sec, nanosec = _STAMP.unpack_from(data, 4)
                raw = data[_STRING_AT:_STRING_AT + length - 1]  # without the NUL
                if raw != self._frame[0]:
                    self._frame = (raw, raw.decode('utf-8', 'replace'))
                return (sec, nanosec, self._frame[1], *layout.reader.unpack_from(data,
                                                                                 layout.start))
        msg = deserialize(data, self.msg_type)
        return (msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id,
                *self._from_message(msg))

    def _layout(self, length):
        probe, fields = self._probe('f' * (length - 1))
        layout = _Layout(probe, fields)
        if layout.order != list(fields):
            raise ValueError(f'{self.msg_type.__name__}: fields out of their declared order')
        return layout


class ImuReader(SerializedReader):
    """
    Read a serialised ``sensor_msgs/Imu`` (:class:`SerializedReader`).

    :meth:`read` returns ``(sec, nanosec, frame_id, qx, qy, qz, qw,
    orientation_covariance[0], ωx, ωy, ωz, angular_velocity_covariance[0], fx, fy, fz)`` (the
    message's order); :meth:`sample` groups them as the nodes use them.
    """

    msg_type = Imu
    _FIELDS = (('orientation', 4), ('orientation_covariance', 1), ('angular_velocity', 3),
               ('angular_velocity_covariance', 1), ('linear_acceleration', 3))

    def sample(self, data: bytes) -> tuple:
        """
        Return ``(sec, nanosec, frame_id, q, ω, f, orientation_cov0, angular_velocity_cov0)``.

        ``q`` is ``(w, x, y, z)`` (the order of :mod:`flexbalance.imu_frames`), ``ω`` (rad/s)
        and ``f`` (m/s²) 3-tuples; the covariances' first elements carry REP 145's "unknown".
        """
        sec, nanosec, frame, qx, qy, qz, qw, cov_o, wx, wy, wz, cov_w, fx, fy, fz = self.read(data)
        return sec, nanosec, frame, (qw, qx, qy, qz), (wx, wy, wz), (fx, fy, fz), cov_o, cov_w

    def _probe(self, frame_id):
        probe = Imu()
        probe.header.frame_id = frame_id
        probe.header.stamp = Time(sec=_MARK_STAMP[0], nanosec=_MARK_STAMP[1])
        marks = iter([-1000.0 - 0.03125 * i for i in range(12)])  # exact and distinct
        fields = {}
        for name, n in self._FIELDS:
            values = tuple(next(marks) for _ in range(n))
            if name.endswith('covariance'):
                getattr(probe, name)[0] = values[0]
            else:
                for axis, value in zip('xyzw', values):
                    setattr(getattr(probe, name), axis, value)
            fields[name] = (struct.Struct(f'<{n}d'), values)
        return probe, fields

    def _from_message(self, msg):
        o, w, a = msg.orientation, msg.angular_velocity, msg.linear_acceleration
        return (o.x, o.y, o.z, o.w, msg.orientation_covariance[0], w.x, w.y, w.z,
                msg.angular_velocity_covariance[0], a.x, a.y, a.z)


class CommandReader(SerializedReader):
    """
    Read a serialised ``geometry_msgs/WrenchStamped`` command (:class:`SerializedReader`).

    :meth:`read` returns ``(sec, nanosec, frame_id, torque)``: the torque (N·m) about the
    plane's axis.
    """

    msg_type = WrenchStamped

    def __init__(self, plane: str):
        super().__init__()
        self.axis = PLANE_TORQUE_AXIS[plane]

    def _probe(self, frame_id):
        return _command_probe(frame_id, self.axis)

    def _from_message(self, msg):
        return (getattr(msg.wrench.torque, self.axis),)


def _command_probe(frame_id: str, axis: str):
    """Return a WrenchStamped with marker stamp and torque on ``axis``, and its torque field."""
    probe = WrenchStamped()
    probe.header.frame_id = frame_id
    probe.header.stamp = Time(sec=_MARK_STAMP[0], nanosec=_MARK_STAMP[1])
    torque = -1234.5678125  # exact in binary, not a value a header or another field holds
    setattr(probe.wrench.torque, axis, torque)
    return probe, {'torque': (_TORQUE, (torque,))}


class SerializedCommand:
    """
    A ``geometry_msgs/WrenchStamped`` command kept serialised (:class:`PatchedMessage`).

    Per sample only the stamp (``sec``, ``nanosec``) and the torque about the plane's axis
    change: sixteen bytes patched instead of a message object converted.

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

    def __init__(self, frame_id: str, plane: str):
        self.axis = PLANE_TORQUE_AXIS[plane]
        template = WrenchStamped()
        template.header.frame_id = frame_id
        probe, fields = _command_probe(frame_id, self.axis)
        message = PatchedMessage(template, probe, {'stamp': (_STAMP, _MARK_STAMP), **fields})
        packers = message.packers()
        self._buffer = message.buffer
        (self._pack_stamp, self._stamp_at), (self._pack_torque, self._torque_at) = (
            packers['stamp'],
            packers['torque'],
        )

    def encode(self, sec: int, nanosec: int, torque: float) -> bytes:
        """Return the serialised command stamped ``sec``/``nanosec`` with ``torque`` (N·m)."""
        buffer = self._buffer
        self._pack_stamp(buffer, self._stamp_at, sec, nanosec)
        self._pack_torque(buffer, self._torque_at, torque)
        return bytes(buffer)


class SerializedImu:
    """
    A ``sensor_msgs/Imu`` kept serialised (:class:`PatchedMessage`): stamp and vectors patched.

    Frame id and covariances are those of ``template`` and stay; per sample the stamp, the
    orientation, the angular velocity and the linear acceleration are written.

    Raises
    ------
    ValueError
        If the layout cannot be found or does not round-trip (then publish message objects).

    """

    _QUATERNION = struct.Struct('<4d')  # x, y, z, w: the message's field order
    _VECTOR = struct.Struct('<3d')

    def __init__(self, template: Imu):
        probe = Imu()
        probe.header.frame_id = template.header.frame_id
        probe.orientation_covariance = template.orientation_covariance
        probe.angular_velocity_covariance = template.angular_velocity_covariance
        probe.linear_acceleration_covariance = template.linear_acceleration_covariance
        probe.header.stamp = Time(sec=_MARK_STAMP[0], nanosec=_MARK_STAMP[1])
        marks = [-1000.0 - 0.03125 * i for i in range(10)]  # exact, distinct, not in a covariance
        o, w, a = probe.orientation, probe.angular_velocity, probe.linear_acceleration
        o.x, o.y, o.z, o.w = marks[:4]
        w.x, w.y, w.z = marks[4:7]
        a.x, a.y, a.z = marks[7:]
        message = PatchedMessage(
            template,
            probe,
            {
                'stamp': (_STAMP, _MARK_STAMP),
                'orientation': (self._QUATERNION, marks[:4]),
                'angular_velocity': (self._VECTOR, marks[4:7]),
                'linear_acceleration': (self._VECTOR, marks[7:]),
            },
        )
        self._buffer = message.buffer
        p = message.packers()
        self._stamp, self._q, self._w, self._a = (
            p[name] for name in ('stamp', 'orientation', 'angular_velocity', 'linear_acceleration')
        )

    def encode(self, stamp_ns: int, q, omega, f) -> bytes:
        """
        Return the serialised message for one sample.

        ``q`` is ``(w, x, y, z)`` (the order of :mod:`flexbalance.imu_frames`), ``omega`` rad/s
        and ``f`` m/s² are 3-tuples of floats.
        """
        buffer = self._buffer
        sec, nanosec = divmod(stamp_ns, 1_000_000_000)
        pack, at = self._stamp
        pack(buffer, at, sec, nanosec)
        pack, at = self._q
        pack(buffer, at, q[1], q[2], q[3], q[0])
        pack, at = self._w
        pack(buffer, at, *omega)
        pack, at = self._a
        pack(buffer, at, *f)
        return bytes(buffer)


def deserialize(data: bytes, msg_type):
    """
    Return ``data`` deserialised by rclpy as a ``msg_type``.

    Raises
    ------
    UndecodableMessage
        If rclpy cannot deserialise the bytes (whatever its reason); the message names the
        type and the payload's length.

    """
    try:
        return deserialize_message(data, msg_type)
    except Exception as exc:  # rclpy raises RMWError, and UnicodeDecodeError on bad strings
        raise UndecodableMessage(
            f'undecodable {msg_type.__name__} ({len(data)} bytes): {type(exc).__name__}'
        ) from None


def _unique_offset(raw: bytes, pattern: bytes, type_name: str) -> int:
    at = raw.find(pattern)
    if at < 0 or raw.find(pattern, at + 1) >= 0:
        raise ValueError(f'{type_name}: cannot locate a field in the serialised message')
    return at


__all__ = [
    'CommandReader',
    'deserialize',
    'field_offsets',
    'fill_imu_message',
    'get_torque',
    'imu_message_vectors',
    'ImuReader',
    'ns_to_stamp',
    'PatchedMessage',
    'PLANE_TORQUE_AXIS',
    'SerializedCommand',
    'SerializedImu',
    'SerializedReader',
    'set_torque',
    'stamp_to_ns',
    'UndecodableMessage',
]
