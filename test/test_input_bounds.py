"""
Bounds of the scheduled inputs, pure (no DDS): the checks, the queues, the IMU model's numbers.

* a disturbance is used only if finite and within the stated multiple of T_max, a reference the
  metrics node records only if finite and within what any torso can do;
* the metrics run keeps at most the schedule's capacity of records per scheduled kind, and says
  so in its status; a plant status on ``/diagnostics`` (anyone can publish one) whose count is
  no plain number is ignored, not parsed;
* the IMU error model never raises on a value with no finite quantised multiple: it passes it
  as numpy's rounding does (the vectorised path is the independent judge), so a plant driven
  out of float range reports non-finite samples (which every reader rejects) instead of exiting.
"""

import math

from flexbalance.model.imu import ImuErrorModel
from flexbalance.model.parameters import PlantParameters
from flexbalance.runtime.metrics import (
    MetricsRun,
    MetricsSettings,
    PLANT_TIMEOUTS_KEY,
    SCHEDULED_KINDS,
)
from flexbalance.runtime.status import WARN
from flexbalance.safety.checks import PhysicalBounds
from flexbalance.safety.inputs import (
    check_disturbance,
    DISTURBANCE_LIMIT_FACTOR,
    recorded_reference,
)
from flexbalance.topics import SCHEDULE_CAPACITY
import numpy as np
import pytest

PLANT = PlantParameters()


@pytest.mark.parametrize('d', [math.nan, math.inf, -math.inf, 1e300, -1e300])
def test_a_non_finite_or_huge_disturbance_is_refused(d):
    why = check_disturbance(d, PLANT.torque_max)
    assert why is not None and why.startswith('disturbance:')


def test_the_disturbance_bound_is_the_stated_multiple_of_torque_max():
    limit = DISTURBANCE_LIMIT_FACTOR * PLANT.torque_max
    assert check_disturbance(280.0, PLANT.torque_max) is None  # the SPEC's impulse
    assert check_disturbance(-limit, PLANT.torque_max) is None
    assert check_disturbance(limit * (1 + 1e-9), PLANT.torque_max) is not None
    assert check_disturbance(limit, 2 * PLANT.torque_max) is None  # it scales with T_max


def test_the_metrics_node_records_any_reference_a_torso_can_follow():
    bounds = PhysicalBounds()
    assert recorded_reference(1.0, 5.0, bounds) is None  # beyond the controller's, recorded
    for phi, dphi in ((math.nan, 0.0), (0.0, math.inf), (2.0, 0.0), (0.0, 1e300)):
        assert recorded_reference(phi, dphi, bounds) is not None


def test_the_metrics_run_keeps_at_most_the_capacity_of_scheduled_records():
    run = MetricsRun(MetricsSettings(scenario='step'), PLANT, 0.0)
    for kind in SCHEDULED_KINDS:
        for k in range(SCHEDULE_CAPACITY + 25):
            run.record(kind, k, (0.0,) * (2 if kind == 'reference' else 1))
        assert len(run.records[kind]) == SCHEDULE_CAPACITY
        assert run.dropped[kind] == 25
    assert run.refused('reference', (math.nan, 0.0))
    assert not run.refused('disturbance', (280.0,))
    status = run.status()
    assert status.level == WARN and 'dropped' in status.message and 'non-finite' in status.message
    assert status.values['dropped_reference'] == '26'
    assert run.status().level != WARN  # reported once


def test_the_imu_model_passes_values_with_no_finite_multiple_as_numpy_does():
    model = ImuErrorModel(PLANT.imu, seed=0)
    model.noise = lambda: np.zeros(3)  # the quantiser alone
    for y in ([math.inf, math.nan, -math.inf], [1e308, -1e308, 1e300], [0.01, -0.2, 3.0]):
        y = np.array(y)
        got = model.measure(y)
        with np.errstate(all='ignore'):
            expected = model.quantise(y)
        finite = np.isfinite(expected)
        np.testing.assert_array_equal(got[finite], expected[finite])
        assert np.array_equal(np.isnan(got), np.isnan(y))
        # where numpy's rounding overflows, the value passes as it is
        np.testing.assert_array_equal(got[~finite & ~np.isnan(y)], y[~finite & ~np.isnan(y)])


@pytest.mark.parametrize('text', ['²', '9' * 5000, '-3', ' 7', '', '٣'])
def test_a_plant_status_count_that_is_no_plain_number_is_ignored(text):
    run = MetricsRun(MetricsSettings(scenario='none'), PLANT, 0.0)
    assert run.plant_status({PLANT_TIMEOUTS_KEY: text}) is False
    assert run.plant_command_timeouts is None
    assert run.plant_status({PLANT_TIMEOUTS_KEY: '3'}) is False  # the first count: a baseline
    assert run.plant_status({PLANT_TIMEOUTS_KEY: '4'}) is True
