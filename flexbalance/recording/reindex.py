"""
``flexbalance reindex BAG``: give an unindexed MCAP bag (a killed recorder's) its index.

A bag written by :class:`~.bag.BagWriter` and killed before its close is complete but has no
summary section (chunk indexes, statistics): ``rosbags`` reads it by scanning, Foxglove's
indexed reader refuses it ("File is not indexed").  Reindexing copies every message, as
recorded (serialised bytes, log times, and each topic's offered QoS profiles), into a new bag
that is closed properly, then puts it in the place of the old one; the old one is kept next
to it, so nothing is lost.
"""

from __future__ import annotations

import os
from pathlib import Path
import shutil
import struct

from rosbags.rosbag2.metadata import dump_qos_v9

from .bag import BagError, BagWriter, open_bag

_MAGIC = b'\x89MCAP0\r\n'
_FOOTER_LEN = 1 + 8 + 20  # opcode, record length, summary_start, summary_offset_start, crc


def mcap_is_indexed(path) -> bool:
    """Return whether the MCAP file at ``path`` has a summary section (an index)."""
    with open(path, 'rb') as f:
        f.seek(0, os.SEEK_END)
        size = f.tell()
        if size < len(_MAGIC) * 2 + _FOOTER_LEN:
            raise BagError(f'{path}: too short for an MCAP file ({size} bytes)')
        f.seek(size - len(_MAGIC) - _FOOTER_LEN)
        tail = f.read()
    if tail[-len(_MAGIC):] != _MAGIC or tail[0] != 0x02:
        raise BagError(f'{path}: no MCAP footer at its end (truncated, or not MCAP)')
    (summary_start,) = struct.unpack_from('<Q', tail, 9)
    return summary_start != 0


def reindex_bag(path) -> dict:
    """
    Reindex the MCAP bag directory at ``path`` (see the module docstring).

    Returns
    -------
    dict
        ``bag`` (the reindexed bag, at ``path``), ``original`` (where the unindexed one is now,
        or None if it was indexed already), ``messages`` per topic.

    Raises
    ------
    BagError
        Not a bag directory, not MCAP, unreadable, or the backup place is taken.

    """
    path = Path(path)
    files = sorted(path.glob('*.mcap')) if path.is_dir() else []
    if not files:
        raise BagError(f'{path}: not a bag directory with an .mcap file')
    if all(mcap_is_indexed(f) for f in files):
        return {'bag': str(path), 'original': None, 'messages': None}
    new = path.with_name(path.name + '.reindexing')
    backup = path.with_name(path.name + '.unindexed')
    if backup.exists():
        raise BagError(f'{backup}: exists already; move it away first (it is never overwritten)')
    if new.exists():
        shutil.rmtree(new)  # a previous reindex that did not finish
    reader = open_bag(path)
    try:
        topics = {c.topic: c.msgtype for c in reader.connections}
        with BagWriter(new, topics) as out:
            for c in reader.connections:
                out.set_offered_qos(c.topic, dump_qos_v9(c.ext.offered_qos_profiles))
            for connection, log_ns, raw in reader.messages():
                out.write(connection.topic, log_ns, raw)
            counts = dict(out.counts)
    finally:
        reader.close()
    path.rename(backup)
    new.rename(path)
    return {'bag': str(path), 'original': str(backup), 'messages': counts}
