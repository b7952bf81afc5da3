"""
One ``main()`` for every node executable: build the nodes, spin them, stop cleanly.

In the style of demo_nodes_py: ``rclpy.init`` → build the nodes → spin → on SIGINT/SIGTERM
(``KeyboardInterrupt``, ``ExternalShutdownException``) stop → ``finally`` destroy the nodes
and ``rclpy.try_shutdown()``.  Bad configuration (an invalid parameter, a refused real-time
setting) is one line on stderr and exit code 2, not a traceback.

The process parameters, declared on every node by :func:`declare_process_parameters`:

* ``executor`` — ``events`` (default; ``rclpy.experimental.EventsExecutor``, several times
  cheaper per callback) or ``single_threaded`` (``rclpy.executors.SingleThreadedExecutor``).
  If the EventsExecutor cannot be built the runner says so and uses the single-threaded one.
  Either is spun as a bounded ``spin_once(timeout_sec=…)`` loop: in the rclpy 7.1.6 wheels the
  EventsExecutor's ``spin()`` never runs a callback and ignores SIGINT.
* ``realtime.priority``, ``realtime.cpu_affinity``, ``realtime.lock_memory`` — see
  :mod:`.process_control`; applied after the nodes are built, refused with exit code 2.

Every process also asks the kernel for SIGTERM when its launcher dies (``PR_SET_PDEATHSIG``),
so killing a ``ros2 run`` process stops the node instead of orphaning it.  SIGINT and SIGTERM
are the runner's own on the main thread (``rclpy.init`` then installs none; elsewhere, where
Python cannot install one, rclpy's): they only note the signal, and the
spin loop, which looks every ``SPIN_TIMEOUT_S``, stops, destroys the nodes and shuts rclpy
down on the main thread.  rclpy's handlers would shut the context down from a thread of
their own while the executor spins, and the EventsExecutor of these wheels sometimes crashed
then (a segmentation fault in its ``spin_once``).  So no ``KeyboardInterrupt`` is raised
inside a callback (the EventsExecutor turns that into a ``RuntimeError`` from pybind11), and
an error raised while the stop is under way is a clean stop, not a crash.

After start-up the objects built so far are frozen out of the garbage collector
(``gc.freeze()``): a full collection then scans only what the loop allocates, not the ~10⁵
objects of numpy, scipy and rclpy, so it cannot stall a sample.
"""

from __future__ import annotations

from dataclasses import dataclass
import functools
import gc
import signal
import sys
import threading
from typing import Callable, Iterable, List, Sequence

import rclpy
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions

from .process_control import apply_realtime, die_with_parent, RealtimeError, RealtimeSettings
from .rclpy_compat import declared_names, events_executor
from .ros_params import dataclass_declarations, dataclass_from_node, unknown_parameter_names
from ..imu.frames import ImuFrameError
from ..model.parameters import ParameterError
from ..safety.checks import SafetyError
from ..schemes.base import SchemeParameterError
from ..units import check_fields, param

EXECUTORS = ('events', 'single_threaded')
SPIN_TIMEOUT_S = 0.1  # bound of one spin_once: how often the loop looks at its stop conditions
CONFIGURATION_ERRORS = (
    ParameterError,
    SchemeParameterError,
    SafetyError,
    ImuFrameError,
    RealtimeError,
    InvalidParameterTypeException,
    InvalidParameterValueException,
)


@dataclass(frozen=True)
class ProcessSettings:
    """How the runner spins the process: executor and real-time settings (``realtime.*``)."""

    realtime: RealtimeSettings
    executor: str = param(
        'events',
        '',
        'executor of the process (events falls back to single_threaded where it cannot be '
        'built)',
        choices=EXECUTORS,
    )

    def __post_init__(self):
        check_fields(self, ParameterError)


def declare_process_parameters(node) -> None:
    """Declare ``executor`` and ``realtime.*`` on ``node`` (already declared ones are kept)."""
    declarations = dataclass_declarations(ProcessSettings) + dataclass_declarations(
        RealtimeSettings, prefix='realtime.'
    )
    for name, value, d in declarations:
        if not node.has_parameter(name):
            node.declare_parameter(name, value, d)


def process_settings(node) -> ProcessSettings:
    """
    Return the process settings from ``node``'s parameters.

    Raises
    ------
    ParameterError
        An unknown executor name.
    RealtimeError
        Invalid real-time values.

    """
    realtime = dataclass_from_node(node, RealtimeSettings, 'realtime.')
    return dataclass_from_node(node, ProcessSettings, realtime=realtime)


def make_executor(kind: str, context=None, log: Callable[[str], None] = print):
    """
    Return the executor ``kind`` (one of :data:`EXECUTORS`) for ``context``.

    ``events`` falls back to the SingleThreadedExecutor, saying why through ``log``, where the
    EventsExecutor cannot be built.
    """
    if kind == 'events':
        try:
            return events_executor(context)
        except Exception as exc:  # ImportError, or a build failure inside rclpy
            log(f'executor: the EventsExecutor is not available ({exc}); using single_threaded')
    return SingleThreadedExecutor(context=context)


def exit_futures(nodes) -> List:
    """
    Return the futures whose completion ends the process.

    A node's ``finished`` future (the plant after ``max_samples``, the metrics node after its
    report), unless the node has ``exit_when_done: false``.
    """
    out = []
    for node in nodes:
        finished = getattr(node, 'finished', None)
        if finished is None:
            continue
        if node.has_parameter('exit_when_done') and not node.get_parameter('exit_when_done').value:
            continue
        out.append(finished)
    return out


class StopSignals:
    """Note SIGINT and SIGTERM; the spin loop stops on them (rclpy installs no handlers)."""

    STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self):
        self.received = None
        self._previous = {}

    def install(self) -> 'StopSignals':
        """Install the handlers (main thread only; elsewhere nothing changes)."""
        if threading.current_thread() is threading.main_thread():
            for sig in self.STOP_SIGNALS:
                self._previous[sig] = signal.signal(sig, self._note)
        return self

    @property
    def installed(self) -> bool:
        """Tell whether the handlers are in place: only the main thread can put them there."""
        return bool(self._previous)

    def _note(self, sig, frame):
        self.received = sig

    def restore(self) -> None:
        """Put the previous handlers back."""
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()


def spin(executor, context, futures: Sequence = (), stop: StopSignals | None = None) -> None:
    """
    Spin ``executor`` in bounded steps until ``context`` shuts down or a future completes.

    Also until ``stop`` noted a signal (the caller then shuts rclpy down).
    """
    spin_once = executor.spin_once
    stop = stop or StopSignals()
    while context.ok() and stop.received is None and not any(f.done() for f in futures):
        spin_once(timeout_sec=SPIN_TIMEOUT_S)


def _warn_unknown_overrides(nodes) -> None:
    """
    Warn about overrides no node of the process declares (a typo; rclpy ignores them).

    Nodes with a ``strict_parameters`` parameter check their own overrides when they are built.
    """
    names = set()
    for node in nodes:
        names.update(declared_names(node))
    for node in nodes:
        if node.has_parameter('strict_parameters'):
            continue
        unknown = unknown_parameter_names(node, also_declared=names)
        if unknown:
            node.get_logger().warn(f'unknown parameter(s) {", ".join(unknown)} (ignored)')


def _start(nodes, executor_holder) -> ProcessSettings:
    """Declare and read the process settings, build the executor, apply real time."""
    for node in nodes:
        declare_process_parameters(node)
    _warn_unknown_overrides(nodes)
    settings = process_settings(nodes[0])
    for node in nodes[1:]:
        if process_settings(node) != settings:
            nodes[0].get_logger().warn(
                f'{node.get_name()}: executor/realtime.* differ from {nodes[0].get_name()}; '
                f"the process uses {nodes[0].get_name()}'s"
            )
    log = nodes[0].get_logger()
    executor = make_executor(settings.executor, nodes[0].context, log.warn)
    executor_holder.append(executor)
    for node in nodes:
        executor.add_node(node)
    for line in apply_realtime(settings.realtime):
        log.info(f'real time: {line}')
    return settings


def destroyed_if_it_cannot_start(init):
    """
    Wrap a node's ``__init__``: a node that cannot start is destroyed, then the error raised.

    So a refused parameter leaves nothing of the node (its graph entry, publishers, timers) in
    the context of a caller that goes on, such as a test script or an in-process run.  The
    node's ``destroy_node`` must allow for a half-built node.
    """
    @functools.wraps(init)
    def start(self, *args, **kwargs):
        try:
            init(self, *args, **kwargs)
        except BaseException:
            if getattr(self, 'handle', None) is not None:  # rclpy's Node itself was made
                self.destroy_node()
            raise
    return start


def run_nodes(
    node_factories: Iterable[Callable[[], object]],
    args=None,
    name: str = '',
    connect: Callable[..., None] | None = None,
) -> int:
    """
    Build the nodes with ``node_factories``, spin them on one executor, return the exit code.

    Parameters
    ----------
    node_factories : iterable of callable () -> rclpy.node.Node
        Called in order after ``rclpy.init``.
    args : list of str, optional
        Command line for ``rclpy.init`` (default ``sys.argv``).
    name : str
        Executable name for messages on stderr.
    connect : callable (*nodes) -> None, optional
        Called with the built nodes before they spin (in-process wiring).

    Returns
    -------
    int
        0 after SIGINT/SIGTERM or when a node's ``finished`` future completed; 2 on bad
        configuration (the reason on stderr).

    """
    die_with_parent()
    stop = StopSignals().install()
    # off the main thread no Python handler can be installed: rclpy's stop the loop there
    handlers = SignalHandlerOptions.NO if stop.installed else SignalHandlerOptions.ALL
    rclpy.init(args=args, signal_handler_options=handlers)
    nodes, holder, code = [], [], 0
    try:
        for factory in node_factories:
            nodes.append(factory())
        if connect is not None:
            connect(*nodes)
        settings = _start(nodes, holder)
        executor = holder[0]
        names = ', '.join(n.get_name() for n in nodes)
        nodes[0].get_logger().info(
            f'running {names} on the {type(executor).__name__} ({settings.executor})'
        )
        gc.freeze()  # start-up objects leave the collector's scans (module docstring)
        spin(executor, nodes[0].context, exit_futures(nodes), stop)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except CONFIGURATION_ERRORS as exc:
        prog = name or (nodes[0].get_name() if nodes else 'flexbalance')
        print(f'[{prog}] {exc}', file=sys.stderr)
        code = 2
    except Exception:
        # SIGINT/SIGTERM shut the context down while the executor was waiting or taking a
        # message: rclpy raises RCLError or RuntimeError instead of ExternalShutdownException
        if rclpy.ok() and stop.received is None:
            raise
    finally:
        for executor in holder:
            executor.shutdown(timeout_sec=1.0)
        for node in reversed(nodes):
            node.destroy_node()
        rclpy.try_shutdown()
        stop.restore()
    return code
