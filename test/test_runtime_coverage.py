"""
The nodes' policy is tested without DDS: the runtime tests alone cover runtime/ almost whole.

The three runtime test files run in a child process under coverage (line coverage of
``flexbalance/runtime/``); no module of rclpy may be imported by them, so what they cover is
reached without a ROS participant.  The bound is the goal of docs/TESTING.md.
"""

import json
import os
from pathlib import Path
import subprocess
import sys

import pytest

ROOT = Path(__file__).resolve().parent.parent
RUNTIME_TESTS = sorted(
    str(p) for p in (ROOT / 'test').glob('test_runtime_*.py') if p != Path(__file__)
)
MIN_COVERAGE = 0.90  # line coverage of each module below
COVERED = ('controller.py', 'plant_loop.py', 'metrics.py')
CHILD = """
import json, sys
import coverage, pytest
cov = coverage.Coverage(source=['flexbalance.runtime'], data_file=None)
cov.start()
code = pytest.main(['-q', '-p', 'no:cacheprovider', *sys.argv[2:]])
cov.stop()
lines = {}
for path in cov.get_data().measured_files():
    _, statements, _, missing, _ = cov.analysis2(path)
    lines[path] = [len(statements), len(missing)]
rclpy = sorted(m for m in sys.modules if m == 'rclpy' or m.startswith('rclpy.'))
with open(sys.argv[1], 'w') as out:
    json.dump({'code': int(code), 'lines': lines, 'rclpy': rclpy}, out)
"""


def test_runtime_tests_cover_the_policy_without_dds(tmp_path):
    pytest.importorskip('coverage')
    result = tmp_path / 'coverage.json'
    path = os.pathsep.join([str(ROOT), os.environ.get('PYTHONPATH', '')])
    env = dict(os.environ, PYTHONPATH=path)
    subprocess.run(
        [sys.executable, '-c', CHILD, str(result), *RUNTIME_TESTS],
        cwd=ROOT, env=env, check=True, capture_output=True, timeout=600,
    )
    found = json.loads(result.read_text())
    assert found['code'] == 0, 'the runtime tests failed'
    assert found['rclpy'] == [], f'the runtime tests imported {found["rclpy"]}'
    share = {
        Path(path).name: 1.0 - missing / statements
        for path, (statements, missing) in found['lines'].items() if statements
    }
    low = {name: share.get(name, 0.0) for name in COVERED if share.get(name, 0.0) < MIN_COVERAGE}
    assert low == {}, f'line coverage below {MIN_COVERAGE:.0%}: {low}'
