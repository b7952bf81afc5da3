"""
Packaging: colcon sees an ament_python package.

And a colcon install tree is usable the way ``ros2 run`` uses it (ament index →
``<prefix>/lib/flexbalance/<exe>``, share files, config).

The build happens once per session in the ``colcon_install`` fixture (test/conftest.py).
"""

from __future__ import annotations

import os
from pathlib import Path
import subprocess
import sys

from conftest import colcon_command, PACKAGE_NAME, REPO_ROOT
import pytest
from tools.deployed import colcon_environment

EXECUTABLES = ('flexbalance', 'plant', 'controller', 'metrics', 'sim')
# console script -> module (must agree with setup.py's entry_points)
ENTRY_POINT_MODULES = {
    'flexbalance': 'flexbalance.cli',
    'plant': 'flexbalance.nodes.plant_node',
    'controller': 'flexbalance.nodes.controller_node',
    'metrics': 'flexbalance.nodes.metrics_node',
    'sim': 'flexbalance.nodes.sim',
}


def _source_module_exists(module: str) -> bool:
    path = REPO_ROOT.joinpath(*module.split('.'))
    return path.with_suffix('.py').is_file() or (path / '__init__.py').is_file()


def _run(args, env, cwd, timeout=120):
    return subprocess.run(
        [str(a) for a in args],
        env=env,
        cwd=cwd,
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_colcon_lists_flexbalance_as_ament_python(tmp_path):
    # If catkin_pkg rejected package.xml, colcon would silently report (python) instead.
    result = _run(
        colcon_command() + ['--log-base', tmp_path / 'log', 'list'],
        env=colcon_environment(tmp_path / 'colcon_home'),
        cwd=REPO_ROOT,
    )
    assert result.returncode == 0, result.stderr
    rows = [line.split('\t') for line in result.stdout.splitlines() if line.strip()]
    ours = [row for row in rows if row[0] == PACKAGE_NAME]
    assert ours == [[PACKAGE_NAME, '.', '(ros.ament_python)']], result.stdout


def test_package_xml_is_valid_and_versions_agree(colcon_install):
    catkin_package = pytest.importorskip('catkin_pkg.package')
    import flexbalance

    package = catkin_package.parse_package(str(REPO_ROOT / 'package.xml'))
    package.validate()
    assert package.package_format == 3
    assert package.name == PACKAGE_NAME
    assert package.get_build_type() == 'ament_python'
    assert package.licenses == ['Apache-2.0']
    exec_depends = {dep.name for dep in package.exec_depends}
    assert {
        'rclpy',
        'sensor_msgs',
        'geometry_msgs',
        'std_msgs',
        'diagnostic_msgs',
        'rosgraph_msgs',
    } <= exec_depends
    # One version everywhere: package.xml, the module, and what setup.py installed.
    egg_info = list(colcon_install.site_packages.glob(f'{PACKAGE_NAME}-*.egg-info'))
    assert len(egg_info) == 1, egg_info
    pkg_info = (egg_info[0] / 'PKG-INFO').read_text().splitlines()
    installed_version = next(
        line.split(':', 1)[1].strip() for line in pkg_info if line.startswith('Version:')
    )
    assert package.version == flexbalance.__version__ == installed_version


def test_ament_index_resolves_installed_executables_like_ros2_run(colcon_install, monkeypatch):
    ament_packages = pytest.importorskip(
        'ament_index_python.packages', reason='ament_index_python (ROS 2) is not installed'
    )
    # ament_index_python reads AMENT_PREFIX_PATH at call time.
    monkeypatch.setenv('AMENT_PREFIX_PATH', colcon_install.env['AMENT_PREFIX_PATH'])
    assert Path(ament_packages.get_packages_with_prefixes()[PACKAGE_NAME]) == colcon_install.prefix
    prefix = Path(ament_packages.get_package_prefix(PACKAGE_NAME))
    assert prefix == colcon_install.prefix

    lib_dir = prefix / 'lib' / PACKAGE_NAME
    for name in EXECUTABLES:
        exe = lib_dir / name
        assert exe.is_file(), f'{exe} missing (setup.cfg install_scripts?)'
        assert os.access(exe, os.X_OK), f'{exe} is not executable'
        assert colcon_install.resolve_executable(name) == exe
    # Scripts in bin/ would mean setup.cfg's install_scripts was ignored: ros2 run misses them.
    assert not (prefix / 'bin').exists()

    share = Path(ament_packages.get_package_share_directory(PACKAGE_NAME))
    assert share == prefix / 'share' / PACKAGE_NAME
    assert (share / 'package.xml').read_bytes() == (REPO_ROOT / 'package.xml').read_bytes()
    source_configs = sorted(p.name for p in (REPO_ROOT / 'config').glob('*.yaml'))
    assert 'plant.yaml' in source_configs
    assert sorted(p.name for p in (share / 'config').glob('*.yaml')) == source_configs
    for name in source_configs:
        assert (share / 'config' / name).read_bytes() == (REPO_ROOT / 'config' / name).read_bytes()


def test_install_holds_the_product_and_no_development_tools(colcon_install):
    site = colcon_install.site_packages
    egg_info = next(site.glob(f'{PACKAGE_NAME}-*.egg-info'))
    assert (egg_info / 'top_level.txt').read_text().split() == [PACKAGE_NAME]
    # the deployed-shape harness, the domain leases and the one-off studies live in tools/
    assert (REPO_ROOT / 'tools' / 'deployed.py').is_file()
    for path in ('tools', 'benchmarks', 'test'):
        assert not (site / path).exists(), f'{path}/ was installed'
    installed = {p.relative_to(site).as_posix() for p in (site / PACKAGE_NAME).rglob('*.py')}
    assert f'{PACKAGE_NAME}/nodes/controller_node.py' in installed
    unwanted = [p for p in installed if p.startswith(f'{PACKAGE_NAME}/testing/')
                or p.endswith(('/deployed.py', '/ros_domain.py', '/imu_rates.py'))]
    assert not unwanted, unwanted


def test_installed_package_finds_its_config_without_sourcing(colcon_install, tmp_path):
    # Plain PYTHONPATH to the install tree, no AMENT_PREFIX_PATH: the config must still be the
    # installed share/flexbalance/config, not the source checkout.
    env = dict(colcon_install.env)
    env.pop('AMENT_PREFIX_PATH')
    result = _run(
        [
            sys.executable,
            '-c',
            'import flexbalance, flexbalance.model as m; '
            'print(flexbalance.__file__); print(m.default_config_dir())',
        ],
        env=env,
        cwd=tmp_path,
    )
    assert result.returncode == 0, result.stderr
    module_file, config_dir = result.stdout.split()[-2:]
    assert Path(module_file).parent == colcon_install.site_packages / PACKAGE_NAME
    assert Path(config_dir) == colcon_install.prefix / 'share' / PACKAGE_NAME / 'config'


def test_installed_entry_point_modules_import(colcon_install, tmp_path):
    missing = [m for m in ENTRY_POINT_MODULES.values() if not _source_module_exists(m)]
    present = {name: m for name, m in ENTRY_POINT_MODULES.items() if m not in missing}
    if present:
        # Every entry point whose source exists must be installed (nodes/ needs __init__.py for
        # find_packages) and expose main().
        code = '; '.join(
            ['import importlib']
            + [
                f'assert callable(importlib.import_module({m!r}).main), {m!r}'
                for m in present.values()
            ]
        )
        result = _run([sys.executable, '-c', code], env=colcon_install.env, cwd=tmp_path)
        assert result.returncode == 0, result.stderr[-3000:]
    if missing:
        pytest.skip(f'entry-point modules not written yet: {", ".join(missing)}')


def test_installed_flexbalance_help_exits_zero(colcon_install, tmp_path):
    if not _source_module_exists('flexbalance.cli'):
        pytest.skip('the module flexbalance.cli does not exist yet')
    exe = colcon_install.resolve_executable('flexbalance')
    result = _run([exe, '--help'], env=colcon_install.env, cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    assert 'usage' in result.stdout.lower()


def _shipped_presets():
    root = REPO_ROOT / 'flexbalance' / 'schemes' / 'presets'
    return root, sorted(p.relative_to(root) for p in root.glob('*/*') if p.is_file())


def test_colcon_install_ships_the_tuner_presets_the_schemes_load(colcon_install, tmp_path):
    root, files = _shipped_presets()
    assert any(f.suffix == '.yaml' for f in files)
    installed = colcon_install.site_packages / PACKAGE_NAME / 'schemes' / 'presets'
    for f in files:
        assert (installed / f).read_bytes() == (root / f).read_bytes(), f
    code = ('from flexbalance.schemes import scheme_class, scheme_names; '
            'from flexbalance.schemes.shipped import PRESETS_DIR; print(PRESETS_DIR); '
            "print(sum('robust' in scheme_class(n).presets for n in scheme_names()))")
    result = _run([sys.executable, '-c', code], env=colcon_install.env, cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    presets_dir, count = result.stdout.split()[-2:]
    assert Path(presets_dir) == installed
    assert int(count) == len({f.parts[0] for f in files if f.suffix == '.yaml'})


def test_setuptools_build_ships_the_tuner_presets(tmp_path):
    # what `pip install .` puts into its wheel is setuptools' build_py tree
    root, files = _shipped_presets()
    result = _run([sys.executable, 'setup.py', '-q', 'build', '--build-base', tmp_path / 'build'],
                  env=dict(os.environ), cwd=REPO_ROOT, timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
    (lib,) = (tmp_path / 'build').glob('lib*')
    for f in files:
        assert (lib / 'flexbalance' / 'schemes' / 'presets' / f).read_bytes() == (
            root / f).read_bytes(), f
