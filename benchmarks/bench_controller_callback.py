"""
Cost of the controller node's IMU callback — decode, safety checks, ``Scheme.step``, publish.

For every registered scheme (default preset) a real :class:`ControllerNode` is built in a
private rclpy context (its own leased ROS domain), and the IMU messages of a noisy closed-loop
run of the nominal plant (1° step, 280 N·m impulse) — serialised ``sensor_msgs/Imu``, the bytes
the plant node publishes and the controller's raw subscription takes — are handed to the node's
subscription callback one by one, each stamped with the wall clock just before the call (an
on-time stream), paced at the sample rate by a busy wait (a faster stream is refused by the
node as two interleaved streams; a sleep would measure the OS's wake-up instead).  Each call
is timed with ``time.perf_counter_ns``; the command is really published (serialised and written to
DDS, with no subscriber).  The garbage collector runs as in the executables (objects built at
start-up frozen with ``gc.freeze()``).  Then, on a fresh node, the same messages are handed
over back to back, each arriving at its stamp 1 ms after the last (a replaced clock,
:func:`arrival_at_stamp`): the cost of the code with warm caches, where the paced figure also
holds what the machine does to a core between two samples (docs/BENCHMARKS.md).  Last, the same
decoded measurements are replayed through ``Scheme.step`` alone.

Printed per scheme, in µs: the paced callback's wall time (median / p99 / max), its CPU time
(median / p99: the thread's time on a core, without the time another thread of this machine
took it — but with the time the host took the virtual CPU, which the guest cannot see), the
back-to-back callback's wall time (median / p99), ``Scheme.step`` alone (median / p99), and
*cut %*: the share of the paced calls that the host's interruptions are expected to cut.  Those
are read before and after the schemes by a busy loop on the benchmark's thread
(:func:`tools.deployed.host_interruptions`): at ``r`` interruptions per second, a
call lasting ``D`` runs through one with probability ``r·D``, so once ``r·D`` passes 1 % the
call's p99 is its length plus an interruption's, whatever its code.  A last row, *plumbing
only*, times the least any Python IMU callback of this node does — read the bytes, a PD law on
the raw angle, publish (:func:`reference_callback`) — paced and back to back like the schemes:
what is left of the goal for the decoder, the safety checks and the scheme; *plumbing +
decoder* adds the decoder.
``--breakdown`` adds the cost of each stage of the callback for one scheme.
The former goal, callback p99 < 60 µs, is retired (docs/BENCHMARKS.md: the loop's goals it served
are met; bench_callback_instructions.py guards the hot path); it is printed as a reference line.

Run:  PYTHONPATH=. .venv/bin/python benchmarks/bench_controller_callback.py [--samples N]
"""

from __future__ import annotations

import argparse
from contextlib import contextmanager
import gc
import math
import os
import time

from flexbalance.imu.frames import decode, encode, encode_vectors
from flexbalance.model.parameters import PlantParameters
from flexbalance.nodes import controller_node as controller_module
from flexbalance.nodes.controller_node import ControllerNode
from flexbalance.nodes.messages import fill_imu_message, ImuReader, SerializedImu
from flexbalance.safety.checks import check_quaternion
from flexbalance.schemes import make_scheme, scheme_names
from flexbalance.simulation.simulator import simulate
import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.parameter import Parameter
from sensor_msgs.msg import Imu
from tools.deployed import host_interruptions
from tools.ros_domain import lease_domain

REF_P99_US = 60.0  # the retired goal, kept as a reference line
# the rows of reference_callback: name → with the decoder
REFERENCES = {'plumbing only': False, 'plumbing + decoder': True}
HOST_PROBE_S = 2.0  # s of busy loop reading what takes the core away, before and after


def recorded_measurements(plant, n, seed=3):
    """Return noisy IMU measurements ``(n, 3)`` of a closed-loop step + impulse run."""
    dt = plant.sample_period
    t = np.arange(n) * dt
    reference = np.zeros((n, 2))
    reference[t >= 0.5, 0] = np.radians(1.0)
    disturbance = np.where((t >= 1.5) & (t < 1.55), 280.0, 0.0)
    result = simulate(
        plant,
        make_scheme('pd_plus', plant, 'nominal'),
        n_samples=n,
        reference=reference,
        disturbance=disturbance,
        seed=seed,
    )
    return result.y


class ImuStream:
    """The rows of ``y`` as the plant node publishes them: serialised Imu, stamped on demand."""

    def __init__(self, y, mounting, frame_id='imu_link'):
        template = Imu()
        template.header.frame_id = frame_id
        fill_imu_message(template, encode(y[0], mounting))
        self._encode = SerializedImu(template).encode
        self.vectors = [encode_vectors(*row.tolist(), mounting) for row in y]

    def __len__(self):
        return len(self.vectors)

    def message(self, k, stamp_ns):
        """Return the serialised message of sample ``k`` stamped ``stamp_ns``."""
        return self._encode(stamp_ns, *self.vectors[k])


def time_callback(node, stream, callback=None):
    """
    Return per-call wall and CPU ns of the node's IMU callback (each message stamped just before).

    The CPU time (``time.thread_time_ns``: this thread on a core) leaves out the time the thread
    was preempted by another thread, which on a loaded machine dominates the wall time's tail.
    ``callback`` replaces the node's (:func:`reference_callback`).
    """
    callback = callback or imu_callback(node)
    clock, cpu = time.perf_counter_ns, time.thread_time_ns
    wall = np.empty(len(stream), dtype=np.int64)
    busy = np.empty(len(stream), dtype=np.int64)
    period = node.safe.dt_ns  # ns
    due = clock()
    for k in range(len(stream)):
        due += period  # paced at the sample rate (busy wait): faster is refused as two streams
        while clock() < due:
            pass
        data = stream.message(k, time.time_ns())
        c0 = cpu()
        t0 = clock()
        callback(data)
        wall[k] = clock() - t0
        busy[k] = cpu() - c0
    return wall, busy


def imu_callback(node):
    """Return the node's IMU callback: what runs per sample once its writer is admitted."""
    return node._on_imu


def reference_callback(node, decoded=False):
    """
    Return the callback's plumbing alone: read the bytes, a PD law on the angle, publish.

    The node's own reader, encoder and publisher, without the safety checks and the scheme
    and, unless ``decoded``, without the decoder (REP 145, mounting: the angle is then read
    from the quaternion directly): the least any Python IMU callback of this node does, so
    its time is the floor this machine sets under the real one.
    """
    read, encode, publish = node._read_imu, node._encode, node.command_pub.publish
    decode = node.runtime.decoder.decode
    gains = node.plant.sample_period  # any finite numbers: the law's cost, not its result

    def plumbing(data):
        sec, nanosec, _, q, w, _, _, _ = read(data)
        phi = 2.0 * math.atan2(q[0], q[3])
        publish(encode(sec, nanosec, -gains * phi - gains * w[0]))

    def decoded_plumbing(data):
        sec, nanosec, frame_id, q, w, f, cov_o, cov_w = read(data)
        y = decode(q, w, f, cov_o, cov_w, frame_id)
        publish(encode(sec, nanosec, -gains * y[0] - gains * y[1]))

    return decoded_plumbing if decoded else plumbing


def time_step(name, plant, y):
    """Return per-call ns of ``Scheme.step`` alone on the measurements ``y``."""
    scheme = make_scheme(name, plant)
    rows = list(y)
    scheme.reset(rows[0], 0.0, (0.0, 0.0))
    step, clock = scheme.step, time.perf_counter_ns
    out = np.empty(len(rows), dtype=np.int64)
    for k, row in enumerate(rows):
        t0 = clock()
        step(row, (0.0, 0.0))
        out[k] = clock() - t0
    return out


def breakdown(node, stream, n):
    """
    Return ``{stage: per-call ns}`` of the callback's stages on the first ``n`` samples.

    Back to back, each message arriving at its stamp, 1 ms after the last one (an on-time
    stream: the node's checks take their normal path, not a refusal's).
    """
    clock, safe, mount = time.perf_counter_ns, node.safe, node.mounting
    tol = node.bounds.quaternion_tolerance
    read = ImuReader().sample
    period = node.safe.dt_ns  # ns
    stamp = time.time_ns()
    stages = {k: [] for k in ('read bytes', 'check_quaternion', 'decode', 'safe.process',
                              'publish')}
    for k in range(n):
        stamp += period
        data = stream.message(k, stamp)
        t0 = clock()
        sec, nanosec, _, q, w, f, _, _ = read(data)
        t1 = clock()
        check_quaternion(q, tol)
        t2 = clock()
        y = decode(q, w, f, mount)
        t3 = clock()
        _, u = safe.process(stamp, stamp, y, node.runtime.reference.at)
        t4 = clock()
        node.command_pub.publish(node._encode(sec, nanosec, u))
        t5 = clock()
        for key, a, b in zip(stages, (t0, t1, t2, t3, t4), (t1, t2, t3, t4, t5)):
            stages[key].append(b - a)
    return {k: np.array(v) for k, v in stages.items()}


@contextmanager
def arrival_at_stamp():
    """
    Replace the controller node's wall clock by a settable one; yield its one-element list.

    With ``clock[0]`` set to each message's stamp, every message arrives exactly on time
    whatever the real time between calls (back to back, or slowed down by valgrind).
    """
    clock = [time.time_ns()]
    real = controller_module.time_ns
    controller_module.time_ns = lambda: clock[0]
    try:
        yield clock
    finally:
        controller_module.time_ns = real


def time_back_to_back(node, stream, callback=None):
    """
    Return per-call wall ns of the node's IMU callback called back to back (warm caches).

    The messages are stamped 1 ms apart and arrive at their stamps (:func:`arrival_at_stamp`),
    so the node answers them as an on-time stream.  ``callback`` replaces the node's.
    """
    callback = callback or imu_callback(node)
    clock = time.perf_counter_ns
    period = node.safe.dt_ns  # ns
    wall = np.empty(len(stream), dtype=np.int64)
    with arrival_at_stamp() as now:
        messages = []
        for k in range(len(stream)):
            now[0] += period
            messages.append((now[0], stream.message(k, now[0])))
        for k, (stamp, data) in enumerate(messages):
            now[0] = stamp
            t0 = clock()
            callback(data)
            wall[k] = clock() - t0
    return wall


def _us(ns, q):
    return float(np.percentile(ns, q)) / 1e3


@contextmanager
def controller_node(scheme):
    """Yield a ControllerNode on ``scheme`` in a private rclpy context; destroy it after."""
    ctx = Context()
    rclpy.init(context=ctx)
    node = ControllerNode(
        context=ctx,
        parameter_overrides=[
            Parameter('scheme', value=scheme),
            Parameter('imu_frame_id', value='imu_link'),
        ],
    )
    try:
        yield node
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


@contextmanager
def start_up_frozen():
    """Keep the objects built so far out of the collector's scans, as the runner does."""
    gc.collect()
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()


def run(args, domain_id):
    os.environ['ROS_DOMAIN_ID'] = str(domain_id)
    plant = PlantParameters()
    y = recorded_measurements(plant, args.samples)
    warm = min(1000, args.samples // 10)
    rows = []
    for name in args.schemes or scheme_names():
        with controller_node(name) as node:
            stream = ImuStream(y, node.mounting)
            with start_up_frozen():
                ns, cpu_ns = (a[warm:] for a in time_callback(node, stream))
                answered = node.counts['samples']
                step_ns = time_step(name, plant, node_measurements(node, stream))[warm:]
                staged = args.breakdown == name
                stages = breakdown(node, stream, min(5000, len(stream))) if staged else None
        with controller_node(name) as node:  # a fresh node: its stream starts anew
            b2b_ns = time_back_to_back(node, ImuStream(y, node.mounting))[warm:]
            if node.counts['samples'] != len(y):
                raise SystemExit(f'{name}: back to back, {node.counts["samples"]} answered')
        rows.append((name, ns, cpu_ns, b2b_ns, step_ns, answered, stages))
    for name, decoded in REFERENCES.items():
        with controller_node(scheme_names()[0]) as node:
            stream = ImuStream(y, node.mounting)
            plumbing = reference_callback(node, decoded)
            with start_up_frozen():
                ns, cpu_ns = (a[warm:] for a in time_callback(node, stream, plumbing))
                b2b_ns = time_back_to_back(node, stream, plumbing)[warm:]
            rows.append((name, ns, cpu_ns, b2b_ns, None, len(y), None))
    return rows


def node_measurements(node, stream):
    """Return the decoded ``(φ_m, φ̇_m, a_m)`` of the stream (what ``step`` gets)."""
    return np.array([decode(*vectors, node.mounting) for vectors in stream.vectors])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument('--samples', type=int, default=20000, help='IMU messages per scheme')
    ap.add_argument('--schemes', nargs='*', help='schemes (default: all registered)')
    ap.add_argument('--breakdown', default='kalman_lqr', help="scheme for the stage costs ('')")
    args = ap.parse_args(argv)
    with lease_domain() as lease:
        host = [host_interruptions(HOST_PROBE_S)]
        rows = run(args, lease.domain_id)
        host.append(host_interruptions(HOST_PROBE_S))
    per_s = sum(h['per_s'] for h in host) / len(host)
    print(
        f'controller IMU callback over {args.samples} serialised Imu messages per scheme; '
        f'reference p99 < {REF_P99_US:.0f} µs (a retired goal); '
        f'load average {os.getloadavg()[0]:.2f}'
    )
    print(
        f'{"":<31} {"paced at 1 kHz":-^46}  {"back to back":-^17}\n'
        f'{"scheme":<22} {"answered":>8} {"cb median":>10} {"cb p99":>8} {"cb max":>8} '
        f'{"cpu median":>11} {"cpu p99":>8}  {"median":>8} {"p99":>8} '
        f'{"step median":>12} {"step p99":>9} {"cut %":>6}  p99 < reference: paced / back to back'
    )
    for name, ns, cpu_ns, b2b_ns, step_ns, answered, _ in rows:
        p99, cpu99, b2b99 = _us(ns, 99), _us(cpu_ns, 99), _us(b2b_ns, 99)
        verdict = 'ok' if p99 < REF_P99_US else ('cpu ok' if cpu99 < REF_P99_US else 'MISSED')
        step = (
            f'{_us(step_ns, 50):>12.1f} {_us(step_ns, 99):>9.1f}'
            if step_ns is not None else f'{"—":>12} {"—":>9}'
        )
        print(
            f'{name:<22} {answered:>8d} {_us(ns, 50):>10.1f} {p99:>8.1f} {ns.max() / 1e3:>8.0f} '
            f'{_us(cpu_ns, 50):>11.1f} {cpu99:>8.1f}  {_us(b2b_ns, 50):>8.1f} {b2b99:>8.1f} '
            f'{step} {100 * per_s * _us(ns, 50) * 1e-6:>6.1f}  '
            f'{verdict} / {"ok" if b2b99 < REF_P99_US else "MISSED"}'
        )
    for when, h in zip(('before', 'after'), host):
        print(
            f'host, {when} the schemes, on this thread: {h["per_s"]:.0f} interruptions/s longer '
            f'than 5 µs (median {h["median_us"]:.0f} µs, p90 {h["p90_us"]:.0f} µs, '
            f'{h["share_pct"]:.1f} % of the time): a call longer than {h["cut_above_us"]:.0f} µs '
            'is cut more than once in 100, and its p99 is then its length plus an interruption'
        )
    print('cut %: the share of paced calls an interruption is expected to cut '
          '(interruptions/s × paced median); above 1 % the p99 is set by the host')
    print('plumbing only: read the bytes, a PD law on the raw angle, publish '
          '(reference_callback): the floor this machine sets under any Python IMU callback of '
          'the node; plumbing + decoder: the same on the decoded angle (imu.decoder.ImuDecoder)')
    for name, *_, stages in rows:
        if stages:
            print(f'stages of the callback ({name}, µs):')
            for key, ns in stages.items():
                print(f'  {key:<18} median {_us(ns, 50):6.2f}  p99 {_us(ns, 99):6.2f}')
    return rows


if __name__ == '__main__':
    main()
