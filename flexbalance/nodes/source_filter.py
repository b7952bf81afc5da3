"""
The compiled part of the source check's fast path (numba, cached on disk, run without the GIL).

:func:`classify_sample` is the decision, :func:`pump_samples` the loop of takes and waits,
:class:`FastPath` the arrays they share with the policy; :mod:`.source_pump` runs them on its
reader thread and explains why.
"""

from __future__ import annotations

from llvmlite import ir
import numba
from numba import types
from numba.extending import intrinsic
import numpy as np

from ..safety.sources import GID_BYTES, MAX_NAMED_SOURCES

# state[] fields shared by the thread's Python and the pump
TRUSTED_SET, KNOWN, TABLE_FULL, DEADLINE_NS, STOP, RESULT_RC = range(6)
TO_POLICY = 0  # classify(): the policy decides; k ≥ 1: known foreign row k; BULK: table full
BULK = MAX_NAMED_SOURCES + 1
IDLE, SAMPLE, STOPPED = 0, 1, 2  # pump() results; a negative result is an rcl error
RCL_RET_OK, RCL_RET_TIMEOUT, RCL_RET_SUBSCRIPTION_TAKE_FAILED = 0, 2, 401
WAIT_TIMEOUT_NS = 50_000_000  # the thread looks at its stop flag and folds counts this often
RECEIVED_WORD = 1  # rmw_message_info_t.received_timestamp, in int64 words


def _c_call(arity):
    """Return an intrinsic calling the C function at an address: ``int f(int64 × arity)``."""
    @intrinsic
    def call(typingctx, address, *args):
        if len(args) == 1 and isinstance(args[0], types.BaseTuple):
            args = tuple(args[0])
        if len(args) != arity or not all(isinstance(a, types.Integer) for a in (address, *args)):
            return None
        word = ir.IntType(64)

        def codegen(context, builder, signature, values):
            _, arguments = values
            items = [builder.extract_value(arguments, i) for i in range(arity)]
            function = builder.inttoptr(
                values[0], ir.FunctionType(ir.IntType(32), [word] * arity).as_pointer()
            )
            return builder.call(function, items)

        return types.int32(address, types.StarArgTuple(args)), codegen

    return call


_call1, _call2, _call3, _call4 = _c_call(1), _c_call(2), _c_call(3), _c_call(4)


@numba.njit(cache=True, nogil=True)
def _same_gid(info, offset, table, row):
    for i in range(GID_BYTES):
        if info[offset + i] != table[row, i]:
            return False
    return True


@numba.njit(cache=True, nogil=True)
def classify_sample(info, offset, received_ns, table, state):
    """
    Return TO_POLICY, or the row of ``table`` whose writer's sample this is and is dropped.

    Parameters
    ----------
    info : uint8 array
        The sample's ``rmw_message_info_t``.
    offset : int
        Where its writer's GID starts in ``info``.
    received_ns : int
        Its reception time (0: unknown).
    table : uint8 array (1 + known, 16)
        Row 0 the trusted GID; rows 1.. the foreign writers the policy already counts.
    state : int64 array
        ``TRUSTED_SET``, ``KNOWN`` rows, ``TABLE_FULL``, ``DEADLINE_NS`` (the trusted writer's
        last sample + the switch timeout).

    Returns
    -------
    int
        TO_POLICY (the trusted writer, a new writer, or the trusted one past its deadline),
        a row 1..KNOWN, or BULK (a new writer while the policy names no more).

    """
    if state[TRUSTED_SET] == 0 or received_ns == 0 or received_ns >= state[DEADLINE_NS]:
        return TO_POLICY
    if _same_gid(info, offset, table, 0):
        return TO_POLICY  # the trusted writer: the policy notes its time
    for row in range(1, 1 + state[KNOWN]):
        if _same_gid(info, offset, table, row):
            return row
    return BULK if state[TABLE_FULL] else TO_POLICY


@numba.njit(cache=True, nogil=True)
def pump_samples(pointers, info, words, offset, table, state, counts):
    """
    Take and drop until a sample is for the policy; wait when there is none.

    ``pointers``: the subscription, wait set, serialised message and ``info`` (``words`` is the
    same memory as int64), then the addresses of rcl's take-serialised, wait-set clear, add and
    wait.  Dropped samples are counted in ``counts`` by row.

    Returns
    -------
    int
        SAMPLE (one taken, for the policy), IDLE (nothing within the wait timeout), STOPPED
        (``state[STOP]``), or -1 (rcl's error code in ``state[RESULT_RC]``).

    """
    subscription, wait_set, message, info_address = pointers[0], pointers[1], pointers[2], \
        pointers[3]
    take, clear, add, wait = pointers[4], pointers[5], pointers[6], pointers[7]
    while True:
        rc = _call4(take, subscription, message, info_address, 0)
        if rc == RCL_RET_OK:
            kind = classify_sample(info, offset, words[RECEIVED_WORD], table, state)
            if kind == TO_POLICY:
                return SAMPLE
            counts[kind] += 1
            continue
        if rc != RCL_RET_SUBSCRIPTION_TAKE_FAILED:
            state[RESULT_RC] = rc
            return -1
        if state[STOP]:
            return STOPPED
        _call1(clear, wait_set)
        _call3(add, wait_set, subscription, 0)
        rc = _call2(wait, wait_set, WAIT_TIMEOUT_NS)
        if rc == RCL_RET_TIMEOUT:
            return IDLE
        if rc != RCL_RET_OK:
            state[RESULT_RC] = rc
            return -1


class FastPath:
    """
    What the pump knows of the policy, and what it dropped: arrays shared with numba.

    Pure (numpy, no ROS): :meth:`sync` after every :meth:`TrustedSource.admit` call, and
    :meth:`fold` before the policy's counts are read.

    Parameters
    ----------
    info_size : int
        Bytes of ``rmw_message_info_t``.

    Attributes
    ----------
    words : int64 array
        The message info's memory (``info`` the same as bytes).
    table, state, counts
        :func:`.source_filter.classify_sample`'s table and state; the drop counts by row.

    """

    def __init__(self, info_size: int):
        self.words = np.zeros(-(-info_size // 8), dtype=np.int64)
        self.info = self.words.view(np.uint8)
        self.table = np.zeros((1 + MAX_NAMED_SOURCES, GID_BYTES), dtype=np.uint8)
        self.state = np.zeros(6, dtype=np.int64)
        self.counts = np.zeros(BULK + 1, dtype=np.int64)
        self._rows, self._synced = [], None

    def sync(self, trust) -> None:
        """Note what ``trust`` now drops: the trusted GID, its deadline, the known writers."""
        state = self.state
        state[DEADLINE_NS] = trust.last_ns + trust.timeout_ns
        seen = (trust.gid, len(trust.foreign))
        if seen == self._synced:
            return
        self._synced = seen
        state[TRUSTED_SET] = trust.gid is not None
        if trust.gid is not None:
            self.table[0] = np.frombuffer(trust.gid, dtype=np.uint8)
        self._rows = [gid for gid in trust.foreign if gid][:MAX_NAMED_SOURCES]
        for row, gid in enumerate(self._rows, start=1):
            self.table[row] = np.frombuffer(gid, dtype=np.uint8)
        state[KNOWN] = len(self._rows)
        state[TABLE_FULL] = len(trust.foreign) >= MAX_NAMED_SOURCES

    def fold(self, trust) -> None:
        """
        Give ``trust`` the counts of the samples dropped here since the last fold.

        Before each of ``trust``'s decisions: a dropped sample is counted as of its arrival.
        """
        counts = self.counts
        if not counts.any():
            return
        for row, gid in enumerate(self._rows, start=1):
            if counts[row]:
                trust.absorb(gid, int(counts[row]))
        if counts[BULK]:
            trust.absorb(b'', int(counts[BULK]))
        counts[:] = 0


__all__ = ['classify_sample', 'FastPath', 'pump_samples', 'BULK', 'TO_POLICY']
