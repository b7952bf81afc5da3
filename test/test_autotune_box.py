"""
The pieces of autotune, pure: the box from the data, the search ranges, the robot's goals, YAML.

Each is checked against an independent expectation: the interval arithmetic by hand, the box's
ends against the ±V box of :func:`scaled_plant`, the ranges against every mode the box allows,
the impulse against the rigid body's rate ``T w / I_0``.
"""

import math

from flexbalance.model import nominal_parameters
from flexbalance.model.parameters import load_ros_parameters
from flexbalance.schemes import scheme_parameters_from_config
from flexbalance.schemes.registry import scheme_class
from flexbalance.simulation import impulse_scenario
from flexbalance.tuning.goals import GoalError, goals_from_dict, load_goals
from flexbalance.tuning.joint import scaled_plant, worst_case_search
from flexbalance.tuning.output import params_yaml, plant_config_parameters
from flexbalance.tuning.parameters import ParameterSpace
from flexbalance.tuning.plant_box import (
    BOX_FIELDS,
    box_from_identification,
    MODEL_ERROR_FLOOR,
    PRIOR_DAMPING_RANGE,
    PRIOR_WIDTH,
)
from flexbalance.tuning.robot_goals import (
    derived_ranges,
    mode_fields,
    mode_placed_start,
    robot_goals,
    scaled_scenarios,
)
import numpy as np
import pytest

# a far robot: half LOLA's I_0, first resonance 6.4 Hz (the robot F)
FAR = nominal_parameters().replace(
    mass=42.0, length=0.738, inertia_cog=5.5, resonance_freqs_hz=(6.4, 10.1, 13.2),
    antiresonance_freqs_hz=(7.2, 11.0, 14.3), resonance_damping=(0.02, 0.018, 0.022),
    antiresonance_damping=(0.017, 0.02, 0.025), actuator_time_constant=0.05)


def _parameters(plant, relative_ci=0.001):
    """identify.json ``parameters`` of ``plant`` with ci95 = relative_ci × value."""
    out = {}
    for name in BOX_FIELDS:
        v = getattr(plant, name)
        ci = [relative_ci * x for x in v] if isinstance(v, tuple) else relative_ci * v
        out[name] = {'value': list(v) if isinstance(v, tuple) else v, 'ci95': ci}
    return out


def _interval(box, name, i=0):
    return box.low[name][i], box.high[name][i]


def test_an_identified_field_takes_its_ci95_and_the_floor_below_it():
    params = _parameters(FAR, relative_ci=0.001)
    params['length']['ci95'] = 0.2 * FAR.length  # wider than the floor: the ci95 itself
    box = box_from_identification(params, FAR)
    lo, hi = _interval(box, 'length')
    assert (lo, hi) == pytest.approx((0.8 * FAR.length, 1.2 * FAR.length))
    assert box.source['length'] == ('ci95',)
    f = FAR.resonance_freqs_hz[1]
    floor = MODEL_ERROR_FLOOR['resonance_freqs_hz']
    assert _interval(box, 'resonance_freqs_hz', 1) == pytest.approx((f * (1 - floor),
                                                                     f * (1 + floor)))
    assert box.source['resonance_freqs_hz'] == ('floor',) * 3


def test_a_field_not_identified_is_prior_wide_whether_flagged_or_without_ci95():
    params = _parameters(FAR)
    params['antiresonance_damping']['identified'] = [True, True, False]
    params['mass']['ci95'] = None
    del params['inertia_cog']  # absent: taken from the plant, not identified
    box = box_from_identification(params, FAR)
    d = FAR.antiresonance_damping[2]
    assert _interval(box, 'antiresonance_damping', 2) == pytest.approx(
        (min(PRIOR_DAMPING_RANGE[0], d), max(PRIOR_DAMPING_RANGE[1], d)))
    assert box.source['antiresonance_damping'] == ('floor', 'floor', 'prior')
    for name in ('mass', 'inertia_cog'):
        v = getattr(FAR, name)
        assert _interval(box, name) == pytest.approx((v * (1 - PRIOR_WIDTH),
                                                      v * (1 + PRIOR_WIDTH)))
    # the case: a damping silently taken from LOLA (0.0013) while the truth is 0.025
    params['antiresonance_damping']['value'] = [0.017, 0.02, 0.0013]
    lola_damping = FAR.replace(antiresonance_damping=(0.017, 0.02, 0.0013))
    box = box_from_identification(params, lola_damping)
    assert box.contains(FAR)['antiresonance_damping']


def test_bad_identification_entries_are_refused_with_the_field_named():
    params = _parameters(FAR)
    params['resonance_damping']['ci95'] = [0.001, 0.001]
    with pytest.raises(ValueError, match='resonance_damping'):
        box_from_identification(params, FAR)


def test_the_box_maps_its_centre_to_the_plant_and_its_ends_to_the_intervals():
    box = box_from_identification(_parameters(FAR), FAR)
    assert box.plant(np.zeros(box.dimension)) == FAR
    ends = box.values(np.ones((1, box.dimension)))[0]
    lows = box.values(-np.ones((1, box.dimension)))[0]
    for (name, i), hi, lo in zip(box.coordinates, ends, lows):
        j = 0 if i is None else i
        assert hi == pytest.approx(box.high[name][j]) and lo == pytest.approx(box.low[name][j])
    # scaled far beyond the box, every entry stays positive and the plant stays valid
    far_out = box.plant(-np.ones(box.dimension), scale=30.0)
    assert all(f > 0 for f in far_out.resonance_freqs_hz)
    assert all(fz > fp for fp, fz in zip(far_out.resonance_freqs_hz,
                                         far_out.antiresonance_freqs_hz))


def test_a_plus_minus_v_box_ends_where_the_group_box_does():
    v = 0.2
    params = _parameters(nominal_parameters(), relative_ci=v)
    box = box_from_identification(params, nominal_parameters())
    names = [n for n, _ in box.coordinates]
    frequencies = np.array([n in ('resonance_freqs_hz', 'antiresonance_freqs_hz')
                            for n in names], dtype=float)
    expected = scaled_plant(nominal_parameters(), [1 + v, 1, 1, 1, 1, 1, 1])
    got = box.plant(frequencies)
    assert got.resonance_freqs_hz == pytest.approx(expected.resonance_freqs_hz)
    assert got.antiresonance_freqs_hz == pytest.approx(expected.antiresonance_freqs_hz)
    length = np.array([n == 'length' for n in names], dtype=float)
    assert box.plant(-length).length == pytest.approx(nominal_parameters().length * (1 - v))


def test_the_box_lists_what_autotune_json_promises_and_its_vertices_cover_the_groups():
    box = box_from_identification(_parameters(FAR), FAR)
    data = box.as_dict()
    assert set(data) == set(BOX_FIELDS)
    assert len(data['resonance_freqs_hz']['low']) == 3
    assert isinstance(data['mass']['low'], float)
    vertices = box.vertices()
    assert vertices.shape == (2 ** 8, box.dimension)
    assert len({tuple(v) for v in vertices}) == 2 ** 8
    assert box.contains(FAR) == dict.fromkeys(BOX_FIELDS, True)
    assert not box.contains(FAR.replace(mass=1.2 * FAR.mass))['mass']


def test_the_worst_case_search_runs_on_the_per_field_box():
    box = box_from_identification(_parameters(FAR, relative_ci=0.02), FAR)
    cls = scheme_class('pd_plus')
    loop = box.loop(cls(FAR))
    worst = worst_case_search(loop, draws=20, starts=1, max_evaluations=20)
    assert set(worst.as_dict()['factors']) == set(loop.groups)
    # the worst plant found lies in the box, and its merit is no better than the centre's
    assert all(box.contains(loop.plant(worst.unit)).values())
    assert worst.merit <= loop.merit(np.zeros((1, box.dimension)))[0] + 1e-12


@pytest.mark.parametrize('name', ['pd_notch', 'pd_notch_daf'])
def test_the_derived_notch_range_lets_a_notch_sit_on_every_mode_the_box_allows(name):
    cls = scheme_class(name)
    box = box_from_identification(_parameters(FAR, relative_ci=0.03), FAR)
    goals = derived_ranges(cls, box, load_goals())
    space = ParameterSpace(cls.preset_parameters(cls.default_preset), goals.parameters[name])
    coords = [c for c in space.coordinates if c.field == 'notch_omega']
    assert coords
    for corner in (-np.ones(box.dimension), np.ones(box.dimension)):
        plant = box.plant(corner)
        for w in list(plant.resonance_omegas) + list(plant.antiresonance_omegas):
            assert all(c.lower <= w <= c.upper for c in coords)
    # the scheme's declared range (LOLA's) cannot reach the low end of the far robot's box
    declared = ParameterSpace(cls.preset_parameters(cls.default_preset))
    lowest = [c.lower for c in declared.coordinates if c.field == 'notch_omega'][0]
    assert box.plant(-np.ones(box.dimension)).resonance_omegas[0] < lowest


def test_a_range_the_goals_file_gives_is_kept_and_the_placed_start_is_on_the_modes():
    cls = scheme_class('pd_notch')
    box = box_from_identification(_parameters(FAR), FAR)
    goals = goals_from_dict({'goals': [{'name': 'p', 'measure': 'resonance_peak_1_db',
                                        'minimize': True}],
                             'parameters': {'pd_notch': {'notch_omega': {'bounds': [20, 30]}}}})
    assert derived_ranges(cls, box, goals).parameters['pd_notch']['notch_omega'] == {
        'bounds': [20, 30]}
    start = mode_placed_start(cls, FAR)
    assert start.notch_omega == pytest.approx(tuple(FAR.resonance_omegas))
    assert mode_fields(scheme_class('pd_plus')) == []


def test_the_impulse_gives_the_robot_the_initial_rate_it_gives_lola():
    lola = nominal_parameters()
    spec = impulse_scenario()
    torque = scaled_scenarios(FAR)['impulse_torque_nm']
    width = 0.05  # s, SPEC §3's pulse
    # the rigid body's rate after a short pulse: the angular impulse over I_0
    assert torque * width / FAR.inertia_joint == pytest.approx(
        spec.amplitude * width / lola.inertia_joint)
    assert scaled_scenarios(lola)['impulse_torque_nm'] == pytest.approx(spec.amplitude)
    assert robot_goals(load_goals(), FAR).scenarios == {'impulse_torque_nm': torque}


def test_a_goals_file_that_sets_the_scenarios_is_taken_as_it_is(tmp_path):
    own = tmp_path / 'own.yaml'
    own.write_text('goals:\n  - {name: p, measure: resonance_peak_1_db, minimize: true}\n'
                   'scenarios: {impulse_torque_nm: 100}\n')
    assert robot_goals(load_goals(own), FAR).scenarios == {'impulse_torque_nm': 100.0}
    bad = tmp_path / 'bad.yaml'
    bad.write_text('goals:\n  - {name: p, measure: resonance_peak_1_db, minimize: true}\n'
                   'scenarios: {impulse_width_s: 1}\n')
    with pytest.raises(GoalError, match='scenarios'):
        load_goals(bad)


def test_the_parameter_file_names_the_plant_by_absolute_path(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    cls = scheme_class('pd_notch')
    params = cls.preset_parameters(cls.default_preset)
    text = params_yaml('pd_notch', params, 'a header',
                       {**plant_config_parameters('robot/plant.yaml'), 'plane': 'sagittal'})
    path = tmp_path / 'controller.yaml'
    path.write_text(text)
    section = load_ros_parameters(path, 'controller')
    assert section['plant_config'] == str(tmp_path / 'robot' / 'plant.yaml')
    assert section['plane'] == 'sagittal' and section['scheme'] == 'pd_notch'
    assert scheme_parameters_from_config('pd_notch', path) == params
    assert plant_config_parameters(None) == {}
    assert math.isfinite(section['pd_notch']['k_p'])


def test_a_sagittal_plant_file_gets_the_section_a_sagittal_controller_reads(tmp_path):
    import yaml

    from flexbalance.recording.autotune import write_plane_section

    (tmp_path / 'plant.yaml').write_text('# identified\n' + yaml.safe_dump(
        {'plant': {'ros__parameters': FAR.to_dict()}}))
    write_plane_section(tmp_path, 'frontal')
    with pytest.raises(ValueError):
        load_ros_parameters(tmp_path / 'plant.yaml', 'plant_sagittal')
    write_plane_section(tmp_path, 'sagittal')
    assert load_ros_parameters(tmp_path / 'plant.yaml', 'plant_sagittal') == \
        load_ros_parameters(tmp_path / 'plant.yaml', 'plant')
    assert (tmp_path / 'plant.yaml').read_text().startswith('# identified\n')
