"""Bags as `ros2 bag` users expect: ros_distro, a lone .mcap, reindexing a killed recorder's."""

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


def _write(path, n, close=True):
    w = BagWriter(path, RUN_TOPICS, flush_period_s=0.5)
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
    assert reindex_bag(bag)['original'] is None  # indexed already: left alone
