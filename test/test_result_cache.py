"""
The result cache (flexbalance.cache) and the joint robustness through it.

* a cached joint robustness equals the one computed with the cache off, and a hit computes
  nothing;
* another seed, draw count, preset, plant, variation or per-field box misses (a new entry), the
  same inputs hit;
* a corrupt, truncated or foreign entry is recomputed and rewritten, never an error;
* an unwritable directory and ``FLEXBALANCE_CACHE=off`` compute without caching;
* a value whose JSON would not read back equal (NaN, a tuple) is returned but not stored;
* the source hash changes when a source file of the tree changes, and a key with it.

Every test runs on a cache directory of its own (the fixture below), never the user's.
"""

import json

from flexbalance import cache
from flexbalance.cli import build_parser
from flexbalance.model.parameters import nominal_parameters
from flexbalance.schemes import make_scheme
from flexbalance.tuning import joint
import pytest

PLANT = nominal_parameters()
SMALL = {'draws': 60, 'margin': False}


@pytest.fixture(autouse=True)
def own_cache_dir(tmp_path, monkeypatch):
    """Point the cache at a fresh directory, switched on, for each test."""
    monkeypatch.setenv(cache.DIRECTORY_VARIABLE, str(tmp_path / 'cache'))
    monkeypatch.delenv(cache.SWITCH_VARIABLE, raising=False)
    return tmp_path / 'cache'


@pytest.fixture
def quick_summary(monkeypatch):
    """Replace the joint computation (not its key) by a cheap function of the same inputs."""
    def summary(box, draws, seed, margin, margin_draws):
        return {'draws': draws, 'seed': seed, 'length': box.nominal.length,
                'gains': [float(abs(m).sum()) for m in box.controller]}

    monkeypatch.setattr(joint, '_summary', summary)


def _entries(root):
    return sorted((root / 'joint_robustness').glob('*.json')) if root.exists() else []


def _summary(preset='robust', plant=PLANT, **kwargs):
    return joint.robustness_summary(make_scheme('pd_notch', plant, preset), plant,
                                    **{**SMALL, **kwargs})


def test_a_cached_joint_robustness_equals_the_recomputed_one(own_cache_dir, monkeypatch):
    args = {'draws': 100, 'margin': True, 'margin_draws': 20}
    first = _summary(**args)
    assert len(_entries(own_cache_dir)) == 1
    with cache.disabled():
        recomputed = _summary(**args)
    assert len(_entries(own_cache_dir)) == 1  # off: neither read nor written
    monkeypatch.setattr(joint, '_summary', lambda *a: pytest.fail('a hit computed again'))
    hit = _summary(**args)
    assert hit == recomputed == first
    assert json.dumps(hit) == json.dumps(recomputed)  # the same text in results.json


@pytest.mark.parametrize('change', [{'seed': 1}, {'draws': 61}, {'preset': 'tuned'},
                                    {'plant': PLANT.replace(length=PLANT.length * 1.01)},
                                    {'variation': 0.1}])
def test_another_input_misses_and_the_same_hits(own_cache_dir, quick_summary, change):
    _summary()
    _summary(**change)
    assert len(_entries(own_cache_dir)) == 2
    _summary(**change)
    _summary()
    assert len(_entries(own_cache_dir)) == 2


@pytest.mark.parametrize('content', [b'', b'{"format": 1, "kind": "joint_rob', b'\xff\xfe\x00',
                                     b'[1, 2]', b'{"format": 1}', b'[' * 100_000])
def test_a_corrupt_entry_is_recomputed_and_rewritten(own_cache_dir, quick_summary, content):
    with cache.disabled():
        expected = _summary()
    _summary()
    (entry,) = _entries(own_cache_dir)
    entry.write_bytes(content)
    assert _summary() == expected
    assert json.loads(entry.read_text())['value'] == expected


def test_a_foreign_entry_under_the_key_is_ignored(own_cache_dir):
    calls = []
    inputs = {'x': 1.5}

    def compute():
        calls.append(1)
        return {'value': 2.0}

    assert cache.cached('kind', inputs, compute) == {'value': 2.0}
    (entry,) = (own_cache_dir / 'kind').glob('*.json')
    other = json.loads(entry.read_text())
    other.update(key='0' * 64, value={'value': 3.0})  # another key's entry copied here
    entry.write_text(json.dumps(other))
    assert cache.cached('kind', inputs, compute) == {'value': 2.0}
    assert len(calls) == 2
    assert cache.cached('kind', inputs, compute) == {'value': 2.0}
    assert len(calls) == 2


def test_an_unwritable_directory_computes_without_caching(tmp_path, monkeypatch, quick_summary):
    blocker = tmp_path / 'a_file'
    blocker.write_text('not a directory')
    monkeypatch.setenv(cache.DIRECTORY_VARIABLE, str(blocker / 'cache'))
    with cache.disabled():
        expected = _summary()
    assert _summary() == expected
    assert blocker.read_text() == 'not a directory'


@pytest.mark.parametrize('word', ['off', 'OFF', '0', 'no', 'false'])
def test_the_switch_turns_the_cache_off(own_cache_dir, monkeypatch, word):
    monkeypatch.setenv(cache.SWITCH_VARIABLE, word)
    assert not cache.enabled()
    cache.cached('kind', [1], lambda: 1.0)
    assert not own_cache_dir.exists()


def test_disabled_restores_the_switch(monkeypatch):
    monkeypatch.setenv(cache.SWITCH_VARIABLE, 'on')
    with cache.disabled():
        assert not cache.enabled()
    assert cache.enabled()


@pytest.mark.parametrize('value', [{'a': float('nan')}, {'a': (1, 2)}, [object()]])
def test_a_value_json_would_change_is_returned_but_not_stored(own_cache_dir, value):
    assert cache.cached('kind', [2], lambda: value) is value
    assert not list((own_cache_dir / 'kind').glob('*.json'))


def test_the_source_hash_follows_every_source_file(tmp_path, monkeypatch):
    tree = tmp_path / 'pkg'
    (tree / 'sub').mkdir(parents=True)
    (tree / 'a.py').write_text('A = 1\n')
    (tree / 'sub' / 'b.py').write_text('B = 2\n')
    (tree / 'notes.txt').write_text('not source')
    first = cache.tree_hash(tree)
    (tree / 'notes.txt').write_text('still not source')
    assert cache.tree_hash(tree) == first
    (tree / 'sub' / 'b.py').write_text('B = 3\n')
    second = cache.tree_hash(tree)
    (tree / 'sub' / 'c.py').write_text('')
    third = cache.tree_hash(tree)
    assert len({first, second, third}) == 3
    key = cache.key('kind', [1])
    monkeypatch.setattr(cache, 'source_hash', lambda: second)
    assert cache.key('kind', [1]) != key


def test_the_package_source_hash_is_its_tree_hash():
    from pathlib import Path

    import flexbalance

    assert cache.source_hash() == cache.tree_hash(Path(flexbalance.__file__).resolve().parent)


def test_keys_tell_apart_what_json_would_mix_up():
    import numpy as np

    keys = {cache.key('k', v) for v in ([1], [1.0], [True], ['1'], [[1]], [None],
                                        [np.array([1.0])], [np.array([1.0], dtype=np.float32)],
                                        [np.array([[1.0]])], {'a': 1}, {'b': 1})}
    assert len(keys) == 11
    with pytest.raises(TypeError):
        cache.key('k', [object()])


@pytest.mark.parametrize('command', [['report'], ['demo']])
def test_report_and_demo_take_no_cache(command):
    assert build_parser().parse_args(command + ['--no-cache']).no_cache
    assert not build_parser().parse_args(command).no_cache


@pytest.mark.parametrize('command', ['report', 'demo'])
def test_no_cache_turns_the_cache_off_for_the_command_only(monkeypatch, tmp_path, command):
    from flexbalance.cli import main, tuning

    seen = []

    def record(*args, **kwargs):
        seen.append(cache.enabled())
        if command == 'demo':
            return 0  # run_demo's exit code
        return {'schemes': {}, 'meta': {'figures': {}, 'wall_time_s': 0.0}}

    monkeypatch.setattr(tuning, 'build_report' if command == 'report' else 'run_demo', record)
    for flags in (['--no-cache'], []):
        assert main([command, '--out', str(tmp_path), *flags]) == 0
    assert seen == [False, True]
    assert cache.enabled()


def _identified_box(plant, relative_ci):
    """Return a per-field box around ``plant`` as `identify` gives it (ci95 = relative_ci × v)."""
    from flexbalance.tuning.plant_box import BOX_FIELDS, box_from_identification

    parameters = {}
    for name in BOX_FIELDS:
        v = getattr(plant, name)
        ci = [relative_ci * x for x in v] if isinstance(v, tuple) else relative_ci * v
        parameters[name] = {'value': list(v) if isinstance(v, tuple) else v, 'ci95': ci}
    return box_from_identification(parameters, plant)


def test_a_per_field_box_is_cached_and_another_box_misses(own_cache_dir, monkeypatch):
    computed = []
    compute = joint._summary
    monkeypatch.setattr(joint, '_summary', lambda *a: computed.append(1) or compute(*a))
    scheme = make_scheme('pd_notch', PLANT)

    def summary(relative_ci):
        return joint.robustness_summary(scheme, PLANT, draws=40, margin=False,
                                        plant_box=_identified_box(PLANT, relative_ci))

    first = summary(0.05)
    assert summary(0.05) == first and len(computed) == 1
    summary(0.08)
    assert len(computed) == 2 and len(_entries(own_cache_dir)) == 2
