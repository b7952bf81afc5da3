"""
``flexbalance tune``: goals, tunable-parameter metadata, plant sets, outputs and the CLI.

The end-to-end runs use small search budgets: they check what is written and that an
infeasible goal set is reported as such (a bound from physics, see the test), not how good
a short search is.
"""

from dataclasses import dataclass, fields
import json
import math

from flexbalance.analysis.requirements import REQUIREMENTS
from flexbalance.cli import main as cli_main
from flexbalance.model import nominal_parameters
from flexbalance.model.parameters import load_ros_parameters
from flexbalance.schemes import scheme_class, scheme_parameters_from_config
from flexbalance.schemes.base import SchemeParameters
from flexbalance.tuning import (
    GoalError,
    load_goals,
    ParameterSpace,
    PlantSet,
    SearchSettings,
    tune,
    variant_set,
)
from flexbalance.tuning.goals import default_goals_path, goals_from_dict
from flexbalance.tuning.output import write_outputs
from flexbalance.units import param
import numpy as np
import pytest
import yaml

TUNED_SCHEMES = [
    'pd_plus', 'pd_daf', 'pd_resonant', 'pd_notch', 'pd_notch_daf', 'roo_pd', 'kalman_pd',
    'kalman_lqr', 'pd_adaptive_notch',
]
PLANT = nominal_parameters()


def assert_same_params(got, expected):
    assert set(got) == set(expected)
    for key, value in expected.items():
        assert got[key] == pytest.approx(value), key


# ---- parameter metadata -------------------------------------------------------------------
def test_param_without_tuning_keys_is_unchanged():
    @dataclass(frozen=True)
    class P(SchemeParameters):
        gain: float = param(2.0, 'N·m', 'a gain', minimum=0.0)

    f = {x.name: x for x in fields(P)}['gain']
    assert f.metadata['tunable'] is False
    assert P().gain == 2.0
    assert ('gain', 2.0, 'N·m', 'a gain', 0.0, None) in P.describe()
    with pytest.raises(ValueError, match='nothing to tune'):
        ParameterSpace(P())


def test_param_refuses_a_log_box_through_zero():
    with pytest.raises(ValueError, match='tuning box'):
        param(1.0, '1', 'x', tunable=True, tune_bounds=(0.0, 10.0), tune_scale='log')


@pytest.mark.parametrize('name', TUNED_SCHEMES)
def test_every_scheme_declares_a_box_its_preset_can_be_mapped_into(name):
    cls = scheme_class(name)
    preset = cls.preset_parameters(cls.default_preset)
    space = ParameterSpace(preset)
    assert space.dimension >= 2
    back = space.parameters(space.unit_point(preset))  # clipped into the box, still valid
    cls(PLANT, back)
    for c in space.coordinates:
        v = getattr(preset, c.field)
        v = v if c.index is None else v[c.index]
        inside = c.lower <= v <= c.upper
        # a preset value outside the box is clipped onto it (kalman_lqr's zero rate weight)
        assert inside or getattr(back, c.field)[c.index] in (c.lower, c.upper)


def test_unit_coordinates_map_log_and_linear_boxes():
    space = ParameterSpace(scheme_class('pd_daf').preset_parameters('tuned'))
    k_p, k_d, k_a = space.coordinates
    assert k_p.scale == 'log' and k_a.scale == 'linear'
    assert k_p.to_value(0.5) == pytest.approx(math.sqrt(k_p.lower * k_p.upper))
    assert k_a.to_value(0.5) == pytest.approx(0.5 * (k_a.lower + k_a.upper))
    assert k_p.to_unit(k_p.to_value(0.3)) == pytest.approx(0.3)


def test_goals_file_can_add_and_remove_parameters():
    base = scheme_class('pd_notch').preset_parameters('tuned')
    space = ParameterSpace(base, {'notch_omega': False, 'bumpless_time_constant':
                                  {'bounds': [0.01, 0.1], 'scale': 'log'}})
    assert 'notch_omega[0]' not in space.labels
    assert 'bumpless_time_constant' in space.labels
    with pytest.raises(ValueError, match='unknown field'):
        ParameterSpace(base, {'k_x': {'bounds': [0, 1]}})


# ---- goals ------------------------------------------------------------------------------------
def test_default_goals_take_the_spec_limits_from_requirements_only():
    text = default_goals_path().read_text()
    raw = yaml.safe_load(text)['goals']
    goals = load_goals()
    for entry, goal in zip(raw, goals.goals):
        if 'requirement' in entry:
            assert 'limit' not in entry and 'sense' not in entry  # stated once, elsewhere
            req = REQUIREMENTS[entry['requirement']]
            assert (goal.sense, goal.limit, goal.hard) == (req.sense, req.limit, True)
    assert {g.requirement for g in goals.goals if g.requirement} == set(REQUIREMENTS)
    assert any(g.measure == 'spectral_radius' and g.over == 'margin_box' and g.hard
               for g in goals.goals)
    assert any(g.measure == 'resonance_peak_1_db' and not g.hard for g in goals.goals)


def test_goal_met_follows_the_requirement_sense():
    goals = load_goals()
    g = next(x for x in goals.goals if x.requirement == 'overshoot_pct')  # strict '<'
    assert g.met(REQUIREMENTS['overshoot_pct'].limit - 1e-9)
    assert not g.met(REQUIREMENTS['overshoot_pct'].limit)
    assert not g.met(math.nan) and not g.met(math.inf)


@pytest.mark.parametrize('entry, message', [
    ({'measure': 'no_such', 'sense': '<', 'limit': 1}, 'unknown measure'),
    ({'requirement': 'overshoot_pct', 'limit': 5}, 'sense and limit from REQUIREMENTS'),
    ({'measure': 'disk_margin', 'hard': True, 'minimize': True}, 'hard goal needs a limit'),
    ({'measure': 'disk_margin', 'sense': '>'}, 'both sense and limit'),
    ({'measure': 'disk_margin', 'sense': '=>', 'limit': 0.3}, 'sense must be'),
    ({'measure': 'disk_margin', 'sense': '>', 'limit': 0.3, 'over': 'all'}, 'over must be'),
    ({'measure': 'disk_margin', 'sense': '>', 'limit': 0.3, 'wieght': 2}, 'unknown key'),
])
def test_bad_goal_is_refused_with_its_name_and_reason(entry, message):
    soft = {'measure': 'resonance_peak_1_db', 'minimize': True}
    with pytest.raises(GoalError, match=message):
        goals_from_dict({'goals': [entry, soft]}, 'g.yaml')


def test_goal_set_needs_something_to_minimise():
    with pytest.raises(GoalError, match='soft goal'):
        goals_from_dict({'goals': [{'requirement': 'overshoot_pct'}]})


def test_infeasible_scores_rank_below_every_feasible_one():
    goals = goals_from_dict({'goals': [
        {'name': 'os', 'measure': 'overshoot_pct', 'sense': '<', 'limit': 20.0},
        {'name': 'peak', 'measure': 'resonance_peak_1_db', 'over': 'variants', 'minimize': True},
    ]})
    good = goals.score({'overshoot_pct': np.array([19.0]),
                        'resonance_peak_1_db': np.array([-20.0, -10.0])})
    bad = goals.score({'overshoot_pct': np.array([20.5]),
                       'resonance_peak_1_db': np.array([-200.0, -190.0])})
    assert good.feasible and not bad.feasible
    assert good.value == -10.0  # the worst plant counts
    assert bad.value > good.value
    assert bad.violations['os'] == pytest.approx(0.5 / 20.0)


# ---- plant sets ------------------------------------------------------------------------------
def test_variant_sets():
    spec = variant_set('spec', PLANT)
    assert list(spec)[0] == 'nominal' and len(spec) == 11
    assert list(variant_set('nominal', PLANT)) == ['nominal']
    a = variant_set('random:5:0.1', PLANT, seed=3)
    b = variant_set('random:5:0.1', PLANT, seed=3)
    assert a == b and len(a) == 6
    for p in list(a.values())[1:]:
        assert 0.9 <= p.length / PLANT.length <= 1.1
        assert 0.9 <= p.inertia_cog / PLANT.inertia_cog <= 1.1
    with pytest.raises(ValueError, match='variants'):
        variant_set('sometimes', PLANT)


def test_variants_file(tmp_path):
    path = tmp_path / 'v.yaml'
    path.write_text('variants:\n  - {name: heavy, scale: {mass: 1.2}}\n'
                    '  - {name: short, set: {length: 0.8}}\n')
    plants = variant_set(str(path), PLANT)
    assert list(plants) == ['nominal', 'heavy', 'short']
    assert plants['heavy'].mass == pytest.approx(1.2 * PLANT.mass)
    assert plants['short'].length == 0.8
    path.write_text('variants:\n  - {name: bad, scale: {mas: 1.2}}\n')
    with pytest.raises(ValueError, match='mas'):
        variant_set(str(path), PLANT)


# ---- end to end (small budgets) ----------------------------------------------------------
TINY = SearchSettings(global_evaluations=40, local_evaluations=15)


def test_impossible_impulse_goal_is_reported_infeasible_naming_it(tmp_path):
    """
    Keep φ_i,max below 0.1°: no controller can.

    During the 50 ms pulse of 280 N·m the actuator gives at most 120 N·m back, so
    φ̈ ≥ (280 − 120) / I_0 and φ reaches ≥ 0.19° by the end of the pulse.
    """
    bound = math.degrees(0.5 * (280.0 - PLANT.torque_max) / PLANT.inertia_joint * 0.05**2)
    assert bound > 0.1
    goals = goals_from_dict({'goals': [
        {'name': 'tiny_deflection', 'measure': 'impulse_max_deg', 'sense': '<', 'limit': 0.1},
        {'name': 'stable', 'measure': 'spectral_radius', 'over': 'variants', 'sense': '<',
         'limit': 1.0},
        {'name': 'peak', 'measure': 'resonance_peak_1_db', 'over': 'variants',
         'minimize': True},
    ]}, 'impossible.yaml')
    plants = PlantSet.from_mapping(variant_set('nominal', PLANT))
    result = tune('pd_plus', goals, plants, fast=True, settings=TINY, progress=False)
    assert not result.feasible
    assert result.violated == ['tiny_deflection']
    value = next(g['value'] for g in result.goals if g['name'] == 'tiny_deflection')
    assert value >= bound  # the verified deflection respects the physical bound
    paths = write_outputs(result, tmp_path)
    assert 'INFEASIBLE' in paths['markdown'].read_text()
    assert 'tiny_deflection' in paths['markdown'].read_text()
    assert json.loads(paths['json'].read_text())['violated_goals'] == ['tiny_deflection']


@pytest.fixture(scope='module')
def tuned_run(tmp_path_factory):
    out = tmp_path_factory.mktemp('tune_results') / 'pd_notch'
    code = cli_main(['tune', 'pd_notch', '--fast', '--evaluations', '40', '--variants',
                     'random:2', '--joint-draws', '20', '--out', str(out), '--quiet'])
    return code, out


def test_cli_tune_writes_the_four_files_with_the_issue_keys(tuned_run):
    code, out = tuned_run
    assert code in (0, 3)
    written = {p.name for p in out.iterdir()}
    assert written >= {'pd_notch.yaml', 'tune.json', 'tune.md', 'convergence.png'}
    data = json.loads((out / 'tune.json').read_text())
    for key in ('scheme', 'params', 'goals', 'robust_peaks_db_max',
                'baseline_robust_peaks_db_max', 'evaluations', 'wall_time_s',
                'parametric_margin', 'baseline_parametric_margin', 'joint_robustness'):
        assert key in data, key
    margin = data['joint_robustness']['parametric_margin']
    assert data['parametric_margin'] == margin['scale'] and 0.0 <= margin['scale'] <= 2.5
    assert data['joint_robustness']['monte_carlo']['draws'] == 20
    assert data['scheme'] == 'pd_notch' and data['plants'][0] == 'nominal'
    assert len(data['plants']) == 3
    for g in data['goals']:
        assert {'name', 'value', 'limit', 'met', 'hard'} <= set(g)
    assert (code == 0) == data['feasible']
    assert (out / 'convergence.png').read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


def test_params_file_loads_as_the_scheme_parameters_with_doubles(tuned_run):
    _, out = tuned_run
    path = out / 'pd_notch.yaml'
    section = load_ros_parameters(path, 'controller')
    assert section['scheme'] == 'pd_notch'
    for key, value in section['pd_notch'].items():
        values = value if isinstance(value, list) else [value]
        assert all(isinstance(v, float) for v in values), key  # ROS wants doubles here
    params = scheme_parameters_from_config('pd_notch', path)
    data = json.loads((out / 'tune.json').read_text())
    assert_same_params(params.to_dict(), data['params'])


def test_simulate_runs_the_params_file(tuned_run, tmp_path, capsys):
    _, out = tuned_run
    js = tmp_path / 'sim.json'
    code = cli_main(['simulate', '--scheme', 'pd_notch', '--params-file',
                     str(out / 'pd_notch.yaml'), '--scenario', 'impulse', '--quiet',
                     '--json', str(js)])
    assert code == 0
    sim = json.loads(js.read_text())['figures']
    assert_same_params(sim['params'], json.loads((out / 'tune.json').read_text())['params'])
    with pytest.raises(SystemExit, match='no pd_plus section'):
        cli_main(['simulate', '--scheme', 'pd_plus', '--params-file', str(out / 'pd_notch.yaml')])


def test_controller_node_loads_the_params_file(tuned_run):
    rclpy = pytest.importorskip('rclpy')
    from flexbalance.nodes.controller_node import ControllerNode
    from rclpy.context import Context

    _, out = tuned_run
    data = json.loads((out / 'tune.json').read_text())
    ctx = Context()
    rclpy.init(args=['--ros-args', '--params-file', str(out / 'pd_notch.yaml')], context=ctx)
    try:
        node = ControllerNode(context=ctx)
        try:
            values = {name: p.value for name, p in node._parameters.items()}
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
    assert values['scheme'] == 'pd_notch'
    for key, expected in data['params'].items():
        got = values[f'pd_notch.{key}']
        assert (list(got) if isinstance(expected, list) else got) == pytest.approx(expected)


def test_report_section_reads_the_tune_results(tuned_run):
    from flexbalance.report.tuning import load_tuning_results, tuning_section

    _, out = tuned_run
    results = load_tuning_results(out.parent)
    assert list(results) == ['pd_notch']
    data = json.loads((out / 'tune.json').read_text())
    text = tuning_section(results)
    row = next(line for line in text.splitlines() if line.startswith('| pd_notch |'))
    before, after = data['baseline_robust_peaks_db_max'][0], data['robust_peaks_db_max'][0]
    assert f'{before:.2f} → {after:.2f}' in row
    assert f"[tune.md](tuning/{results['pd_notch']['_dir']}/tune.md)" in row
    assert load_tuning_results(out / 'nothing_here') == {}


def test_preset_that_cannot_be_designed_is_reported_as_failing(monkeypatch):
    from flexbalance.schemes.base import SchemeParameterError
    from flexbalance.tuning.evaluator import LinearEvaluator

    preset = scheme_class('pd_plus').preset_parameters('nominal')
    original = LinearEvaluator.measures

    def refusing(self, params):
        if params == preset:  # as a preset made for another robot might
            raise SchemeParameterError('k_p: cannot be designed for this plant')
        return original(self, params)

    monkeypatch.setattr(LinearEvaluator, 'measures', refusing)
    goals = load_goals()
    plants = PlantSet.from_mapping(variant_set('nominal', PLANT))
    result = tune('pd_plus', goals, plants, fast=True, settings=TINY, progress=False)
    assert all(g['value'] is None and (not g['met'] or not g['hard'])
               for g in result.baseline_goals)
    assert 'cannot be designed' in result.baseline_verification.sources['bandwidth_hz']
    assert result.params != preset
