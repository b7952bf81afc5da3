"""
The deployed shape, briefly: two installed executables as separate processes close the loop.

``sim`` (plant + metrics in one process) + ``controller`` through a 1° step, or, where no
``sim`` executable is installed, ``plant`` + ``controller`` recovering from a 1.15° tilt — 3 s
of loop through the colcon-installed executables, each in its own session as ``ros2 run``
starts them.  Not a timing test: it asserts that the loop balances (no fall, the angle where
the reference puts it), that every sample got its command back and that the measures are
finite; the timing figures are benchmarks/bench_deployed.py's.
"""

import math
import os

from flexbalance.model import nominal_parameters
from flexbalance.simulation.faults import fall_angle
from flexbalance.testing.deployed import Install, run_loop
import pytest

pytestmark = pytest.mark.slow  # colcon-installed executables as separate processes

pytest.importorskip('rclpy')
# the executables spin the EventsExecutor through the runner of issue 11; with the
# SingleThreadedExecutor a 1 kHz loop over two Python processes loses samples (docs/NODES.md)
pytest.importorskip('flexbalance.nodes.runner', reason='needs the node runner (issue 11)')

PLANT = nominal_parameters()
LOOP_S = 3.0
TILT = 0.02  # rad


# Real time on a 2-core machine: another process's burst can starve the loop for a few ms, so a
# run may lose a sample that a rerun does not (pytest-rerunfailures; the figures are in
# docs/BENCHMARKS.md, measured by benchmarks/bench_deployed.py).
@pytest.mark.flaky(reruns=2)
def test_two_installed_processes_balance_and_answer_every_sample(colcon_install, tmp_path):
    install = Install(prefix=colcon_install.prefix, env=colcon_install.env)
    with_sim = install.executable('sim') is not None
    params = {
        'plant': {'seed': 1, 'wait_for_controller': True},
        'controller': {'scheme': 'pd_plus'},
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
        }
    else:
        shape, until = 'plant+controller', 'plant'
        params['plant'].update(initial_tilt=TILT, max_samples=int(LOOP_S * 1000))
    run = run_loop(
        install, shape, int(os.environ['ROS_DOMAIN_ID']), tmp_path, params, until, timeout=120.0
    )
    stats = run.plant
    assert stats is not None, f'no plant statistics; returncodes {run.returncodes}'
    assert stats['samples'] >= LOOP_S * 1000 * 0.95
    # every sample published after the loop closed got its command (on time or late)
    assert stats['commands_answered'] > 0
    assert stats['samples_lost'] == 0, stats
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
