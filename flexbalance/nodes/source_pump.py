"""
The source check's fast path: a reader thread that drops known foreign samples in compiled code.

Under a flood the work per foreign sample decides whether the trusted loop keeps its rate.  On
the executor's path every sample costs the executor's own Python plumbing (in the
EventsExecutor, a Task per sample of a Waitable), before any check.  Here a thread of the node
waits on the subscription and takes from it in a numba function that runs without the GIL
(:func:`~.source_filter.pump_samples`): a sample of a writer the policy already drops — a
known foreign GID, while the trusted writer is live — is counted there and never reaches
Python; the trusted writer's samples and every undecided one (a new writer, the trusted one
silent for the timeout) return to the thread, which asks the policy
(:class:`~flexbalance.safety.sources.TrustedSource`) and hands an admitted sample to the
node's executor (a queue, and a task of the executor that empties it), so that the node's
callbacks stay on the executor's thread, in arrival order.
:func:`~.source_filter.classify_sample` is the decision; it drops exactly the samples the
policy would drop and count (``test/test_source_filter.py`` compares the two).

Pointers, and the rcl functions' addresses, are passed to numba as 64-bit integers (the width
of a pointer on every platform the wheels exist for), so the compiled code is cached on disk.
docs/RELIABILITY.md "Trust model".
"""

from __future__ import annotations

from collections import deque
import ctypes
import threading
from time import time_ns


from .message_bytes import MessageBytes
from .source_filter import (
    DROPPED, FastPath, GID_BYTES, pump_block, RECEIVED_WORD, SAMPLE, STOP,
)

EXECUTOR_WAIT_S = 0.01  # polled until the node is added to an executor
HANDOVER_CAPACITY = 1000  # admitted samples waiting for the executor: as deep as the history
STOP_TIMEOUT_S = 5.0  # a stop waits this long for the thread (it looks every wait timeout)


def _addresses(lib):
    """Return the addresses of the rcl calls the pump makes (take, clear, add, wait)."""
    names = ('rcl_take_serialized_message', 'rcl_wait_set_clear', 'rcl_wait_set_add_subscription',
             'rcl_wait')
    return [ctypes.cast(getattr(lib, name), ctypes.c_void_p).value for name in names]


class SourcePump:
    """
    A node's reader thread for one source-checked subscription.

    Parameters
    ----------
    node : rclpy.node.Node
        Its executor runs the admitted samples' callback.
    lib : ctypes.CDLL
        The ``librcl`` rclpy loaded.
    handle : rclpy subscription handle
        Registered with no executor.
    message : ctypes structure
        The take's ``rcutils_uint8_array_t``.
    trust : TrustedSource
        The policy; only this thread calls ``admit`` and ``absorb``.
    callback : callable (bytes) -> None
        Called on the executor's thread with an admitted sample's bytes.
    info_size, gid_offset : int
        Bytes of ``rmw_message_info_t``, and where its GID bytes start.
    release : callable () -> None, optional
        Frees ``message``; called by the thread when it ends, so that the buffer it takes into
        is never freed under it (a stop that outlasts its join leaks it rather than crash).

    Attributes
    ----------
    deliver : callable (bytes) -> None
        What is done with an admitted sample (default: ``callback`` as a task of the node's
        executor).
    take_errors : int
        rcl errors of the take or the wait.

    """

    def __init__(
        self, node, lib, handle, message, trust, callback, info_size, gid_offset, release=None
    ):
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

        self._node, self._handle = node, handle
        self._trust, self._callback = trust, callback
        self._wait_set = _rclpy.WaitSet(1, 0, 0, 0, 0, 0, node.context.handle)
        self.fast = fast = FastPath(info_size)
        self._block = fast.block(
            handle.pointer, self._wait_set.pointer, ctypes.addressof(message), _addresses(lib),
            gid_offset,
        )
        self._block_address = self._block.ctypes.data
        self._pump = ctypes.CFUNCTYPE(ctypes.c_int64, ctypes.c_void_p)(pump_block.address)
        words = memoryview(fast.words)
        self._received = words[RECEIVED_WORD:RECEIVED_WORD + 1]
        self._gid = memoryview(fast.info)[gid_offset:gid_offset + GID_BYTES]
        self.deliver = self._to_executor
        self._queue, self._posted = deque(maxlen=HANDOVER_CAPACITY), False
        self.take_errors = 0
        self._bytes = MessageBytes(message)
        self._release = release
        self.thread = threading.Thread(
            target=self._run, name=f'source {handle.get_topic_name()}', daemon=True
        )
        self.thread.start()

    def _run(self):
        try:
            self._pump_until_stopped()
        finally:
            if self._release is not None:
                self._release()

    def _pump_until_stopped(self):
        while self._node.executor is None and not self.fast.state_view[STOP]:
            threading.Event().wait(EXECUTOR_WAIT_S)
        with self._handle, self._wait_set:  # neither is destroyed while the pump uses it
            while not self.fast.state_view[STOP]:  # read once per sample: a memoryview
                try:
                    result = self.step()
                except Exception as exc:  # the input must outlive any one sample
                    result = -1
                    self._node.get_logger().error(
                        f'{self._handle.get_topic_name()}: reader thread: {exc!r}',
                        throttle_duration_sec=1.0,
                    )
                if result < 0:
                    self.take_errors += 1
                    threading.Event().wait(EXECUTOR_WAIT_S)

    def step(self) -> int:
        """Pump until a sample is for the policy (then decide on it) or there is none."""
        result = self._pump(self._block_address)  # the GIL released meanwhile (ctypes)
        fast = self.fast
        if fast.state_view[DROPPED]:
            fast.fold(self._trust)
        if result == SAMPLE:
            received = self._received[0] or time_ns()
            if self._trust.admit(self._gid.tobytes(), received):
                self.deliver(self._bytes())
            fast.sync(self._trust)
        return result

    def drain(self) -> None:
        """Take and decide on every waiting sample here (after ``stop(release=False)``)."""
        while self.step() == SAMPLE:
            pass

    def _to_executor(self, data):
        # a queue of our own: an executor's tasks need not run in the order they were made
        # (rclpy's SingleThreadedExecutor runs the waiting ones newest first)
        self._queue.append(data)
        if not self._posted:
            executor = self._node.executor
            if executor is not None and executor.context.ok():
                self._posted = True
                executor.create_task(self._hand_over)

    def _hand_over(self):
        """Run the callback on each queued sample, oldest first (on the executor's thread)."""
        self._posted = False  # before the queue is read: a sample queued from now on is posted
        queue, callback = self._queue, self._callback
        while queue:
            callback(queue.popleft())

    def stop(self, timeout: float = STOP_TIMEOUT_S, release: bool = True) -> bool:
        """
        Stop the thread (it notices within a wait timeout); return whether it ended.

        With ``release`` False the thread leaves the take buffer to the caller (:meth:`drain`).
        """
        if not release:
            self._release = None
        self.fast.state_view[STOP] = 1
        if self.thread.is_alive() and self.thread is not threading.current_thread():
            self.thread.join(timeout)
        return not self.thread.is_alive()


__all__ = ['SourcePump']
