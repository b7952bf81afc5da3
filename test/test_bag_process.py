"""The bag written by a child process: every message back in order, also when the parent dies."""

import os
import signal
import subprocess
import sys
import time

from flexbalance.recording.bag import BagError, open_bag, RUN_TOPICS, typestore
from flexbalance.recording.bag_process import BagWriterProcess
from flexbalance.recording.messages import reference_message, wrench_message
import pytest

DT_NS = 1_000_000


def _positions(path):
    store = typestore()
    reader = open_bag(path)
    try:
        return [
            (log_ns, store.deserialize_cdr(raw, c.msgtype).position[0])
            for c, log_ns, raw in reader.messages()
        ]
    finally:
        reader.close()


def _serialized(k):
    return bytes(typestore().serialize_cdr(reference_message(k * DT_NS, float(k)),
                                           RUN_TOPICS['reference']))


def test_every_message_written_is_in_the_closed_bag_in_order(tmp_path):
    with BagWriterProcess(tmp_path / 'bag', RUN_TOPICS) as bag:
        for k in range(3000):
            bag.write('reference', k * DT_NS, _serialized(k))
            if k % 100 == 0:
                time.sleep(0.021)  # a hand-over to the child now and then, as a node's timer
                bag.flush_if_due()
    assert bag.counts['reference'] == 3000
    assert _positions(tmp_path / 'bag') == [(k * DT_NS, float(k)) for k in range(3000)]


def test_offered_qos_is_asked_once_per_topic_and_a_failed_ask_loses_no_message(tmp_path):
    asked = []
    infinite = {'sec': 9223372036, 'nsec': 854775807}
    profile = {'history': 'keep_last', 'depth': 10, 'reliability': 'best_effort',
               'durability': 'volatile', 'deadline': infinite, 'lifespan': infinite,
               'liveliness': 'automatic', 'liveliness_lease_duration': infinite,
               'avoid_ros_namespace_conventions': False}

    def offered(topic):
        asked.append(topic)
        if topic == 'disturbance':
            raise RuntimeError('the graph is gone')  # e.g. the node's context shut down
        return [profile]

    with BagWriterProcess(tmp_path / 'bag', RUN_TOPICS, offered_qos=offered) as bag:
        for k in range(50):
            bag.write('reference', k * DT_NS, _serialized(k))
        bag.write('disturbance', 0, bytes(typestore().serialize_cdr(
            wrench_message(0, 'frontal', 1.0), RUN_TOPICS['disturbance'])))
    assert asked == ['reference', 'disturbance']
    reader = open_bag(tmp_path / 'bag')
    try:
        qos = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
        assert reader.topics['disturbance'].msgcount == 1
        assert reader.topics['reference'].msgcount == 50
    finally:
        reader.close()
    assert [q.reliability.name for q in qos['reference']] == ['BEST_EFFORT']
    assert qos['disturbance'] == [] and qos['imu'] == []


def test_bad_input_is_refused_in_the_parent(tmp_path):
    (tmp_path / 'there').mkdir()
    with pytest.raises(BagError, match='exists already'):
        BagWriterProcess(tmp_path / 'there')
    with BagWriterProcess(tmp_path / 'bag') as bag:
        with pytest.raises(BagError, match='not a topic of this bag'):
            bag.write('/nope', 0, b'')
    with pytest.raises(BagError, match='closed'):
        bag.write('reference', 0, _serialized(0))


PARENT = """
import sys, time
from flexbalance.recording.bag import RUN_TOPICS, typestore
from flexbalance.recording.bag_process import BagWriterProcess
from flexbalance.recording.messages import reference_message
bag = BagWriterProcess(sys.argv[1], RUN_TOPICS)
store = typestore()
for k in range(500):
    raw = store.serialize_cdr(reference_message(k * 1_000_000, float(k)), RUN_TOPICS['reference'])
    bag.write('reference', k * 1_000_000, bytes(raw))
time.sleep(0.05)
bag.flush_if_due()  # everything handed over to the child
print('handed over', flush=True)
time.sleep(60)
"""


def test_a_killed_parent_leaves_a_complete_bag(tmp_path):
    """SIGKILL of the recording process: the child reads the end of the pipe and closes."""
    path = tmp_path / 'bag'
    parent = subprocess.Popen(
        [sys.executable, '-c', PARENT, str(path)],
        stdout=subprocess.PIPE,
        env=dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path)),
    )
    try:
        assert parent.stdout.readline().strip() == b'handed over'
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait(10)
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            try:
                got = _positions(path)
            except BagError:
                got = None
            if got is not None and len(got) == 500:
                break
            time.sleep(0.1)
    finally:
        if parent.poll() is None:
            parent.kill()
    assert got == [(k * DT_NS, float(k)) for k in range(500)]


def test_the_writer_runs_below_the_loop_but_is_never_idle(tmp_path):
    """The child: out of any real-time class, at nice WRITER_NICE once its bag is open."""
    from flexbalance.recording.bag_process import WRITER_NICE

    with BagWriterProcess(tmp_path / 'bag', RUN_TOPICS) as bag:
        pid = bag._child.pid
        deadline = time.monotonic() + 30
        while os.getpriority(os.PRIO_PROCESS, pid) != WRITER_NICE and time.monotonic() < deadline:
            time.sleep(0.01)  # it renices itself right after answering 'ready'
        assert os.getpriority(os.PRIO_PROCESS, pid) == WRITER_NICE
        assert os.sched_getscheduler(pid) == os.SCHED_OTHER
