"""
The IMU stamp checks of the controller (pure): order, clock offset, rate, bursts, a second stream.

No ROS imports; :class:`flexbalance.safety.supervisor.SafeController` runs these per received
sample
(stamp ``t_k`` on the IMU's clock, arrival ``a_k`` on the node's clock; only differences of
``a − t`` are compared, so any pair of clocks works).

* :class:`StampMonitor` — per sample: ``duplicate`` (the last accepted stamp again), ``old``
  (older than it), ``future`` (the offset ``a − t`` dropped more than ``max_future`` below its
  running minimum: the stamp jumped ahead of the clock), ``late`` (offset more than
  ``max_latency`` above it; used, counted), ``resync`` (``resync_after`` rejections in a row:
  the stream re-based, followed) or ``ok``.  The minimum is *provisional* for the first
  ``baseline_samples`` samples after a (re)start: a lower offset then lowers it instead of
  being "future" (up to 1 s lower) — so a delayed first sample after a timeout no longer makes
  the on-time stream that follows look like it came from the future.
* :class:`SampleClock` — how many sample periods a sample advances the schemes' time base,
  from the stamps: ``n = max(1, round((t − s)/T))`` against a schedule ``s`` that advances by
  ``n T`` and is kept within ``[t, t + burst_window]``.  A regular stream gives ``s = t``
  (missed samples are filled exactly); a bursty but monotonic one (USB drivers stamping on
  arrival: "10 µs, 10 µs, 45 ms") steps once per message while its stamps stay within the
  burst window of the schedule.
* :class:`RateCheck` — at start: the stamps' mean rate (least squares over
  ``rate_check_time``) against the configured ``sample_rate``; refused beyond
  ``rate_tolerance`` unless the stream is at the right rate with samples missing (the
  single-period intervals then have the right mean).
* :class:`InterleaveDetector` — two publishers on one topic: a second stamp stream running
  behind the accepted one (many ``old`` stamps, themselves increasing, alternating with
  accepted ones), or more messages than
  the stamps' time span holds (two streams on one clock, or repeated stamps with different
  data).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
import math
from typing import Optional

from ..units import param


class StampError(ValueError):
    """An invalid stamp policy (the message names the field)."""


@dataclass(frozen=True)
class StampPolicy:
    """
    How stamps are judged.

    ``max_future`` (s): a sample whose *arrival − stamp* offset drops by more than this below
    the running baseline is from the future (its stamp jumped ahead of the clock).
    ``max_latency`` (s): arrival − stamp more than this above the baseline → late (used, counted).
    ``baseline_leak`` (s per s): the baseline (minimum offset) rises this fast so a lasting
    latency change or clock drift becomes the new normal.
    ``resync_after``: consecutive samples rejected as old/future after which the stream is
    accepted as re-based (an IMU or plant restart).
    ``baseline_samples``: samples after a (re)start over which the baseline is provisional.
    ``burst_window`` (s): how far a bursty stream's stamps may run behind the schedule before
    the gap counts as missed samples (:class:`SampleClock`).
    ``rate_tolerance``: relative disagreement of the measured stamp rate with the configured
    one beyond which the stream is refused at start (0: no start check).
    ``rate_check_time`` (s): span of stamps the start check measures over.
    ``interleave_window``: messages the interleave detector looks back over.
    """

    max_future: float = param(
        0.05, 's', "a stamp this far ahead of the stream's clock offset is rejected", 0.0
    )
    max_latency: float = param(
        0.02, 's', 'arrival this much later than the best seen → counted as late', 0.0
    )
    baseline_leak: float = param(
        1e-3, 's/s', 'rise of the latency baseline (clock drift, lasting latency change)', 0.0, 1.0
    )
    resync_after: int = param(
        200,
        '',
        'consecutive old/future stamps after which the stream is followed (restart)',
        1,
        10**9,
    )
    baseline_samples: int = param(
        20, 'samples', 'samples after a (re)start over which the latency baseline is provisional',
        1, 10**6,
    )
    burst_window: float = param(
        0.05,
        's',
        'a bursty stream (USB drivers stamping on arrival) may run this far behind its schedule '
        'before the gap counts as missed samples',
        0.0,
        1e6,
    )
    rate_tolerance: float = param(
        0.05,
        '',
        'refuse the stream at start when its stamp rate differs from sample_rate by more than '
        'this fraction (0 = no check)',
        0.0,
        0.99,
    )
    rate_check_time: float = param(
        0.5, 's', 'span of stamps the start rate check measures over', 0.0, 1e6
    )
    interleave_window: int = param(
        64, 'messages', 'messages the interleaved-stream detector looks back over', 8, 10**6
    )

    def __post_init__(self):
        for name in (
            'max_future', 'max_latency', 'baseline_leak', 'burst_window', 'rate_tolerance',
            'rate_check_time',
        ):
            v = getattr(self, name)
            if (
                isinstance(v, bool)
                or not isinstance(v, (int, float))
                or not math.isfinite(v)
                or v < 0
            ):
                raise StampError(f'stamps.{name}: expected a finite number ≥ 0, got {v!r}')
        for name, lo in (('resync_after', 1), ('baseline_samples', 1), ('interleave_window', 8)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise StampError(f'stamps.{name}: expected an integer ≥ {lo}, got {v!r}')
        if self.rate_tolerance >= 1.0:
            raise StampError(
                f'stamps.rate_tolerance: expected a fraction below 1, got {self.rate_tolerance!r}'
            )


class StampMonitor:
    """
    Classifies IMU stamps against the last accepted one and the arrival clock.

    Classes: ``ok``, ``duplicate``, ``old``, ``future``, ``late``, ``resync`` (module
    docstring).  ``ok``, ``late`` and ``resync`` samples become the last accepted one.
    """

    PROVISIONAL_DROP = 1.0  # s: a larger drop of the offset is "future" even while provisional

    def __init__(self, policy: StampPolicy = StampPolicy()):
        self.policy = policy
        # the policy's limits in ns, once: classify runs per sample
        self._future_ns = int(policy.max_future * 1e9)
        self._provisional_future_ns = int(max(policy.max_future, self.PROVISIONAL_DROP) * 1e9)
        self._latency_ns = int(policy.max_latency * 1e9)
        self.reset()

    def reset(self):
        """Forget the stream: the next stamp is accepted whatever it is."""
        self.last_stamp: Optional[int] = None
        self._baseline: Optional[int] = None  # ns, minimum of arrival − stamp (leaky)
        self._baseline_at: Optional[int] = None
        self._baseline_count = 0  # samples since the reset (provisional while few)
        self._consecutive_rejects = 0

    def _base(self, arrival_ns):
        return self._baseline + int(
            self.policy.baseline_leak * max(0, arrival_ns - self._baseline_at)
        )

    def classify(self, stamp_ns: int, arrival_ns: int) -> str:
        """Class of a sample; ``ok``/``late``/``resync`` samples become the last accepted one."""
        p = self.policy
        offset = int(arrival_ns) - int(stamp_ns)
        last = self.last_stamp
        if last is not None and stamp_ns == last:
            return 'duplicate'
        settled = self._baseline_count >= p.baseline_samples
        # provisional baseline: an offset up to PROVISIONAL_DROP lower lowers it instead
        allowed_ns = self._future_ns if settled else self._provisional_future_ns
        base = None if self._baseline is None else self._base(arrival_ns)
        verdict = None
        if last is not None and stamp_ns < last:
            verdict = 'old'
        elif base is not None and offset < base - allowed_ns:
            verdict = 'future'
        if verdict is not None:
            self._consecutive_rejects += 1
            if self._consecutive_rejects < p.resync_after:
                return verdict
            self.reset()  # the stream re-based itself (restart, clock jump): follow it
            verdict, base = 'resync', None
        self._consecutive_rejects = 0
        late = False
        if base is None:
            self._baseline, self._baseline_at = offset, arrival_ns
        else:
            late = settled and offset > base + self._latency_ns
            if offset <= base:
                self._baseline, self._baseline_at = offset, arrival_ns
        self._baseline_count += 1
        self.last_stamp = int(stamp_ns)
        if verdict == 'resync':
            return 'resync'
        return 'late' if late else 'ok'


class SampleClock:
    """
    Sample periods per accepted sample, from the stamps (module docstring).

    Parameters
    ----------
    period_ns : int
        Configured sample period ``T``, ns.
    burst_window_ns : int
        How far the schedule may run ahead of the stamps, ns.

    """

    def __init__(self, period_ns: int, burst_window_ns: int):
        self.period_ns = int(period_ns)
        self.window_ns = int(burst_window_ns)
        self.schedule_ns: Optional[int] = None

    def reset(self):
        self.schedule_ns = None

    def advance(self, stamp_ns: int) -> int:
        """Return ``n ≥ 1``, the periods this sample advances the time base (``n − 1`` missed)."""
        s = self.schedule_ns
        if s is None:
            self.schedule_ns = int(stamp_ns)
            return 1
        T = self.period_ns
        n = max(1, int(round((stamp_ns - s) / T)))
        self.schedule_ns = min(max(s + n * T, stamp_ns), stamp_ns + self.window_ns)
        return n


class RateCheck:
    """
    The stamp rate at start against the configured one (module docstring).

    Feed every accepted sample's stamp to :meth:`add` until :attr:`verdict` is set:
    ``''`` (passed) or the reason to refuse the stream.
    """

    def __init__(self, period_ns: int, tolerance: float, span_s: float, min_samples: int = 20):
        self.period_ns = int(period_ns)
        self.tolerance = float(tolerance)
        self.span_ns = int(span_s * 1e9)
        self.min_samples = int(min_samples)
        self.reset()

    def reset(self):
        self.verdict: Optional[str] = '' if self.tolerance == 0 else None
        self.rate_hz = math.nan
        self.jitter_s = math.nan
        self._stamps = []

    def add(self, stamp_ns: int) -> Optional[str]:
        """Take one accepted stamp; return the verdict once decided (None while measuring)."""
        if self.verdict is not None:
            return self.verdict
        st = self._stamps
        st.append(int(stamp_ns))
        if len(st) < self.min_samples or st[-1] - st[0] < self.span_ns:
            return None
        self.verdict = self._decide(st)
        self._stamps = []
        return self.verdict

    def _decide(self, stamps) -> str:
        n = len(stamps)
        t0 = stamps[0]
        x_mean = 0.5 * (n - 1)
        y = [s - t0 for s in stamps]
        y_mean = sum(y) / n
        sxx = sum((i - x_mean) ** 2 for i in range(n))
        slope = sum((i - x_mean) * (v - y_mean) for i, v in enumerate(y)) / sxx  # ns per sample
        self.rate_hz = 1e9 / slope if slope > 0 else math.inf
        residuals = (abs(v - (y_mean + (i - x_mean) * slope)) for i, v in enumerate(y))
        self.jitter_s = 1e-9 * max(residuals)
        T, tol = self.period_ns, self.tolerance
        nominal = 1e9 / T
        if abs(slope / T - 1.0) <= tol:
            return ''
        # samples missing from a stream at the right rate: the single intervals say so
        singles = [b - a for a, b in zip(stamps, stamps[1:]) if 0.5 * T <= b - a <= 1.5 * T]
        if slope > T and len(singles) >= 0.5 * (n - 1):
            mean = sum(singles) / len(singles)
            if abs(mean / T - 1.0) <= tol:
                return ''
        return (
            f'IMU stamps arrive at {self.rate_hz:.1f} Hz but sample_rate is {nominal:.1f} Hz '
            f'({100 * abs(nominal / self.rate_hz - 1):.1f} % apart, tolerance '
            f'{100 * tol:.0f} %): set sample_rate to the rate the driver publishes at'
        )


class InterleaveDetector:
    """
    A second publisher on the IMU topic, from the stamps alone (module docstring).

    :meth:`observe` takes each received sample's stamp and class (``ok``, ``old``, ``repeat``
    for a repeated stamp with different data, ...); :attr:`reason` names the interleaving or
    is None.  It clears after a whole clean window.
    """

    OLD_FRACTION = 0.25  # of the window's messages
    RATE_RATIO = 1.5  # messages per stamp period

    def __init__(self, period_ns: int, window: int):
        self.period_ns = int(period_ns)
        self.window = int(window)
        self.reset()

    def reset(self):
        self.reason: Optional[str] = None
        self._recent = deque(maxlen=self.window)  # (stamp, accepted)
        # kept up to date per sample, so that a clean stream costs O(1), not O(window):
        self._index = 0  # samples observed
        self._old = 0  # samples in the window not accepted
        self._switches = 0  # neighbours in the window whose flags differ
        self._max = deque()  # (index, stamp) of accepted samples, stamps decreasing: max first
        self._min = deque()  # the same, stamps increasing: min first

    def observe(self, stamp_ns: int, verdict: str) -> Optional[str]:
        """Take one sample; return the reason while an interleaved stream is seen."""
        accepted = verdict not in ('old', 'future')
        stamp = int(stamp_ns)
        recent = self._recent
        if len(recent) == self.window:  # the oldest sample leaves the window
            oldest = recent[0][1]
            self._old -= not oldest
            self._switches -= oldest != recent[1][1]
        if recent:
            self._switches += recent[-1][1] != accepted
        recent.append((stamp, accepted))
        self._old += not accepted
        self._index = i = self._index + 1
        highest, lowest = self._max, self._min
        gone = i - self.window  # indices up to this one have left the window
        while highest and highest[0][0] <= gone:
            highest.popleft()
        while lowest and lowest[0][0] <= gone:
            lowest.popleft()
        if accepted:
            while highest and highest[-1][1] <= stamp:
                highest.pop()
            highest.append((i, stamp))
            while lowest and lowest[-1][1] >= stamp:
                lowest.pop()
            lowest.append((i, stamp))
        if len(recent) < self.window:
            return self.reason
        self.reason = self._old_stream() or self._too_many()
        return self.reason

    def _old_stream(self) -> Optional[str]:
        least = self.OLD_FRACTION * self.window
        if self._old < least or self._switches < least:
            return None  # (one switch: a restarted stream, resynchronised after resync_after)
        old = [s for s, ok in self._recent if not ok]
        rising = sum(b > a for a, b in zip(old, old[1:]))
        if rising < 0.8 * (len(old) - 1):
            return None
        newest = max(s for s, ok in self._recent if ok)
        lag = 1e-9 * (newest - old[-1])
        return (
            f'two interleaved IMU stamp streams: {len(old)} of the last {self.window} stamps '
            f'form a second, increasing stream {lag:.3f} s behind the accepted one — a second '
            f'publisher on the IMU topic?'
        )

    def _too_many(self) -> Optional[str]:
        n_ok = len(self._recent) - self._old
        if n_ok < 2:
            return None
        span = self._max[0][1] - self._min[0][1]  # of the accepted stamps in the window
        ratio = (n_ok - 1) * self.period_ns / max(span, 1)
        if ratio < self.RATE_RATIO:
            return None
        return (
            f'{ratio:.1f} IMU messages per sample period over the last {self.window}: two '
            f'interleaved streams (a second publisher on the IMU topic?) or a driver publishing '
            f'faster than sample_rate'
        )


__all__ = [
    'StampError',
    'StampPolicy',
    'StampMonitor',
    'SampleClock',
    'RateCheck',
    'InterleaveDetector',
]
