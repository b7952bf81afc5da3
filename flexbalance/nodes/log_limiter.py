"""
Rate limiting of repeated log messages (pure Python, no ROS).

A flapping condition ("IMU rate 480 Hz below 50 % of nominal" / "IMU rate back to 990 Hz")
must not fill the log dozens of times a minute.  Messages are grouped by kind — the text with
its numbers blanked — and each kind passes at most once per ``period`` seconds; the rest are
counted, and :meth:`LogLimiter.flush` reports each suppressed kind once its period is over,
with its latest text and the count, in the order they last occurred (so the last line logged
tells the current state).
"""

from __future__ import annotations

import re
import time
from typing import Callable, Dict, List, Optional

_NUMBER = re.compile(r'[-+]?\d+(?:\.\d*)?(?:[eE][-+]?\d+)?')


def message_kind(text: str) -> str:
    """Return ``text`` with every number replaced by ``#`` (its kind)."""
    return _NUMBER.sub('#', text)


class _Kind:
    __slots__ = ('passed_at', 'suppressed', 'last_text', 'last_at')

    def __init__(self, now):
        self.passed_at = now
        self.suppressed = 0
        self.last_text = ''
        self.last_at = now


class LogLimiter:
    """
    Pass each kind of message at most once per ``period`` seconds.

    Parameters
    ----------
    period : float
        s.
    clock : callable () -> float
        s, monotonic (a fake clock in tests).

    """

    def __init__(self, period: float = 10.0, clock: Callable[[], float] = time.monotonic):
        if not period > 0:
            raise ValueError(f'period: expected a positive number of seconds, got {period!r}')
        self.period = float(period)
        self._clock = clock
        self._kinds: Dict[str, _Kind] = {}

    def __call__(self, text: str) -> Optional[str]:
        """Return the line to log for ``text``, or None if it is suppressed (and counted)."""
        now = self._clock()
        key = message_kind(text)
        kind = self._kinds.get(key)
        if kind is None or now - kind.passed_at >= self.period:
            note = self._note(kind) if kind is not None else ''
            self._kinds[key] = _Kind(now)
            return text + note
        kind.suppressed += 1
        kind.last_text, kind.last_at = text, now
        return None

    def _note(self, kind: _Kind) -> str:
        if not kind.suppressed:
            return ''
        return f' ({kind.suppressed} more like it suppressed in the last {self.period:g} s)'

    def flush(self) -> List[str]:
        """Return the pending reports of suppressed kinds whose period is over, oldest first."""
        now = self._clock()
        due = [
            (kind.last_at, key, kind)
            for key, kind in self._kinds.items()
            if kind.suppressed and now - kind.passed_at >= self.period
        ]
        out = []
        for _, key, kind in sorted(due, key=lambda d: d[0]):
            n = kind.suppressed
            out.append(
                f'{kind.last_text} (latest of {n} like it suppressed in the last '
                f'{self.period:g} s)'
            )
            self._kinds[key] = _Kind(now)
        return out

    @property
    def suppressed(self) -> int:
        """Messages suppressed and not yet reported."""
        return sum(kind.suppressed for kind in self._kinds.values())
