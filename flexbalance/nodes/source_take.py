"""
A raw subscription whose every sample is taken with its writer's GID, checked before decoding.

rclpy (7.1) hands a callback the message info without ``publisher_gid``, and its executors take
the message themselves, so no callback can tell which writer sent a sample.  rcl can:
``rcl_take_serialized_message`` fills ``rmw_message_info_t.publisher_gid``.  This module takes
through it (ctypes on the ``librcl`` rclpy itself loaded), on a subscription the executor does
not take from:

* the subscription is rclpy's own pybind object (created as ``Node.create_subscription``
  does), not registered with the node, so no executor takes from it;
* it is a :class:`rclpy.waitable.Waitable` of the node, which both executors wait on (the
  EventsExecutor sets rcl's on-new-message callback on a waitable's subscription itself);
* when it is ready, on the executor's thread, every waiting sample is taken (at most a batch
  per wake): the 16 GID bytes go to ``admit`` (the policy,
  :class:`~flexbalance.safety.sources.TrustedSource`), and only an admitted sample's bytes are
  copied out and passed on.  A foreign sample costs one take and one comparison.

:func:`source_checked_subscription` returns None, with the reason, where this is unavailable
(no ``librcl`` or its symbols, an error setting it up): the node then keeps the publisher-count
check.  The structures are Jazzy's (``rmw/types.h``: ``RMW_GID_STORAGE_SIZE`` 16).
docs/RELIABILITY.md "Trust model".
"""

from __future__ import annotations

import ctypes
import os
from time import time_ns

from rclpy.waitable import NumberOfEntities, Waitable

from .diagnostics import PUBLISHER_CHECK_PERIOD_S, publisher_names, writer_name, writers
from .message_bytes import MessageBytes
from ..runtime.status import publisher_conflict
from ..safety.sources import GID_BYTES, TrustedSource

RCL_RET_OK = 0
RCL_RET_SUBSCRIPTION_TAKE_FAILED = 401
MAX_TAKES_PER_WAKE = 1024  # a bound on one wake; what is left is taken at the next
# 'executor' takes on the executor's thread even where the reader thread is available (to
# compare the two side by side: benchmarks/bench_trust_flood.py)
TAKE_ENVIRONMENT = 'FLEXBALANCE_SOURCE_TAKE'


class _Allocator(ctypes.Structure):
    _fields_ = [
        ('allocate', ctypes.c_void_p),
        ('deallocate', ctypes.c_void_p),
        ('reallocate', ctypes.c_void_p),
        ('zero_allocate', ctypes.c_void_p),
        ('state', ctypes.c_void_p),
    ]


class _SerializedMessage(ctypes.Structure):  # rcutils_uint8_array_t
    _fields_ = [
        ('buffer', ctypes.c_void_p),
        ('buffer_length', ctypes.c_size_t),
        ('buffer_capacity', ctypes.c_size_t),
        ('allocator', _Allocator),
    ]


class _Gid(ctypes.Structure):
    _fields_ = [
        ('implementation_identifier', ctypes.c_char_p), ('data', ctypes.c_uint8 * GID_BYTES)
    ]


class _MessageInfo(ctypes.Structure):  # rmw_message_info_t
    _fields_ = [
        ('source_timestamp', ctypes.c_int64),
        ('received_timestamp', ctypes.c_int64),
        ('publication_sequence_number', ctypes.c_uint64),
        ('reception_sequence_number', ctypes.c_uint64),
        ('publisher_gid', _Gid),
        ('from_intra_process', ctypes.c_bool),
    ]


def _loaded_librcl():
    """Return the ``librcl`` rclpy loaded (the same copy, found in this process's maps)."""
    path = 'librcl.so'
    try:
        with open('/proc/self/maps') as maps:
            for line in maps:
                if line.rstrip().endswith('/librcl.so'):
                    path = line.split(None, 5)[-1].strip()
                    break
    except OSError:
        pass
    lib = ctypes.CDLL(path)
    lib.rcutils_get_default_allocator.restype = _Allocator
    lib.rcutils_uint8_array_init.argtypes = [
        ctypes.POINTER(_SerializedMessage), ctypes.c_size_t, ctypes.POINTER(_Allocator)
    ]
    lib.rcutils_uint8_array_fini.argtypes = [ctypes.POINTER(_SerializedMessage)]
    lib.rcl_take_serialized_message.restype = ctypes.c_int  # rcl_ret_t; arguments made once
    return lib


class _Wakeup(Waitable):
    """The executor's hook: waits on the subscription, and drains it when ready."""

    def __init__(self, callback_group, handle, drain):
        super().__init__(callback_group)
        self._handle, self._drain, self._index = handle, drain, None

    def add_to_wait_set(self, wait_set):
        self._index = wait_set.add_subscription(self._handle)

    def is_ready(self, wait_set):
        return self._index is not None and wait_set.is_ready('subscription', self._index)

    def get_num_entities(self):
        return NumberOfEntities(num_subs=1)

    def take_data(self):
        return True

    async def execute(self, taken_data):
        self._drain()


class SourceCheckedSubscription:
    """
    Raw samples of one topic, each passed on only if ``admit(gid, now_ns)`` says so.

    Parameters
    ----------
    node : rclpy.node.Node
    msg_type : message class
    topic : str
    qos_profile : rclpy.qos.QoSProfile
    admit : callable (bytes, int) -> bool
        The writer's 16-byte GID and the sample's reception time (ns, the DDS layer's clock:
        the system clock in Fast DDS); True to pass the sample on.
    callback : callable (bytes) -> None
        Called with an admitted sample's serialised bytes.
    policy : TrustedSource, optional
        ``admit``'s policy: given, the samples are taken by a :class:`.source_pump.SourcePump`
        thread where numba is installed (known foreign samples dropped in compiled code), else
        on the executor's thread.

    Attributes
    ----------
    pump : SourcePump or None
        The reader thread, or None (taken on the executor's thread; ``pump_unavailable`` says
        why).

    """

    def __init__(self, node, msg_type, topic, qos_profile, admit, callback, policy=None):
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
        from rclpy.type_support import check_is_valid_msg_type

        check_is_valid_msg_type(msg_type)  # imports the type support, as create_subscription
        self._lib = lib = _loaded_librcl()
        self._admit, self._callback = admit, callback
        with node.handle:
            self.handle = _rclpy.Subscription(
                node.handle, msg_type, topic, qos_profile.get_c_qos_profile()
            )
        self.topic_name = self.handle.get_topic_name()
        self._message = _SerializedMessage()
        allocator = lib.rcutils_get_default_allocator()
        if lib.rcutils_uint8_array_init(ctypes.byref(self._message), 512, ctypes.byref(allocator)):
            raise RuntimeError('rcutils_uint8_array_init failed')
        self._info = _MessageInfo()
        self.take_errors = 0
        # per sample: no ctypes conversion (the take's arguments made once, its argtypes unset),
        # the GID read through a view of the info, the bytes sliced from the take buffer
        offset = _MessageInfo.publisher_gid.offset + _Gid.data.offset
        self._gid_view = memoryview(self._info).cast('B')[offset:offset + GID_BYTES]
        self._take = lib.rcl_take_serialized_message
        self._take_args = (
            ctypes.c_void_p(self.handle.pointer), ctypes.byref(self._message),
            ctypes.byref(self._info), None,
        )
        self._bytes = MessageBytes(self._message)
        self._node, self._waitable = node, None
        self.pump, self.pump_unavailable = None, 'no policy given'
        if policy is not None:
            self.pump, self.pump_unavailable = _started_pump(
                node, lib, self.handle, self._message, policy, callback, self._release_message
            )
        if self.pump is None:
            self._waitable = _Wakeup(node.default_callback_group, self.handle, self._drain)
            node.add_waitable(self._waitable)

    def get_publisher_count(self) -> int:
        """Return how many writers are matched."""
        return self.handle.get_publisher_count()

    def _drain(self):
        """Take every waiting sample (at most a batch; then wake again): check, pass on."""
        info, take, args = self._info, self._take, self._take_args
        gid, admit, callback = self._gid_view, self._admit, self._callback
        for _ in range(MAX_TAKES_PER_WAKE):
            rc = take(*args)
            if rc != RCL_RET_OK:
                if rc != RCL_RET_SUBSCRIPTION_TAKE_FAILED:
                    self.take_errors += 1
                return
            # arrival, not now: a stall of this process must not look like the writer's silence
            if admit(gid.tobytes(), info.received_timestamp or time_ns()):
                callback(self._bytes())

    def destroy(self):
        """Remove the waitable and destroy the subscription (idempotent)."""
        if self._node is None:
            return
        if self.pump is not None:
            if not self.pump.stop():  # it frees the take buffer when it ends, not now
                self._node.get_logger().warn(f'{self.topic_name}: reader thread still running')
        else:
            self._node.remove_waitable(self._waitable)
            self._release_message()
        self.handle.destroy_when_not_in_use()
        self._node = None

    def _release_message(self):
        """Free the take buffer (the reader thread calls it when it ends, where there is one)."""
        self._lib.rcutils_uint8_array_fini(ctypes.byref(self._message))


def _started_pump(node, lib, handle, message, policy, callback, release):
    """Return a running :class:`.source_pump.SourcePump` and '', or None and why not."""
    if os.environ.get(TAKE_ENVIRONMENT, 'thread') == 'executor':
        return None, f'{TAKE_ENVIRONMENT}=executor'
    try:
        from .source_pump import SourcePump

        offset = _MessageInfo.publisher_gid.offset + _Gid.data.offset
        return SourcePump(
            node, lib, handle, message, policy, callback, ctypes.sizeof(_MessageInfo), offset,
            release=release,
        ), ''
    except (ImportError, OSError, AttributeError, RuntimeError, TypeError) as exc:
        return None, f'the compiled fast path is unavailable ({type(exc).__name__}: {exc})'


def source_checked_subscription(node, msg_type, topic, qos_profile, admit, callback, policy=None):
    """
    Return a :class:`SourceCheckedSubscription` and '' or, where unavailable, None and why.

    Unavailable: ``librcl`` or its symbols not found, or an error setting it up.
    """
    try:
        subscription = SourceCheckedSubscription(
            node, msg_type, topic, qos_profile, admit, callback, policy
        )
        return subscription, ''
    except (OSError, AttributeError, RuntimeError, ImportError) as exc:
        return None, f'per-sample writer GID unavailable ({exc})'


def _on_executor(node, function):
    """Return ``function`` called as a task of the node's executor (at once if it has none)."""
    def call():
        executor = node.executor
        if executor is None:
            function()
        else:
            executor.create_task(function)
    return call


class TrustedInput:
    """
    One input topic of a node with one trusted writer: policy, subscription, graph check.

    Parameters
    ----------
    node : rclpy.node.Node
    msg_type, name, qos_profile
        The subscription's message type, topic name and QoS.
    callback : callable (bytes) -> None
        Called with each trusted sample's serialised bytes.
    timeout, source
        :class:`~flexbalance.safety.sources.TrustedSource`'s.
    warn : callable (str) -> None
        The node's rate-limited warnings.
    report : callable () -> None
        Publishes the node's status at once.
    fallback : (int, str, str, callable (str) -> None)
        Where the per-sample check is unavailable: more publishers than the int (0 = no
        check) → ``on_conflict(why)`` (the consequence the first str names), and
        ``on_conflict('')`` once they are gone (the second str says what happens then).
    **policy
        More :class:`~flexbalance.safety.sources.TrustedSource` keywords (``counts``,
        ``dropped_key``, ``on_switch``).

    Attributes
    ----------
    trust : TrustedSource or None
        None where the per-sample check is unavailable (``unavailable`` says why): then
        ``subscription`` is a plain raw one and the node's publisher-count check applies.
    other_writers : list of str
        The topic's publishers other than the trusted one, from the graph (updated in place).

    """

    def __init__(
        self, node, msg_type, name, qos_profile, callback, timeout, source, warn, report,
        fallback, **policy
    ):
        from rclpy.clock import Clock, ClockType

        topic = node.resolve_topic_name(name)
        self.trust = TrustedSource(
            topic, timeout, source, describe=lambda gid: writer_name(node, topic, gid),
            log=warn, info=node.get_logger().info, report=report, **policy,
        )
        self.subscription, self.unavailable = source_checked_subscription(
            node, msg_type, name, qos_profile, self.trust.admit, callback, self.trust
        )
        if getattr(self.subscription, 'pump', None) is not None:
            # admit runs on the reader thread: what it triggers runs on the executor's, in order
            self.trust.report = _on_executor(node, self.trust.report)
            self.trust.on_switch = _on_executor(node, self.trust.on_switch)
        if self.subscription is None:
            self.trust = None
            node.get_logger().warn(
                f'{topic}: {self.unavailable}; more than {fallback[0]} publisher(s): '
                f'{fallback[1]}'
            )
            self.subscription = node.create_subscription(
                msg_type, name, callback, qos_profile, raw=True
            )
        self.other_writers = []
        self._node, self._warn, self._report, self._seen = node, warn, report, (0, None)
        self._fallback, self._conflict = fallback, ''
        if self.trust is not None or fallback[0]:  # steady: whatever use_sim_time says
            steady = Clock(clock_type=ClockType.STEADY_TIME)
            node.create_timer(PUBLISHER_CHECK_PERIOD_S, self.check_writers, clock=steady)

    def check_writers(self):
        """Name the publishers other than the trusted one (reported at once on a change)."""
        count = self.subscription.get_publisher_count()
        # the graph is asked again when the count or the trusted writer changes, and every time
        # while there are several writers (a node's name comes later)
        seen = (count, self.trust.gid if self.trust is not None else None)
        if seen == self._seen and (count < 2 or self.trust is None):
            return
        self._seen = seen
        topic = self.subscription.topic_name
        if self.trust is None:
            self._count_check(count, topic)
            return
        others = self.trust.others(writers(self._node, topic))
        if others != self.other_writers:
            self.other_writers[:] = others
            if others:
                self._warn(
                    f'{topic}: other publishers {", ".join(others)}: what they send is dropped '
                    f'(trusting {self.trust.trusted_text()})'
                )
            self._report()

    def _count_check(self, count, topic):
        limit, consequence, resumed, on_conflict = self._fallback
        if count > limit and not self._conflict:
            names = publisher_names(self._node, topic)
            self._conflict = publisher_conflict(topic, count, names, limit, consequence)
            self._node.get_logger().error(self._conflict)
            on_conflict(self._conflict)
        elif count <= limit and self._conflict:
            self._conflict = ''
            self._node.get_logger().warn(f'{count} publisher(s) on {topic} again: {resumed}')
            on_conflict('')

    def destroy(self):
        """Destroy the source-checked subscription (the node destroys a plain one)."""
        if self.trust is not None:
            self.subscription.destroy()


__all__ = ['source_checked_subscription', 'TrustedInput', 'SourceCheckedSubscription']
