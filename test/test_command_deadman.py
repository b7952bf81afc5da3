"""
The actuator side's command deadman (pure) and its place in the offline loop with faults.

A command is applied for at most ``command_timeout``; then zero torque (or the command held),
until the next command; with several command publishers, the timeout action throughout.
"""

import math

from flexbalance.errors import SafetyError
from flexbalance.model.parameters import PlantParameters
from flexbalance.runtime.log_limiter import LogLimiter, MAX_LINE, message_kind, quoted
from flexbalance.safety.checks import COMMAND_TIMEOUT, CommandDeadman
from flexbalance.schemes.registry import make_scheme
from flexbalance.simulation.fault_injection import FaultConfig
from flexbalance.simulation.fault_runs import simulate_with_faults
from flexbalance.simulation.scenarios import step_scenario
import numpy as np
import pytest

MS = 1_000_000  # ns


def test_a_command_is_applied_until_it_is_older_than_the_timeout_then_zero():
    d = CommandDeadman(0.02, 'zero')
    assert d.applied(0) == 0.0  # nothing commanded yet
    d.receive(5.0, 100 * MS)
    assert d.applied(100 * MS) == 5.0
    assert d.applied(120 * MS) == 5.0  # exactly the timeout old: still applied
    assert not d.timed_out and d.timeouts == 0
    assert d.applied(120 * MS + 1) == 0.0
    assert d.timed_out and d.timeouts == 1
    assert d.age_at_timeout == pytest.approx(0.02 + 1e-9)
    assert d.applied(500 * MS) == 0.0 and d.timeouts == 1  # one timeout, however long
    d.receive(-3.0, 600 * MS)  # good commands resume the actuator at once
    assert d.applied(600 * MS) == -3.0 and not d.timed_out
    assert d.applied(700 * MS) == 0.0 and d.timeouts == 2


def test_hold_keeps_the_last_command_and_counts_the_timeout():
    d = CommandDeadman(0.005, 'hold')
    d.receive(7.5, 0)
    assert d.applied(10 * MS) == 7.5 and d.timed_out and d.timeouts == 1


def test_a_conflict_applies_the_timeout_action_and_ignores_commands_until_cleared():
    d = CommandDeadman(0.02, 'zero')
    d.receive(4.0, 0)
    d.set_conflict('2 publishers on /command')
    assert d.applied(1 * MS) == 0.0
    assert not d.receive(9.0, 2 * MS) and d.ignored == 1
    assert d.applied(3 * MS) == 0.0
    d.set_conflict('')
    assert d.applied(4 * MS) == 4.0  # the last trusted command, still young
    assert d.receive(9.0, 5 * MS) and d.applied(5 * MS) == 9.0


@pytest.mark.parametrize(
    'timeout, action', [(0.0, 'zero'), (-1.0, 'zero'), (math.nan, 'zero'), (True, 'zero'),
                        (0.02, 'coast')]
)
def test_bad_configuration_is_refused_with_the_parameter_named(timeout, action):
    with pytest.raises(SafetyError, match='command_timeout'):
        CommandDeadman(timeout, action)


def test_the_offline_loop_zeroes_the_torque_exactly_where_a_command_grew_too_old():
    """
    Against the same run with the deadman out of reach (a 10 s timeout, the old hold).

    While no sample reaches the controller, its command is held: bit-identical values in a
    row.  The two runs must agree until the first hold longer than the timeout, and part
    exactly at its sample ``timeout / T_s + 1`` (the first sample whose command is older).
    """
    plant = PlantParameters()
    faults = FaultConfig(burst_probability=0.004, burst_length=40)
    sc = step_scenario(observe=1.0)

    def run(timeout):
        return simulate_with_faults(
            plant, make_scheme('pd_notch_daf', plant), sc, faults, seed=2, fault_seed=5,
            command_timeout=timeout,
        )

    held, guarded = run(10.0), run(COMMAND_TIMEOUT)
    u = held.result.u
    n_allowed = int(round(COMMAND_TIMEOUT / plant.sample_period))
    repeats = 0
    expected = None
    for k in range(1, len(u)):
        repeats = repeats + 1 if u[k] == u[k - 1] and u[k] != 0.0 else 0
        if repeats > n_allowed:
            expected = k
            break
    assert expected is not None, 'no burst longer than the timeout: choose other seeds'
    differ = np.flatnonzero(guarded.result.u != u)
    assert differ[0] == expected
    assert guarded.result.u[expected] == 0.0
    assert guarded.counts['command_timeouts'] >= 1 and held.counts['command_timeouts'] == 0


# ---- text from the network in log lines --------------------------------------------------------
def test_network_text_is_escaped_and_cut_and_log_lines_are_bounded():
    hostile = 'imu_link\x00_ned\n[FATAL] forged line' + 'x' * 10_000
    shown = quoted(hostile)
    assert '\n' not in shown and '\x00' not in shown and f'{len(hostile)} characters' in shown
    assert len(shown) < 80
    assert quoted('imu_link') == "'imu_link'"
    assert quoted("it's") == "'it\\'s'"
    limiter = LogLimiter(10.0, clock=lambda: 0.0)
    line = limiter('frame_id ' + quoted(hostile) + ' ' + 'y' * 500)
    assert line is not None and len(line) <= MAX_LINE
    # every frame id is one kind of message: a stream of different ones is suppressed as one
    assert message_kind(f'frame_id {quoted("a" * 5)}') == message_kind(f'frame_id {quoted("b")}')
    assert limiter(f'rejected: frame_id {quoted("a")}') is not None
    assert limiter(f'rejected: frame_id {quoted("b" * 30)}') is None
    assert limiter(f'rejected: frame_id {quoted("c" * 300)}') is not None  # a cut one: a kind
    assert limiter(f'rejected: frame_id {quoted("d" * 4000)}') is None
