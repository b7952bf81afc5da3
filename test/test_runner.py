"""
The node runner: clean stop on SIGINT/SIGTERM, death with the launcher, executor choice, exit 2.

Real processes (``python -m`` of the node modules, as ``ros2 run`` starts them), each in its
own session, ended by killing their process group.  No timing asserts: a process that does not
stop within a generous bound fails as a hang; the stop times are printed (``-s``) and the
figures are in docs/BENCHMARKS.md.
"""

import os
from pathlib import Path
import signal
import subprocess
import sys
import threading
import time

import pytest

rclpy = pytest.importorskip('rclpy')

from flexbalance.nodes import runner  # noqa: E402, I100
from rclpy.context import Context  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
HANG_S = 20.0  # a process not done after this long is hung (not a timing requirement)
MODULES = {
    'controller': 'flexbalance.nodes.controller_node',
    'plant': 'flexbalance.nodes.plant_node',
    'sim': 'flexbalance.nodes.sim',
}


def _env():
    return dict(os.environ, PYTHONPATH=str(REPO), PYTHONUNBUFFERED='1')


def _popen(args):
    """Start ``args`` in its own session; a thread collects its output lines (``.lines``)."""
    proc = subprocess.Popen(
        args,
        env=_env(),
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    proc.lines = []
    proc.reader = threading.Thread(target=lambda: proc.lines.extend(proc.stdout), daemon=True)
    proc.reader.start()
    return proc


def _start(module, *ros_args):
    return _popen([sys.executable, '-m', module] + (['--ros-args', *ros_args] if ros_args else []))


def _output(proc):
    return ''.join(proc.lines)


def _diagnosis(out):
    """Return the end of ``out`` for a failure message, without faulthandler's module list."""
    kept = [line for line in out.splitlines() if not line.startswith('Extension modules:')]
    return '\n'.join(kept)[-3000:]


def _wait_for(proc, text, timeout=60.0):
    """Return the output up to the first line containing ``text`` (fail if the process ends)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if any(text in line for line in list(proc.lines)):
            return _output(proc)
        if proc.poll() is not None and not proc.reader.is_alive():
            break
        time.sleep(0.05)
    pytest.fail(f'no line with {text!r} (exit {proc.poll()}):\n' + _diagnosis(_output(proc)))


def _finish(proc, timeout=HANG_S):
    """Wait for the process to exit; return its whole output."""
    proc.wait(timeout=timeout)
    proc.reader.join(timeout=timeout)
    return _output(proc)


def _end(proc):
    """Kill what is left of the process group (SIGKILL) and reap the process."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    _finish(proc)


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
@pytest.mark.parametrize('exe', sorted(MODULES))
def test_node_process_stops_cleanly_on_a_signal(exe, sig, tmp_path):
    extra = []
    if exe == 'sim':
        extra += ['-p', 'scenario:=none', '-p', f'bag_path:={tmp_path / "bag"}']
        extra += ['-p', "report_file:=''"]
    if exe in ('plant', 'sim'):
        extra += ['-p', f'stats_file:={tmp_path / "stats.json"}']
    proc = _start(MODULES[exe], *extra)
    try:
        _wait_for(proc, 'Executor (events)')  # the runner's "running ... on the ..." line
        sent = time.monotonic()
        os.killpg(proc.pid, sig)
        proc.wait(timeout=HANG_S)
        stopped = time.monotonic() - sent
        out = _finish(proc)
    finally:
        if proc.poll() is None:
            _end(proc)
    print(f'{exe} stopped {stopped:.3f} s after {sig.name}')
    assert proc.returncode == 0, _diagnosis(out)
    assert 'Traceback' not in out, _diagnosis(out)
    if exe in ('plant', 'sim'):
        assert (tmp_path / 'stats.json').is_file()  # what it recorded is written at the stop


LAUNCHER = r"""
import subprocess, sys
node = subprocess.Popen([sys.executable, '-m', 'flexbalance.nodes.controller_node'])
print('node pid', node.pid, flush=True)
node.wait()
"""


def _running(pid):
    """Whether ``pid`` is a live process (a zombie waiting for its reaper counts as ended)."""
    try:
        state = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state not in ('Z', 'X')


@pytest.mark.skipif(not sys.platform.startswith('linux'), reason='PR_SET_PDEATHSIG is Linux')
def test_node_dies_with_its_launcher():
    launcher = _popen([sys.executable, '-c', LAUNCHER])
    try:
        out = _wait_for(launcher, 'node pid')
        pid = int(out.split('node pid')[1].split()[0])
        _wait_for(launcher, 'Executor (events)')
        assert _running(pid)
        launcher.kill()  # SIGKILL to the launcher only, as `kill -9 <ros2 run pid>` does
        launcher.wait(timeout=HANG_S)
        deadline = time.monotonic() + HANG_S
        while _running(pid) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not _running(pid), 'the node outlived its launcher (orphaned)'
    finally:
        _end(launcher)


def test_bad_executor_name_exits_2_with_the_reason():
    proc = subprocess.run(
        [sys.executable, '-m', MODULES['plant'], '--ros-args', '-p', 'executor:=multi'],
        env=_env(),
        capture_output=True,
        text=True,
        timeout=120,
        stdin=subprocess.DEVNULL,
    )
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert 'executor' in proc.stderr and 'single_threaded' in proc.stderr


def test_impossible_cpu_affinity_is_refused_with_exit_2():
    proc = subprocess.run(
        [
            sys.executable, '-m', MODULES['plant'], '--ros-args',
            '-p', 'realtime.cpu_affinity:=[4095]',
        ],
        env=_env(),
        capture_output=True,
        text=True,
        timeout=120,
        stdin=subprocess.DEVNULL,
    )
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert 'realtime.cpu_affinity' in proc.stderr and '4095' in proc.stderr


def test_single_threaded_executor_by_parameter():
    proc = _start(MODULES['plant'], '-p', 'executor:=single_threaded')
    try:
        _wait_for(proc, 'SingleThreadedExecutor (single_threaded)')
        os.killpg(proc.pid, signal.SIGINT)
        out = _finish(proc)
    finally:
        if proc.poll() is None:
            _end(proc)
    assert proc.returncode == 0, _diagnosis(out)


# ---- in process ---------------------------------------------------------------------------
def test_events_executor_falls_back_to_single_threaded(monkeypatch):
    def unavailable(context=None):
        raise ImportError('no rclpy.experimental here')

    monkeypatch.setattr(runner, 'events_executor', unavailable)
    said = []
    ctx = Context()
    rclpy.init(context=ctx)
    try:
        executor = runner.make_executor('events', ctx, said.append)
        assert isinstance(executor, SingleThreadedExecutor)
        assert said and 'no rclpy.experimental here' in said[0] and 'single_threaded' in said[0]
        executor.shutdown()
        assert isinstance(runner.make_executor('single_threaded', ctx), SingleThreadedExecutor)
    finally:
        rclpy.try_shutdown(context=ctx)


def test_process_parameters_are_declared_on_every_node_and_read_back():
    from rclpy.parameter import Parameter

    ctx = Context()
    rclpy.init(context=ctx)
    try:
        node = rclpy.create_node(
            'runner_params',
            context=ctx,
            parameter_overrides=[
                Parameter('realtime.priority', value=10),
                Parameter('realtime.cpu_affinity', value=[0]),
            ],
        )
        runner.declare_process_parameters(node)
        runner.declare_process_parameters(node)  # idempotent
        settings = runner.process_settings(node)
        assert settings.executor == 'events'
        assert settings.realtime.priority == 10 and settings.realtime.cpu_affinity == (0,)
        assert settings.realtime.lock_memory is False
        described = node.describe_parameter('realtime.priority')
        assert described.integer_range[0].to_value == 99 and 'SCHED_FIFO' in described.description
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
