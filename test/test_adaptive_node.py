"""The controller node publishes the adaptive notch's estimates; a parameter stops adapting."""

import math

import pytest

pytest.importorskip('rclpy')

from flexbalance.nodes.inprocess import InProcessLoop  # noqa: E402, I100
from rclpy.parameter import Parameter  # noqa: E402


def _values(status):
    return {kv.key: kv.value for kv in status.values}


def test_estimates_in_diagnostics_and_adaptation_switch():
    with InProcessLoop('pd_adaptive_notch', seed=1, n_samples=1200) as loop:
        loop.run_until(600)
        values = _values(loop.controller.diagnostics())
        estimates = [float(x) for x in values['pd_adaptive_notch.estimates_hz'].split(',')]
        confidence = [float(x) for x in values['pd_adaptive_notch.confidence'].split(',')]
        assert len(estimates) == 3 and all(math.isfinite(f) and 5.0 < f < 30.0 for f in estimates)
        assert all(0.0 <= c <= 1.0 for c in confidence)
        assert values['pd_adaptive_notch.adapting'] == 'True'
        result = loop.set_parameters(
            [Parameter('pd_adaptive_notch.adaptation_enabled', value=False)]
        )
        assert all(r.successful for r in result), result
        loop.run_until(1100)  # applied at a loop boundary, i.e. with the next IMU samples
        values = _values(loop.controller.diagnostics())
        assert values['pd_adaptive_notch.adapting'] == 'False'
