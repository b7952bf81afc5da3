"""
The deployed shape, briefly: two installed executables as separate processes close the loop.

``sim`` (plant + metrics in one process) + ``controller`` through a 1° step, or, where no
``sim`` executable is installed, ``plant`` + ``controller`` recovering from a 1.15° tilt — 3 s
of loop through the colcon-installed executables, each in its own session as ``ros2 run``
starts them.  Not a timing test: it asserts that the loop balances (no fall, the angle where
the reference puts it), that every sample got its command back and that the measures are
finite; the timing figures are benchmarks/bench_deployed.py's.

"Every sample answered" holds on a machine that can run a 1 kHz loop at all: when the machine
itself is not (a lone 1 kHz sleep loop wakes more than :data:`QUIET_WAKEUP_P99_US` late at p99
before or after the run, or the hypervisor took more than :data:`QUIET_STEAL_PCT` of the CPU
time during it) the controller rightly refuses samples that arrive too old, and the test then
allows :data:`NOISY_LOST_FRACTION` of them unanswered and says so in a warning.
"""

import math
import os
import warnings

from flexbalance.model import nominal_parameters
from flexbalance.simulation.fault_runs import fall_angle
import pytest
from tools.deployed import (
    cpu_times,
    machine_wakeup,
    realtime_allowed,
    realtime_params,
    run_loop,
    steal_pct,
)

pytestmark = pytest.mark.slow  # colcon-installed executables as separate processes

pytest.importorskip('rclpy')
# the executables spin the EventsExecutor through the node runner; with the
# SingleThreadedExecutor a 1 kHz loop over two Python processes loses samples (docs/NODES.md)
pytest.importorskip('flexbalance.nodes.runner', reason='needs the node runner')

PLANT = nominal_parameters()
LOOP_S = 3.0
TILT = 0.02  # rad
QUIET_WAKEUP_P99_US = 500.0
QUIET_STEAL_PCT = 2.0
NOISY_LOST_FRACTION = 0.01


# Real time on a 2-core virtual machine: a burst of another process or of the host (CPU steal)
# can starve the loop for tens of ms, so a run may lose samples that a rerun, a little later,
# does not (pytest-rerunfailures; the figures are in docs/BENCHMARKS.md, measured by
# benchmarks/bench_deployed.py with the machine's own wake-up latency and steal next to them).
@pytest.mark.flaky(reruns=4, reruns_delay=20)
def test_two_installed_processes_balance_and_answer_every_sample(colcon_install, tmp_path):
    with_sim = colcon_install.executable('sim') is not None
    # as a user of a 2-core machine runs the loop: config/realtime.yaml where it is allowed
    realtime = realtime_params() if realtime_allowed() else {}
    priority = 90 if realtime else 0
    params = {
        'plant': {'seed': 1, 'wait_for_controller': True, **realtime.get('plant', {})},
        'controller': {'scheme': 'pd_plus', **realtime.get('controller', {})},
    }
    if with_sim:
        shape, until = 'sim+controller', 'report'
        params['metrics'] = {
            'scenario': 'step',
            'step_time': 1.0,
            'observe': LOOP_S - 1.0,
            'record_format': 'csv',
            'csv_file': str(tmp_path / 'record.csv'),
            'discovery_timeout': 60.0,
            **realtime.get('metrics', {}),
        }
    else:
        shape, until = 'plant+controller', 'plant'
        params['plant'].update(initial_tilt=TILT, max_samples=int(LOOP_S * 1000))
    before, cpu0 = machine_wakeup(priority, seconds=1.0), cpu_times()
    domain_id = int(os.environ['ROS_DOMAIN_ID'])
    run = run_loop(colcon_install, shape, domain_id, tmp_path, params, until, timeout=120.0)
    steal, after = steal_pct(cpu0, cpu_times()), machine_wakeup(priority, seconds=1.0)
    quiet = (
        max(before['p99_us'], after['p99_us']) < QUIET_WAKEUP_P99_US and steal < QUIET_STEAL_PCT
    )
    stats = run.plant
    assert stats is not None, f'no plant statistics; returncodes {run.returncodes}'
    assert stats['samples'] >= LOOP_S * 1000 * 0.95
    # every sample published after the loop closed got its command (on time or late)
    assert stats['commands_answered'] > 0
    if quiet:
        assert stats['samples_lost'] == 0, stats
    else:
        machine = (
            f'wake-up p99 {before["p99_us"]:.0f} / {after["p99_us"]:.0f} µs before / after, '
            f'CPU steal {steal:.1f} %'
        )
        assert stats['samples_lost'] <= NOISY_LOST_FRACTION * stats['samples'], (machine, stats)
        warnings.warn(f'machine not quiet ({machine}): {stats["samples_lost"]} samples lost')
    # balances: far from the fall angle, and where the reference puts it
    assert stats['max_abs_phi_deg'] < math.degrees(fall_angle(PLANT)) / 4
    for key in ('latency_median_us', 'latency_p99_us', 'period_median_us', 'jitter_p99_us'):
        assert math.isfinite(stats[key]), key
    if with_sim:
        report = run.report
        assert report is not None and report['status'] == 'ok', report
        assert math.isfinite(report['settling_time_s']) and math.isfinite(report['overshoot_pct'])
        assert stats['final_phi_deg'] == pytest.approx(1.0, abs=0.1)
    else:
        # pd_plus settles in ≈ 1.6 s (T5 %): after 3 s the tilt is gone to well within 10 %
        assert abs(stats['final_phi_deg']) < 0.1 * math.degrees(TILT)
    assert all(code == 0 for code in run.returncodes.values()), run.returncodes
