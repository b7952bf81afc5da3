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
TRUSTED_SET, KNOWN, TABLE_FULL, DEADLINE_NS, STOP, RESULT_RC, DROPPED = range(7)
STATE_WORDS = 7
TO_POLICY = 0  # classify(): the policy decides; k ≥ 1: known foreign row k; BULK: table full
BULK = MAX_NAMED_SOURCES + 1
IDLE, SAMPLE, STOPPED = 0, 1, 2  # pump() results; a negative result is an rcl error
RCL_RET_OK, RCL_RET_TIMEOUT, RCL_RET_SUBSCRIPTION_TAKE_FAILED = 0, 2, 401
WAIT_TIMEOUT_NS = 50_000_000  # the thread looks at its stop flag and folds counts this often
RECEIVED_WORD = 1  # rmw_message_info_t.received_timestamp, in int64 words
INFO_WORDS = 9  # rmw_message_info_t in int64 words, with room (Jazzy's is 64 bytes)
# pump_block's argument: pump_samples' pointers (the subscription, wait set, serialised message,
# info, rcl's take, clear, add and wait), then the addresses of table, state, counts, then the
# GID's offset in info
BLOCK_WORDS = 12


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


def _pointer_to(numba_type):
    """Return an intrinsic turning an address (an integer) into a pointer to ``numba_type``."""
    pointer = types.CPointer(numba_type)

    @intrinsic
    def cast(typingctx, address):
        if not isinstance(address, types.Integer):
            return None

        def codegen(context, builder, signature, values):
            return builder.inttoptr(values[0], context.get_value_type(pointer))

        return pointer(address), codegen

    return cast


_bytes_at, _words_at = _pointer_to(types.uint8), _pointer_to(types.int64)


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
            state[DROPPED] += 1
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


@numba.cfunc(types.int64(types.CPointer(types.int64)), cache=True, nogil=True)
def pump_block(block):
    """
    Run :func:`pump_samples` on the arrays whose addresses ``block`` holds (BLOCK_WORDS).

    Called through ctypes (which releases the GIL for the call): one argument, no numba
    dispatch.  :meth:`FastPath.block` makes the block.
    """
    words = numba.carray(block, BLOCK_WORDS)
    info = numba.carray(_bytes_at(words[3]), 8 * INFO_WORDS)
    info_words = numba.carray(_words_at(words[3]), INFO_WORDS)
    table = numba.carray(_bytes_at(words[8]), (1 + MAX_NAMED_SOURCES, GID_BYTES))
    state = numba.carray(_words_at(words[9]), STATE_WORDS)
    counts = numba.carray(_words_at(words[10]), BULK + 1)
    return pump_samples(words[:8], info, info_words, words[11], table, state, counts)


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

    def __init__(self, info_size: int = 8 * INFO_WORDS):
        if info_size > 8 * INFO_WORDS:
            raise ValueError(f'rmw_message_info_t of {info_size} bytes: INFO_WORDS too small')
        self.words = np.zeros(INFO_WORDS, dtype=np.int64)
        self.info = self.words.view(np.uint8)
        self.table = np.zeros((1 + MAX_NAMED_SOURCES, GID_BYTES), dtype=np.uint8)
        self.state = np.zeros(STATE_WORDS, dtype=np.int64)
        self.counts = np.zeros(BULK + 1, dtype=np.int64)
        self.state_view = memoryview(self.state)  # item access from Python, cheaply
        self._rows, self._synced = [], None

    def block(self, subscription, wait_set, message, calls, offset) -> np.ndarray:
        """Return :func:`pump_block`'s argument for these pointers and rcl ``calls``."""
        return np.array([
            subscription, wait_set, message, self.words.ctypes.data, *calls,
            self.table.ctypes.data, self.state.ctypes.data, self.counts.ctypes.data, offset,
        ], dtype=np.int64)

    def sync(self, trust) -> None:
        """Note what ``trust`` now drops: the trusted GID, its deadline, the known writers."""
        self.state_view[DEADLINE_NS] = trust.last_ns + trust.timeout_ns
        seen = (trust.gid, len(trust.foreign))
        if seen == self._synced:
            return
        self._synced = seen
        state = self.state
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
        self.state_view[DROPPED] = 0
        if not counts.any():
            return
        for row, gid in enumerate(self._rows, start=1):
            if counts[row]:
                trust.absorb(gid, int(counts[row]))
        if counts[BULK]:
            trust.absorb(b'', int(counts[BULK]))
        counts[:] = 0


__all__ = ['classify_sample', 'FastPath', 'pump_samples', 'BULK', 'TO_POLICY']
