"""
The trust policy of one input (flexbalance.safety.sources), without DDS.

One writer is trusted: the named one, or the first seen; every other writer's samples are
dropped, counted and named; another writer is trusted only after the trusted one was silent
for the timeout, and the switch is logged.
"""

from flexbalance.safety.sources import node_matches, parse_gid, TrustedSource
import pytest

MS = 1_000_000
A, B, C = bytes(range(16)), bytes(range(1, 17)), bytes(range(2, 18))
NAMES = {A: '/robot/imu_driver', B: '/forgotten_plant', C: '/imu_driver'}


class Recorder:
    def __init__(self, names=NAMES):
        self.names, self.logs, self.infos, self.reports, self.switches = names, [], [], 0, 0
        self.lookups = 0

    def describe(self, gid):
        self.lookups += 1
        return self.names.get(gid, '')

    def trust(self, source='', timeout=0.1):
        def report():
            self.reports += 1

        def switched():
            self.switches += 1

        return TrustedSource(
            '/imu', timeout, source, self.describe, self.logs.append, self.infos.append,
            report=report, on_switch=switched,
        )


def test_the_first_writer_seen_is_trusted_and_the_others_dropped_counted_named():
    rec = Recorder()
    t = rec.trust()
    assert t.admit(A, 0)
    admitted = [t.admit(A if k % 2 else B, k * MS) for k in range(1, 101)]
    assert admitted == [k % 2 == 1 for k in range(1, 101)]
    assert t.counts['foreign_samples'] == 50 and t.counts['source_switches'] == 0
    assert t.foreign[B] == ['/forgotten_plant', 50]
    assert rec.reports == 1  # reported once, when first seen
    assert any('/forgotten_plant' in line and 'dropped' in line for line in rec.logs)
    assert t.trusted_text().startswith('/robot/imu_driver (')
    assert t.foreign_names(0) == [f'/forgotten_plant ({B.hex()}): 50 dropped']


def test_a_new_writer_is_trusted_only_after_the_trusted_one_was_silent_for_the_timeout():
    rec = Recorder()
    t = rec.trust(timeout=0.1)
    assert t.admit(A, 0)
    assert not t.admit(B, 99 * MS)  # A silent for 99 ms: still trusted
    assert t.admit(A, 100 * MS)
    assert not t.admit(B, 199 * MS)
    assert t.admit(B, 200 * MS)  # A silent for the timeout: B is trusted, the switch logged
    assert t.gid == B and t.counts['source_switches'] == 1 and rec.switches == 1
    assert any('trusting /forgotten_plant' in line and '0.100 s' in line for line in rec.logs)
    assert not t.admit(A, 201 * MS)  # and now A is the foreign one
    assert B not in t.foreign


def test_a_named_node_or_gid_is_the_only_one_ever_trusted():
    rec = Recorder()
    t = rec.trust('imu_driver')  # a bare name matches any namespace
    assert not t.admit(B, 0)
    assert t.admit(A, MS)
    assert not t.admit(B, 10_000 * MS)  # A silent for 10 s: B still not the named node
    assert t.admit(C, 10_001 * MS)  # the named node again (a restarted driver): trusted
    assert t.counts['source_switches'] == 1
    by_gid = rec.trust(C.hex())
    assert not by_gid.admit(A, 0) and by_gid.admit(C, MS)
    by_full_name = rec.trust('/imu_driver')
    assert not by_full_name.admit(A, 0) and by_full_name.admit(C, MS)


def test_a_writer_the_graph_does_not_know_yet_is_asked_again_later_not_per_sample():
    rec = Recorder(names={})
    t = rec.trust('imu_driver')
    for k in range(1000):  # a flood from a writer the graph does not know (yet)
        assert not t.admit(A, k * 10_000)  # 100 kHz for 10 ms
    assert rec.lookups <= 2
    rec.names[A] = '/imu_driver'
    assert t.admit(A, 200 * MS)


def test_foreign_writers_beyond_the_named_ones_are_counted_together():
    rec = Recorder(names={})
    t = rec.trust()
    t.admit(A, 0)
    for k in range(100):
        assert not t.admit(bytes([k]) * 16 if k != 0 else bytes([200]) * 16, MS)
    assert t.counts['foreign_samples'] == 100
    assert len(t.foreign) <= 17 and sum(e[1] for e in t.foreign.values()) == 100


def test_the_report_at_a_new_writers_first_sample_names_it():
    named = []
    t = TrustedSource(
        '/imu', 0.1, '', NAMES.get, print, print, report=lambda: named.append(t.recent_foreign())
    )
    t.admit(A, 0)
    t.admit(B, MS)
    assert named == [['/forgotten_plant']]
    assert t.recent_foreign(['/silent']) == ['/silent']  # nothing dropped since: not named again
    t.admit(B, 2 * MS)
    assert t.recent_foreign() == ['/forgotten_plant']


def test_gids_and_names_parse():
    assert parse_gid(A.hex()) == A
    assert parse_gid('.'.join(f'{b:02x}' for b in A)) == A
    assert parse_gid('imu_driver') is None and parse_gid('zz' * 16) is None
    assert node_matches('imu', '/robot/imu') and node_matches('/robot/imu', '/robot/imu')
    assert not node_matches('/imu', '/robot/imu') and not node_matches('imu', '')
    with pytest.raises(ValueError):
        TrustedSource('/imu', 0.0, '', lambda g: '', print, print)
