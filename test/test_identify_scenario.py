"""The metrics node's ``identify`` scenario, and the controller's excitation through a bag."""

import math
import re

from flexbalance.nodes.identify_scenario import identify_result
import pytest

MS = 1_000_000


def _rows(n, phi=0.001):
    return [(k * MS, phi, 0.0, 0.0) for k in range(n)]


def test_a_complete_recording_points_to_identify(tmp_path):
    result = identify_result(_rows(100), 100, tmp_path / 'bag')
    assert result['status'] == 'ok'
    assert result['next'].startswith(f'flexbalance identify {tmp_path / "bag"}')


@pytest.mark.parametrize('rows, excitation, bag, problems, match', [
    (_rows(10) + [(10 * MS, 1.2, 0.0, 0.0)], 11, 'bag', (), 'fall.*at 0.010 s'),
    (_rows(10) + [(10 * MS, math.nan, 0.0, 0.0)], 11, 'bag', (), 'fall'),
    (_rows(10), 0, 'bag', (), 'excitation.enabled:=true'),
    (_rows(10), 10, None, (), 'needs a bag'),
    (_rows(10), 10, 'bag', ('the IMU stream stopped at 3 s',), 'stream stopped'),
    ([], 0, 'bag', (), 'no IMU samples'),
])
def test_a_recording_that_cannot_be_identified_is_an_error(rows, excitation, bag, problems,
                                                           match):
    result = identify_result(rows, excitation, bag, problems)
    assert result['status'] == 'error'
    assert re.search(match, result['reason'])


@pytest.mark.slow
def test_lockstep_identify_run_recorded_by_the_metrics_node(tmp_path):
    """Controller (excitation on) + plant + metrics node over DDS → a bag identify reads."""
    pytest.importorskip('rclpy')
    from flexbalance.model import nominal_parameters
    from flexbalance.nodes.inprocess import InProcessLoop
    from flexbalance.nodes.metrics_node import MetricsNode
    from flexbalance.recording.identify import IdentifyOptions, recorded_series
    from flexbalance.simulation.excitation import excitation_signal, ExcitationSettings
    import numpy as np
    from rclpy.parameter import Parameter

    nominal = nominal_parameters()
    settings = ExcitationSettings(enabled=True, duration_s=3.0, start_s=0.5, f_min_hz=1.0)
    window = 4.0
    n = int(round(window / nominal.sample_period)) + 10
    bag = tmp_path / 'run'
    excitation = {f'excitation.{k}': getattr(settings, k)
                  for k in ('enabled', 'duration_s', 'start_s', 'f_min_hz')}
    with InProcessLoop('pd_plus', seed=2, n_samples=n, controller_parameters=excitation) as loop:
        metrics = MetricsNode(context=loop.context, parameter_overrides=[
            Parameter('scenario', value='identify'),
            Parameter('identify_window', value=window),
            Parameter('exit_when_done', value=False),
            Parameter('bag_path', value=str(bag)),
            Parameter('report_file', value=''),
        ])
        loop.executor.add_node(metrics)
        try:
            loop.spin_until(
                lambda: loop.controller.excitation.publisher.get_subscription_count() >= 1
                and loop.controller.command_pub.get_subscription_count() >= 2,
                20.0, 'the metrics node')
            loop.run_until(None, timeout=300.0)
            loop.spin_until(lambda: metrics.result is not None, 60.0, 'the report')
        finally:
            loop.executor.remove_node(metrics)
            metrics.destroy_node()
    assert metrics.result['status'] == 'ok', metrics.result
    y, u, e, dt, _ = recorded_series(bag, IdentifyOptions(), nominal)
    start = int(round(settings.start_s / dt))
    expected = excitation_signal(settings, dt)
    np.testing.assert_allclose(e[start:start + len(expected)], expected, atol=1e-12)
    assert np.all(e[:start] == 0.0)
    assert np.std(u[start:start + len(expected)]) > 0.9 * settings.rms_nm  # in the command
