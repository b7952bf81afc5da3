"""
The import graph of flexbalance: every import points down the tiers, no cycle, a short stack.

A *unit* is a top-level module or subpackage of flexbalance.  The layer order is stated here
and only here, as tiers, lowest first.  A unit imports only from lower tiers; units of one
tier are independent of each other (no import between tier-mates), so a tier is a set of
units that could be built in any order.  The longest chain of imports between units is
bounded, so the stack stays as short as the design, and so is the number of tiers; modules,
functions and node files are short enough to read whole.
"""

import ast
import functools
import graphlib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TIERS = [
    ['errors', 'files', 'topics', 'units'],  # the bottom: no flexbalance imports
    ['model', 'imu', 'estimation', 'cache'],
    ['safety', 'schemes'],
    ['simulation'],
    ['analysis'],
    ['report', 'tuning'],
    ['recording'],
    ['runtime'],
    ['nodes'],
    ['demo'],
    ['cli'],
]
MAX_TIERS = 11  # floors of the house: a new unit joins a floor before it adds one
MAX_CHAIN = 10  # units in the longest import chain, both ends counted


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


def unit(module):
    """Return the top-level unit of a module (``flexbalance.safety.checks`` → ``safety``)."""
    return module.split('.')[1] if '.' in module else None


def unit_graph():
    """Return ``{unit: {units it imports}}`` (imports inside a unit left out)."""
    units = {}
    for module, deps in import_graph().items():
        if module == 'flexbalance':
            continue
        units.setdefault(unit(module), set()).update({unit(d) for d in deps} - {unit(module)})
    return units


def longest_chain(units):
    """Return the longest import chain of units, as a list from the importer down."""
    @functools.lru_cache(maxsize=None)
    def down(u):
        return max(([u] + down(d) for d in units.get(u, ())), key=len, default=[u])
    return max((down(u) for u in units), key=len)


def test_every_unit_has_a_tier():
    tiered = [u for tier in TIERS for u in tier]
    assert len(tiered) == len(set(tiered)), 'a unit is in two tiers'
    unknown = sorted(set(unit_graph()) - set(tiered))
    assert unknown == [], f'units without a tier (add them to TIERS): {unknown}'


def test_the_house_has_few_floors():
    assert len(TIERS) <= MAX_TIERS, f'{len(TIERS)} tiers: merge floors rather than add one'


def test_every_import_points_down_the_tiers():
    tier = {u: i for i, t in enumerate(TIERS) for u in t}
    graph = import_graph()
    not_down = [
        f'{m} -> {d}'
        for m in sorted(graph) if m != 'flexbalance'
        for d in sorted(graph[m])
        if unit(d) != unit(m) and unit(m) in tier and unit(d) in tier  # others: test above
        and tier[unit(d)] >= tier[unit(m)]
    ]
    assert not_down == [], 'imports up or sideways between units:\n' + '\n'.join(not_down)


def test_no_import_cycles():
    graphlib.TopologicalSorter(import_graph()).prepare()  # CycleError names the cycle


def test_the_stack_is_short():
    chain = longest_chain(unit_graph())
    assert len(chain) <= MAX_CHAIN, ' -> '.join(chain)


MAX_NODE_LINES = 300  # a node subscribes, calls the runtime layer and publishes


def test_every_node_module_is_short():
    long = {
        p.name: n
        for p in sorted((ROOT / 'flexbalance' / 'nodes').glob('*_node.py'))
        if (n := len(p.read_text().splitlines())) > MAX_NODE_LINES
    }
    assert long == {}, f'over {MAX_NODE_LINES} lines: move policy into flexbalance/runtime/'


MAX_FILE_LINES = 600  # a module one reads whole
MAX_FUNCTION_LINES = 80  # a function from its ``def`` line to its end, docstring included


def _lines(function):
    return function.end_lineno - function.lineno + 1


def test_every_module_and_function_is_short():
    long = []
    for path in sorted((ROOT / 'flexbalance').rglob('*.py')):
        text = path.read_text()
        name = path.relative_to(ROOT)
        if len(text.splitlines()) > MAX_FILE_LINES:
            long.append(f'{name}: {len(text.splitlines())} lines')
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                if (n := _lines(node)) > MAX_FUNCTION_LINES:
                    long.append(f'{name}: {node.name}, {n} lines')
    limits = f'{MAX_FILE_LINES} lines a module, {MAX_FUNCTION_LINES} a function'
    assert long == [], f'over {limits}:\n' + '\n'.join(long)
