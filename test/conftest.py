"""
Shared pytest fixtures.

``colcon_install`` builds this package once per session with colcon into a temporary
install tree (the way a ROS user does) and returns a :class:`tools.deployed.Install` for
running the installed executables, e.g. the ROS node tests::

    def test_controller_node(colcon_install):
        exe = colcon_install.resolve_executable("controller")   # like `ros2 run`
        proc = subprocess.Popen([str(exe), "--ros-args", ...], env=colcon_install.env)
"""

from __future__ import annotations

import fcntl
import importlib.util
import os
from pathlib import Path

import pytest
from tools import deployed
from tools.deployed import Install
from tools.ros_domain import lease_domain

REPO_ROOT = Path(__file__).resolve().parent.parent
PACKAGE_NAME = 'flexbalance'
COLCON_BUILD_TIMEOUT_S = 600


def colcon_command() -> list:
    """Return the colcon command line prefix; skip the calling test if colcon is missing."""
    if importlib.util.find_spec('colcon_core') is None:
        pytest.skip('colcon is not installed (pip install colcon-common-extensions)')
    return deployed.colcon_command()


@pytest.fixture(scope='session')
def colcon_install(tmp_path_factory) -> Install:
    """
    Build flexbalance with ``colcon build`` once per session into a temporary tree.

    Under pytest-xdist the workers share one build: the first to get here builds it in the
    session's common temporary folder, under a lock the others wait on, and they reuse it.
    """
    colcon_command()  # skips the session's colcon tests if colcon is missing
    if 'PYTEST_XDIST_WORKER' not in os.environ:  # not distributed
        root = tmp_path_factory.mktemp('colcon')
        install = _colcon_build(root)
    else:
        root = tmp_path_factory.getbasetemp().parent / 'colcon'
        root.mkdir(exist_ok=True)
        with open(root / 'build.lock', 'w') as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
            built = root / 'built'
            if built.exists():
                install = deployed.install_from(Path(built.read_text()))
            else:
                install = _colcon_build(root)
                built.write_text(str(install.prefix))
    if not (install.site_packages / PACKAGE_NAME / '__init__.py').is_file():
        missing = install.site_packages / PACKAGE_NAME
        pytest.fail(f'colcon build succeeded but {missing} is missing')
    return install


@pytest.fixture(scope='session', autouse=True)
def one_blas_thread():
    """
    Run the session on one BLAS thread, as the package's own long runs do.

    The package's matrices are at most ~45×45: OpenBLAS threads only spin on them, and on a
    busy machine that spinning made the box and robustness tests several times slower.  The
    nodes the tests start run in processes of their own, unaffected.
    """
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api='blas'):
        yield


@pytest.fixture(scope='session', autouse=True)
def own_result_cache(tmp_path_factory):
    """
    Keep the suite out of the user's result cache (``flexbalance.cache``).

    Each worker, and every process a test starts, reads and writes a cache of its own, so no
    test reads an entry left by an earlier run or by the user's own reports.
    """
    previous = os.environ.get('FLEXBALANCE_CACHE_DIR')
    os.environ['FLEXBALANCE_CACHE_DIR'] = str(tmp_path_factory.mktemp('result_cache'))
    yield
    if previous is None:
        os.environ.pop('FLEXBALANCE_CACHE_DIR', None)
    else:
        os.environ['FLEXBALANCE_CACHE_DIR'] = previous


@pytest.fixture
def harness():
    """Give a test ROS nodes in a context of their own (:class:`ros_harness.Harness`)."""
    from ros_harness import Harness  # imports rclpy: only where a test asks for it

    h = Harness()
    yield h
    h.close()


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


def pytest_collection_modifyitems(items):
    """
    Put the long groups (:data:`LONG_GROUPS`) first, so the last ones to start are short.

    Under xdist the workers then end together; in one process only the order changes.  Within
    a group the modules, and within a module the tests, keep their order.
    """
    first = {group: rank for rank, group in enumerate(LONG_GROUPS)}
    order = {id(item): k for k, item in enumerate(items)}
    items.sort(key=lambda item: (first.get(group_of(item.path.stem), len(first)),
                                 order[id(item)]))


def pytest_xdist_make_scheduler(config, log):
    """
    Give ``--dist loadgroup`` the suite's groups (:func:`group_of`); other modes: xdist's own.

    Each module is a group of its own (its module-scoped fixtures are made once, its ROS domain
    leased once, as with ``--dist loadfile``), except :data:`REAL_TIME_MODULES`, which form one
    group: they run one after another in one worker, never beside each other.  The groups are
    handed out in the collection's order (with ``--no-loadscope-reorder``: long ones first).
    The groups are told by the scheduler, not by ``xdist_group`` marks: pytest-xdist 3.8 names
    a marked test through an attribute pytest 9 no longer reads, so the marks group nothing.
    """
    if config.getvalue('dist') != 'loadgroup':
        return None
    from xdist.scheduler import LoadScopeScheduling

    class SuiteGroups(LoadScopeScheduling):
        def _split_scope(self, nodeid: str) -> str:
            return group_of(Path(nodeid.split('::', 1)[0]).stem)

    return SuiteGroups(config, log)


def group_of(module: str) -> str:
    """Return the group of the test module ``module`` (its file name without .py)."""
    return REAL_TIME_GROUP if module in REAL_TIME_MODULES else module


def _colcon_build(root: Path) -> Install:
    try:
        return deployed.colcon_build(REPO_ROOT, root, COLCON_BUILD_TIMEOUT_S)
    except deployed.DeployedError as exc:
        pytest.fail(str(exc))


# Module name → the domain id it was leased, for every module this session ran.
MODULE_DOMAINS = {}

# The modules whose assertions hold only if they get the cores when they ask: nodes running in
# real time against the wall clock (watchdogs, deadman, late samples, stop times), processes
# killed mid-write and watched, the busy-loop probe.  Under xdist they share one worker
# (pytest_xdist_make_scheduler) and so never run beside each other; beside them runs one
# worker of numerics and lockstep DDS tests, which do not depend on the timing.
REAL_TIME_GROUP = 'real_time'
REAL_TIME_MODULES = frozenset({
    'test_deployed',
    'test_deployed_deadman',
    'test_host_interruptions',
    'test_imu_publishers',
    'test_nothing_lost',
    'test_reliability_input_topics',
    'test_reliability_inputs',
    'test_runner',
})
# The groups that take longest, longest first (the suite's --durations, docs/TESTING.md).
LONG_GROUPS = (
    'test_plant_identification',
    'test_identify_independent',
    REAL_TIME_GROUP,
    'test_autotune',
    'test_trust_closed_loop',
    'test_identify_cli',
    'test_recording_node',
    'test_identify_scenario',
    'test_driver_conformance',
    'test_flake8',
)
