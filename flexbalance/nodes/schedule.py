"""
Values that take effect at a time stamp: the reference (controller) and disturbance (plant).

Pure Python, no ROS: a scenario can be sent ahead of time and is applied at exactly the sample
it names, whatever the topic latency.
"""

from __future__ import annotations

import bisect
from typing import Any, List, Tuple


class Schedule:
    """
    Values that take effect at a time stamp (ns); stamp 0 means "at the next sample".

    Parameters
    ----------
    initial : object
        The value in force before any scheduled change.

    """

    def __init__(self, initial):
        self.value = initial
        self._pending: List[Tuple[int, int, Any]] = []  # (stamp, arrival order, value), sorted
        self._count = 0
        self._next_stamp = None  # stamp of the first pending change (None: nothing pending)

    def add(self, stamp_ns: int, value) -> None:
        """Schedule ``value`` from ``stamp_ns`` on; equal stamps apply in arrival order."""
        self._count += 1
        bisect.insort(self._pending, (int(stamp_ns), self._count, value), key=_order)
        self._next_stamp = self._pending[0][0]

    def at(self, stamp_ns: int):
        """Return the value in force at ``stamp_ns``: every pending change stamped ≤ it applied."""
        if self._next_stamp is None or stamp_ns < self._next_stamp:
            return self.value  # the per-sample case: nothing due, two comparisons
        pending = self._pending
        i = 0
        while i < len(pending) and pending[i][0] <= stamp_ns:
            i += 1
        self.value = pending[i - 1][2]
        del pending[:i]
        self._next_stamp = pending[0][0] if pending else None
        return self.value

    def __len__(self):
        return len(self._pending)


def _order(entry):
    return entry[0], entry[1]


__all__ = ['Schedule']
