"""
The deployed shape: the colcon-installed executables as separate processes, as ``ros2 run``.

Used by ``benchmarks/bench_deployed.py`` and ``test/test_deployed.py``.  :func:`colcon_build`
builds the package into a temporary install tree (the test suite's ``colcon_install`` fixture
uses it too) and :class:`Install` resolves ``lib/flexbalance/<exe>`` through the ament index;
:func:`run_loop` starts one configuration — ``plant`` alone, ``sim`` + ``controller``,
``plant`` + ``controller``, or ``plant`` + ``controller`` + ``metrics`` — each process in its
own session, parameters from a params file with one section per node, and ends every process
by SIGINT to its process group (SIGKILL after a timeout).  It returns what the nodes wrote
(the plant's loop statistics, the metrics report), the CPU each process used (from
``/proc/<pid>/stat``) and how long each took to stop.  No rclpy here: the processes are the
installed ones.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import json
import math
import os
from pathlib import Path
import signal
import subprocess
import sys
import time
from typing import Dict, List, Mapping, Optional

from flexbalance.model.parameters import default_config_dir
import yaml

PACKAGE = 'flexbalance'
CLK_TCK = os.sysconf('SC_CLK_TCK')
SHAPES = {
    # configuration → the processes, started in this order (the plant last: it starts the loop)
    'plant': ('plant',),
    'sim+controller': ('controller', 'sim'),
    'plant+controller': ('controller', 'plant'),
    'plant+controller+metrics': ('controller', 'metrics', 'plant'),
}
SELF_EXITING = ('metrics', 'sim')  # they exit after writing the report (exit_when_done)
SELF_EXIT_GRACE_S = 5.0
NODES = {
    'plant': ('plant',),
    'controller': ('controller',),
    'metrics': ('metrics',),
    'sim': ('plant', 'metrics'),
}


class DeployedError(RuntimeError):
    """A process of the deployed shape failed to start, exited early or did not finish."""


# ---- the install tree -------------------------------------------------------------------------
@dataclass(frozen=True)
class Install:
    """
    A colcon install tree of flexbalance (isolated layout) and how to run what it installed.

    The one description of an install tree, for the test suite's ``colcon_install`` fixture
    and the deployed-shape benchmark alike; :func:`install_from` builds it from a prefix.

    Attributes
    ----------
    prefix : Path
        The package's install prefix ``<install_base>/flexbalance`` (what
        ``ament_index_python.get_package_prefix('flexbalance')`` returns).
    env : dict
        Environment for running installed executables: ``AMENT_PREFIX_PATH`` and
        ``PYTHONPATH`` start with the install tree, and no ``PYTHONPATH`` entry that holds a
        ``flexbalance`` package (a source checkout) is kept, so the *installed* code runs.

    """

    prefix: Path
    env: dict

    @property
    def install_base(self) -> Path:
        """Return the ``--install-base`` directory."""
        return self.prefix.parent

    @property
    def site_packages(self) -> Path:
        """Return the install tree's ``lib/pythonX.Y/site-packages``."""
        py = f'python{sys.version_info.major}.{sys.version_info.minor}'
        return self.prefix / 'lib' / py / 'site-packages'

    def executable(self, name: str) -> Optional[Path]:
        """
        Return executable ``name`` as ``ros2 run flexbalance <name>`` finds it, or None.

        The first prefix of ``AMENT_PREFIX_PATH`` (of :attr:`env`) with the package's ament
        index marker, then ``<prefix>/lib/flexbalance/<name>``, which must be executable.
        """
        prefixes = self.env.get('AMENT_PREFIX_PATH', '').split(os.pathsep)
        for prefix in prefixes:
            marker = Path(prefix) / 'share/ament_index/resource_index/packages' / PACKAGE
            path = Path(prefix) / 'lib' / PACKAGE / name
            if marker.is_file():
                return path if path.is_file() and os.access(path, os.X_OK) else None
        return None

    def resolve_executable(self, name: str) -> Path:
        """
        Return executable ``name`` like :meth:`executable`.

        Raises
        ------
        FileNotFoundError
            If the install tree has no such executable.

        """
        path = self.executable(name)
        if path is None:
            raise FileNotFoundError(f'no executable {name!r} in {self.prefix / "lib" / PACKAGE}')
        return path


def _holds_source_package(entry: str) -> bool:
    return (Path(entry) / PACKAGE / '__init__.py').is_file()


def install_from(prefix: Path, base_env: Optional[Mapping] = None) -> Install:
    """Return the :class:`Install` of a package prefix ``<install_base>/flexbalance``."""
    env = dict(os.environ if base_env is None else base_env)
    install = Install(prefix=prefix, env=env)
    env['AMENT_PREFIX_PATH'] = os.pathsep.join(
        [str(prefix)] + [p for p in env.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    )
    kept = [
        p for p in env.get('PYTHONPATH', '').split(os.pathsep)
        if p and not _holds_source_package(p)
    ]
    env['PYTHONPATH'] = os.pathsep.join([str(install.site_packages)] + kept)
    env.pop('ROS_DOMAIN_ID', None)  # each run adds the domain it leased
    return install


def colcon_command() -> List[str]:
    """
    Return the colcon command line prefix, run by *this* interpreter.

    colcon builds Python packages with ``sys.executable``, so running it from this interpreter
    makes the installed scripts' shebang (and their dependencies) this environment's.
    """
    script = Path(sys.executable).with_name('colcon')
    if script.is_file():
        return [str(script)]
    return [
        sys.executable,
        '-c',
        'import sys; from colcon_core.command import main; sys.exit(main())',
    ]


def colcon_environment(home: Path) -> dict:
    """Return the environment for running colcon: user-level colcon defaults are ignored."""
    env = os.environ.copy()
    env['COLCON_HOME'] = str(home)
    env.pop('COLCON_DEFAULTS_FILE', None)
    return env


def colcon_build(source: Path, root: Path, timeout: float = 600.0) -> Install:
    """
    Build the package at ``source`` with ``colcon build`` into ``root``; return the tree.

    colcon runs from this interpreter, so the installed scripts run this interpreter too.

    Raises
    ------
    DeployedError
        If the build fails (with colcon's output).

    """
    command = colcon_command()
    root.mkdir(parents=True, exist_ok=True)
    env = colcon_environment(root / 'colcon_home')
    result = subprocess.run(
        command
        + [
            '--log-base',
            str(root / 'log'),
            'build',
            '--base-paths',
            str(source),
            '--build-base',
            str(root / 'build'),
            '--install-base',
            str(root / 'install'),
            '--packages-select',
            PACKAGE,
        ],
        cwd=root,
        env=env,
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    if result.returncode != 0:
        raise DeployedError(
            f'colcon build failed ({result.returncode}):\n{result.stdout[-3000:]}\n'
            f'{result.stderr[-3000:]}'
        )
    return install_from(root / 'install' / PACKAGE)


# ---- processes --------------------------------------------------------------------------------
def cpu_seconds(pid: int) -> float:
    """Return utime + stime of process ``pid`` (s), from ``/proc/<pid>/stat``."""
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


class NodeProcess:
    """
    One installed executable in its own session (process group), output to a log file.

    It runs in the log file's directory, so its default output files (a bag) land there.
    """

    def __init__(self, name: str, exe: Path, args: List[str], env: dict, log: Path):
        self.name, self.log = name, log
        with open(log, 'w') as fh:
            self.proc = subprocess.Popen(
                [str(exe)] + args,
                env=env,
                stdin=subprocess.DEVNULL,
                stdout=fh,
                stderr=subprocess.STDOUT,
                start_new_session=True,
                cwd=log.parent,
            )
        self.cpu: List[tuple] = []  # (monotonic s, cpu s) samples
        self.stop_s: Optional[float] = None

    def alive(self) -> bool:
        """Return True while the process runs."""
        return self.proc.poll() is None

    def logged(self, text: str) -> bool:
        """Return True once ``text`` appears in the process's output."""
        try:
            return text in self.log.read_text(errors='replace')
        except FileNotFoundError:
            return False

    def sample_cpu(self) -> None:
        """Append a CPU-time sample (nothing once the process is gone)."""
        try:
            self.cpu.append((time.monotonic(), cpu_seconds(self.proc.pid)))
        except (FileNotFoundError, ProcessLookupError, ValueError):
            pass

    def cpu_percent(self, start: float, end: float) -> float:
        """Return the CPU used between monotonic ``start`` and ``end``, % of one core."""
        inside = [(t, c) for t, c in self.cpu if start <= t <= end]
        if len(inside) < 2 or inside[-1][0] - inside[0][0] < 0.5:
            return float('nan')
        return 100.0 * (inside[-1][1] - inside[0][1]) / (inside[-1][0] - inside[0][0])

    def stop(self, timeout: float = 5.0) -> None:
        """SIGINT to the process group; SIGKILL after ``timeout`` s; note the time it took."""
        t0 = time.monotonic()
        if self.alive():
            try:
                os.killpg(self.proc.pid, signal.SIGINT)
            except ProcessLookupError:
                pass
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(timeout=5.0)
            self.stop_s = time.monotonic() - t0
        try:  # anything left in the group (the node's own children)
            os.killpg(self.proc.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass

    def tail(self, lines: int = 15) -> str:
        """Return the last lines of the output."""
        try:
            return '\n'.join(self.log.read_text(errors='replace').splitlines()[-lines:])
        except FileNotFoundError:
            return ''


# ---- one configuration ------------------------------------------------------------------------
@dataclass
class LoopRun:
    """What one run of a configuration left: node outputs, CPU and stop times per process."""

    shape: str
    report: Optional[dict]
    plant: Optional[dict]
    cpu_pct: Dict[str, float] = field(default_factory=dict)
    stop_s: Dict[str, Optional[float]] = field(default_factory=dict)
    returncodes: Dict[str, Optional[int]] = field(default_factory=dict)
    wall_s: float = 0.0
    loop_start: float = 0.0  # monotonic s when the plant was up (reference of `steady`)
    processes: Dict[str, NodeProcess] = field(default_factory=dict)


def _params_file(path: Path, process: str, params: Mapping[str, Mapping]) -> Path:
    sections = {node: {'ros__parameters': dict(params.get(node, {}))} for node in NODES[process]}
    path.write_text(yaml.safe_dump(sections, sort_keys=True))
    return path


def _wait(cond, timeout, what, procs, may_exit=()):
    """Sample CPU until ``cond()``; DeployedError on timeout or a process exiting early."""
    deadline = time.monotonic() + timeout
    while not cond():
        for p in procs:
            p.sample_cpu()
        dead = [p for p in procs if not p.alive() and p.name not in may_exit]
        if dead and not cond():
            p = dead[0]
            raise DeployedError(
                f'{p.name} exited ({p.proc.returncode}) while waiting for {what}:\n{p.tail()}'
            )
        if time.monotonic() > deadline:
            raise DeployedError(f'timed out after {timeout:g} s waiting for {what}')
        time.sleep(0.05)


def run_loop(
    install: Install,
    shape: str,
    domain_id: int,
    workdir: Path,
    params: Mapping[str, Mapping],
    until: str = 'report',
    timeout: float = 60.0,
    start_timeout: float = 60.0,
    on_started=None,
    may_exit=(),
) -> LoopRun:
    """
    Run one configuration of the deployed shape until it is done; return what it left.

    Parameters
    ----------
    install : Install
        The executables and their environment.
    shape : str
        A key of :data:`SHAPES`.
    domain_id : int
        ``ROS_DOMAIN_ID`` of every process (a leased one).
    workdir : Path
        Params files, logs, ``plant_stats.json`` and ``metrics.json`` go here.
    params : mapping
        Node name (``plant``, ``controller``, ``metrics``) → parameters; ``stats_file`` and
        ``report_file`` are set here.
    until : {'report', 'plant'}
        Stop when the metrics report is written, or when the plant process exits (it ran
        ``max_samples``).
    timeout : float
        s from the start of the last process to the end condition.
    start_timeout : float
        s for each process to log its first line.
    on_started : callable, optional
        Called with the run once every process is up (e.g. to start a probe).
    may_exit : collection of str
        Processes that may end before the end condition (e.g. one the caller kills).

    Raises
    ------
    DeployedError
        A process missing, exiting early, or the end condition not reached in time (every
        process is stopped first; the message has the tail of each one's output).

    """
    workdir.mkdir(parents=True, exist_ok=True)
    stats, report = workdir / 'plant_stats.json', workdir / 'metrics.json'
    for f in (stats, report):
        f.unlink(missing_ok=True)
    params = {k: dict(v) for k, v in params.items()}
    params.setdefault('plant', {})['stats_file'] = str(stats)
    params.setdefault('metrics', {})['report_file'] = str(report)
    env = dict(
        install.env,
        ROS_DOMAIN_ID=str(domain_id),
        PYTHONUNBUFFERED='1',
        RCUTILS_LOGGING_BUFFERED_STREAM='0',
    )
    run = LoopRun(shape, None, None)
    t_start = time.monotonic()
    try:
        _start(run, install, env, workdir, params, start_timeout)
        if on_started is not None:
            on_started(run)
        _until_done(run, until, report, timeout, may_exit)
    finally:
        for p in reversed(list(run.processes.values())):
            p.stop()
        run.wall_s = time.monotonic() - t_start
    run.stop_s = {n: p.stop_s for n, p in run.processes.items()}
    run.returncodes = {n: p.proc.returncode for n, p in run.processes.items()}
    run.report = _read_json(report)
    run.plant = _read_json(stats)
    return run


def _start(run, install, env, workdir, params, start_timeout):
    """Start the shape's processes in order, each once the one before has logged its start."""
    for name in SHAPES[run.shape]:
        exe = install.executable(name)
        if exe is None:
            raise DeployedError(f'no installed executable {name!r} in {install.prefix}')
        pf = _params_file(workdir / f'{name}.yaml', name, params)
        proc = NodeProcess(
            name, exe, ['--ros-args', '--params-file', str(pf)], env, workdir / f'{name}.log'
        )
        run.processes[name] = proc
        _wait(
            lambda p=proc: p.logged(f'[{NODES[name][-1]}]'),
            start_timeout,
            f'{name} to start',
            list(run.processes.values()),
        )
    run.loop_start = time.monotonic()


def _until_done(run, until, report, timeout, may_exit=()):
    """Wait for the end condition; note the CPU each process used since the loop started."""
    procs = list(run.processes.values())
    last = run.processes[SHAPES[run.shape][-1]]
    if until == 'report':
        done = report.exists  # (the metrics or sim process exits after writing it)
        may_exit = tuple(may_exit)
    else:
        done = lambda: not last.alive()  # noqa: E731
        may_exit = (*may_exit, last.name)
    _wait(done, timeout, f'the end of the run ({until})', procs, may_exit)
    for p in procs:
        p.sample_cpu()
    end = time.monotonic()
    # a process that ends itself after the report (metrics, sim: exit_when_done) is given
    # time to finish writing before the stop signal
    for p in procs:
        if p.name in SELF_EXITING and until == 'report':
            try:
                p.proc.wait(timeout=SELF_EXIT_GRACE_S)
            except subprocess.TimeoutExpired:
                pass
    run.cpu_pct = {n: p.cpu_percent(run.loop_start + 1.0, end) for n, p in run.processes.items()}


def _read_json(path: Path) -> Optional[dict]:
    try:
        return json.loads(path.read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return None


# ---- how quiet the machine is ---------------------------------------------------------------
# A 1 kHz absolute-deadline sleep loop alone in a process (SCHED_FIFO with --realtime): its
# wake-up latency is the floor under every figure of the loop (a virtual machine's host can
# raise it from ~0.2 ms to several ms p99 within minutes), so it is measured next to them.
WAKEUP_PROBE = """
import os, sys, time
prio = int(sys.argv[1])
if prio:
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
late, t = [], time.monotonic_ns()
for _ in range(int(float(sys.argv[2]) * 1000)):
    t += 1_000_000
    time.sleep(max(0.0, (t - time.monotonic_ns()) / 1e9))
    late.append(time.monotonic_ns() - t)
late.sort()
print(late[len(late) // 2] / 1e3, late[int(len(late) * 0.99)] / 1e3, late[-1] / 1e3)
"""


def cpu_times():
    """Return (steal, total) jiffies of all CPUs from ``/proc/stat`` (steal: taken by the host)."""
    with open('/proc/stat') as fh:
        fields = [int(v) for v in fh.readline().split()[1:]]
    return fields[7], sum(fields[:8])


def steal_pct(start, end) -> float:
    """Return the share (%) of CPU time the hypervisor took from this machine between two reads."""
    total = end[1] - start[1]
    return 100.0 * (end[0] - start[0]) / total if total > 0 else math.nan


def host_interruptions(seconds=2.0, threshold_ns=5_000) -> dict:
    """
    Return how often and for how long this thread's core is taken away, read by a busy loop.

    The loop reads the clock for ``seconds`` (normal priority: a SCHED_FIFO busy loop would
    be throttled by the kernel's real-time limit); any two reads more than ``threshold_ns``
    apart are an interruption: an interrupt handler, another thread, or — on a virtual machine,
    even with no steal reported — the host running something else on the vCPU.
    See :func:`interruption_figures` for the figures.
    """
    clock = time.perf_counter_ns
    start = last = clock()
    end = start + int(seconds * 1e9)
    gaps = []
    while last < end:
        now = clock()
        if now - last > threshold_ns:
            gaps.append(now - last)
        last = now
    return interruption_figures(gaps, (last - start) / 1e9)


def interruption_figures(gaps_ns, seconds) -> dict:
    """
    Return the figures of the interruptions ``gaps_ns`` (ns) seen in ``seconds`` of a busy loop.

    ``per_s`` (interruptions per second), ``median_us`` and ``p90_us`` (their length),
    ``share_pct`` (of the time), and ``cut_above_us``: a call lasting ``D`` µs starts or
    runs through an interruption with probability ≈ ``per_s · D · 1e-6``, so every call
    longer than ``cut_above_us`` = 1 / (100 ``per_s``) s is cut more often than one time in a
    hundred — its p99 is its length plus an interruption's, whatever the code.
    """
    gaps = sorted(gaps_ns)
    per_s = len(gaps) / seconds
    if not gaps:
        return {'per_s': 0.0, 'median_us': 0.0, 'p90_us': 0.0, 'share_pct': 0.0,
                'cut_above_us': math.inf}
    return {
        'per_s': per_s,
        'median_us': gaps[len(gaps) // 2] / 1e3,
        'p90_us': gaps[min(len(gaps) - 1, (9 * len(gaps)) // 10)] / 1e3,
        'share_pct': 100.0 * sum(gaps) / (seconds * 1e9),
        'cut_above_us': 1e6 / (100.0 * per_s),
    }


def machine_wakeup(priority, seconds=3.0) -> dict:
    """Return the timer wake-up latency (µs) of a lone 1 kHz sleep loop on this machine."""
    out = subprocess.run(
        [sys.executable, '-c', WAKEUP_PROBE, str(priority), str(seconds)],
        capture_output=True, text=True, timeout=seconds + 30, check=True,
    )
    median, p99, worst = (float(v) for v in out.stdout.split())
    return {'median_us': median, 'p99_us': p99, 'max_us': worst}


# ---- real-time settings -----------------------------------------------------------------------
def realtime_params(priority: Optional[int] = None) -> Dict[str, dict]:
    """
    Return the shipped ``config/realtime.yaml`` as ``realtime.*`` overrides per node.

    ``priority`` (if given) replaces the file's SCHED_FIFO priority.
    """
    shipped = yaml.safe_load((default_config_dir() / 'realtime.yaml').read_text())
    out = {}
    for node, section in shipped.items():
        values = {f'realtime.{k}': v for k, v in section['ros__parameters']['realtime'].items()}
        if priority is not None:
            values['realtime.priority'] = priority
        out[node] = values
    return out


def realtime_allowed(priority: int = 80) -> bool:
    """Return whether a process here may take SCHED_FIFO ``priority`` and has two CPUs."""
    probe = f'import os; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param({priority}))'
    allowed = subprocess.run([sys.executable, '-c', probe], capture_output=True).returncode == 0
    return allowed and len(os.sched_getaffinity(0)) >= 2
