"""
Identification on recordings the package did not make, judged on the true robot.

The recordings come from the independent robot model of the tests (test/independent_robot.py:
nonlinear pendulum, its own realisation of the spine, RK4, its own IMU and bag writer) with
deliberate mismatch — a fourth spine mode above the band, a one-sample IMU delay, the IMU tilted
1.5° on its mount, Coulomb friction, an actuator limit below the command clamp — and other
excitations and balancing gains.  Expectations are the robots' true parameters and the goals of
docs/IDENTIFY.md; a fit is never written confidently wrong: a field either meets its goal or
its ci95 covers the truth, or it is reported not identified with a warning.

Each identification of a 60 s record takes tens of seconds: each recording is made once per
session and shared by the cases that identify it (with and without the excitation topic), each
case identified once and shared by its tests; the documented workflow's run by default, the
others are slow, and the wide sweep lives in benchmarks/bench_identify_independent.py.
"""

import functools
import math

from flexbalance.analysis.plant_identification import IdentificationRefused, identify_plant
from flexbalance.analysis.plant_intervals import not_identified_entries
from flexbalance.model import nominal_parameters
from independent_robot import (  # test/ helper
    ALL_MISMATCHES,
    Balancing,
    effective_actuator_time_constant,
    ExcitationSignal,
    Mismatch,
    MODEL_MISMATCHES,
    record,
    Robot,
    ROBOT_F,
    ROBOT_X,
)
import pytest

PRIOR = nominal_parameters()
#: relative goals: mode 1 / the others
FREQUENCY_GOAL = (0.01, 0.03)
DAMPING_GOAL = (0.25, 0.5)
SCALAR_GOALS = {'length': 0.03, 'mass': 0.05, 'actuator_time_constant': 0.10}
INERTIA_GOAL, INERTIA_CI_MAX = 0.05, 0.15
MISSES_MAX = 1  # of the 16 ci95
#: the documented workflow (multisine, with the excitation topic) and the same recordings
#: identified without it: judged on every goal
GOAL_CASES = {
    'X-mismatched-multisine': (ROBOT_X, MODEL_MISMATCHES, Balancing(),
                               ExcitationSignal(seed=1), True),
    'F-mismatched-multisine': (ROBOT_F, MODEL_MISMATCHES, Balancing(),
                               ExcitationSignal(seed=1), True),
    'X-mismatched-multisine-no-excitation-topic': (ROBOT_X, MODEL_MISMATCHES, Balancing(),
                                                   ExcitationSignal(seed=1), False),
    'F-mismatched-multisine-no-excitation-topic': (ROBOT_F, MODEL_MISMATCHES, Balancing(),
                                                   ExcitationSignal(seed=1), False),
}
#: other excitations, gains: never confidently wrong
OTHER_CASES = {
    'X-mismatched-prbs-aggressive-no-excitation-topic': (
        ROBOT_X, MODEL_MISMATCHES, Balancing(k_p=2200.0, k_d=390.0),
        ExcitationSignal(kind='prbs', seed=3), False),
    'F-mismatched-chirp': (ROBOT_F, MODEL_MISMATCHES, Balancing(),
                           ExcitationSignal(kind='chirp'), True),
}
CASES = {**GOAL_CASES, **OTHER_CASES}


@functools.lru_cache(maxsize=None)
def _recorded(robot, mismatch, balancing, excitation):
    """Return one recording per robot, mismatch, gains and excitation, shared by its cases."""
    return record(robot, mismatch, balancing, excitation, seed=1)


@pytest.fixture(scope='session')
def identified():
    """Return a function giving (robot, mismatch, result) of a case, identified once."""
    cache = {}

    def get(name):
        if name not in cache:
            robot, mismatch, balancing, excitation, with_topic = CASES[name]
            rec = _recorded(robot, mismatch, balancing, excitation)
            result = identify_plant(rec.reported, rec.command, robot.sample_period, PRIOR,
                                    rec.excitation if with_topic else None)
            cache[name] = (robot, mismatch, result)
        return cache[name]
    return get


def _entries(result, robot, mismatch=Mismatch()):
    """
    Yield ``(entry, field, mode or None, value, ci95, identified, truth)``.

    The truth of the actuator lag is the effective one: the IMU delay the identification did
    not find and remove is seen as lag (test/independent_robot.py).
    """
    lag = effective_actuator_time_constant(robot, mismatch, result.fit['imu_delay_samples'])
    for name, row in result.parameters.items():
        if name == 'imu.noise_variance':
            continue
        if isinstance(row['value'], list):
            for i, (v, c, ok) in enumerate(zip(row['value'], row['ci95'], row['identified'])):
                yield f'{name}[{i}]', name, i, v, c, ok, getattr(robot, name)[i]
        else:
            truth = lag if name == 'actuator_time_constant' else getattr(robot, name)
            yield name, name, None, row['value'], row['ci95'], row['identified'], truth


def _goal(name, mode):
    if name.endswith('freqs_hz'):
        return FREQUENCY_GOAL[0 if mode == 0 else 1]
    if name.endswith('damping'):
        return DAMPING_GOAL[0 if mode == 0 else 1]
    return SCALAR_GOALS.get(name)


@pytest.mark.parametrize('case', list(GOAL_CASES))
def test_each_field_meets_its_goal_or_says_it_is_not_identified(identified, case):
    robot, mismatch, result = identified(case)
    failures = []
    for entry, name, mode, value, ci, ok, truth in _entries(result, robot, mismatch):
        error = abs(value / truth - 1)
        if not ok:
            assert any(entry in w for w in result.warnings), entry
            continue
        if name == 'inertia_cog':
            met = error <= INERTIA_GOAL or (
                abs(value - truth) <= ci and ci / truth <= INERTIA_CI_MAX)
        else:
            met = error <= _goal(name, mode)
        if not met:
            failures.append(f'{entry}: {value:.5g} vs {truth:.5g} ({100 * error:+.1f} %)')
    assert not failures, failures


@pytest.mark.parametrize('case', list(GOAL_CASES))
def test_at_most_one_interval_misses_the_truth(identified, case):
    robot, mismatch, result = identified(case)
    misses = [entry for entry, _, _, value, ci, ok, truth in _entries(result, robot, mismatch)
              if ok and not abs(value - truth) <= ci]
    assert len(misses) <= MISSES_MAX, misses


@pytest.mark.parametrize('case', list(GOAL_CASES))
def test_identify_json_names_its_interval_method_and_degeneracy_checks(identified, case):
    _, _, result = identified(case)
    summary = result.as_dict()
    assert summary['interval_method']
    checks = summary['degeneracy']
    assert {'rank', 'condition', 'cancellations', 'band_edges'} <= set(checks['checked'])
    for row in summary['parameters'].values():
        assert {'value', 'ci95', 'identified'} <= set(row)
    assert summary['fit']['imu_delay_samples'] in (0, 1, 2)
    if 'no-excitation-topic' in case:  # the catch of the tilted start is left out, and said
        assert summary['fit']['start_transient']['left_out_s'] > 0
    missing = not_identified_entries(summary['parameters'])
    for entry in missing:
        assert any(entry in w for w in summary['warnings'])


def _confidently_wrong(result, robot, mismatch):
    """Return the identified entries beyond their goal whose ci95 misses the truth."""
    return [entry for entry, name, mode, value, ci, ok, truth
            in _entries(result, robot, mismatch)
            if ok and abs(value - truth) > ci
            and abs(value / truth - 1) > (_goal(name, mode) or INERTIA_GOAL)]


@pytest.mark.slow
@pytest.mark.parametrize('case', list(OTHER_CASES))
def test_other_excitations_and_gains_are_never_confidently_wrong(identified, case):
    robot, mismatch, result = identified(case)
    assert _confidently_wrong(result, robot, mismatch) == []


def _identified_or_refused(robot, mismatch, excitation, seed):
    """Return the result, or None when refused (the refusal saying what to record)."""
    rec = record(robot, mismatch, excitation=excitation, seed=seed)
    try:
        return identify_plant(rec.reported, rec.command, robot.sample_period, PRIOR,
                              rec.excitation)
    except IdentificationRefused as exc:
        assert 'record' in str(exc)
        return None


@pytest.mark.slow
def test_a_resonance_on_its_neighbouring_anti_resonance_is_never_written_silently():
    """The second anti-resonance 0.1 Hz below the third resonance: the pair nearly cancels."""
    robot = Robot(**{**ROBOT_X.fields(), 'resonance_freqs_hz': (10.3, 14.2, 15.1),
                     'antiresonance_freqs_hz': (11.5, 15.0, 16.2)})
    result = _identified_or_refused(robot, Mismatch(), ExcitationSignal(duration_s=40.0), 5)
    if result is not None:  # the second and third pairs: given within goal, covered, or not
        wrong = _confidently_wrong(result, robot, Mismatch())
        assert [entry for entry in wrong if entry.endswith(('[1]', '[2]'))] == []
        assert math.isfinite(result.fit['jacobian']['jacobian_condition'])


@pytest.mark.slow
def test_with_joint_friction_no_field_is_confidently_wrong_without_a_warning():
    """
    Friction has no term in the model: refused, or every identified field covered, met, or named.

    The fields friction moves (it damps the rigid body's slow motion, which the fit puts in
    T_act) may miss their goal and ci95 only under a warning that names them; the warning is
    the residuals' colour in the slow band, which a record without friction does not show.
    """
    result = _identified_or_refused(ROBOT_X, ALL_MISMATCHES, ExcitationSignal(), 7)
    if result is not None:
        slow = [w for w in result.warnings if 'not white' in w]
        for entry in _confidently_wrong(result, ROBOT_X, ALL_MISMATCHES):
            assert any(entry in w for w in slow), (entry, result.warnings)


def test_no_slow_band_warning_without_friction(identified):
    """The colour check does not fire on the documented workflow's record without friction."""
    _, _, result = identified('X-mismatched-multisine')
    assert not any('not white' in w for w in result.warnings), result.warnings


@pytest.mark.parametrize('delay', [pytest.param(0, marks=pytest.mark.slow), 1])
def test_the_imu_delay_is_found_on_30_s_at_the_default_band(delay):
    """
    The controller's default excitation band, 0.3–20 Hz, and half the documented duration.

    A sample's phase ω T_s is small in that band (7° at 20 Hz): the delay is compared by the
    time-domain likelihood, which every frequency the loop moves informs; without a delay none
    is reported.
    """
    rec = record(ROBOT_X, Mismatch(imu_delay_samples=delay),
                 excitation=ExcitationSignal(f_max_hz=20.0, duration_s=30.0), seed=2)
    result = identify_plant(rec.reported, rec.command, ROBOT_X.sample_period, PRIOR,
                            rec.excitation)
    assert result.fit['imu_delay_samples'] == delay
    assert any('sample(s) late' in w for w in result.warnings) == bool(delay)
