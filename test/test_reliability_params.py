"""
Bad parameters over the real parameter service.

Rejected with a reason naming the parameter, the running scheme untouched (same commands as an
undisturbed run); a parameter file with a typo'd key stops the node at start with the key and the
closest valid name.
"""

import math
import os
from pathlib import Path
import subprocess
import sys

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')

from flexbalance.model.parameters import ParameterError, PlantParameters  # noqa: E402, I100
from flexbalance.nodes.controller_node import ControllerNode  # noqa: E402
from flexbalance.nodes.inprocess import InProcessLoop  # noqa: E402
from flexbalance.schemes.base import SchemeParameterError  # noqa: E402
from flexbalance.schemes.registry import make_scheme, scheme_names  # noqa: E402
from flexbalance.simulation.scenarios import step_scenario  # noqa: E402
from flexbalance.simulation.simulator import simulate  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

PLANT = PlantParameters()
REPO = Path(__file__).resolve().parent.parent

CASES = [
    # wrong type (rclpy's own reason does not name it: the node adds the name)
    ([Parameter('pd_plus.k_p', value='fast')], ['pd_plus.k_p', 'type']),
    ([Parameter('pd_plus.k_p', value=2000)], ['pd_plus.k_p', 'type']),
    ([Parameter('pd_notch.notch_omega', value='60,80,90')], ['pd_notch.notch_omega']),
    ([Parameter('timeout', value='soon')], ['timeout']),
    # NaN, out of range
    ([Parameter('pd_plus.k_p', value=math.nan)], ['pd_plus.k_p']),
    ([Parameter('pd_plus.k_d', value=-5.0)], ['pd_plus.k_d']),
    ([Parameter('timeout', value=-1.0)], ['timeout']),
    ([Parameter('timeout_action', value='explode')], ['timeout_action', 'zero', 'hold']),
    (
        [Parameter('kalman_pd.measurement_noise', value=[0.0, 1e-6, 1e-3])],
        ['kalman_pd.measurement_noise'],
    ),
    # unknown scheme: the reason lists the valid names
    ([Parameter('scheme', value='pd_pluss')], ['scheme', 'pd_pluss'] + list(scheme_names())),
    # designs invalid by a stated property on every machine (not by a solver's failure):
    # a weight that hides the unstable mode, a negative weight, a repeated pole, observer poles
    # on the stability boundary
    (
        [Parameter('kalman_lqr.output_weight', value=[0.0, 0.0, 0.0])],
        ['kalman_lqr.output_weight', 'not detectable'],
    ),
    (
        [Parameter('kalman_lqr.output_weight', value=[-1.0, 0.0, 0.0])],
        ['kalman_lqr.output_weight'],
    ),
    ([Parameter('roo_pd.observer_pole_split', value=0.0)], ['roo_pd.observer_pole_split', 'pole']),
    ([Parameter('roo_pd.k_d', value=0.0)], ['roo_pd.k_d', 'not be stable']),
    # gains that would make the robot fall: beyond the gain's bound, or within it but unstable
    # on the design plant (the running scheme's or another one's), the figure in the reason
    ([Parameter('pd_plus.k_p', value=1.0e12)], ['pd_plus.k_p']),
    ([Parameter('pd_plus.k_p', value=1.0e6)], ['pd_plus.k_p']),
    ([Parameter('pd_plus.k_p', value=3.0e4)], ['pd_plus', 'refused', 'spectral radius 1.00']),
    ([Parameter('pd_plus.k_p', value=5000.0)], ['pd_plus', 'refused', 'disk margin α = 0.0']),
    ([Parameter('pd_notch.k_p', value=9.0e4)], ['pd_notch', 'spectral radius 1.0']),
    # read-only safety limits, an undeclared (typo'd) name
    ([Parameter('limits.max_angle', value=3.0)], ['limits.max_angle', 'read-only']),
    ([Parameter('pd_plus.kp', value=1000.0)], ['pd_plus.kp']),
]


def test_bad_parameters_are_rejected_with_a_reason_and_the_scheme_is_untouched():
    scenario = step_scenario(observe=0.3)
    with InProcessLoop('pd_plus', seed=9, n_samples=scenario.n_samples) as loop:
        loop.schedule(scenario)
        loop.run_until(1010)
        for params, words in CASES:
            (result,) = loop.set_parameters(params)
            assert not result.successful, params[0].name
            for word in words:
                assert word in result.reason, (word, result.reason)
        # atomically: a good change together with a bad one is rejected as a whole
        from rcl_interfaces.srv import SetParametersAtomically

        client = loop.driver.create_client(
            SetParametersAtomically, '/controller/set_parameters_atomically'
        )
        loop.spin_until(client.service_is_ready, 10.0)
        fut = client.call_async(
            SetParametersAtomically.Request(
                parameters=[
                    Parameter('scheme', value='kalman_lqr').to_parameter_msg(),
                    Parameter(
                        'kalman_lqr.output_weight', value=[0.0, 0.0, 0.0]
                    ).to_parameter_msg(),
                ]
            )
        )
        loop.spin_until(fut.done, 10.0)
        assert not fut.result().result.successful
        assert 'kalman_lqr.output_weight' in fut.result().result.reason
        assert loop.controller.get_parameter('scheme').value == 'pd_plus'
        assert loop.controller.get_parameter('pd_plus.k_p').value == 1250.0
        loop.run_until(None)
        res = loop.result()
        assert loop.controller.counts['swaps'] == 0 and loop.controller.scheme.name == 'pd_plus'
    off = simulate(PLANT, make_scheme('pd_plus', PLANT), scenario, seed=9)
    np.testing.assert_allclose(res.u, off.u, rtol=0, atol=1e-6)  # as if nothing had been tried


def _typo_file(tmp_path):
    path = tmp_path / 'typo.yaml'
    path.write_text(
        'controller:\n  ros__parameters:\n    scheme: pd_plus\n    pd_plus:\n'
        '      k_pp: 1500.0\n      k_d: 260.0\n    timout: 0.2\n'
    )
    return path


def test_parameter_file_with_a_typo_is_rejected_at_start(tmp_path):
    path = _typo_file(tmp_path)
    ctx = Context()
    rclpy.init(context=ctx)
    try:
        with pytest.raises(ParameterError) as err:
            ControllerNode(context=ctx, cli_args=['--ros-args', '--params-file', str(path)])
        text = str(err.value)
        assert 'pd_plus.k_pp' in text and 'did you mean pd_plus.k_p' in text
        assert 'timout' in text and 'did you mean timeout' in text
        # without strict checking the node starts (and says what it ignores)
        node = ControllerNode(
            context=ctx,
            cli_args=['--ros-args', '--params-file', str(path)],
            parameter_overrides=[Parameter('strict_parameters', value=False)],
        )
        assert node.get_parameter('pd_plus.k_p').value == 1250.0
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


def test_controller_process_exits_with_the_reason_on_a_typo_file(tmp_path):
    path = _typo_file(tmp_path)
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.run(
        [
            sys.executable,
            '-m',
            'flexbalance.nodes.controller_node',
            '--ros-args',
            '--params-file',
            str(path),
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
        stdin=subprocess.DEVNULL,
    )
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert 'pd_plus.k_pp' in proc.stderr and 'did you mean pd_plus.k_p' in proc.stderr


@pytest.mark.parametrize('override', [
    Parameter('pd_plus.k_p', value=3.0e4),  # the scheme it would run
    Parameter('pd_notch.k_p', value=9.0e4),  # one it could be swapped to
])
def test_gains_given_at_launch_that_would_make_it_fall_stop_the_start(override):
    ctx = Context()
    rclpy.init(context=ctx)
    try:
        with pytest.raises(SchemeParameterError) as err:
            ControllerNode(context=ctx, parameter_overrides=[override])
        text = str(err.value)
        assert 'cannot start' in text and override.name.split('.')[0] in text
        assert 'spectral radius' in text
    finally:
        rclpy.try_shutdown(context=ctx)
