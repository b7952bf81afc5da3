"""
``flexbalance autotune`` end to end, on a bag of the far robot F that the package did not make.

The recording comes from the independent robot model (``test/independent_robot.py``: its own
nonlinear model, integrator, IMU and bag writer).  What autotune wrote is judged on F's true
parameters, not on the identified model: the box holds the truth, the recommended controller,
designed on the identified plant as the node designs it from ``controller.yaml``, is stable on
the true robot, and its first-mode peak there is within its own worst-over-the-box prediction;
every default autotune calls safe is stable on the truth.  One scheme, a small search budget.
"""

import json
import math

from flexbalance.cli import main
from flexbalance.model.parameters import load_ros_parameters, PlantParameters
from flexbalance.schemes import scheme_parameters_from_config
from flexbalance.schemes.registry import scheme_class
from flexbalance.tuning.joint import box_measures
from flexbalance.tuning.plant_box import BOX_FIELDS, box_from_identification
import independent_robot as robot
import pytest

PEAK_TOLERANCE_DB = 0.5  # the allowance over the worst-over-the-box prediction


@pytest.fixture(scope='module')
def far_bag(tmp_path_factory):
    rec = robot.record(robot.ROBOT_F)  # 60 s of multisine, as docs/IDENTIFY.md records
    return robot.write_bag(rec, tmp_path_factory.mktemp('far') / 'bag')


@pytest.fixture(scope='module')
def autotuned(far_bag, tmp_path_factory):
    root = tmp_path_factory.mktemp('autotune')
    goals = root / 'goals.yaml'
    goals.write_text('extends: ' + str(_default_goals()) + '\n'
                     'search: {global_evaluations: 120, local_evaluations: 40}\n')
    out = root / 'out'
    code = main(['autotune', str(far_bag), '--out', str(out), '--schemes', 'pd_notch',
                 '--fast', '--quiet', '--goals', str(goals)])
    return code, out, json.loads((out / 'autotune.json').read_text())


def _default_goals():
    from flexbalance.tuning.goals import default_goals_path

    return default_goals_path()


def test_autotune_writes_a_deployable_controller_and_its_account(autotuned):
    code, out, data = autotuned
    assert code in (0, 3) and (code == 0) == data['verified']
    for name in ('controller.yaml', 'plant.yaml', 'identify.json', 'autotune.md', 'box.png',
                 'response.png', 'schemes.png', 'identify.png'):
        assert (out / name).is_file(), name
    section = load_ros_parameters(out / 'controller.yaml', 'controller')
    assert section['scheme'] == data['scheme'] == 'pd_notch'
    assert section['plant_config'] == str((out / 'plant.yaml').resolve())
    assert set(data['box']) == set(BOX_FIELDS)
    for key in ('settling_time_s', 'overshoot_pct', 'worst_peak_1_db'):
        assert math.isfinite(data['predicted'][key])
    assert all('met' in g for g in data['goals'])
    assert set(data['defaults']) >= {'pd_notch', 'roo_pd'}
    # the impulse is sized for the identified robot's I_0: SPEC's initial rate on LOLA
    torque = data['scenarios']['impulse_torque_nm']
    identified = PlantParameters.from_yaml(out / 'plant.yaml')
    assert torque / identified.inertia_joint == pytest.approx(280.0 / robot.Robot(
    ).inertia_joint)
    if code == 3:
        assert data['violated_goals']


def test_the_box_holds_the_true_robot(autotuned):
    _, out, _ = autotuned
    identified = json.loads((out / 'identify.json').read_text())
    plant = PlantParameters.from_yaml(out / 'plant.yaml')
    box = box_from_identification(identified['parameters'], plant)
    truth = robot.ROBOT_F.plant_parameters()
    assert box.contains(truth) == dict.fromkeys(BOX_FIELDS, True)


def test_the_controller_on_the_true_robot_is_stable_and_within_its_prediction(autotuned):
    _, out, data = autotuned
    plant = PlantParameters.from_yaml(out / 'plant.yaml')  # the node designs for this file
    truth = robot.ROBOT_F.plant_parameters()
    cls = scheme_class(data['scheme'])
    scheme = cls(plant, scheme_parameters_from_config(data['scheme'], out / 'controller.yaml'))
    on_truth = box_measures(scheme.linear_form(), [truth])
    assert on_truth['spectral_radius'][0] < 1.0
    assert on_truth['resonance_peak_1_db'][0] <= (data['predicted']['worst_peak_1_db']
                                                  + PEAK_TOLERANCE_DB)
    for name, default in data['defaults'].items():
        if not default['safe']:
            continue  # autotune says it is not safe here: it is not recommended
        c = scheme_class(name)
        designed = c(plant, c.preset_parameters(default['preset']))
        rho = box_measures(designed.linear_form(), [truth], peaks=False)['spectral_radius']
        assert rho[0] < 1.0, name


def test_a_recording_that_cannot_be_identified_is_refused_before_any_tuning(tmp_path, capsys):
    rec = robot.record(robot.ROBOT_F, excitation=robot.ExcitationSignal(duration_s=5.0),
                       lead_s=0.5, tail_s=0.2)
    bag = robot.write_bag(rec, tmp_path / 'short')
    code = main(['autotune', str(bag), '--out', str(tmp_path / 'out'), '--quiet'])
    assert code == 2
    assert 'too short' in capsys.readouterr().err
    assert not (tmp_path / 'out' / 'controller.yaml').exists()
