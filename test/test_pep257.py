"""The docstrings pass pep257 with the ament convention (as every ROS 2 Python package checks)."""

from pathlib import Path

from ament_pep257.main import main
import pytest

REPO = Path(__file__).resolve().parent.parent
CHECKED = ['flexbalance', 'test', 'benchmarks', 'tools', 'setup.py']


@pytest.mark.linter
@pytest.mark.pep257
def test_pep257():
    rc = main(argv=[str(REPO / path) for path in CHECKED])
    assert rc == 0, 'Found code style errors / warnings'
