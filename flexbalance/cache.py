"""
A content-addressed cache of computed JSON results, in the user's cache directory.

An entry's key hashes every input of the computation, the package's own source (every
``flexbalance/**/*.py``, so that any change of the code misses) and the numerical libraries'
versions.  An entry is a JSON file ``<directory>/<kind>/<key>.json`` written atomically
(:func:`~flexbalance.files.write_atomic`); an entry that cannot be read, does not parse or
names another key is ignored and recomputed, and a directory that cannot be written leaves
the result uncached: the cache only ever saves time, it never fails a run or changes a result.
A result is stored only if its JSON reads back equal to it (no NaN, no tuples, no numpy
integers), so a hit returns what the computation returns.

Where: ``$FLEXBALANCE_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/flexbalance``, else
``~/.cache/flexbalance``.  ``FLEXBALANCE_CACHE=off`` (or ``0``, ``no``, ``false``) turns it
off; :func:`disabled` does so for a block (the command line's ``--no-cache``), and the worker
processes a block starts inherit it.
"""

from __future__ import annotations

from contextlib import contextmanager
import functools
import hashlib
from importlib import metadata
import json
import math
import os
from pathlib import Path
import platform
import sys
from typing import Callable, Optional

import numpy as np

from .files import write_atomic

DIRECTORY_VARIABLE = 'FLEXBALANCE_CACHE_DIR'
SWITCH_VARIABLE = 'FLEXBALANCE_CACHE'
OFF_VALUES = ('off', '0', 'no', 'false')
FORMAT = 1  # the entry layout; a change of it is a change of the source, so it misses too
LIBRARIES = ('numpy', 'scipy', 'numba', 'threadpoolctl')  # their results are in the entries


def enabled() -> bool:
    """Return False if ``FLEXBALANCE_CACHE`` turns the cache off."""
    return os.environ.get(SWITCH_VARIABLE, '').strip().lower() not in OFF_VALUES


@contextmanager
def disabled():
    """Turn the cache off inside the block (and in the processes it starts)."""
    previous = os.environ.get(SWITCH_VARIABLE)
    os.environ[SWITCH_VARIABLE] = 'off'
    try:
        yield
    finally:
        if previous is None:
            os.environ.pop(SWITCH_VARIABLE, None)
        else:
            os.environ[SWITCH_VARIABLE] = previous


def directory() -> Path:
    """Return where the cache's entries go (the directory need not exist)."""
    chosen = os.environ.get(DIRECTORY_VARIABLE)
    if chosen:
        return Path(chosen).expanduser()
    base = os.environ.get('XDG_CACHE_HOME') or os.path.join(os.path.expanduser('~'), '.cache')
    return Path(base) / 'flexbalance'


def tree_hash(root) -> str:
    """SHA-256 over every ``*.py`` below ``root``: relative paths and contents, in path order."""
    root = Path(root)
    digest = hashlib.sha256()
    for path in sorted(root.rglob('*.py'), key=lambda p: p.relative_to(root).as_posix()):
        digest.update(path.relative_to(root).as_posix().encode() + b'\0')
        digest.update(path.read_bytes() + b'\0')
    return digest.hexdigest()


@functools.lru_cache(maxsize=1)
def source_hash() -> str:
    """:func:`tree_hash` of the installed package's source, computed once per process."""
    return tree_hash(Path(__file__).resolve().parent)


@functools.lru_cache(maxsize=1)
def _environment() -> dict:
    """Return what besides the inputs and our source decides the numbers."""
    versions = {}
    for name in LIBRARIES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    return {'python': sys.version, 'machine': platform.machine(), 'libraries': versions}


def _feed(digest, value) -> None:
    """Feed ``value`` to ``digest`` unambiguously: each item tagged with its type and size."""
    if isinstance(value, np.ndarray):
        data = np.ascontiguousarray(value)
        head = f'a{data.dtype.str}{data.shape}'.encode()
        digest.update(head + b'%d:' % data.nbytes + data.tobytes())
    elif isinstance(value, dict):
        digest.update(b'd%d:' % len(value))
        for k in sorted(value, key=str):
            _feed(digest, str(k))
            _feed(digest, value[k])
    elif isinstance(value, (list, tuple)):
        digest.update(b'l%d:' % len(value))
        for item in value:
            _feed(digest, item)
    elif value is None or isinstance(value, (bool, np.bool_)):
        digest.update(b'c' + repr(None if value is None else bool(value)).encode())
    elif isinstance(value, (int, np.integer)):
        digest.update(b'i' + str(int(value)).encode() + b';')
    elif isinstance(value, (float, np.floating)):
        digest.update(b'f' + float(value).hex().encode() + b';')
    elif isinstance(value, str):
        data = value.encode()
        digest.update(b's%d:' % len(data) + data)
    else:
        raise TypeError(f'cache key: cannot hash a {type(value).__name__}')


def key(kind: str, inputs) -> str:
    """Return the entry key of ``inputs`` (nested dicts, lists, numbers, strings, arrays)."""
    digest = hashlib.sha256()
    _feed(digest, [FORMAT, kind, source_hash(), _environment(), inputs])
    return digest.hexdigest()


def _read(path: Path, kind: str, entry_key: str):
    """Return ``(True, value)`` of a valid entry at ``path``, else ``(False, None)``."""
    try:
        entry = json.loads(path.read_text(encoding='utf-8'))
    except (OSError, ValueError, RecursionError):  # missing, unreadable, not UTF-8, not JSON
        return False, None
    if (not isinstance(entry, dict) or entry.get('format') != FORMAT
            or entry.get('kind') != kind or entry.get('key') != entry_key
            or 'value' not in entry):
        return False, None  # another layout, or a file that is not this entry
    return True, entry['value']


def _storable(value) -> Optional[str]:
    """Return the JSON text of ``value`` if it reads back equal to it, else None."""
    try:
        text = json.dumps(value, allow_nan=False)
    except (TypeError, ValueError):
        return None
    return text if _same(json.loads(text), value) else None


def _same(a, b) -> bool:
    """Equal, types included as JSON keeps them (a float is not an int, a list not a tuple)."""
    if isinstance(b, dict):
        return (isinstance(a, dict) and list(a) == list(b)
                and all(_same(a[k], b[k]) for k in b))
    if isinstance(b, list):
        return isinstance(a, list) and len(a) == len(b) and all(map(_same, a, b))
    if isinstance(b, float):
        return isinstance(a, float) and (a == b) and math.copysign(1, a) == math.copysign(1, b)
    if isinstance(b, (bool, int, str)) or b is None:
        return type(a) is type(b) and a == b
    return False


def cached(kind: str, inputs, compute: Callable[[], object]):
    """
    Return ``compute()``'s value for ``inputs``, from the cache if an entry holds it.

    Parameters
    ----------
    kind : str
        The computation (a folder of the cache, and part of the key).
    inputs : nested dicts, lists, numbers, strings, ndarrays
        Every input the value depends on besides the package's source and libraries.
    compute : callable
        Computes the value (JSON data) on a miss.

    """
    if not enabled():
        return compute()
    entry_key = key(kind, inputs)
    path = directory() / kind / f'{entry_key}.json'
    hit, value = _read(path, kind, entry_key)
    if hit:
        return value
    value = compute()
    text = _storable(value)
    if text is not None:
        try:
            write_atomic(path, f'{{"format": {FORMAT}, "kind": {json.dumps(kind)}, '
                               f'"key": "{entry_key}", "value": {text}}}\n')
        except OSError:  # read-only or full: the run goes on uncached
            pass
    return value


__all__ = ['DIRECTORY_VARIABLE', 'SWITCH_VARIABLE', 'cached', 'directory', 'disabled',
           'enabled', 'key', 'source_hash', 'tree_hash']
