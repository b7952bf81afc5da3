"""
Process-level settings of a node executable: real-time scheduling, CPU affinity, memory lock.

Pure Python (``os`` and ``ctypes``, no rclpy), Linux only; the runner applies them after the
nodes are built (:func:`flexbalance.nodes.runner.run_nodes`).  All off by default:

* ``realtime.priority`` — SCHED_FIFO priority 1–99 of the executor's thread (the one that
  applies the settings); every other thread of the process (the middleware's reception, the
  trusted inputs' reader threads) runs one below, so that receiving a flood never preempts the
  loop; threads started later inherit their creator's; 0 = normal scheduling.
* ``realtime.cpu_affinity`` — the CPUs every thread may run on; empty = any.
* ``realtime.lock_memory`` — ``mlockall(MCL_CURRENT | MCL_FUTURE)``: no page fault (swap-in,
  first touch) stalls the loop.  Under ``MCL_FUTURE`` every later allocation is faulted in and
  locked at once, so a large buffer allocated lazily costs its whole size at first use: the
  BLAS work buffer numpy's LAPACK allocates at its first call (tens of MB) is allocated here,
  at start-up (:func:`prefault_numeric_buffers`), not in the loop's first sample.

As ros2-realtime-demo and upkie do.  A setting the process has no right to (no CAP_SYS_NICE /
RLIMIT_RTPRIO, RLIMIT_MEMLOCK too small, a CPU outside the process's set) is refused with a
:class:`RealtimeError` that says which parameter, why and what to do.

:func:`die_with_parent` makes the process receive SIGTERM when its launcher dies
(``prctl(PR_SET_PDEATHSIG)``), so killing a ``ros2 run`` process does not orphan the node.
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass
import errno
import os
import signal
import sys
import threading
from typing import List, Tuple

import numpy as np

from ..units import param

PR_SET_PDEATHSIG = 1  # <linux/prctl.h>
MCL_CURRENT, MCL_FUTURE = 1, 2  # <sys/mman.h> (Linux, every architecture we run on)


class RealtimeError(RuntimeError):
    """A real-time setting that is invalid or that the process has no right to."""


@dataclass(frozen=True)
class RealtimeSettings:
    """Real-time settings of a node process (ROS parameters ``realtime.*``)."""

    priority: int = param(
        0,
        '',
        'SCHED_FIFO priority of the executor thread, 1-99 (the other threads one below); '
        '0 = off (normal scheduling)',
        minimum=0,
        maximum=99,
    )
    cpu_affinity: Tuple[int, ...] = param(
        (), '', 'CPUs the threads of the process may run on, e.g. [1]; empty = off (any CPU)'
    )
    lock_memory: bool = param(
        False, '', 'lock all memory of the process in RAM (mlockall) so no page fault stalls it'
    )

    def __post_init__(self):
        p = self.priority
        if isinstance(p, bool) or not isinstance(p, int) or not 0 <= p <= 99:
            raise RealtimeError(f'realtime.priority: expected an integer 0-99, got {p!r}')
        cpus = tuple(self.cpu_affinity)
        if any(isinstance(c, bool) or not isinstance(c, int) or c < 0 for c in cpus):
            raise RealtimeError(
                f'realtime.cpu_affinity: expected CPU numbers >= 0, got {list(cpus)!r}'
            )
        object.__setattr__(self, 'cpu_affinity', cpus)
        if not isinstance(self.lock_memory, bool):
            raise RealtimeError(
                f'realtime.lock_memory: expected true/false, got {self.lock_memory!r}'
            )

    @property
    def active(self) -> bool:
        """Whether any setting is on."""
        return bool(self.priority or self.cpu_affinity or self.lock_memory)


def _libc():
    if not sys.platform.startswith('linux'):
        raise RealtimeError(f'real-time settings need Linux, this is {sys.platform}')
    return ctypes.CDLL(None, use_errno=True)


def _threads() -> List[int]:
    """Return the ids of this process's threads (Linux ``/proc/self/task``)."""
    try:
        return sorted(int(t) for t in os.listdir('/proc/self/task'))
    except OSError:
        return [threading.get_native_id()]


def _each_thread(call) -> None:
    """Call ``call(tid)`` for every thread; one that ended meanwhile is skipped."""
    for tid in _threads():
        try:
            call(tid)
        except ProcessLookupError:
            continue


def set_cpu_affinity(cpus) -> str:
    """Restrict every thread to ``cpus``; return what was done."""
    allowed = sorted(os.sched_getaffinity(0))
    missing = sorted(set(cpus) - set(allowed))
    if missing:
        raise RealtimeError(
            f'realtime.cpu_affinity: CPU {", ".join(map(str, missing))} is not available to '
            f'this process (available: {", ".join(map(str, allowed))})'
        )
    try:
        _each_thread(lambda tid: os.sched_setaffinity(tid, set(cpus)))
    except OSError as exc:
        raise RealtimeError(
            f'realtime.cpu_affinity: {list(cpus)} refused ({exc.strerror or exc}); '
            'set realtime.cpu_affinity: [] to run on any CPU'
        ) from None
    return f'CPU affinity {sorted(cpus)}'


def set_fifo_priority(priority: int) -> str:
    """
    Put the calling thread on SCHED_FIFO at ``priority``, every other one below; say so.

    The calling thread runs the executor.  The others, one below it, are the middleware's
    (reception of every sample on the topic, a flood's too) and the trusted inputs' reader
    threads: at one priority a thread receiving a flood never blocks, and SCHED_FIFO would not
    let the loop's thread in.
    """
    top = os.sched_get_priority_max(os.SCHED_FIFO)
    if priority > top:
        raise RealtimeError(f'realtime.priority: {priority} above the maximum {top}')
    below = max(priority - 1, os.sched_get_priority_min(os.SCHED_FIFO))
    me = threading.get_native_id()
    try:
        _each_thread(
            lambda tid: os.sched_setscheduler(
                tid, os.SCHED_FIFO, os.sched_param(priority if tid == me else below)
            )
        )
    except OSError as exc:
        hint = (
            'the process needs CAP_SYS_NICE or an RLIMIT_RTPRIO of at least '
            f'{priority} (ulimit -r; /etc/security/limits.conf "@realtime - rtprio 98"; in a '
            'container --cap-add=sys_nice)'
            if exc.errno == errno.EPERM
            else 'the kernel refused it'
        )
        raise RealtimeError(
            f'realtime.priority: SCHED_FIFO priority {priority} refused '
            f'({exc.strerror or exc}): {hint}; set realtime.priority: 0 to run without'
        ) from None
    return f'SCHED_FIFO priority {priority} (executor thread), {below} (the others)'


def lock_memory() -> str:
    """Lock all current and future pages of the process in RAM; return what was done."""
    libc = _libc()
    if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
        code = ctypes.get_errno()
        hint = {
            errno.ENOMEM: 'RLIMIT_MEMLOCK is too small (ulimit -l; limits.conf "memlock")',
            errno.EPERM: 'the process needs CAP_IPC_LOCK or a larger RLIMIT_MEMLOCK',
        }.get(code, 'the kernel refused it')
        raise RealtimeError(
            f'realtime.lock_memory: mlockall failed ({os.strerror(code)}): {hint}; set '
            'realtime.lock_memory: false to run without'
        )
    prefault_numeric_buffers()
    return 'memory locked (mlockall)'


def prefault_numeric_buffers() -> None:
    """
    Make numpy's lazily allocated LAPACK work buffer exist now, in the calling thread.

    OpenBLAS allocates its work buffer at a thread's first LAPACK call (a matrix product
    allocates none); with the memory locked that call faults the whole buffer in.  Called from
    the thread that runs the callbacks, so a scheme's first ``numpy.linalg`` call in the loop
    (e.g. at its reset) finds it there.
    """
    np.linalg.solve(np.eye(2), np.ones(2))


def apply_realtime(settings: RealtimeSettings) -> List[str]:
    """
    Apply ``settings`` to this process; return one line per setting applied.

    Order: affinity, then memory lock, then priority (so a refused setting leaves the process
    on normal scheduling).

    Raises
    ------
    RealtimeError
        A setting that is refused, naming the parameter, the reason and the way out.

    """
    done = []
    if settings.cpu_affinity:
        done.append(set_cpu_affinity(settings.cpu_affinity))
    if settings.lock_memory:
        done.append(lock_memory())
    if settings.priority:
        done.append(set_fifo_priority(settings.priority))
    return done


def die_with_parent(sig: int = signal.SIGTERM) -> bool:
    """
    Have the kernel send ``sig`` to this process when its parent (the launcher) dies.

    Returns False where that is not available (not Linux).  If the parent died between the
    start of this process and the call, ``sig`` is raised at once.
    """
    if not sys.platform.startswith('linux'):
        return False
    parent = os.getppid()
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0) != 0:
        return False
    if os.getppid() != parent:
        os.kill(os.getpid(), sig)  # orphaned between fork and here: go as the parent did
    return True
