"""Bags as `ros2 bag` users expect: ros_distro, offered QoS, a lone .mcap, reindexing."""

import shutil

from flexbalance.cli import main
from flexbalance.recording.analyze import analyze_bag
from flexbalance.recording.bag import BagError, BagWriter, RUN_TOPICS, typestore
from flexbalance.recording.messages import reference_message
from flexbalance.recording.reindex import mcap_is_indexed, reindex_bag
import pytest
from rosbags.rosbag2 import Reader
import yaml

DT_NS = 1_000_000


def _profile(durability, depth=10):
    """One publisher's QoS profile in rosbag2's metadata form (version 9)."""
    infinite = {'sec': 9223372036, 'nsec': 854775807}
    return {'history': 'keep_last', 'depth': depth, 'reliability': 'reliable',
            'durability': durability, 'deadline': infinite, 'lifespan': infinite,
            'liveliness': 'automatic', 'liveliness_lease_duration': infinite,
            'avoid_ros_namespace_conventions': False}


def _write(path, n, close=True):
    w = BagWriter(path, RUN_TOPICS, flush_period_s=0.5)
    w.set_offered_qos('reference', [_profile('volatile')])
    for k in range(n):
        w.write_message('reference', k * DT_NS, reference_message(k * DT_NS, float(k)))
    if close:
        w.close()
    else:
        w.flush()  # what a killed recorder leaves: flushed, never closed
    return w


def _positions(path):
    with Reader(path) as r:
        return [typestore().deserialize_cdr(raw, c.msgtype).position[0]
                for c, _, raw in r.messages()]


def test_metadata_names_the_ros_distribution(tmp_path):
    _write(tmp_path / 'bag', 5)
    meta = yaml.safe_load((tmp_path / 'bag' / 'metadata.yaml').read_text())
    assert meta['rosbag2_bagfile_information']['ros_distro'] == 'jazzy'


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_offered_qos_profiles_are_in_the_metadata_and_the_library_reads_the_bag(
        tmp_path, storage):
    bag = tmp_path / 'bag'
    offered = [_profile('volatile'), _profile('transient_local', depth=1)]
    w = BagWriter(bag, RUN_TOPICS, storage=storage)
    w.set_offered_qos('reference', offered)
    w.write_message('reference', 0, reference_message(0, 1.0))
    w.set_offered_qos('reference', [_profile('volatile', depth=5)])  # fixed by the first message
    w.write_message('reference', DT_NS, reference_message(DT_NS, 2.0))
    assert w.offered_qos('reference') == offered
    with pytest.raises(BagError, match='imu: not a QoS profile in rosbag2 form'):
        w.set_offered_qos('imu', [{'history': 'keep_last'}])
    w.close()
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    by_name = {t['topic_metadata']['name']: t for t in meta['topics_with_message_count']}
    assert by_name['reference']['topic_metadata']['offered_qos_profiles'] == offered
    assert by_name['imu']['topic_metadata']['offered_qos_profiles'] == []
    assert set(by_name) == set(RUN_TOPICS)  # a topic without messages is in the bag too
    # rosbags pairs metadata.yaml's topics with the storage's, QoS included
    assert _positions(bag) == [1.0, 2.0]


def test_a_directory_with_only_an_mcap_says_to_give_the_file(tmp_path):
    _write(tmp_path / 'bag', 5)
    (tmp_path / 'bag' / 'metadata.yaml').unlink()
    (mcap,) = (tmp_path / 'bag').glob('*.mcap')
    with pytest.raises(BagError, match=f'give the file itself \\({mcap}\\)'):
        analyze_bag(tmp_path / 'bag')


def test_reindex_gives_a_killed_recorders_bag_its_index_and_keeps_the_original(tmp_path):
    bag = tmp_path / 'bag'
    writer = _write(bag, 300, close=False)
    (mcap,) = bag.glob('*.mcap')
    assert not mcap_is_indexed(mcap)
    snapshot = tmp_path / 'snapshot'
    shutil.copytree(bag, snapshot)  # the killed process's files, as they are on disk
    writer._closed = True  # the "killed" writer never writes again
    shutil.rmtree(bag)
    snapshot.rename(bag)
    before = _positions(bag)
    assert main(['reindex', str(bag)]) == 0
    (mcap,) = bag.glob('*.mcap')
    assert mcap_is_indexed(mcap)
    assert _positions(bag) == before == [float(k) for k in range(300)]
    assert _positions(tmp_path / 'bag.unindexed') == before  # nothing lost
    with Reader(bag) as r:  # the offered profiles are copied
        (reference,) = [c for c in r.connections if c.topic == 'reference']
        assert [q.durability.name for q in reference.ext.offered_qos_profiles] == ['VOLATILE']
    assert reindex_bag(bag)['original'] is None  # indexed already: left alone
