"""
Instructions per controller IMU callback, counted by valgrind (callgrind).

The count is the hot path's cost independent of what else the machine is doing.
On this shared VM the callback's time varies 2–3× from one run to the next (the neighbours'
load, cold caches after every 1 ms idle: docs/BENCHMARKS.md), so a change to the hot path cannot
be judged by its time.  ``valgrind --tool=callgrind`` counts the instructions executed, which are
the same run after run for the same code and inputs.  For each scheme this script runs itself
under callgrind: a real :class:`ControllerNode` (private rclpy context, its own ROS domain)
takes ``WARM`` serialised ``sensor_msgs/Imu`` messages of a noisy closed-loop run, then
``--calls`` more inside ``sys.call_tracing``, the only place callgrind counts
(``--toggle-collect``): the count over ``--calls`` is the cost of one callback (decode, safety
checks, ``Scheme.step``, publish to DDS).  Only the main thread is counted: the DDS and OpenBLAS
threads run by the clock (valgrind's runs ~50× slow), not per sample.

The node's wall clock is replaced by the stamps' clock (each message arrives exactly at its
stamp, 1 ms apart): under valgrind a call takes about a millisecond of real time, and a real
clock would make every sample late.

Needs valgrind (Debian package ``valgrind``).  Run:
    PYTHONPATH=. .venv/bin/python benchmarks/bench_callback_instructions.py [--schemes a b]
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
import re
import shutil
import subprocess
import sys
import tempfile
import time

WARM = 1500  # samples before the counted ones: the tilt estimate's start-up is over
MODES = ('callback', 'plain', 'checked')
TOTALS = re.compile(r'^(?:summary|totals): (\d+)', re.MULTILINE)


def child(scheme: str, calls: int, domain_id: int, mode: str = 'callback') -> None:
    """Run ``WARM + calls`` callbacks of a controller node on ``scheme`` (under callgrind)."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import bench_controller_callback as bench
    from flexbalance.model.parameters import PlantParameters

    os.environ['ROS_DOMAIN_ID'] = str(domain_id)
    plant = PlantParameters()
    total = WARM + calls
    with bench.controller_node(scheme) as node, bench.arrival_at_stamp() as clock:
        stream = bench.ImuStream(bench.recorded_measurements(plant, total), node.mounting)
        messages = []
        for k in range(total):
            clock[0] += 1_000_000
            messages.append((clock[0], stream.message(k, clock[0])))
        callback = bench.imu_callback(node)

        def answer(batch):
            for stamp, data in batch:
                clock[0] = stamp
                callback(data)

        answer(messages[:WARM])
        if mode == 'callback':
            # counted: valgrind collects only inside sys.call_tracing (--toggle-collect)
            sys.call_tracing(answer, (messages[WARM:],))
        else:
            take_and_answer(node, mode, messages[WARM:], callback, clock)
        answered = node.counts['samples']
        if answered != total:
            raise SystemExit(f'{scheme}: {answered} of {total} samples answered')


def take_and_answer(node, mode, batch, callback, clock):
    """
    Count the whole path of each sample of ``batch``, taken from DDS: take, check, callback.

    The node publishes the batch to itself; once it is queued (every reader's history holds
    it), ``plain`` takes it as rclpy does (``take_message`` of a raw subscription) and calls the
    callback; ``checked`` runs the node's source-checked drain (rcl take with the writer's GID,
    the trust check, the callback; where the reader thread takes, its path: the compiled pump,
    the policy, the callback, on this thread, the handoff to the executor not counted, as
    rclpy's dispatch is not in ``plain``).  The wall clock is set to each sample's stamp.
    """
    from flexbalance.nodes import qos
    from sensor_msgs.msg import Imu

    plain = node.create_subscription(Imu, 'imu', lambda data: None, qos.TRUSTED_SENSOR, raw=True)
    pub = node.create_publisher(Imu, 'imu', qos.TRUSTED_COMMANDS)
    stamps = iter([stamp for stamp, _ in batch])

    def answer_at_stamp(data):
        clock[0] = next(stamps)
        callback(data)

    deadline = time.monotonic() + 120.0
    while pub.get_subscription_count() < 2 and time.monotonic() < deadline:
        time.sleep(0.05)
    for _, data in batch:
        pub.publish(data)
    time.sleep(5.0)  # delivered to both readers (valgrind's DDS threads are slow)
    if mode == 'plain':
        def take_all():
            for _ in batch:
                answer_at_stamp(plain.handle.take_message(Imu, True)[0])
        sys.call_tracing(take_all, ())
    else:
        checked = node.trusted_imu.subscription
        if checked.pump is None:  # taken on the executor's thread
            checked._callback = answer_at_stamp
            sys.call_tracing(checked._drain, ())
        else:  # the reader thread's path, here on the counted thread: pump, policy, callback
            checked.pump.stop(release=False)  # the take buffer stays for the drain
            checked.pump.deliver = answer_at_stamp
            sys.call_tracing(checked.pump.drain, ())


def count(scheme: str, calls: int, domain_id: int, workdir: str, mode: str) -> int:
    """Return the main thread's instructions in ``calls`` callbacks (after ``WARM``)."""
    out = Path(tempfile.mkdtemp(dir=workdir))
    cmd = [
        'valgrind', '--tool=callgrind', '--trace-children=yes', '--separate-threads=yes',
        '--toggle-collect=sys_call_tracing',
        f'--callgrind-out-file={out}/callgrind.%p.out',
        sys.executable, __file__, '--child', scheme, str(calls), str(domain_id), mode,
    ]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=1800)
    if run.returncode != 0:
        raise SystemExit(f'{scheme}: the run under valgrind failed:\n{run.stderr[-2000:]}')
    # the ROS wheels re-exec python (same pid): the main thread's file of the last image
    main_threads = sorted(out.glob('callgrind.*.out-01'), key=lambda f: f.stat().st_mtime)
    totals = TOTALS.findall(main_threads[-1].read_text()) if main_threads else []
    if not totals:
        raise SystemExit(f'{scheme}: callgrind wrote no count for the main thread')
    return int(totals[-1])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument('--schemes', nargs='*', help='schemes (default: all registered)')
    ap.add_argument('--calls', type=int, default=2000, help='callbacks counted per scheme')
    ap.add_argument(
        '--modes', nargs='*', default=['callback'], choices=MODES,
        help='callback: the callback alone; plain / checked: taken from DDS as rclpy does / '
        'with the writer checked (the source check), at most 1000 calls',
    )
    ap.add_argument('--child', nargs=4, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        scheme, calls, domain_id, mode = args.child
        return child(scheme, int(calls), int(domain_id), mode)
    if shutil.which('valgrind') is None:
        raise SystemExit('valgrind not found: apt-get install valgrind')
    from flexbalance.schemes import scheme_names
    from tools.ros_domain import lease_domain

    print(f'instructions per controller IMU callback (callgrind, {args.calls} callbacks after '
          f'{WARM}; the same count on every run of the same code)')
    print(f'{"scheme":<22} ' + ' '.join(f'{m:>12}' for m in args.modes))
    rows = {}
    with lease_domain() as lease, tempfile.TemporaryDirectory() as workdir:
        for name in args.schemes or scheme_names():
            rows[name] = {
                mode: count(name, args.calls, lease.domain_id, workdir, mode) / args.calls
                for mode in args.modes
            }
            print(f'{name:<22} ' + ' '.join(f'{rows[name][m]:>12,.0f}' for m in args.modes))
            if {'plain', 'checked'} <= set(args.modes):
                ratio = rows[name]['checked'] / rows[name]['plain'] - 1
                print(f'{"":<22} checked vs plain: {100 * ratio:+.2f} %', flush=True)
    return rows


if __name__ == '__main__':
    main()
