"""
ROS message helpers shared by the nodes: rclpy messages built and kept serialised.

Reading a message's fields (stamps, the torque about the plane's axis, the Imu vectors) is the
topic contract's, :mod:`flexbalance.topics`, for rclpy and ``rosbags`` messages alike.  No node,
no parameters.
:class:`SerializedCommand` and :class:`SerializedImu` keep the controller's command and the
plant's IMU message serialised, so the hot paths patch a few bytes instead of converting a
message object per sample (:class:`PatchedMessage`).
"""

from __future__ import annotations

import struct

from builtin_interfaces.msg import Time
from geometry_msgs.msg import WrenchStamped
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import Imu, JointState

from ..imu.frames import encode, encode_vectors
from ..topics import PLANE_TORQUE_AXIS


class UndecodableMessage(ValueError):
    """Bytes from a raw subscription that are not a message of the expected type."""


def ns_to_stamp(ns: int) -> Time:
    """Return integer nanoseconds as a builtin_interfaces/Time."""
    ns = int(ns)
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def set_torque(wrench_stamped, plane: str, value: float) -> None:
    """Put ``value`` (N·m) on the plane's axis of a WrenchStamped's torque."""
    setattr(wrench_stamped.wrench.torque, PLANE_TORQUE_AXIS[plane], float(value))


def fill_imu_message(msg, imu_fields) -> None:
    """Copy :class:`~flexbalance.imu.frames.ImuFields` into a ``sensor_msgs/Imu``."""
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


class PatchedMessage:
    """
    A ROS message kept as its serialised (CDR) bytes, some fields patched in place per use.

    The bytes are made by rclpy's own serializer from ``template``; the fields' offsets are
    given (computed by the CDR rules, :func:`float64_at`) and checked once: ``probe``'s values
    patched into the bytes must deserialise, by rclpy, to a message equal to ``probe``.
    Publishing the bytes (``Publisher.publish`` takes them as they are) skips the Python → C
    message conversion per sample, the costliest step of a publish.

    Parameters
    ----------
    template, probe : ROS message
        Same type; ``probe`` is ``template`` with distinct values in ``fields`` (markers that
        no other field holds, so that a wrong offset cannot pass the check).
    fields : mapping
        Name → (``struct.Struct``, byte offset, values in ``probe``): each name patched with one
        struct at its offset.

    Raises
    ------
    ValueError
        If the bytes are not little-endian CDR or the patched bytes do not round-trip (then
        publish message objects).

    """

    def __init__(self, template, probe, fields):
        self._buffer = bytearray(serialize_message(template))
        if self._buffer[:2] != _CDR_LE:
            raise ValueError(f'{type(template).__name__}: not serialised as little-endian CDR')
        self._fields = {name: (st, at) for name, (st, at, _) in fields.items()}
        for name, (st, at, values) in fields.items():
            if at + st.size > len(self._buffer):
                raise ValueError(f'{type(probe).__name__}: {name} lies past the end')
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


# The serialised layout (XCDR1, "plain CDR"; rmw_fastrtps and rclpy.serialization): a 4-byte
# encapsulation header, then the message, each value aligned to its size counted from the end
# of the encapsulation header.  std_msgs/Header: stamp (int32 sec, uint32 nanosec), frame_id
# (uint32 length counting the NUL, the UTF-8 text, NUL); then only float64s, all contiguous
# from the first one, which is aligned to 8.
_CDR_LE = b'\x00\x01'  # encapsulation: plain CDR, little endian (rclpy ignores the options)
_ENCAPSULATION = 4  # bytes: kind (2), options (2); the origin of the alignment
_HEADER = struct.Struct('<iII')  # header.stamp.sec, header.stamp.nanosec, frame_id's length
_STAMP = struct.Struct('<iI')
_STRING_AT = _ENCAPSULATION + _HEADER.size  # header.frame_id's text
_FLOAT64 = 8  # bytes, and their alignment
_MARK_STAMP = (0x5EC0_1D, 0x0A_05EC)  # distinct byte patterns
_TORQUE = struct.Struct('<d')

# The float64s after the header, in the message's order: (field, count).
IMU_FLOAT64 = (
    ('orientation', 4),  # x, y, z, w
    ('orientation_covariance', 9),
    ('angular_velocity', 3),
    ('angular_velocity_covariance', 9),
    ('linear_acceleration', 3),
    ('linear_acceleration_covariance', 9),
)
WRENCH_STAMPED_FLOAT64 = (('force', 3), ('torque', 3))


def float64_at(frame_id_length: int) -> int:
    """
    Return the byte offset of the first float64 after a header with this frame id's length.

    Parameters
    ----------
    frame_id_length : int
        ``header.frame_id``'s CDR length field (bytes of text and its NUL).

    """
    end = _STRING_AT + frame_id_length
    return end + (_ENCAPSULATION - end) % _FLOAT64


def _float64_index(layout, name: str) -> int:
    """Return how many float64s precede field ``name`` in ``layout`` (``IMU_FLOAT64``, ...)."""
    index = 0
    for field, count in layout:
        if field == name:
            return index
        index += count
    raise KeyError(name)


def _float64_reader(layout, read) -> tuple:
    """
    Return ``(struct.Struct, bytes)``: reads ``read``'s float64s from the first one on.

    ``read`` maps a field of ``layout`` to how many of its leading float64s are read (in the
    message's order); the bytes are all of ``layout``'s float64s, which a message must hold.
    """
    fmt, skip = '<', 0
    for field, count in layout:
        n = read.get(field, 0)
        if n:
            fmt += (f'{skip * _FLOAT64}x' if skip else '') + f'{n}d'
            skip = 0
        skip += count - n
    return struct.Struct(fmt), _FLOAT64 * sum(count for _, count in layout)


def frame_id_bytes(frame_id: str) -> bytes:
    """
    Return ``frame_id`` as the UTF-8 bytes rclpy serialises, refusing what it cannot keep.

    Raises
    ------
    ValueError
        If ``frame_id`` is not a string, holds a NUL (rclpy would cut it there) or is not
        encodable as UTF-8 (a lone surrogate).

    """
    if not isinstance(frame_id, str):
        raise ValueError(f'frame id must be a string, not {type(frame_id).__name__}')
    if '\0' in frame_id:
        raise ValueError(f'frame id {frame_id[:40]!r} holds a NUL: a ROS string ends there')
    try:
        return frame_id.encode('utf-8')
    except UnicodeEncodeError:
        raise ValueError(f'frame id {frame_id[:40]!r} is not encodable as UTF-8') from None


class SerializedReader:
    """
    Read fields of a serialised message (a raw subscription's bytes) without a message object.

    Converting a ``sensor_msgs/Imu`` to a Python object is the most expensive step a typed
    subscription takes per message; these fields are read from the bytes directly (the cost of
    both: docs/NODES.md, "The hot path"), at offsets computed by the CDR rules from the frame
    id's length (:func:`float64_at`).  The result is always what
    ``rclpy.serialization.deserialize_message`` gives: the bytes are read directly only where
    rclpy's result is certain — little-endian plain CDR, every float64 of the message present
    (rclpy ignores trailing bytes, such as the DDS padding to a multiple of 4), a frame id
    ended by its NUL with no NUL before it (its text decoded as rclpy does, invalid UTF-8
    replaced by U+FFFD).  Anything else is deserialised by rclpy (:func:`deserialize`), which
    raises :class:`UndecodableMessage` if it cannot.  Only the last frame id is kept (decoded
    once per change).

    Subclasses give ``msg_type``, ``_body`` (``struct.Struct`` reading the fields from the first
    float64 on), ``_body_size`` (bytes of the message's float64s) and ``_from_message(msg)`` →
    the fields :meth:`read` returns after the frame id.
    """

    msg_type = None

    def __init__(self):
        self._frame = (b'\0', '')  # the last frame id: bytes (with the NUL) → str

    def read(self, data: bytes) -> tuple:
        """
        Return ``(sec, nanosec, frame_id, *fields)`` of the serialised message ``data``.

        Raises
        ------
        UndecodableMessage
            If rclpy cannot deserialise ``data``.

        """
        if data[:2] == _CDR_LE and len(data) >= _STRING_AT:
            sec, nanosec, length = _HEADER.unpack_from(data, _ENCAPSULATION)
            end = _STRING_AT + length
            start = end + ((_ENCAPSULATION - end) & 7)  # float64_at, inlined for the hot path
            if len(data) >= start + self._body_size:
                raw = data[_STRING_AT:end]
                known, frame = self._frame
                if raw != known:
                    frame = self._new_frame(raw)
                if frame is not None:
                    return (sec, nanosec, frame, *self._body.unpack_from(data, start))
        msg = deserialize(data, self.msg_type)
        return (msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id,
                *self._from_message(msg))

    def _new_frame(self, raw: bytes):
        """Return and keep ``raw`` (frame id and NUL) decoded; None where rclpy reads otherwise."""
        if not raw or raw.find(b'\0') != len(raw) - 1:  # no NUL, or one before the end
            return None
        frame = raw[:-1].decode('utf-8', 'replace')  # as rclpy converts a string
        self._frame = (raw, frame)
        return frame


class ImuReader(SerializedReader):
    """
    Read a serialised ``sensor_msgs/Imu`` (:class:`SerializedReader`).

    :meth:`read` returns ``(sec, nanosec, frame_id, qx, qy, qz, qw,
    orientation_covariance[0], ωx, ωy, ωz, angular_velocity_covariance[0], fx, fy, fz)`` (the
    message's order); :meth:`sample` groups them as the nodes use them.
    """

    msg_type = Imu
    _body, _body_size = _float64_reader(IMU_FLOAT64, {
        'orientation': 4, 'orientation_covariance': 1, 'angular_velocity': 3,
        'angular_velocity_covariance': 1, 'linear_acceleration': 3,
    })

    def sample(self, data: bytes) -> tuple:
        """
        Return ``(sec, nanosec, frame_id, q, ω, f, orientation_cov0, angular_velocity_cov0)``.

        ``q`` is ``(w, x, y, z)`` (the order of :mod:`flexbalance.imu.frames`), ``ω`` (rad/s)
        and ``f`` (m/s²) 3-tuples; the covariances' first elements carry REP 145's "unknown".

        Raises
        ------
        UndecodableMessage
            If rclpy cannot deserialise ``data``.

        """
        sec, nanosec, frame, qx, qy, qz, qw, cov_o, wx, wy, wz, cov_w, fx, fy, fz = self.read(data)
        return sec, nanosec, frame, (qw, qx, qy, qz), (wx, wy, wz), (fx, fy, fz), cov_o, cov_w

    def _from_message(self, msg):
        o, w, a = msg.orientation, msg.angular_velocity, msg.linear_acceleration
        # the covariances are numpy arrays: their elements as floats, as from the bytes
        return (o.x, o.y, o.z, o.w, float(msg.orientation_covariance[0]), w.x, w.y, w.z,
                float(msg.angular_velocity_covariance[0]), a.x, a.y, a.z)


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
        skip = _float64_index(WRENCH_STAMPED_FLOAT64, 'torque') + 'xyz'.index(self.axis)
        self._body = struct.Struct(f'<{skip * _FLOAT64}xd')
        self._body_size = _FLOAT64 * sum(count for _, count in WRENCH_STAMPED_FLOAT64)

    def _from_message(self, msg):
        return (getattr(msg.wrench.torque, self.axis),)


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
        If ``frame_id`` cannot be serialised as it is (:func:`frame_id_bytes`), or the bytes do
        not round-trip (then publish message objects).

    """

    def __init__(self, frame_id: str, plane: str):
        self.axis = PLANE_TORQUE_AXIS[plane]
        text = frame_id_bytes(frame_id)
        torque_at = float64_at(len(text) + 1) + _FLOAT64 * (
            _float64_index(WRENCH_STAMPED_FLOAT64, 'torque') + 'xyz'.index(self.axis)
        )
        template = WrenchStamped()
        template.header.frame_id = frame_id
        probe = WrenchStamped()
        probe.header.frame_id = frame_id
        probe.header.stamp = Time(sec=_MARK_STAMP[0], nanosec=_MARK_STAMP[1])
        torque = -1234.5678125  # exact in binary, not a value a header or another field holds
        setattr(probe.wrench.torque, self.axis, torque)
        message = PatchedMessage(template, probe, {
            'stamp': (_STAMP, _ENCAPSULATION, _MARK_STAMP),
            'torque': (_TORQUE, torque_at, (torque,)),
        })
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
        If the frame id cannot be serialised as it is (:func:`frame_id_bytes`), or the bytes do
        not round-trip (then publish message objects).

    """

    _QUATERNION = struct.Struct('<4d')  # x, y, z, w: the message's field order
    _VECTOR = struct.Struct('<3d')

    def __init__(self, template: Imu):
        first = float64_at(len(frame_id_bytes(template.header.frame_id)) + 1)
        at = {
            name: first + _FLOAT64 * _float64_index(IMU_FLOAT64, name)
            for name in ('orientation', 'angular_velocity', 'linear_acceleration')
        }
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
                'stamp': (_STAMP, _ENCAPSULATION, _MARK_STAMP),
                'orientation': (self._QUATERNION, at['orientation'], marks[:4]),
                'angular_velocity': (self._VECTOR, at['angular_velocity'], marks[4:7]),
                'linear_acceleration': (self._VECTOR, at['linear_acceleration'], marks[7:]),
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

        ``q`` is ``(w, x, y, z)`` (the order of :mod:`flexbalance.imu.frames`), ``omega`` rad/s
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
    except Exception as exc:  # rclpy raises RMWError; no exception from data may escape
        raise UndecodableMessage(
            f'undecodable {msg_type.__name__} ({len(data)} bytes): {type(exc).__name__}'
        ) from None


class ImuWriter:
    """
    One topic's ``sensor_msgs/Imu`` kept serialised and patched per sample (SerializedImu).

    Frame id and covariances are constant and set once; per sample only the stamp and the ten
    numbers change (:func:`~flexbalance.imu.frames.encode_vectors`), and the bytes are
    published as they are.  ``values`` holds the last sample's ``(φ_m, φ̇_m, a_m)`` for the
    plant's sample listeners (the measurement the message encodes, so they need not decode it).
    """

    def __init__(self, publisher, frame_id, mounting, noise_variance):
        self.publisher = publisher
        self.mounting = mounting
        template = Imu()
        template.header.frame_id = frame_id
        fill_imu_message(template, encode((0.0, 0.0, 0.0), mounting, noise_variance))
        self._encode = SerializedImu(template).encode
        self.values = None

    def publish(self, stamp_ns, y):
        """Publish the sample ``y = (φ_m, φ̇_m, a_m)`` stamped ``stamp_ns``; return its bytes."""
        self.values = phi, dphi, acc = y.tolist()
        data = self._encode(stamp_ns, *encode_vectors(phi, dphi, acc, self.mounting))
        self.publisher.publish(data)
        return data


def scenario_message(topic: str, stamp_ns: int, value: float, plane: str):
    """
    Return a scenario's message stamped ``stamp_ns``: a reference step or a disturbance.

    ``'reference'``: a JointState ``balance`` at angle ``value`` (rad), at rest;
    ``'disturbance'``: a WrenchStamped of ``value`` N·m about the plane's axis.
    """
    if topic == 'reference':
        msg = JointState()
        msg.header.stamp = ns_to_stamp(stamp_ns)
        msg.name = ['balance']
        msg.position = [float(value)]
        msg.velocity = [0.0]
        return msg
    msg = WrenchStamped()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    set_torque(msg, plane, value)
    return msg


__all__ = [
    'CommandReader',
    'deserialize',
    'float64_at',
    'frame_id_bytes',
    'fill_imu_message',
    'IMU_FLOAT64',
    'ImuReader',
    'ImuWriter',
    'ns_to_stamp',
    'PatchedMessage',
    'SerializedCommand',
    'SerializedImu',
    'scenario_message',
    'SerializedReader',
    'set_torque',
    'UndecodableMessage',
    'WRENCH_STAMPED_FLOAT64',
]
