"""
Rate limiting of repeated log messages (pure Python, no ROS).

A flapping condition ("IMU rate 480 Hz below 50 % of nominal" / "IMU rate back to 990 Hz")
must not fill the log dozens of times a minute.  Messages are grouped by kind — the text with
its numbers blanked — and each kind passes at most once per ``period`` seconds; the rest are
counted, and :meth:`LogLimiter.flush` reports each suppressed kind once its period is over,
with its latest text and the count, in the order they last occurred (so the last line logged
tells the current state).

Text that came from the network (a frame id, a node name) is shown through :func:`quoted`:
escaped and cut, so a hostile message can neither fill a log line nor forge one; every line a
:class:`LogLimiter` passes is at most :data:`MAX_LINE` characters.
"""

from __future__ import annotations

import re
import time
from typing import Callable, Dict, List, Optional

_NUMBER = re.compile(r'[-+]?\d+(?:\.\d*)?(?:[eE][-+]?\d+)?')
_QUOTED = re.compile(r"'(?:[^'\\]|\\.)*'")  # a text of quoted(): its escapes kept whole
NETWORK_TEXT_LIMIT = 40  # characters of a network text shown in a log line or a diagnostic
MAX_LINE = 150  # characters of a log message: with rcutils' prefix a line stays within 200


def quoted(text, limit: int = NETWORK_TEXT_LIMIT) -> str:
    r"""
    Return ``text`` from the network quoted for a log line or a diagnostic value.

    Control and non-ASCII characters and quotes are escaped (``\n``, ``\x00``, ``\xe9``,
    ``\'``); at most ``limit`` characters of the escaped text are kept, and a cut text says
    how long the original was.
    """
    text = str(text)
    kept, size = [], 0
    for char in text:  # whole escape sequences only: a cut never splits one
        escaped = char.encode('unicode_escape').decode('ascii').replace("'", "\\'")
        if size + len(escaped) > limit:
            return f"'{''.join(kept)}'… ({len(text)} characters)"
        kept.append(escaped)
        size += len(escaped)
    return f"'{''.join(kept)}'"


def message_kind(text: str) -> str:
    """Return ``text`` with every number and :func:`quoted` text blanked (its kind)."""
    return _NUMBER.sub('#', _QUOTED.sub("'…'", text))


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
            return cut_line(text + note)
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
                cut_line(
                    f'{kind.last_text} (latest of {n} like it suppressed in the last '
                    f'{self.period:g} s)'
                )
            )
            self._kinds[key] = _Kind(now)
        return out

    @property
    def suppressed(self) -> int:
        """Messages suppressed and not yet reported."""
        return sum(kind.suppressed for kind in self._kinds.values())


def cut_line(line: str) -> str:
    """Return ``line`` cut to :data:`MAX_LINE` characters (an ellipsis marks the cut)."""
    return line if len(line) <= MAX_LINE else line[: MAX_LINE - 1] + '…'
