"""
Every reference the repository's text makes resolves inside the repository.

A clone holds everything its text points to.  The texts read: every tracked Markdown file
(README.md, docs/), every file of config/, and the docstrings and comments of every ``*.py`` of
flexbalance/, tools/, benchmarks/ and test/ (through :func:`test_code_text.texts`).  Checked:

* **repository paths**: a word that starts with a top directory of the repository
  (:data:`TOP_DIRECTORIES`: ``flexbalance/schemes/base.py``, ``docs/TUNING.md``,
  ``config/plant.yaml``, ``test/…``, ``benchmarks/…``, ``tools/…``) or names one of its top
  files (:data:`TOP_FILES`) exists; a trailing ``/`` asks for a directory, a ``*`` for a glob
  with at least one match.  Not paths: URLs, words inside a longer path (``/opt/ros/…``,
  ``install/lib/…``), placeholders (``<file>``, ``SCHEME``, ``{name}``), and ``out/``, where
  the commands write (generated, not tracked);
* **Markdown links** (``[text](target)``) to anything but a URL resolve from the linking
  file's directory, and their ``#anchor`` is an explicit ``<a id=…>`` or a heading of the
  target;
* **Sphinx roles** in docstrings and comments: ``:mod:`` names a module or package of
  flexbalance/, a
  ``:func:``, ``:class:``, ``:meth:``, ``:data:`` or ``:attr:`` names an object the package
  defines or imports — as Sphinx reads them: ``flexbalance.x.name`` exactly, ``.x.name`` as
  the end of some object's full name (a ``:mod:`` role naming ``.schedule`` asks for a module
  called ``schedule`` somewhere); unqualified names are not checked;
* **specification sections**: every ``SPEC §N`` or ``SPEC §N.M`` (with the sections listed
  after it: ``SPEC §1.4/§1.5``, ``SPEC §2.2–2.5``, ``SPEC §1.2, §1.5``) in every tracked text
  file has its section in docs/SPEC.md, as a heading ``§N.M`` with the anchor ``sec-N.M``
  (and so has every bare ``§N.M`` inside docs/SPEC.md);
* **no issue number** in any tracked text file: the pattern of ``test_code_text.RULES``
  (``issue 12``, ``issues 7 and 16``, ``#3``, a branch name such as ``i26``) everywhere —
  Markdown, YAML, code and strings alike; an upstream project's issue is written with its
  repository (``ros2/rclpy#1473``), which the rule lets pass.  The two test files that state the
  rule (:data:`RULE_FILES`) are not read for it.
"""

from __future__ import annotations

import ast
import functools
from pathlib import Path
import re
import subprocess

import pytest

from test_code_text import RULES, texts

ROOT = Path(__file__).resolve().parent.parent
SPEC = ROOT / 'docs' / 'SPEC.md'
TOP_DIRECTORIES = ('flexbalance', 'docs', 'config', 'test', 'benchmarks', 'tools', 'resource')
TOP_FILES = ('README.md', 'Makefile', 'setup.py', 'setup.cfg', 'package.xml', 'constraints.txt')
RULE_FILES = {'test/test_code_text.py', 'test/test_references.py'}  # they state the rule
PYTHON_TREES = ('flexbalance', 'tools', 'benchmarks', 'test')

_PATH = re.compile(
    rf'(?<![\w/.$~-])((?:{"|".join(TOP_DIRECTORIES)})/[\w./*-]*'
    rf'|(?:{"|".join(re.escape(f) for f in TOP_FILES)})(?![\w.-]))'
)
_PLACEHOLDER = re.compile(r'[<>{}]|(?:^|/)[A-Z][A-Z_]+(?:/|$)|\.\.\.|…')
# the nodes' diagnostic status names (docs/NODES.md): written like paths, they are none
STATUS_NAMES = {'flexbalance/plant', 'flexbalance/controller', 'flexbalance/metrics'}
_LINK = re.compile(r'\]\(([^()\s]+)\)')
_URL = re.compile(r'^[a-z][a-z0-9+.-]*:', re.IGNORECASE)
_ROLE = re.compile(r':(mod|func|class|meth|data|attr|exc):`~?([\w.]+)`')
_SECTION = r'(\d+(?:\.\d+)?)'
# the sections listed after the first: "/" or a dash may drop the "§" (§2.2–2.5), "," and
# "and" may not (so "SPEC §1.6, 9.81 m/s²" cites §1.6 alone)
_CITATION = re.compile(
    rf'SPEC\s?§{_SECTION}((?:\s?[/–-]\s?§?{_SECTION}|\s?(?:,|and|or)\s?§{_SECTION})*)'
)
_CODE_SPAN = re.compile(r'``?[^`]+``?')
_ANCHOR = re.compile(r'<a id="([^"]+)"></a>')


# what a source tree without git holds that is not the repository's
UNTRACKED = {'.git', '.venv', '.pytest_cache', 'out', 'build', 'install', 'log'}


def tracked_files():
    """Return the repository's tracked files (relative paths), text files only."""
    try:
        out = subprocess.run(['git', 'ls-files', '-z'], cwd=ROOT, capture_output=True,
                             check=True)
        names = [n for n in out.stdout.decode().split('\0') if n]
    except (OSError, subprocess.CalledProcessError):  # a source tree without git: all of it
        names = [p.relative_to(ROOT).as_posix() for p in ROOT.rglob('*')
                 if p.is_file() and not UNTRACKED & set(p.relative_to(ROOT).parts)
                 and '__pycache__' not in p.parts]
    result = []
    for name in names:
        path = ROOT / name
        if not path.is_file():
            continue  # deleted in the work tree, not yet committed
        data = path.read_bytes()
        if b'\0' not in data[:8192]:
            result.append(name)
    return result


@functools.lru_cache(maxsize=None)
def python_texts(name):
    """Return ``[(line, text)]``: the docstrings and comment blocks of the Python file ``name``."""
    return tuple(texts((ROOT / name).read_text()))


@functools.lru_cache(maxsize=None)
def prose(name):
    """Return ``[(line, text)]`` of a file whose references are read (empty for any other)."""
    if name.endswith('.py'):
        return python_texts(name) if name.split('/')[0] in PYTHON_TREES else ()
    if name.endswith('.md') or name.startswith('config/'):
        return tuple(enumerate((ROOT / name).read_text().splitlines(), 1))
    return ()


# ---- paths -----------------------------------------------------------------------------------
def path_target(word):
    """Return the path ``word`` names (trailing punctuation cut), or None if it names none."""
    word = re.sub(r'::.*$', '', word)  # a pytest node id
    word = re.sub(r':[\d-]+$', '', word)  # file:line
    word = word.rstrip('.,;:')
    if _PLACEHOLDER.search(word) or word.startswith('out/') or word in STATUS_NAMES:
        return None
    return word


def path_exists(word):
    """Return whether the repository path ``word`` exists (a glob: matches a file)."""
    if '*' in word:
        return any(ROOT.glob(word))
    path = ROOT / word
    if word.endswith('/'):
        return path.is_dir()
    return path.exists()


def missing_paths(name):
    """Return ``[(line, path)]`` of the repository paths named in ``name`` that do not exist."""
    missing = []
    for line, text in prose(name):
        text = _LINK.sub('](…)', text)  # a link's target is relative to its file: checked below
        for match in _PATH.finditer(text):
            word = path_target(match.group(1))
            if word and not path_exists(word):
                missing.append((line, word))
    return missing


# ---- Markdown links --------------------------------------------------------------------------
def github_anchor(heading):
    """Return the anchor GitHub gives a Markdown heading's text."""
    text = re.sub(r'[`*]|\[([^\]]*)\]\([^)]*\)', r'\1', heading.strip()).lower()
    return re.sub(r'[^\w\- ]', '', text).replace(' ', '-')


@functools.lru_cache(maxsize=None)
def anchors(path):
    """Return the anchors of the Markdown file ``path``: explicit ids and headings."""
    text = path.read_text()
    found = set(_ANCHOR.findall(text))
    fence = False
    for line in text.splitlines():
        if line.startswith('```'):
            fence = not fence
        elif not fence and re.match(r'#{1,6} ', line):
            found.add(github_anchor(line.lstrip('#')))
    return found


def broken_links(name):
    """Return ``[(line, target)]`` of the Markdown links in ``name`` that lead nowhere."""
    broken = []
    for line, text in prose(name):
        for match in _LINK.finditer(_CODE_SPAN.sub('', text)):
            target = match.group(1)
            if _URL.match(target):
                continue
            file, _, anchor = target.partition('#')
            path = (ROOT / name).parent / file if file else ROOT / name
            if not path.exists():
                broken.append((line, target))
            elif anchor and path.suffix == '.md' and anchor not in anchors(path):
                broken.append((line, target))
    return broken


# ---- Sphinx roles ----------------------------------------------------------------------------
def _members(prefix, body):
    """Yield the dotted names a module's or a class's ``body`` defines under ``prefix``."""
    for node in body:
        names = []
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names = [node.name]
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            names = [n.id for t in targets for n in ast.walk(t) if isinstance(n, ast.Name)]
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            names = [(a.asname or a.name).split('.')[0] for a in node.names]
        elif isinstance(node, (ast.If, ast.Try)):
            yield from _members(prefix, node.body)
        for name in names:
            yield f'{prefix}.{name}'
        if isinstance(node, ast.ClassDef):
            yield from _members(f'{prefix}.{node.name}', node.body)


@functools.lru_cache(maxsize=None)
def package_objects():
    """Return ``(modules, objects)``: flexbalance's dotted module names, and every name in them."""
    modules, objects = set(), set()
    for path in (ROOT / 'flexbalance').rglob('*.py'):
        parts = path.relative_to(ROOT).with_suffix('').parts
        module = '.'.join(parts[:-1] if parts[-1] == '__init__' else parts)
        modules.add(module)
        objects.update(_members(module, ast.parse(path.read_text()).body))
    return frozenset(modules), frozenset(objects | modules)


def unresolved_role(role, target):
    """
    Return why the role ``:role:`target``` names nothing of flexbalance, or None.

    As Sphinx resolves it: ``flexbalance.x.name`` exactly; ``.x.name`` (a leading dot) as the
    end of some object's full name; an unqualified ``name`` or ``Class.name`` as the end of one,
    or of something else (a name of another library: not checked).
    """
    modules, objects = package_objects()
    names = modules if role == 'mod' else objects
    if target.startswith('flexbalance'):
        return None if target in names else 'no such object in flexbalance'
    if target.startswith('.'):
        found = any(n.endswith(target) for n in names)
        return None if found else f'no object of flexbalance ends with {target}'
    return None


def broken_roles(name):
    """Return ``[(line, role target, why)]`` of the Sphinx roles in ``name`` that lead nowhere."""
    if not name.endswith('.py'):
        return []
    broken = []
    for line, text in python_texts(name):
        for role, target in _ROLE.findall(text):
            why = unresolved_role(role, target)
            if why:
                broken.append((line, f':{role}:`{target}`', why))
    return broken


# ---- specification sections ------------------------------------------------------------------
def spec_sections():
    """Return the section numbers of docs/SPEC.md with both their heading and their anchor."""
    text = SPEC.read_text()
    headings = set(re.findall(r'^#{2,3} §(\d+(?:\.\d+)?) ', text, re.MULTILINE))
    ids = {a[len('sec-'):] for a in _ANCHOR.findall(text) if a.startswith('sec-')}
    return headings & ids


def cited_sections(text):
    """Return every section number a ``SPEC §…`` citation in ``text`` names."""
    cited = []
    for match in _CITATION.finditer(' '.join(text.split())):
        cited.append(match.group(1))
        cited += re.findall(_SECTION, match.group(2))
    return cited


def uncited(name, sections):
    """Return ``[(line, section)]`` of ``name``'s SPEC citations without a section."""
    missing = []
    lines = (ROOT / name).read_text().splitlines()
    for number, line in enumerate(lines, 1):
        # a citation may break across lines: read each with the next one's start
        joined = line + ' ' + (lines[number] if number < len(lines) else '')[:40]
        for section in cited_sections(joined):
            if section not in sections and 'SPEC' in line:
                missing.append((number, section))
    return sorted(set(missing))


# ---- the tests -------------------------------------------------------------------------------
FILES = tracked_files()


def _report(failures, what):
    return f'{what}:\n' + '\n'.join(failures)


def test_every_named_repository_path_exists():
    failures = [f'{n}:{line}: {path}' for n in FILES for line, path in missing_paths(n)]
    assert not failures, _report(failures, 'paths that do not exist')


def test_every_markdown_link_resolves():
    failures = [f'{n}:{line}: {target}' for n in FILES for line, target in broken_links(n)]
    assert not failures, _report(failures, 'links that lead nowhere')


def test_every_sphinx_role_resolves():
    failures = [f'{n}:{line}: {t} ({why})' for n in FILES for line, t, why in broken_roles(n)]
    assert not failures, _report(failures, 'roles that name nothing')


def test_every_spec_citation_has_its_section():
    sections = spec_sections()
    failures = [f'{n}:{line}: SPEC §{s}' for n in FILES for line, s in uncited(n, sections)]
    assert not failures, _report(failures, f'sections not in {SPEC.relative_to(ROOT)}')


def test_no_file_refers_outside_the_repository_for_the_specification():
    failures = [
        f'{n}:{number}' for n in FILES if n not in RULE_FILES
        for number, line in enumerate((ROOT / n).read_text().splitlines(), 1)
        if '../shared' in line
    ]
    assert not failures, _report(failures, 'references to a file no clone has')


def test_no_issue_number_in_any_tracked_file():
    rule = RULES['issue number']
    failures = [
        f'{n}:{number}: {m.group(0)!r}' for n in FILES if n not in RULE_FILES
        for number, line in enumerate((ROOT / n).read_text().splitlines(), 1)
        for m in rule.finditer(line)
    ]
    assert not failures, _report(failures, 'issue numbers (they mean nothing to a reader)')


# ---- the checks catch what they must ---------------------------------------------------------
@pytest.mark.parametrize('text, found', [
    ('see flexbalance/estimation/tilt.py', ['flexbalance/estimation/tilt.py']),
    ('(flexbalance/safety.py, docs/RELIABILITY.md)', ['flexbalance/safety.py']),
    ('`config/nothing.yaml`.', ['config/nothing.yaml']),
    ('test/test_none.py::test_x and tools/none.py:12', ['test/test_none.py', 'tools/none.py']),
    ('docs/NOPE.md', ['docs/NOPE.md']),
    ('flexbalance/imu/tilt.py, flexbalance/safety/, config/*.yaml, docs/', []),
    ('https://github.com/x/flexbalance/blob/docs/NOPE.md and /opt/ros/tools/x.py', []),
    ('out/report/report.md, flexbalance/schemes/presets/SCHEME, test/<file>.py', []),
])
def test_the_path_check_catches_missing_paths(text, found):
    words = [path_target(m.group(1)) for m in _PATH.finditer(text)]
    assert [w for w in words if w and not path_exists(w)] == found


def test_the_role_check_catches_missing_modules_and_names():
    assert unresolved_role('mod', '.schedule')  # nodes/__init__: no module of that name
    assert unresolved_role('mod', '.qos') is None
    assert unresolved_role('func', '.bag.read_run')
    assert unresolved_role('meth', '.BagWriter.set_offered_qos') is None
    assert unresolved_role('func', 'flexbalance.tuning.robust.robust_tune')
    assert unresolved_role('func', 'flexbalance.tuning.tuner.robust_tune') is None
    assert unresolved_role('class', 'flexbalance.simulation.Scenario') is None  # re-exported
    assert unresolved_role('class', 'numpy.ndarray') is None  # another library's


@pytest.mark.parametrize('text, sections', [
    ('(SPEC §1.4/§1.5)', ['1.4', '1.5']),
    ('filter-based schemes (SPEC §2.2–2.5)', ['2.2', '2.5']),
    ('(SPEC §1.2, §1.5): integration', ['1.2', '1.5']),
    ('SPEC §3/§4 and more', ['3', '4']),
    ('SPEC §4: T_5% ≤ 1 s, Δh < 20 %', ['4']),
    ('SPEC §2.1, preset "nominal"', ['2.1']),
    ('SPEC §3: 280 N·m for 50 ms', ['3']),
])
def test_the_citation_check_reads_lists_and_ranges(text, sections):
    assert cited_sections(text) == sections


def test_the_specification_cites_its_own_sections():
    # inside docs/SPEC.md a bare "§2.9" is one of its own sections
    text = SPEC.read_text()
    cited = set(re.findall(r'§(\d+(?:\.\d+)?)', text))
    assert cited <= spec_sections(), sorted(cited - spec_sections())


def test_every_section_of_the_specification_is_found():
    # the shared numbering is kept, so that no citation had to change
    expected = {'1', '2', '3', '4', '5', '6'} | {f'1.{i}' for i in range(1, 7)}
    expected |= {f'2.{i}' for i in range(1, 12)} | {f'4.{i}' for i in range(1, 6)}
    assert expected <= spec_sections()


@pytest.mark.parametrize('text, caught', [
    ('see issue 12', True), ('issues 7 and 16', True), ('fixed in #3', True),
    ('the branch i26 did it', True), ('on i34spec', True),
    ('upstream ros2/rclpy#1473', False), ('i0 = sent.index(x)', False), ('a #fff colour', False),
    ('[the method](#3-identification)', False),
])
def test_the_issue_rule_reads_every_form(text, caught):
    assert bool(RULES['issue number'].search(text)) is caught
