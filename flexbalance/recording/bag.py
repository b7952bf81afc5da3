"""
rosbag2 bags written crash-safely and read back with clear errors, through ``rosbags``.

Why ``rosbags``: it is pure Python, reads and writes rosbag2 in both storages a ROS 2 user
meets (MCAP, Jazzy's default, and sqlite3), serialises CDR and ships the standard message
definitions of every ROS 2 distribution — so bags are written and read here without a ROS
installation, and the MCAP files carry the schemas Foxglove and PlotJuggler need.  (``mcap``
+ ``mcap-ros2-support`` read and write MCAP only, not sqlite3, and need each message
definition supplied.)

Crash safety (:class:`BagWriter`, MCAP storage).  ``rosbags`` writes a chunk to disk only
when 1 MiB has gathered, and the index, footer and ``metadata.yaml`` only on close; a killed
recorder would leave a file its reader rejects.  Here the storage stages every record in
memory and, at least every ``flush_period_s``, closes the chunk and writes it together with a
provisional trailer (DataEnd, a Footer without summary, the magic) in one ``pwrite`` at the
place of the previous trailer; ``metadata.yaml`` is rewritten atomically after it.  On disk
there is thus always a complete MCAP file (which ``rosbags`` reads by scanning, since it has
no summary) and a matching ``metadata.yaml``: a SIGKILL loses the messages of the last flush
period only.  A clean close writes the full summary (chunk indexes, statistics) in place of
the trailer.  Log times are kept non-decreasing, as a reader of an unindexed MCAP requires.
"""

from __future__ import annotations

from functools import lru_cache
import io
import os
from pathlib import Path
import re
import struct
import time
from typing import Dict, List, Mapping, Optional, Sequence, Tuple

from rosbags.rosbag2 import (
    CompressionFormat,
    CompressionMode,
    Reader,
    ReaderError,
    StoragePlugin,
    Writer,
)
from rosbags.rosbag2.metadata import dump_qos_v9, parse_qos
from rosbags.rosbag2.storage_mcap import McapWriter
from rosbags.rosbag2.storage_sqlite3 import Sqlite3Writer
from rosbags.typesys import get_typestore, Stores

IMU_TYPE = 'sensor_msgs/msg/Imu'
WRENCH_TYPE = 'geometry_msgs/msg/WrenchStamped'
JOINT_STATE_TYPE = 'sensor_msgs/msg/JointState'
DIAGNOSTICS_TYPE = 'diagnostic_msgs/msg/DiagnosticArray'

#: The topics of a flexbalance run and their types (names relative, as the nodes use them).
RUN_TOPICS: Mapping[str, str] = {
    'imu': IMU_TYPE,
    'imu_ideal': IMU_TYPE,
    'command': WRENCH_TYPE,
    'reference': JOINT_STATE_TYPE,
    'disturbance': WRENCH_TYPE,
    '/diagnostics': DIAGNOSTICS_TYPE,
    'excitation': WRENCH_TYPE,
}
STORAGES = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}
ROS_DISTRO = 'jazzy'  # metadata's ros_distro (``rosbags`` writes its own name there)
#: One publisher's QoS profile as rosbag2 (metadata version 9) writes it in
#: ``offered_qos_profiles``: history, depth, reliability, durability, deadline, lifespan,
#: liveliness, liveliness_lease_duration ({sec, nsec}), avoid_ros_namespace_conventions.
QosProfileDict = Mapping[str, object]
DEFAULT_FLUSH_PERIOD_S = 0.5

_MAGIC = b'\x89MCAP0\r\n'
# DataEnd (crc 0), then a Footer with no summary section (summary_start 0), then the magic
_TRAILER = (
    b'\x0f' + struct.pack('<QI', 4, 0) + b'\x02' + struct.pack('<QQQI', 20, 0, 0, 0) + _MAGIC
)


class BagError(ValueError):
    """A bag that cannot be written or read as asked (the message says why and what is there)."""


@lru_cache(maxsize=1)
def typestore():
    """Return the ROS 2 Jazzy message types of ``rosbags`` (definitions and CDR)."""
    return get_typestore(Stores.ROS2_JAZZY)


# ---- writing --------------------------------------------------------------------------------
class _OffsetBuffer(io.BytesIO):
    """Staging buffer whose ``tell()`` is the file offset its bytes will be written at."""

    def __init__(self, base: int):
        super().__init__()
        self.base = base

    def tell(self) -> int:  # noqa: D102
        return self.base + super().tell()

    def close(self) -> None:  # noqa: D102
        pass  # the storage's close() ends with bio.close(); the bytes are written after it


class _CrashSafeMcapStorage(McapWriter):
    """``rosbags``' MCAP storage writing staged records with a provisional trailer (above)."""

    def __init__(self, path: Path, compression: CompressionMode):
        super().__init__(path, compression)  # creates the file, writes magic and header
        self._file = self.bio
        self._file.flush()
        self._committed = self._file.tell()
        self.bio = _OffsetBuffer(self._committed)
        self._commit(trailer=True)

    def _commit(self, trailer: bool) -> None:
        staged = self.bio.getvalue()
        data = memoryview(staged + (_TRAILER if trailer else b''))
        offset = self._committed
        while data:  # one pwrite in practice; loop for a short write
            n = os.pwrite(self._file.fileno(), data, offset)
            data, offset = data[n:], offset + n
        self._committed += len(staged)
        self.bio = _OffsetBuffer(self._committed)

    def flush(self) -> None:
        """Write the pending chunk (if it holds messages) and a provisional trailer."""
        if self.chunk.msgs:
            self.close_chunk()
        if self.bio.getbuffer().nbytes:
            self._commit(trailer=True)

    def close(self, version: int, metadata: str) -> None:  # noqa: D102
        metadata = _with_ros_distro(metadata)
        super().close(version, metadata)  # summary and footer into the staging buffer
        self._commit(trailer=False)
        os.ftruncate(self._file.fileno(), self._committed)
        self._file.close()

    def abort(self) -> None:  # noqa: D102
        self.flush()
        self._file.close()


class _MetadataOnly:
    """Storage stand-in: lets ``Writer.close`` write ``metadata.yaml`` and nothing else."""

    def __init__(self, path: Path):
        self.path = path

    def close(self, version: int, metadata: str) -> None:  # noqa: D102
        pass


class _Writer(Writer):
    STORAGE_PLUGINS = {
        StoragePlugin.SQLITE3: Sqlite3Writer,
        StoragePlugin.MCAP: _CrashSafeMcapStorage,
    }

    def write_metadata(self) -> None:
        """Write ``metadata.yaml`` for what is written so far (atomically, as close does)."""
        storage = self.storage
        self.storage = _MetadataOnly(storage.path)
        try:
            Writer.close(self)
        finally:
            self.storage = storage
        _set_ros_distro(self.metapath)

    def close(self) -> None:  # noqa: D102
        super().close()
        _set_ros_distro(self.metapath)


def _with_ros_distro(text: str) -> str:
    return re.sub(r'(?m)^(\s*ros_distro:) rosbags$', rf'\1 {ROS_DISTRO}', text)


def _set_ros_distro(metapath: Path) -> None:
    """Put :data:`ROS_DISTRO` in ``metadata.yaml`` (atomically, as ``rosbags`` writes it)."""
    text = metapath.read_text('utf8')
    fixed = _with_ros_distro(text)
    if fixed != text:
        tmp = metapath.with_suffix('.yaml.tmp')
        tmp.write_text(fixed, 'utf8')
        tmp.replace(metapath)


def qos_profiles(topic: str, profiles: Sequence[QosProfileDict]) -> list:
    """Return ``profiles`` as ``rosbags`` QoS objects; :class:`BagError` if one is not one."""
    try:
        return parse_qos([dict(p) for p in profiles])
    except (KeyError, TypeError, ValueError) as exc:
        raise BagError(f'{topic}: not a QoS profile in rosbag2 form ({exc!r})') from None


def check_new_bag(path: Path, storage: str, flush_period_s: float) -> None:
    """Refuse, with the reason, a bag that :class:`BagWriter` could not create as asked."""
    if storage not in STORAGES:
        raise BagError(f"storage: expected 'mcap' or 'sqlite3', got {storage!r}")
    if not flush_period_s > 0:
        raise BagError(f'flush_period_s: must be positive, got {flush_period_s!r}')
    if Path(path).exists():
        raise BagError(f'{path}: exists already; a bag is never overwritten')


class BagWriter:
    """
    A rosbag2 bag written incrementally; a kill loses at most the last ``flush_period_s``.

    Parameters
    ----------
    path : path-like
        The bag directory to create (it must not exist; a bag is never overwritten).
    topics : mapping
        Topic name → message type (``'sensor_msgs/msg/Imu'``), e.g. :data:`RUN_TOPICS`.
    storage : {'mcap', 'sqlite3'}
    flush_period_s : float
        Longest time (s, monotonic clock) written messages stay in memory; see
        :meth:`flush_if_due` for a recorder whose messages may stop coming.
    compress : bool
        zstd-compress MCAP chunks (as ``ros2 bag record``'s default MCAP profile does).

    """

    def __init__(
        self,
        path,
        topics: Mapping[str, str] = RUN_TOPICS,
        storage: str = 'mcap',
        flush_period_s: float = DEFAULT_FLUSH_PERIOD_S,
        compress: bool = True,
    ):
        self.path = Path(path)
        check_new_bag(self.path, storage, flush_period_s)
        self.storage = storage
        self.flush_period_s = float(flush_period_s)
        self._writer = _Writer(self.path, version=9, storage_plugin=STORAGES[storage])
        if storage == 'mcap' and compress:
            self._writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._writer.open()
        # a topic's connection (its MCAP channel, its sqlite3 row) is made with its first
        # message, so that it carries the QoS profiles set before (the storage keeps them, and
        # readers match them with metadata.yaml's); a topic without messages at the close
        self._connections = {}
        self._offered: Dict[str, list] = {}
        self.types = dict(topics)
        self.counts: Dict[str, int] = dict.fromkeys(topics, 0)
        self._last_log_ns = 0
        self._closed = False
        self.flush()

    def _check_topic(self, topic: str) -> None:
        if self._closed:
            raise BagError(f'{self.path}: the bag is closed')
        if topic not in self.types:
            raise BagError(f'{topic!r}: not a topic of this bag ({", ".join(self.types)})')

    def _connection(self, topic: str):
        connection = self._connections.get(topic)
        if connection is None:
            self._check_topic(topic)
            connection = self._connections[topic] = self._writer.add_connection(
                topic, self.types[topic], typestore=typestore(),
                offered_qos_profiles=self._offered.pop(topic, ()),
            )
        elif self._closed:
            self._check_topic(topic)
        return connection

    def write(self, topic: str, log_time_ns: int, data: bytes) -> None:
        """
        Append one CDR-serialised message (as rclpy's ``serialize_message`` returns it).

        ``log_time_ns`` is the receive time; it is raised to the previous one if it is earlier
        (a stepped clock), so the log stays in order.
        """
        connection = self._connection(topic)
        self._last_log_ns = max(int(log_time_ns), self._last_log_ns)
        self._writer.write(connection, self._last_log_ns, bytes(data))
        self.counts[topic] += 1
        self.flush_if_due()

    def set_offered_qos(self, topic: str, profiles: Sequence[QosProfileDict]) -> None:
        """
        Set the QoS profiles the publishers of ``topic`` offer, one per publisher.

        They go to ``offered_qos_profiles`` of ``metadata.yaml`` and of the storage, as
        ``ros2 bag record`` keeps the profiles of the publishers it discovered (``ros2 bag
        play`` offers them again).  Set before the topic's first message; later they are
        fixed, and a change is ignored.  ``profiles`` in :data:`QosProfileDict` form.
        """
        self._check_topic(topic)
        parsed = qos_profiles(topic, profiles)
        if topic not in self._connections:
            self._offered[topic] = parsed

    def offered_qos(self, topic: str) -> List[QosProfileDict]:
        """Return the QoS profiles of ``topic`` (:data:`QosProfileDict` form)."""
        self._check_topic(topic)
        connection = self._connections.get(topic)
        if connection is None:
            return dump_qos_v9(self._offered.get(topic, []))
        return dump_qos_v9(connection.ext.offered_qos_profiles)

    def write_message(self, topic: str, log_time_ns: int, message) -> None:
        """Serialise a ``rosbags`` message object (see :mod:`.messages`) and append it."""
        self.write(topic, log_time_ns, typestore().serialize_cdr(message, self.types[topic]))

    def flush_if_due(self) -> None:
        """Flush if the last flush is ``flush_period_s`` ago (call it from a timer, too)."""
        if not self._closed and time.monotonic() - self._flushed_at >= self.flush_period_s:
            self.flush()

    def flush(self) -> None:
        """Put everything written so far on disk as a readable bag."""
        if self._closed:
            return
        storage = self._writer.storage
        if isinstance(storage, _CrashSafeMcapStorage):
            storage.flush()
        else:
            storage.conn.commit()
        self._writer.write_metadata()
        self._flushed_at = time.monotonic()

    def close(self) -> None:
        """Write the index and the final ``metadata.yaml``; further writes are refused."""
        if not self._closed:
            for topic in self.types:  # every topic is in the bag, with messages or without
                self._connection(topic)
            self._closed = True
            self._writer.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# ---- reading --------------------------------------------------------------------------------
def open_bag(path) -> Reader:
    """
    Open a rosbag2 bag: a directory with ``metadata.yaml``, or one ``.mcap`` / ``.db3`` file.

    Returns an open ``rosbags.rosbag2.Reader`` (close it, or use it as a context manager).

    Raises
    ------
    BagError
        Naming the path and what is wrong (missing, not a bag, a truncated MCAP file).

    """
    path = Path(path)
    if not path.exists():
        raise BagError(f'{path}: no such bag (a rosbag2 directory or a .mcap / .db3 file)')
    if path.is_dir() and not (path / 'metadata.yaml').exists():
        files = sorted(f.name for f in [*path.glob('*.mcap'), *path.glob('*.db3')])
        if files:
            raise BagError(
                f'{path}: no metadata.yaml in the directory; it holds {", ".join(files)}: give '
                f'the file itself ({path / files[0]}), it is a bag on its own'
            )
    try:
        reader = Reader(path)
        reader.open()
    except (ReaderError, FileNotFoundError) as exc:
        text = str(exc)
        hint = ''
        if 'end magic' in text or 'footer' in text.lower():
            hint = (
                ' — the MCAP file has no footer: its recorder was killed before closing it '
                '(`ros2 bag reindex` or `mcap recover` repairs it)'
            )
        raise BagError(f'{path}: cannot be read as a rosbag2 bag: {text}{hint}') from None
    return reader


def bag_topics(reader: Reader) -> Dict[str, Tuple[str, int]]:
    """Return topic → (message type, message count) of an open bag."""
    return {name: (info.msgtype, info.msgcount) for name, info in reader.topics.items()}


def describe_topics(topics: Mapping[str, Tuple[str, int]]) -> str:
    """Describe the topics as ``name (type, n messages), ...`` for error messages."""
    if not topics:
        return 'no topics'
    return ', '.join(f'{n} ({t}, {c} messages)' for n, (t, c) in sorted(topics.items()))


def resolve_topic(
    topics: Mapping[str, Tuple[str, int]],
    name: str,
    expected_type: str,
    required: bool,
    role: str,
) -> Optional[str]:
    """
    Find the bag's topic for ``name`` (``imu`` matches ``imu`` and ``/imu``), type-checked.

    Returns None if absent and not ``required``.

    Raises
    ------
    BagError
        If required and absent (listing the bag's topics), or of another type than
        ``expected_type`` (naming the type found).

    """
    candidates = [name] if name.startswith('/') else [name, '/' + name]
    found = next((c for c in candidates if c in topics), None)
    if found is None:
        if required:
            raise BagError(
                f'{role} topic {name!r} is not in the bag; it has {describe_topics(topics)}'
            )
        return None
    msgtype = topics[found][0]
    if msgtype != expected_type:
        raise BagError(
            f'{role} topic {found!r} has type {msgtype}, expected {expected_type}'
        )
    return found


def _raw_messages(reader: Reader, topic: str):
    """
    Yield ``(connection, log_time_ns, raw)`` of one topic.

    ``rosbags`` pairs a directory's ``metadata.yaml`` topics with the storage's by topic, type
    *and* QoS profiles; where those disagree (a hand-edited or converted bag) it yields nothing.
    Then the storage files are read one by one, in their split order.
    """
    connections = [c for c in reader.connections if c.topic == topic]
    expected = sum(c.msgcount for c in connections)
    count = 0
    for item in reader.messages(connections=connections):
        count += 1
        yield item
    path = Path(reader.path)
    if count or not expected or not path.is_dir():
        return
    files = sorted(
        [*path.glob('*.mcap'), *path.glob('*.db3')],
        key=lambda f: [int(p) if p.isdigit() else p for p in re.split(r'(\d+)', f.name)],
    )
    for file in files:
        with Reader(file) as part:
            own = [c for c in part.connections if c.topic == topic]
            if own:
                yield from part.messages(connections=own)


def read_messages(reader: Reader, topic: str):
    """Yield ``(log_time_ns, message)`` of one topic, deserialised with the Jazzy types."""
    store = typestore()
    for connection, log_ns, raw in _raw_messages(reader, topic):
        try:
            yield log_ns, store.deserialize_cdr(raw, connection.msgtype)
        except Exception as exc:  # a corrupt or foreign-layout message: say which
            raise BagError(
                f'{topic!r}: a message at log time {log_ns} ns does not decode as '
                f'{connection.msgtype}: {exc}'
            ) from None
