"""
A :class:`~.bag.BagWriter` in a child process, so that recording costs a 1 kHz loop nothing.

Writing a bag in the node's own thread stalls it: every flush closes and compresses an MCAP
chunk and rewrites ``metadata.yaml`` (pure-Python YAML), which takes milliseconds, and the
messages themselves cost tens of µs each in ``rosbags``.  :class:`BagWriterProcess` has the
writer's interface (``write``, ``flush_if_due``, ``close``, ``counts``, ``path``) but only
appends a frame per message to a buffer and hands the buffer to a child process through a
pipe (one non-blocking ``write`` every :data:`PIPE_PERIOD_S`); the child leaves any real-time
class it inherits, opens the bag at the parent's niceness, then runs the
:class:`~.bag.BagWriter` at nice :data:`WRITER_NICE`: below the loop (a real-time loop it
never preempts; one at nice 0 outweighs it ≈ 10 : 1), yet never starved — at ``SCHED_IDLE``
it did not even open its bag within :data:`START_TIMEOUT_S` while other work filled every core.

Nothing is lost when the recorder stops: a clean close sends the rest and waits for the child
to close the bag; if the parent is killed, the child reads the end of the pipe and closes the
bag too, so the bag is complete up to the last buffer handed over.  The child ignores SIGINT
and SIGTERM (a Ctrl-C reaches the whole process group) and ends only at the end of its input.

Frame on the pipe: ``<B topic index><q log time ns><I length>`` then the serialised message,
or, with index :data:`QOS_FRAME`, a JSON ``[topic, offered QoS profiles]``; the child answers
on its stdout: ``ready`` once the bag is open (or ``error: <why>``) and ``closed <json
counts>`` at the end.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
import select
import signal
import struct
import subprocess
import sys
import tempfile
import time
from typing import Callable, Dict, Mapping, Optional, Sequence

from rosbags.rosbag2.metadata import dump_qos_v9

from .bag import (
    BagError,
    BagWriter,
    check_new_bag,
    DEFAULT_FLUSH_PERIOD_S,
    qos_profiles,
    QosProfileDict,
    RUN_TOPICS,
)

_FRAME = struct.Struct('<BqI')
QOS_FRAME = 255  # the frame's index for a topic's offered QoS profiles (so at most 255 topics)
PIPE_PERIOD_S = 0.02  # buffered messages go to the child at least this often
START_TIMEOUT_S = 30.0  # the child imports rosbags and opens the bag within this
WRITER_NICE = 10  # the child's niceness once its bag is open (weight 110 against nice 0's 1024)
CLOSE_TIMEOUT_S = 30.0  # the child writes the bag's summary within this


class BagWriterProcess:
    """
    Record to a rosbag2 bag written by a child process (arguments as :class:`~.bag.BagWriter`).

    ``flush_if_due`` must be called regularly (a timer of the node): it hands the buffered
    messages to the child.  ``offered_qos(topic)``, if given, returns the QoS profiles the
    topic's publishers offer (:meth:`.BagWriter.set_offered_qos`); it is asked once per
    topic, when its first message comes, as ``ros2 bag record`` asks when it subscribes.
    Raises :class:`~.bag.BagError` if the bag cannot be created, with the child's reason.
    """

    def __init__(
        self,
        path,
        topics: Mapping[str, str] = RUN_TOPICS,
        storage: str = 'mcap',
        flush_period_s: float = DEFAULT_FLUSH_PERIOD_S,
        offered_qos: Optional[Callable[[str], Sequence[QosProfileDict]]] = None,
    ):
        self.path = Path(path)
        check_new_bag(self.path, storage, flush_period_s)  # refused here, not in the child
        self.types = dict(topics)
        if len(self.types) >= QOS_FRAME:
            raise BagError(f'{self.path}: {len(self.types)} topics; at most {QOS_FRAME - 1}')
        self._index = {topic: i for i, topic in enumerate(self.types)}
        self._offered_qos = offered_qos
        self._qos_sent = set()
        self.counts: Dict[str, int] = dict.fromkeys(self.types, 0)
        config = {
            'path': str(self.path.resolve()),
            'topics': self.types,
            'storage': storage,
            'flush_period_s': flush_period_s,
        }
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p))
        # the child's stderr to a file: a pipe nobody reads while it runs could fill and stall it
        self._errors = tempfile.TemporaryFile()
        self._child = subprocess.Popen(
            [sys.executable, '-m', __name__, json.dumps(config)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=self._errors,
            env=env,
        )
        self._buffer = bytearray()
        self._sent_at = time.monotonic()
        self._closed = False
        answer = self._read_answer(START_TIMEOUT_S)
        if answer != 'ready':
            self._abort()
            self._errors.close()
            raise BagError(f'{self.path}: the bag recorder did not start: {answer}')
        os.set_blocking(self._child.stdin.fileno(), False)

    def write(self, topic: str, log_time_ns: int, data) -> None:
        """Append one CDR-serialised message (sent to the child with the next hand-over)."""
        if self._closed:
            raise BagError(f'{self.path}: the bag is closed')
        index = self._index.get(topic)
        if index is None:
            raise BagError(f'{topic!r}: not a topic of this bag ({", ".join(self._index)})')
        if topic not in self._qos_sent and self._offered_qos is not None:
            self._send_offered_qos(topic)
        self._buffer += _FRAME.pack(index, int(log_time_ns), len(data))
        self._buffer += data
        self.counts[topic] += 1

    def _send_offered_qos(self, topic: str) -> None:
        # before the topic's first message, so that the child makes its connection with them
        self._qos_sent.add(topic)
        try:
            profiles = dump_qos_v9(qos_profiles(topic, self._offered_qos(topic)))
        except (RuntimeError, BagError):  # the graph cannot be asked: the message still counts
            return
        data = json.dumps([topic, profiles]).encode()
        self._buffer += _FRAME.pack(QOS_FRAME, 0, len(data))
        self._buffer += data

    def flush_if_due(self) -> None:
        """Hand the buffered messages to the child if :data:`PIPE_PERIOD_S` has passed."""
        if not self._closed and time.monotonic() - self._sent_at >= PIPE_PERIOD_S:
            self._send()

    def _send(self) -> None:
        self._sent_at = time.monotonic()
        if not self._buffer:
            return
        try:
            n = os.write(self._child.stdin.fileno(), self._buffer)
        except BlockingIOError:  # the pipe is full: the child is behind; keep it for later
            return
        except BrokenPipeError:
            self._closed = True
            raise BagError(f'{self.path}: the bag recorder died: {self._stderr()}') from None
        del self._buffer[:n]

    def close(self) -> None:
        """Send the rest, let the child close the bag and wait for it; writes are refused."""
        if self._closed:
            return
        self._closed = True
        stdin = self._child.stdin
        try:
            os.set_blocking(stdin.fileno(), True)
            stdin.write(self._buffer)
            stdin.close()
        except BrokenPipeError:
            pass
        self._buffer = bytearray()
        answer = self._read_answer(CLOSE_TIMEOUT_S)
        try:
            self._child.wait(timeout=CLOSE_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            self._abort()
        self._errors.close()
        if not answer.startswith('closed'):
            raise BagError(f'{self.path}: the bag recorder failed: {answer}')

    def _read_answer(self, timeout: float) -> str:
        out = self._child.stdout
        ready, _, _ = select.select([out], [], [], timeout)
        line = out.readline().decode(errors='replace').strip() if ready else ''
        if not line:
            return f'no answer in {timeout:g} s ({self._stderr()})'
        return line

    def _stderr(self) -> str:
        if self._child.poll() is None:
            return 'still running'
        self._errors.seek(0)
        text = self._errors.read().decode(errors='replace').strip()
        return text.splitlines()[-1] if text else f'exit code {self._child.returncode}'

    def _abort(self) -> None:
        self._child.kill()
        self._child.wait()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# ---- the child --------------------------------------------------------------------------------
def serve(config: dict, fd: int = 0, out=sys.stdout) -> None:
    """Write the frames read from ``fd`` to the bag of ``config`` until the end of input."""
    try:
        bag = BagWriter(
            config['path'],
            config['topics'],
            storage=config['storage'],
            flush_period_s=config['flush_period_s'],
        )
    except (BagError, OSError) as exc:
        print(f'error: {exc}', file=out, flush=True)
        return
    print('ready', file=out, flush=True)
    below_the_loop()
    topics = list(config['topics'])
    pending = bytearray()
    try:
        while True:
            ready, _, _ = select.select([fd], [], [], bag.flush_period_s / 2)
            if not ready:
                bag.flush_if_due()
                continue
            data = os.read(fd, 1 << 20)
            if not data:
                break
            pending += data
            offset = 0
            while len(pending) - offset >= _FRAME.size:
                index, log_ns, size = _FRAME.unpack_from(pending, offset)
                end = offset + _FRAME.size + size
                if end > len(pending):
                    break
                payload = pending[offset + _FRAME.size:end]
                if index == QOS_FRAME:
                    bag.set_offered_qos(*json.loads(bytes(payload)))
                else:
                    bag.write(topics[index], log_ns, payload)
                offset = end
            del pending[:offset]
            bag.flush_if_due()
    finally:
        bag.close()
    print(f'closed {json.dumps(bag.counts)}', file=out, flush=True)


def out_of_real_time() -> None:
    """Leave a real-time class inherited from the loop's thread (SCHED_OTHER, its niceness)."""
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (AttributeError, OSError):  # no such call here, or not allowed: nothing to leave
        pass


def below_the_loop() -> None:
    """Run at nice :data:`WRITER_NICE` (or lower): behind the loop, never starved."""
    increment = WRITER_NICE - os.nice(0)
    if increment > 0:
        os.nice(increment)


def main(argv=None) -> int:
    """Child entry point: ``python -m flexbalance.recording.bag_process '<json config>'``."""
    argv = sys.argv[1:] if argv is None else argv
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)  # the parent's stop is the end of the pipe
    out_of_real_time()
    serve(json.loads(argv[0]))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
