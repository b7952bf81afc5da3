"""
The generated parameter files and tables are what the declarations make of them.

config/plant.yaml, config/plant_node.yaml, config/controller.yaml, config/metrics.yaml and the
parameter tables of docs/MODEL.md and docs/NODES.md are written by tools/parameter_files.py
(``make config``) from the ``param()`` fields the nodes declare their parameters from; a file
edited by hand, or a declaration changed without ``make config``, fails here.
"""

import pytest

pytest.importorskip('rclpy')

from flexbalance.model.parameters import load_ros_parameters  # noqa: E402, I100
from tools import parameter_files  # noqa: E402


@pytest.fixture(scope='module')
def configs():
    return parameter_files.config_files()


def _flat(mapping, prefix=''):
    out = {}
    for key, value in mapping.items():
        if isinstance(value, dict):
            out.update(_flat(value, f'{prefix}{key}.'))
        else:
            out[f'{prefix}{key}'] = value
    return out


def test_every_generated_file_is_up_to_date(configs):
    stale = [
        str(path.relative_to(parameter_files.REPO))
        for path, text in parameter_files.files(configs).items()
        if path.read_text() != text
    ]
    assert stale == [], f'{stale} differ from their declarations: run make config'


@pytest.mark.parametrize(
    'name', ['plant.yaml', 'plant_node.yaml', 'controller.yaml', 'metrics.yaml']
)
def test_a_file_reads_back_every_declared_default_with_its_type(configs, name):
    _, node, declarations, shipped, _ = configs[name]
    values = _flat(load_ros_parameters(parameter_files.REPO / 'config' / name, node))
    assert sorted(values) == sorted(n for n, _, _ in declarations)
    for ros_name, value, _ in declarations:
        expected = shipped[ros_name][0] if ros_name in shipped else value
        got = values[ros_name]
        assert got == expected and type(got) is type(expected), ros_name
