"""
Shared pytest fixtures.

``colcon_install`` builds this package once per session with colcon into a temporary
install tree (the way a ROS user does) and returns a :class:`ColconInstall` for running the
installed executables, e.g. the ROS node tests::

    def test_controller_node(colcon_install):
        exe = colcon_install.resolve_executable("controller")   # like `ros2 run`
        proc = subprocess.Popen([str(exe), "--ros-args", ...], env=colcon_install.env)
"""

from __future__ import annotations

from dataclasses import dataclass
import importlib.util
import os
from pathlib import Path
import sys
from unittest import mock

from flexbalance.testing import deployed
from flexbalance.testing.deployed import colcon_environment  # noqa: F401 (test_packaging)
from flexbalance.testing.ros_domain import lease_domain
import pytest

REPO_ROOT = Path(__file__).resolve().parent.parent
PACKAGE_NAME = 'flexbalance'
COLCON_BUILD_TIMEOUT_S = 600


def colcon_command() -> list:
    """Return the colcon command line prefix; skip the calling test if colcon is missing."""
    if importlib.util.find_spec('colcon_core') is None:
        pytest.skip('colcon is not installed (pip install colcon-common-extensions)')
    return deployed.colcon_command()


@dataclass(frozen=True)
class ColconInstall:
    """
    A colcon install tree of flexbalance (isolated layout).

    Attributes
    ----------
    install_base : Path
        The ``--install-base`` directory.
    prefix : Path
        The package's install prefix ``<install_base>/flexbalance`` (what
        ``ament_index_python.get_package_prefix('flexbalance')`` returns).
    site_packages : Path
        The install tree's ``lib/pythonX.Y/site-packages``.
    env : dict
        Environment for running installed executables: ``AMENT_PREFIX_PATH`` and
        ``PYTHONPATH`` start with the install tree and the source checkout is removed from
        ``PYTHONPATH``, so the *installed* code runs.

    """

    install_base: Path
    prefix: Path
    site_packages: Path
    env: dict

    def resolve_executable(self, name: str) -> Path:
        """
        Find executable ``name`` of flexbalance the way ``ros2 run flexbalance <name>`` does.

        Package prefix from the ament index (``AMENT_PREFIX_PATH`` of :attr:`env`), then
        ``<prefix>/lib/flexbalance/<name>``, which must be executable.
        """
        ament_packages = pytest.importorskip(
            'ament_index_python.packages', reason='ament_index_python (ROS 2) is not installed'
        )
        # ament_index_python reads AMENT_PREFIX_PATH at call time.
        with mock.patch.dict(os.environ, {'AMENT_PREFIX_PATH': self.env['AMENT_PREFIX_PATH']}):
            prefix = Path(ament_packages.get_package_prefix(PACKAGE_NAME))
        path = prefix / 'lib' / PACKAGE_NAME / name
        if not (path.is_file() and os.access(path, os.X_OK)):
            raise FileNotFoundError(f'no executable {name!r} in {path.parent}')
        return path


def _python_path_without_source(site_packages: Path) -> str:
    kept = [
        p
        for p in os.environ.get('PYTHONPATH', '').split(os.pathsep)
        if p and Path(p).resolve() != REPO_ROOT
    ]
    return os.pathsep.join([str(site_packages)] + kept)


@pytest.fixture(scope='session')
def colcon_install(tmp_path_factory) -> ColconInstall:
    """Build flexbalance with ``colcon build`` once per session into a temporary tree."""
    colcon_command()  # skips the session's colcon tests if colcon is missing
    root = tmp_path_factory.mktemp('colcon')
    install_base = root / 'install'
    try:
        deployed.colcon_build(REPO_ROOT, root, COLCON_BUILD_TIMEOUT_S)
    except deployed.DeployedError as exc:
        pytest.fail(str(exc))
    prefix = install_base / PACKAGE_NAME
    python_dir = f'python{sys.version_info.major}.{sys.version_info.minor}'
    site_packages = prefix / 'lib' / python_dir / 'site-packages'
    if not (site_packages / PACKAGE_NAME / '__init__.py').is_file():
        pytest.fail(f'colcon build succeeded but {site_packages / PACKAGE_NAME} is missing')
    env = os.environ.copy()
    env.pop('ROS_DOMAIN_ID', None)  # each test module's own domain is added where a node runs
    env['AMENT_PREFIX_PATH'] = os.pathsep.join(
        [str(prefix)] + [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    )
    env['PYTHONPATH'] = _python_path_without_source(site_packages)
    return ColconInstall(
        install_base=install_base, prefix=prefix, site_packages=site_packages, env=env
    )


@pytest.fixture(scope='module', autouse=True)
def ros_domain(request):
    """
    Give each test module a ROS 2 domain id no other module or process on this machine holds.

    Set in ``ROS_DOMAIN_ID`` before the module's first test (rcl reads it at each context
    init), restored after its last, so two suites on one machine never hear each other.
    """
    previous = os.environ.get('ROS_DOMAIN_ID')
    with lease_domain(avoid=set(MODULE_DOMAINS.values())) as lease:
        os.environ['ROS_DOMAIN_ID'] = str(lease.domain_id)
        MODULE_DOMAINS[request.module.__name__] = lease.domain_id
        yield lease.domain_id
    if previous is None:
        os.environ.pop('ROS_DOMAIN_ID', None)
    else:
        os.environ['ROS_DOMAIN_ID'] = previous


# Module name → the domain id it was leased, for every module this session ran.
MODULE_DOMAINS = {}
