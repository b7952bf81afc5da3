"""
No measured figures and no issue numbers in the docstrings and comments of flexbalance/.

Measured figures change with the machine, the load and the code; issue numbers mean nothing
to a reader of the package.  Both belong in the docs (docs/BENCHMARKS.md and the pages it
links), where they carry their date and host.  Like the import-graph test, this reads every
``*.py`` under flexbalance/: the docstrings (module, class, function) through :mod:`ast`, the
comments through :mod:`tokenize` (consecutive comment lines as one text), whitespace folded.

The rule, narrow on purpose so that legitimate text never trips it.  A text fails on

* **an issue number**: ``issue 12``, ``issues 7 and 16``, ``issue #3``, a bare ``#3``, a branch
  name such as ``i26`` (test/test_references.py applies this rule to every tracked file);
* **a cost figure**: a duration (a number or a range such as ``20–100``, then ``ns``, ``µs``,
  ``us``, ``ms`` or ``s``) right after a cost word — *cost*, *take*/*took*, *spend*/*spent*
  in any form — with at most a qualifier between (*about*, *up to*, *less than*, ``≈``, ``<``
  ...: "takes about 13 µs"), or before one within the same clause, 25 characters at most
  ("the 32 µs an IMU message took"); or a duration or a rate (``Hz``, ``kHz``) right after
  *measured* ("measured: 998 Hz");
* **an approximate duration**: ``≈`` or ``~`` right before a duration (``≈ 35 µs``) — a
  duration the code sets or computes is exact, an approximate one was measured;
* **a clock time or a date**: ``22:52``, ``2026-12-21`` (a diary's entries).

Fine, because none of these match: units in parameter docs (``timeout : float, s``), a value
or default with its unit (``flushed every 50 ms``, ``20 ms`` default, ``up to 0.1 s``), rates
and frequencies of the physics (``resonances at 10–16 Hz``), derived figures without a cost
word (``2**17 samples, ≈ 2 min at 1 kHz``: minutes are no cost unit here), and words without
a figure (``the measured IMU angle``, ``costs a 1 kHz loop nothing``).

:data:`PENDING` names files another branch owns that still hold a hit, with the reason; an
entry goes when that branch is merged.
"""

import ast
import io
from pathlib import Path
import re
import tokenize

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / 'flexbalance'
# file (relative to the repository) → why it may still fail, until its owner's branch lands
PENDING = {}

_NUMBER = r'(?<![\w.])\d+(?:[.,]\d+)?(?:\s?[–-]\s?\d+(?:[.,]\d+)?)?'
_DURATION = _NUMBER + r'\s?(?:ns|µs|us|ms|s)\b'
_RATE = _NUMBER + r'\s?k?Hz\b'
_COST = r'\b(?:cost|costs|costing|take|takes|taking|took|spend|spends|spending|spent)\b'
# what may stand between a cost word and its figure: "takes about 13 µs", "costs ≈ 35 µs"
_QUALIFIER = r'about|around|roughly|only|just|up to|at most|less than|more than|[≈~<>≤≥]'
_FILLER = rf'(?:\s*(?:{_QUALIFIER}))*\s*'
RULES = {
    # "issue 12", "issues 7 and 16", a bare "#3" (not "ros2/rclpy#1473": another project's; not
    # the anchor "#3-identification"), a branch name such as "i26"
    'issue number': re.compile(
        r'\bissues?\s?#?\d+|(?<![\w/&])#\d+(?![\w-])|(?-i:\bi\d{2,}[a-z]*\b)', re.IGNORECASE
    ),
    'cost figure': re.compile(
        rf'{_COST}{_FILLER}{_DURATION}'  # "each costs 20–100 µs"
        rf'|{_DURATION}[^.;:()\[\]]{{0,25}}?{_COST}'  # "26 of the 32 µs an IMU message took"
        rf'|\bmeasured\b\s*[:(]?{_FILLER}(?:{_DURATION}|{_RATE})',  # "measured: 998 Hz"
        re.IGNORECASE,
    ),
    'approximate duration': re.compile(rf'[≈~]\s?{_DURATION}'),
    'clock time': re.compile(r'(?<![\w\[:.,])(?:[01]?\d|2[0-3]):[0-5]\d(?![\w\]:])'),
    'date': re.compile(r'\b20\d\d-[01]\d-[0-3]\d\b'),
}


def texts(source: str):
    """Yield ``(line, text)`` for every docstring and every block of comment lines."""
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            doc = ast.get_docstring(node, clean=False)
            if doc is not None:
                yield node.body[0].lineno, doc
    block, start, last = [], 0, -1
    for token in tokenize.generate_tokens(io.StringIO(source).readline):
        if token.type != tokenize.COMMENT:
            continue
        line = token.start[0]
        if block and line != last + 1:
            yield start, ' '.join(block)
            block = []
        if not block:
            start = line
        block.append(token.string.lstrip('#').strip())
        last = line
    if block:
        yield start, ' '.join(block)


def hits(source: str):
    """Return ``[(line, rule, matched text)]`` of ``source``'s docstrings and comments."""
    found = []
    for line, text in texts(source):
        folded = ' '.join(text.split())
        for rule, pattern in RULES.items():
            found += [(line, rule, m.group(0)) for m in pattern.finditer(folded)]
    return found


def test_no_measured_figures_or_issue_numbers_in_the_package():
    failures = []
    for path in sorted(PACKAGE.rglob('*.py')):
        name = path.relative_to(ROOT).as_posix()
        if name in PENDING:
            continue
        failures += [f'{name}:{line}: {rule}: {text!r}' for line, rule, text in
                     hits(path.read_text())]
    assert not failures, 'move these to the docs:\n' + '\n'.join(failures)


@pytest.mark.parametrize('text', [
    'see issue 12', 'Closed loop (issues 7 and 16).', 'fixed in issue #3',
    'converting it costs ≈ 35 µs of the thread', 'each costs 20–100 µs on this machine',
    'a write per line (26 of the 32 µs an IMU message took)', 'heavy (≈ 0.3–0.4 s)',
    'measured: 998.0 Hz', 'the host took 3 ms', 'takes about 13 µs warm', 'measured 2026-12-21',
    'run at 22:52',
])
def test_the_rule_catches_figures_and_issue_numbers(text):
    assert hits(f'"""{text}."""\n'), text
    assert hits(f'x = 1  # {text}\n'), text


@pytest.mark.parametrize('text', [
    'timeout : float, s', 'flushed every 50 ms and at the stop', 'default 20 ms',
    'a reliable reader stalled for up to 0.1 s loses none', 'resonances at 10–16 Hz',
    'samples kept (≈ 2 min at 1 kHz)', 'so that recording costs a 1 kHz loop nothing',
    'the measured IMU angle and rate', 'x[1:20] of the window', 'a 1:1 gear',
    'Times in µs on the steady clock', 'takes the newest sample, 1 ms after the last',
    'the IMU measured at 1 kHz', 'the rate measured over 1 s windows',
])
def test_the_rule_passes_legitimate_text(text):
    assert not hits(f'"""{text}."""\n'), hits(f'"""{text}."""\n')
