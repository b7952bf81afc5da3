"""The import graph of flexbalance: every import points down the layers, and none is a cycle."""

import ast
import graphlib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
# The layers, lowest first: a module imports only from its own layer and the layers below.
LAYERS = [
    'errors',
    'model',
    'topics',
    'imu_frames',
    'design',
    'estimation',
    'schemes',
    'stamps',
    'safety_checks',
    'safety',
    'simulation',
    'analysis',
    'report',
    'recording',
    'tuning',
    'runtime',
    'nodes',
    'demo',
    'cli',
]


def import_graph():
    """Return ``{module: {flexbalance modules it imports}}``, imports inside functions too."""
    files = sorted((ROOT / 'flexbalance').rglob('*.py'))
    paths = {'.'.join(p.relative_to(ROOT).with_suffix('').parts): p for p in files}
    paths = {m.removesuffix('.__init__'): p for m, p in paths.items()}
    graph = {}
    for module, path in paths.items():
        package = (module if path.name == '__init__.py' else module.rpartition('.')[0]).split('.')
        found = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                found |= {alias.name for alias in node.names}
            elif isinstance(node, ast.ImportFrom):
                base = package[: len(package) + 1 - node.level] if node.level else []
                base = '.'.join(base + ([node.module] if node.module else []))
                found |= {f'{base}.{a.name}' if f'{base}.{a.name}' in paths else base
                          for a in node.names}
        graph[module] = {m for m in found if m in paths} - {module, 'flexbalance'}
    return graph


def layer(module):
    return module.split('.')[1] if '.' in module else None


def test_every_import_points_down_the_layers():
    graph = import_graph()
    assert [m for m in graph if m != 'flexbalance' and layer(m) not in LAYERS] == []
    rank = {m: LAYERS.index(layer(m)) for m in graph if m != 'flexbalance'}
    upward = [f'{m} -> {i}' for m in rank for i in sorted(graph[m]) if rank[i] > rank[m]]
    assert upward == []


def test_no_import_cycles():
    graphlib.TopologicalSorter(import_graph()).prepare()  # CycleError names the cycle
