"""
The source check's compiled fast path (flexbalance.nodes.source_filter), without DDS.

The pump drops, in compiled code, only samples the policy (TrustedSource.admit, the reference)
would drop and count: fuzzed here against the policy itself, sample by sample — the same
samples admitted, the same counts and named writers once the pump's counts are folded in.
"""

import numpy as np
import pytest

pytest.importorskip('numba')

from flexbalance.nodes.source_filter import BULK, classify_sample, FastPath, TO_POLICY  # noqa: E402, I100, E501
from flexbalance.safety.sources import GID_BYTES, MAX_NAMED_SOURCES, TrustedSource  # noqa: E402

MS = 1_000_000
OFFSET = 40  # where the GID sits in the fake message info (as in rmw_message_info_t)
INFO_SIZE = 72


def policy(source, timeout, names):
    return TrustedSource(
        '/imu', timeout, source, lambda gid: names.get(gid, ''), lambda line: None,
        lambda line: None,
    )


def fast_run(trust, samples, fold_every):
    """
    Return which ``samples`` (gid, ns) pass the fast path in front of ``trust``.

    As :meth:`SourcePump.step`: the counts are folded before each decision of the policy (and
    here also every ``fold_every`` samples, as the thread's idle returns do).
    """
    fast = FastPath(INFO_SIZE)
    admitted = []
    for k, (gid, now_ns) in enumerate(samples):
        fast.info[OFFSET:OFFSET + GID_BYTES] = np.frombuffer(gid, dtype=np.uint8)
        kind = classify_sample(fast.info, OFFSET, now_ns, fast.table, fast.state)
        if kind == TO_POLICY:
            fast.fold(trust)  # as the pump does: what it dropped before, then the decision
            admitted.append(trust.admit(gid, now_ns))
            fast.sync(trust)
        else:
            assert 1 <= kind <= BULK
            fast.counts[kind] += 1
            admitted.append(False)
        if k % fold_every == 0:
            fast.fold(trust)
    fast.fold(trust)
    return admitted


def draw_samples(rng, gids, n):
    """Return samples of a few writers, with gaps beyond and within the switch timeout."""
    weights = rng.dirichlet(np.ones(len(gids)))
    who = rng.choice(len(gids), size=n, p=weights)
    gaps = rng.choice([0, 1, 1, 1, 5, 40, 150], size=n) * MS  # the timeout is 100 ms
    times = np.cumsum(gaps) + 1
    return [(gids[i], int(t)) for i, t in zip(who, times)]


@pytest.mark.parametrize('seed', range(12))
def test_the_fast_path_drops_exactly_what_the_policy_drops(seed):
    rng = np.random.default_rng(seed)
    n_writers = int(rng.integers(2, MAX_NAMED_SOURCES + 6))  # past the named table too
    gids = [bytes(rng.integers(0, 256, GID_BYTES, dtype=np.uint8)) for _ in range(n_writers)]
    names = {gid: f'/node_{i}' for i, gid in enumerate(gids) if rng.random() < 0.8}
    source = ['', 'node_0', gids[1].hex()][seed % 3]
    samples = draw_samples(rng, gids, 4000)
    reference, fast = policy(source, 0.1, names), policy(source, 0.1, names)
    expected = [reference.admit(gid, t) for gid, t in samples]
    got = fast_run(fast, samples, fold_every=int(rng.integers(1, 200)))
    assert got == expected
    assert fast.counts == reference.counts
    assert fast.gid == reference.gid and fast.last_ns == reference.last_ns
    assert {g: e[1] for g, e in fast.foreign.items()} == {
        g: e[1] for g, e in reference.foreign.items()
    }
    assert fast.counts['foreign_samples'] > 0


def test_known_foreign_samples_are_dropped_in_compiled_code_while_the_trusted_writer_is_live():
    a, b = bytes(range(16)), bytes(range(1, 17))
    trust = policy('', 0.1, {})
    samples = [(a, MS)] + [(b, MS + k) for k in range(1, 1001)] + [(a, 2 * MS)]
    fast = FastPath(INFO_SIZE)
    decided = 0
    for gid, now_ns in samples:
        fast.info[OFFSET:OFFSET + GID_BYTES] = np.frombuffer(gid, dtype=np.uint8)
        kind = classify_sample(fast.info, OFFSET, now_ns, fast.table, fast.state)
        if kind == TO_POLICY:
            decided += 1
            trust.admit(gid, now_ns)
            fast.sync(trust)
        else:
            fast.counts[kind] += 1
    fast.fold(trust)
    # the policy saw the trusted writer's two samples and the intruder's first one only
    assert decided == 3
    assert trust.counts['foreign_samples'] == 1000 and trust.foreign[b][1] == 1000
    # past the deadline, or with no reception time, every sample goes to the policy again
    fast.info[OFFSET:OFFSET + GID_BYTES] = np.frombuffer(b, dtype=np.uint8)
    late = 2 * MS + 100 * MS
    assert classify_sample(fast.info, OFFSET, late, fast.table, fast.state) == TO_POLICY
    assert classify_sample(fast.info, OFFSET, 0, fast.table, fast.state) == TO_POLICY
