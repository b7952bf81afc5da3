"""The metrics node drives a SPEC §3 scenario itself and measures it like the offline simulator."""

import json
import math
import time

import pytest

pytest.importorskip('rclpy')

from flexbalance.analysis import impulse_metrics, step_metrics  # noqa: E402, I100
from flexbalance.model import nominal_parameters  # noqa: E402
from flexbalance.nodes.inprocess import InProcessLoop  # noqa: E402
from flexbalance.nodes.metrics_node import MetricsNode  # noqa: E402
from flexbalance.schemes import make_scheme  # noqa: E402
from flexbalance.simulation import impulse_scenario, simulate, step_scenario  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

P = nominal_parameters()


@pytest.mark.slow
@pytest.mark.parametrize('scenario', ['step', 'impulse'])
def test_metrics_node_drives_the_scenario_and_matches_offline(tmp_path, scenario):
    seed = 3
    with InProcessLoop('pd_plus', seed=seed, n_samples=3600) as loop:
        metrics = MetricsNode(
            context=loop.context,
            parameter_overrides=[
                Parameter('scenario', value=scenario),
                Parameter('drive', value=True),
                Parameter('observe', value=2.4),
                Parameter('exit_when_done', value=False),
                Parameter('csv_file', value=str(tmp_path / 'record.csv')),
                Parameter('record_format', value='csv'),
                Parameter('report_file', value=str(tmp_path / 'metrics.json')),
            ],
        )
        loop.executor.add_node(metrics)
        try:
            loop.run_until(None)
            deadline = time.monotonic() + 20.0
            while not metrics.finished.done() and time.monotonic() < deadline:
                loop.executor.spin_once(timeout_sec=0.05)
            assert metrics.finished.done(), 'metrics node did not finish'
            result = metrics.result
        finally:
            loop.executor.remove_node(metrics)
            metrics.destroy_node()
    written = json.loads((tmp_path / 'metrics.json').read_text())
    # the offline simulator with the same seed and the scenario the node scheduled (event at 1 s)
    if scenario == 'step':
        sc = step_scenario(observe=2.4)
        off = simulate(P, make_scheme('pd_plus', P), sc, seed=seed)
        m = step_metrics(off.t, off.y_ideal[:, 0], sc.event_time, 0.0, sc.amplitude)
        assert result['settling_time_s'] == pytest.approx(m.settling_time_s, abs=1.5e-3)
        assert result['overshoot_pct'] == pytest.approx(m.overshoot_pct, abs=1e-3)
    else:
        sc = impulse_scenario(observe=2.4)
        off = simulate(P, make_scheme('pd_plus', P), sc, seed=seed)
        m = impulse_metrics(off.t, off.y_ideal[:, 0], off.u, sc.event_time, P.torque_max)
        assert result['impulse_max_deg'] == pytest.approx(m.impulse_max_deg, rel=1e-4)
        assert result['impulse_min_deg'] == pytest.approx(m.impulse_min_deg, rel=1e-4)
    for key, value in result.items():
        if isinstance(value, float) and math.isfinite(value):
            assert written[key] == pytest.approx(value)
