"""
Each test module runs on a ROS 2 domain id of its own, held against every other process.

Two suites on one machine (a developer's and CI's) must never hear each other's nodes.
"""

import os
import subprocess
import sys

from conftest import MODULE_DOMAINS, REPO_ROOT
from tools.ros_domain import lease_domain

HOLD_CHECK = (
    'import fcntl, os, sys; from tools.ros_domain import LOCK_DIR; '
    "fd = os.open(LOCK_DIR / f'{sys.argv[1]}.lock', os.O_RDWR); "
    'fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)'
)


def test_this_module_has_its_own_domain_in_the_environment(ros_domain):
    assert os.environ['ROS_DOMAIN_ID'] == str(ros_domain)
    assert MODULE_DOMAINS[__name__] == ros_domain


def test_modules_of_this_session_never_shared_a_domain():
    # conftest and this module at least; the whole suite when run together
    assert len(set(MODULE_DOMAINS.values())) == len(MODULE_DOMAINS)


def test_a_held_domain_is_refused_to_another_lease_and_another_process(ros_domain):
    with lease_domain() as other:
        assert other.domain_id != ros_domain
    result = subprocess.run(
        [sys.executable, '-c', HOLD_CHECK, str(ros_domain)],
        capture_output=True,
        text=True,
        cwd=REPO_ROOT,  # tools/ is importable from the source checkout only
    )
    assert result.returncode != 0 and 'BlockingIOError' in result.stderr
