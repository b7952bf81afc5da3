"""
Real-time settings (SCHED_FIFO, CPU affinity, mlockall) and dying with the launcher.

The refusals are tested with a failing system call (monkeypatched) or a CPU that does not
exist, not by dropping privileges; the settings that succeed are applied in a child process,
never in the test process.
"""

import ctypes
import errno
import os
import subprocess
import sys

from flexbalance.nodes import process_control as pc
import pytest

linux_only = pytest.mark.skipif(not sys.platform.startswith('linux'), reason='Linux only')


def test_all_off_by_default_does_nothing():
    settings = pc.RealtimeSettings()
    assert not settings.active and pc.apply_realtime(settings) == []


@pytest.mark.parametrize(
    'kwargs,field',
    [
        ({'priority': 100}, 'realtime.priority'),
        ({'priority': -1}, 'realtime.priority'),
        ({'priority': 1.5}, 'realtime.priority'),
        ({'cpu_affinity': (0, -2)}, 'realtime.cpu_affinity'),
        ({'lock_memory': 1}, 'realtime.lock_memory'),
    ],
)
def test_invalid_values_name_the_parameter(kwargs, field):
    with pytest.raises(pc.RealtimeError, match=field):
        pc.RealtimeSettings(**kwargs)


@linux_only
def test_refused_priority_says_why_and_what_to_do(monkeypatch):
    def refuse(pid, policy, param):
        raise PermissionError(errno.EPERM, 'Operation not permitted')

    monkeypatch.setattr(pc.os, 'sched_setscheduler', refuse)
    with pytest.raises(pc.RealtimeError) as err:
        pc.apply_realtime(pc.RealtimeSettings(priority=80))
    text = str(err.value)
    assert 'realtime.priority' in text and '80' in text and 'Operation not permitted' in text
    assert 'CAP_SYS_NICE' in text and 'realtime.priority: 0' in text


@linux_only
def test_a_cpu_that_does_not_exist_is_refused():
    available = sorted(os.sched_getaffinity(0))
    with pytest.raises(pc.RealtimeError) as err:
        pc.set_cpu_affinity([4095])
    text = str(err.value)
    assert 'realtime.cpu_affinity' in text and '4095' in text
    assert ', '.join(map(str, available)) in text
    assert sorted(os.sched_getaffinity(0)) == available  # nothing changed


@linux_only
def test_refused_memory_lock_names_the_limit(monkeypatch):
    class Libc:
        def mlockall(self, flags):
            assert flags == pc.MCL_CURRENT | pc.MCL_FUTURE
            ctypes.set_errno(errno.ENOMEM)
            return -1

    monkeypatch.setattr(pc, '_libc', Libc)
    with pytest.raises(pc.RealtimeError) as err:
        pc.apply_realtime(pc.RealtimeSettings(lock_memory=True))
    assert 'realtime.lock_memory' in str(err.value) and 'RLIMIT_MEMLOCK' in str(err.value)


CHILD = r"""
import os, threading, time
from flexbalance.nodes.process_control import apply_realtime, RealtimeError, RealtimeSettings
worker = threading.Thread(target=time.sleep, args=(5,), daemon=True)
worker.start()  # a thread that exists before the call, as the middleware's do
try:
    done = apply_realtime(RealtimeSettings(priority=2, cpu_affinity=(0,), lock_memory=True))
except RealtimeError as exc:
    print('refused', exc)
else:
    tids = [int(t) for t in os.listdir('/proc/self/task')]
    print('applied', len(done), len(tids),
          all(os.sched_getscheduler(t) == os.SCHED_FIFO for t in tids),
          all(os.sched_getaffinity(t) == {0} for t in tids),
          os.sched_getparam(threading.get_native_id()).sched_priority,
          sorted({os.sched_getparam(t).sched_priority for t in tids
                  if t != threading.get_native_id()}) == [1],
          'VmLck:\t       0 kB' not in open('/proc/self/status').read())
"""


FIRST_SOLVE = r"""
import ctypes, sys
import numpy as np
from flexbalance.nodes.process_control import lock_memory, RealtimeError

def locked_kb():
    for line in open('/proc/self/status'):
        if line.startswith('VmLck:'):
            return int(line.split()[1])

if sys.argv[1] == 'lock_memory':
    try:
        lock_memory()
    except RealtimeError as exc:
        print('refused', exc)
        raise SystemExit
elif ctypes.CDLL(None, use_errno=True).mlockall(3) != 0:  # MCL_CURRENT | MCL_FUTURE
    print('refused mlockall')
    raise SystemExit
before = locked_kb()
np.linalg.solve(np.eye(3), np.ones(3))  # a scheme's first linear solve, in the loop
print('grew', locked_kb() - before)
"""


def _locked_growth_of_first_solve(mode):
    out = subprocess.run(
        [sys.executable, '-c', FIRST_SOLVE, mode], capture_output=True, text=True, timeout=120,
        env=dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path)),
    )
    assert out.returncode == 0, out.stderr[-2000:]
    words = out.stdout.split()
    if words[0] == 'refused':
        pytest.skip(f'memory lock not allowed here: {out.stdout.strip()}')
    return int(words[1])


@linux_only
def test_locked_memory_leaves_no_blas_buffer_to_fault_in_at_the_first_solve():
    # with mlockall alone the first LAPACK call faults in (and locks) OpenBLAS's whole work
    # buffer, in the loop's first sample; lock_memory() allocates it at start-up
    plain = _locked_growth_of_first_solve('mlockall')
    if plain < 1024:
        pytest.skip(f'this numpy allocates no lazy BLAS buffer ({plain} kB at the first solve)')
    assert _locked_growth_of_first_solve('lock_memory') < 256


@linux_only
def test_settings_apply_to_every_thread_or_are_refused_with_a_reason(tmp_path):
    # the calling thread (the executor's) at the priority, every other one below it
    out = subprocess.run(
        [sys.executable, '-c', CHILD], capture_output=True, text=True, timeout=120,
        env=dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path)),
    )
    assert out.returncode == 0, out.stderr[-2000:]
    words = out.stdout.split()
    if words[0] == 'refused':  # a machine without the rights: the reason names the parameter
        assert 'realtime.' in out.stdout
    else:
        assert words[1:] == ['3', words[2], 'True', 'True', '2', 'True', 'True']
        assert int(words[2]) >= 2
