"""The report's one-line progress bar on stderr."""

from __future__ import annotations

import sys
import time


class ProgressBar:
    """One line on ``stream`` (stderr) redrawn in place: bar, percent, elapsed time, stage."""

    def __init__(self, stream=None, width=28, enabled=True):
        self.stream = stream or sys.stderr
        self.width = width
        self.enabled = enabled
        self.start = time.perf_counter()
        self._last = 0.0
        self._shown = 0

    def update(self, fraction, text='', force=False):
        if not self.enabled:
            return
        now = time.perf_counter()
        if not force and now - self._last < 0.1:
            return
        self._last = now
        fraction = min(max(fraction, 0.0), 1.0)
        filled = int(round(self.width * fraction))
        line = (
            f'[{"#" * filled}{"." * (self.width - filled)}] {100 * fraction:5.1f} % '
            f'{now - self.start:6.1f} s  {text}'
        )[:110]
        pad = max(0, self._shown - len(line))
        self.stream.write('\r' + line + ' ' * pad)
        self.stream.flush()
        self._shown = len(line)

    def close(self, text='done'):
        if self.enabled:
            self.update(1.0, text, force=True)
            self.stream.write('\n')
            self.stream.flush()
