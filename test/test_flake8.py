"""The code passes flake8 with the ament settings (as every ROS 2 Python package checks)."""

from pathlib import Path
import subprocess
import sys

import pytest

REPO = Path(__file__).resolve().parent.parent
CHECKED = ['flexbalance', 'test', 'benchmarks', 'tools', 'setup.py']
# ament_flake8 in a fresh interpreter: its worker processes are forked, and a fork of this test
# process (rclpy contexts, DDS threads of earlier tests) is no safe place to run them
RUN = (
    'import sys; from ament_flake8.main import main_with_errors; '
    'rc, errors = main_with_errors(argv=sys.argv[1:]); print("\\n".join(errors)); sys.exit(rc)'
)


@pytest.mark.flake8
@pytest.mark.linter
def test_flake8():
    run = subprocess.run(
        [sys.executable, '-c', RUN, *(str(REPO / path) for path in CHECKED)],
        capture_output=True, text=True, timeout=600, cwd=REPO,
    )
    errors = [line for line in run.stdout.splitlines() if line.strip()]
    assert run.returncode == 0, (
        f'Found {len(errors)} code style errors / warnings:\n' + '\n'.join(errors) + run.stderr
    )
