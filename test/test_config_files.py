"""
The shipped parameter files load into the real nodes exactly as `--params-file` gives them.

ROS rejects an integer for a double parameter, and the nodes reject unknown keys, so a single
mistyped value in config/*.yaml would stop `ros2 run flexbalance controller --ros-args
--params-file config/controller.yaml` at start.  Each node is built in a private context with
the files as command-line arguments.
"""


import pytest

rclpy = pytest.importorskip('rclpy')

from flexbalance.model.parameters import (  # noqa: E402, I100
    default_config_dir,
    load_ros_parameters,
)
from flexbalance.schemes import scheme_names, scheme_parameters_from_config  # noqa: E402
from rclpy.context import Context  # noqa: E402

CONFIG = default_config_dir()


def _build(node_cls, files):
    ctx = Context()
    args = ['--ros-args']
    for f in files:
        args += ['--params-file', str(CONFIG / f)]
    rclpy.init(args=args, context=ctx)
    try:
        node = node_cls(context=ctx)
        try:
            return {name: p.value for name, p in node._parameters.items()}
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


def test_controller_loads_controller_yaml_with_every_scheme_section():
    from flexbalance.nodes.controller_node import ControllerNode

    values = _build(ControllerNode, ['controller.yaml'])
    file_values = load_ros_parameters(CONFIG / 'controller.yaml', 'controller')
    assert values['scheme'] == file_values['scheme']
    for name in scheme_names():
        if name not in file_values:
            continue
        params = scheme_parameters_from_config(name)
        for key, expected in params.to_dict().items():
            got = values[f'{name}.{key}']
            got = list(got) if isinstance(expected, list) else got
            assert got == pytest.approx(expected), f'{name}.{key}'


def test_plant_loads_plant_and_node_yaml():
    from flexbalance.nodes.plant_node import PlantNode

    values = _build(PlantNode, ['plant.yaml', 'plant_node.yaml'])
    assert values['mass'] == pytest.approx(60.885)
    assert list(values['resonance_freqs_hz']) == pytest.approx([9.8, 13.8, 15.7])


def test_metrics_loads_metrics_yaml(tmp_path, monkeypatch):
    from flexbalance.nodes.metrics_node import MetricsNode

    monkeypatch.chdir(tmp_path)  # the file's csv_file is relative: keep it out of the checkout
    values = _build(MetricsNode, ['metrics.yaml'])
    assert (
        values['scenario'] == load_ros_parameters(CONFIG / 'metrics.yaml', 'metrics')['scenario']
    )


@pytest.mark.parametrize('section', ['controller', 'plant', 'metrics'])
def test_realtime_yaml_gives_every_node_its_process_settings(section, tmp_path, monkeypatch):
    import importlib

    from flexbalance.nodes.process_control import RealtimeSettings
    from flexbalance.nodes.runner import declare_process_parameters, process_settings
    import yaml

    monkeypatch.chdir(tmp_path)  # the metrics node's default bag goes to the working directory
    module = importlib.import_module(f'flexbalance.nodes.{section}_node')
    node_cls = {'controller': 'ControllerNode', 'plant': 'PlantNode', 'metrics': 'MetricsNode'}
    expected = yaml.safe_load((CONFIG / 'realtime.yaml').read_text())[section]
    expected = expected['ros__parameters']['realtime']
    ctx = Context()
    rclpy.init(args=['--ros-args', '--params-file', str(CONFIG / 'realtime.yaml')], context=ctx)
    try:
        node = getattr(module, node_cls[section])(context=ctx)
        try:
            declare_process_parameters(node)
            settings = process_settings(node)
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
    assert settings.realtime == RealtimeSettings(
        priority=expected['priority'],
        cpu_affinity=tuple(expected['cpu_affinity']),
        lock_memory=expected['lock_memory'],
    )


def test_a_file_tuned_for_another_robot_deploys_with_that_robot_s_plant(tmp_path, monkeypatch):
    # the YAML `flexbalance tune --plant-config` and `autotune` write, started from elsewhere
    import yaml

    from flexbalance.model import nominal_parameters
    from flexbalance.nodes.controller_node import ControllerNode
    from flexbalance.schemes.registry import scheme_class
    from flexbalance.tuning.output import params_yaml, plant_config_parameters

    robot = nominal_parameters().replace(mass=42.0, length=0.738, inertia_cog=5.5)
    (tmp_path / 'robot').mkdir()
    plant_file = tmp_path / 'robot' / 'plant.yaml'
    plant_file.write_text(yaml.safe_dump({'plant': {'ros__parameters': robot.to_dict()}}))
    cls = scheme_class('pd_notch')
    params = cls.preset_parameters(cls.default_preset).replace(k_p=1500.0)
    monkeypatch.chdir(tmp_path / 'robot')
    text = params_yaml('pd_notch', params, '', plant_config_parameters('plant.yaml'))
    (tmp_path / 'controller.yaml').write_text(text)
    elsewhere = tmp_path / 'elsewhere'
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    ctx = Context()
    rclpy.init(args=['--ros-args', '--params-file', str(tmp_path / 'controller.yaml')],
               context=ctx)
    try:
        node = ControllerNode(context=ctx)
        try:
            assert node.plant.mass == robot.mass and node.plant.length == robot.length
            scheme = node.safe.scheme
            assert scheme.name == 'pd_notch' and scheme.params.k_p == 1500.0
            # the gravity term is the robot's m g l, not LOLA's
            assert scheme.plant.gravity_torque_gain == pytest.approx(
                robot.mass * robot.gravity * robot.length)
            assert scheme.plant.gravity_torque_gain < 0.6 * nominal_parameters(
            ).gravity_torque_gain
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
