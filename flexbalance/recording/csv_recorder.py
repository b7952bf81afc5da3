"""
A run's messages as CSV lines ``kind,stamp_ns,v0,v1,v2`` (the metrics node's ``csv`` format).

Read back with :func:`flexbalance.analysis.recorded.read_csv`.
"""

from __future__ import annotations

from pathlib import Path

from ..analysis.recorded import CSV_HEADER


class CsvRecorder:
    """
    Every message as one CSV line ``kind,stamp_ns,v0,v1,v2``.

    The recorder interface of the metrics node: ``write(kind, stamp_ns, values)``,
    ``flush()``, ``close()``.  Block-buffered and flushed by its owner periodically and at the
    stop: a write per line would cost a system call per message, most of what recording a
    message takes (docs/NODES.md), and a killed process (SIGKILL) loses at most the last flush
    period.
    """

    def __init__(self, path):
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = open(path, 'w', newline='')
        self._fh.write(','.join(CSV_HEADER) + '\n')
        self._fh.flush()

    def write(self, kind, stamp_ns, values):
        """Write one message: ``values`` (up to three numbers) stamped ``stamp_ns``."""
        cells = [repr(float(v)) for v in values] + [''] * (3 - len(values))
        self._fh.write(f'{kind},{stamp_ns},{",".join(cells)}\n')

    def flush(self):
        """Hand the buffered lines to the operating system."""
        self._fh.flush()

    def close(self):
        """Flush and close the file."""
        self._fh.close()


def open_recorders(record_format: str, csv_file: str) -> list:
    """Return the line recorders ``record_format`` asks for (``csv`` with a ``csv_file``)."""
    return [CsvRecorder(csv_file)] if record_format == 'csv' and csv_file else []
