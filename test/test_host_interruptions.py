"""
The busy-loop probe of what takes a core away (``tools.deployed.host_interruptions``).

Checked against a known interferer: a SCHED_FIFO process on the probe's core that takes the
core for a set time at a set rate must appear as that many interruptions of that length, and
the figures' closed forms hold on gaps given by hand.  The probe runs in a process of its own at
a SCHED_FIFO priority below the interferer's, so that the machine's ordinary load (other tests,
other programs) cannot take its core: only the interferer and the kernel can.
"""

import json
import os
from pathlib import Path
import signal
import subprocess
import sys

import pytest
from tools.deployed import interruption_figures, realtime_allowed

BUSY_US = 300  # the interferer's time on the core, per wake-up
EVERY_MS = 10  # its period: 100 wake-ups per second
INTERFERER_PRIORITY = 50
PROBE_PRIORITY = 40  # above any ordinary process, below the interferer
REPO = Path(__file__).resolve().parent.parent

INTERFERER = f"""
import os, sys, time
os.sched_setaffinity(0, {{int(sys.argv[1])}})
os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param({INTERFERER_PRIORITY}))
print('ready', flush=True)
t = time.monotonic_ns()
end = t + int(float(sys.argv[2]) * 1e9)
while t < end:
    t += {EVERY_MS} * 1_000_000
    time.sleep(max(0.0, (t - time.monotonic_ns()) / 1e9))
    busy_until = time.monotonic_ns() + {BUSY_US} * 1000
    while time.monotonic_ns() < busy_until:
        pass
"""

PROBE = f"""
import json, os, sys
from tools.deployed import host_interruptions
os.sched_setaffinity(0, {{int(sys.argv[1])}})
os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param({PROBE_PRIORITY}))
print(json.dumps(host_interruptions(float(sys.argv[2]), threshold_ns={BUSY_US} * 1000 // 2)))
"""


def test_figures_follow_from_the_gaps():
    gaps = [10_000] * 50 + [40_000] * 50  # 100 gaps in 0.5 s: 200 per second
    figures = interruption_figures(gaps, 0.5)
    assert figures['per_s'] == 200.0
    assert figures['median_us'] == 40.0  # the upper median of an even count
    assert figures['p90_us'] == 40.0
    assert figures['share_pct'] == pytest.approx(100 * (50 * 10e-6 + 50 * 40e-6) / 0.5)
    # cut more often than 1 in 100: per_s · D > 0.01  ⇔  D > 1 / (100 · 200) s = 50 µs
    assert figures['cut_above_us'] == pytest.approx(50.0)
    assert interruption_figures([], 1.0)['per_s'] == 0.0


@pytest.mark.slow  # 3 s of busy loop and interferer
@pytest.mark.skipif(not realtime_allowed(INTERFERER_PRIORITY),
                    reason='needs SCHED_FIFO and two CPUs')
def test_a_process_taking_the_core_is_seen_for_as_long_and_as_often_as_it_takes_it():
    seconds = 2.0
    cpu = sorted(os.sched_getaffinity(0))[-1]
    interferer = subprocess.Popen(
        [sys.executable, '-c', INTERFERER, str(cpu), str(10 * seconds)],  # ended below
        stdout=subprocess.PIPE, text=True, start_new_session=True,
    )
    try:
        assert interferer.stdout.readline().strip() == 'ready'
        probe = subprocess.run(
            [sys.executable, '-c', PROBE, str(cpu), str(seconds)], cwd=REPO,
            capture_output=True, text=True, timeout=60, start_new_session=True,
        )
    finally:
        os.killpg(interferer.pid, signal.SIGKILL)
        interferer.wait(timeout=10)
    assert probe.returncode == 0, probe.stderr
    figures = json.loads(probe.stdout)
    expected_per_s = 1000 / EVERY_MS
    # the host's own interruptions longer than 150 µs are rare; a wake-up may be missed at
    # either end of the window (the share of the time is left out: one long stall of the host
    # would dominate it)
    assert 0.9 * expected_per_s <= figures['per_s'] <= 1.3 * expected_per_s
    assert BUSY_US <= figures['median_us'] <= 1.5 * BUSY_US
