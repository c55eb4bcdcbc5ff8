"""bagio: segmented writing and raw reading of real rosbag2 files (MCAP and sqlite3)."""
import json
import warnings

import numpy as np
import pytest
import yaml
from rosbags.rosbag2 import Reader

from soft_arm_sim.io import bag_reader, bag_writer, bagio, provenance
from soft_arm_sim.io.topics import JOINT_STATES, ROBOT_DESCRIPTION, SIGMA, TYPES
from bag_helpers import joint_state

TYPES = {JOINT_STATES: TYPES[JOINT_STATES], SIGMA: TYPES[SIGMA],
         ROBOT_DESCRIPTION: TYPES[ROBOT_DESCRIPTION]}
SEGMENTS = 3
PER_SEGMENT = 40         # control ticks per segment; 2 messages per tick


def sigma(k: int, stamp_ns: int = 0) -> bytes:
    ts = bagio.typestore()
    JointState, Header, Time = (ts.types[t] for t in (
        'sensor_msgs/msg/JointState', 'std_msgs/msg/Header', 'builtin_interfaces/msg/Time'))
    msg = JointState(header=Header(stamp=Time(sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9),
                                   frame_id=''), name=['sigma_0', 'sigma_1'],
                     position=np.zeros(0), velocity=np.zeros(0),
                     effort=np.array([k * 0.5, -k * 0.25]))
    return bagio.serialize(msg, TYPES[SIGMA])


def write_bag(path, storage):
    """A bag of SEGMENTS segments (fake wall clock) and the messages written, in order."""
    now = [0.0]
    written = []
    meta = provenance.provenance({'sim.step_s': 0.001}, ['a.yaml'])
    with bag_writer.SegmentedBagWriter(path, storage=storage, segment_s=1.0, topics=TYPES,
                                  metadata=meta, clock=lambda: now[0],
                                  qos={ROBOT_DESCRIPTION: bagio.transient_local_qos()}) as w:
        urdf = bagio.serialize(bagio.typestore().types['std_msgs/msg/String'](data='<robot/>'),
                               TYPES[ROBOT_DESCRIPTION])
        w.write(ROBOT_DESCRIPTION, 10**18, urdf)
        written.append((ROBOT_DESCRIPTION, 10**18, urdf))
        for k in range(SEGMENTS * PER_SEGMENT):
            now[0] = k / PER_SEGMENT + 0.5 / PER_SEGMENT   # 1 s of fake wall time per segment
            t = 10**18 + (k + 1) * 1_000_000
            for topic, raw in ((JOINT_STATES, joint_state(k)), (SIGMA, sigma(k))):
                w.write(topic, t + (topic == SIGMA) * 1000, raw)
                written.append((topic, t + (topic == SIGMA) * 1000, raw))
    return written, w


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_segments_round_trip(tmp_path, storage):
    path = tmp_path / 'run1'
    written, w = write_bag(path, storage)
    suffix = bag_writer.STORAGES[storage][0]
    files = sorted(p.name for p in path.iterdir() if p.suffix == suffix)
    assert files == [f'run1_{i}{suffix}' for i in range(SEGMENTS)]
    info = yaml.safe_load((path / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['relative_file_paths'] == files
    assert info['message_count'] == len(written)
    assert sum(f['message_count'] for f in info['files']) == len(written)

    got = list(bag_reader.iter_raw(path))
    assert [(t, ns, bytes(raw)) for t, _, ns, raw in got] == written
    assert all(ty == TYPES[t] for t, ty, _, _ in got)
    only = list(bag_reader.iter_raw(path, [SIGMA]))
    assert [bytes(r) for *_, r in only] == [r for t, _, r in written if t == SIGMA]
    js = bagio.deserialize(got[1][3], TYPES[JOINT_STATES])
    np.testing.assert_allclose(js.position, np.sin(np.arange(3)))
    assert js.header.frame_id == 'base'

    # the standard rosbag2 reader sees the same split bag, provenance in custom_data
    with Reader(path) as reader:
        assert reader.message_count == len(written)
        assert sum(1 for _ in reader.messages()) == len(written)
        prov = json.loads(reader.storage.metadata.custom[provenance.PROVENANCE_KEY])
    assert prov['config'] == {'sim.step_s': 0.001}
    meta = provenance.read_metadata(path)
    assert meta['config_files'] == ['a.yaml'] and meta['hostname'] and meta['start_time']
    assert meta['versions']['rosbags']
    summary = bag_reader.bag_info(path)
    assert summary['topics'][JOINT_STATES] == (TYPES[JOINT_STATES], SEGMENTS * PER_SEGMENT)


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_truncated_segment_is_skipped_with_warning(tmp_path, storage):
    path = tmp_path / 'run2'
    written, w = write_bag(path, storage)
    last = path / w.closed[-1]['path']
    data = last.read_bytes()
    last.write_bytes(data[:len(data) // 2])
    with pytest.warns(UserWarning, match=last.name):
        got = list(bag_reader.iter_raw(path))
    kept = sum(f['count'] for f in w.closed[:-1])
    assert 0 < kept < len(written)
    assert [(t, ns, bytes(r)) for t, _, ns, r in got][:kept] == written[:kept]
    assert len(got) == kept      # nothing of the damaged segment is read


def test_bare_file_and_unclosed_segment(tmp_path):
    path = tmp_path / 'run3'
    written, w = write_bag(path, 'mcap')
    first = path / w.closed[0]['path']
    n0 = w.closed[0]['count']
    with warnings.catch_warnings():
        warnings.simplefilter('error')          # a bare, complete file reads silently
        got = list(bag_reader.iter_raw(first))
    assert [(t, ns, bytes(r)) for t, _, ns, r in got] == written[:n0]
    # a recorder killed mid-segment leaves <run>_<i>/<run>_<i>.mcap without a footer
    open_dir = path / f'run3_{SEGMENTS}'
    open_dir.mkdir()
    (open_dir / f'run3_{SEGMENTS}.mcap').write_bytes(first.read_bytes()[:200])
    with pytest.warns(UserWarning, match=f'run3_{SEGMENTS}.mcap'):
        assert len(list(bag_reader.iter_raw(path))) == len(written)


def test_writer_refuses_to_overwrite(tmp_path):
    path = tmp_path / 'run4'
    write_bag(path, 'mcap')
    with pytest.raises(FileExistsError):
        bag_writer.SegmentedBagWriter(path, topics=TYPES)


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_write_error_closes_what_was_written(tmp_path, storage, monkeypatch):
    """A write that fails (ENOSPC injected into the storage after 100 messages) does not
    raise: the bag keeps every message of the closed segments, readable, the writer says
    why and counts what it dropped afterwards."""
    import errno
    from rosbags.rosbag2 import Writer
    real, calls = Writer.write, [0]

    def failing(self, *args):
        calls[0] += 1
        if calls[0] > 100:
            raise OSError(errno.ENOSPC, 'No space left on device')
        return real(self, *args)
    monkeypatch.setattr(Writer, 'write', failing)
    path, now = tmp_path / 'full', [0.0]
    w = bag_writer.SegmentedBagWriter(path, storage=storage, segment_s=1.0, topics=TYPES,
                                 clock=lambda: now[0])
    ok = []
    for k in range(150):
        now[0] = k / 40                              # a segment per 40 messages
        ok.append(w.write(JOINT_STATES, 10**18 + k, joint_state(k)))
    w.close()
    assert ok == [True] * 100 + [False] * 50
    assert 'No space left' in w.failed and w.dropped == 50
    in_closed = sum(f['count'] for f in w.closed)
    assert 80 <= in_closed <= 100 and w.message_count == in_closed   # 2 segments + the open
    info = yaml.safe_load((path / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['message_count'] == in_closed
    with warnings.catch_warnings():
        warnings.simplefilter('ignore')            # the aborted open segment, if left
        got = [bagio.deserialize(r, ty).position[0] for _, ty, _, r in bag_reader.iter_raw(path)]
    np.testing.assert_allclose(got, [np.sin(0.01 * k) for k in range(in_closed)])


def test_low_disk_space_closes_the_open_segment(tmp_path, monkeypatch):
    """Below ``min_free_bytes`` poll() closes the open segment while it still fits: every
    message written stays readable."""
    from soft_arm_sim.io import bag_writer
    free = [10 * 2**20]
    monkeypatch.setattr(bag_writer, 'free_bytes', lambda _p: free[0])
    w = bag_writer.SegmentedBagWriter(tmp_path / 'low', topics=TYPES, min_free_bytes=2**20)
    for k in range(30):
        w.write(JOINT_STATES, 10**18 + k, joint_state(k))
    w.poll()
    assert w.failed is None
    free[0] = 2**19
    w.poll()
    assert w.failed.startswith('disk full') and not w.write(JOINT_STATES, 10**18 + 99, joint_state(99))
    w.close()
    assert w.message_count == 30 and len(w.closed) == 1
    assert len(list(bag_reader.iter_raw(tmp_path / 'low'))) == 30


def test_a_batch_written_without_a_poll_stops_at_the_margin(tmp_path, monkeypatch):
    """A batch written after a stall (no poll() in between) checks the free space every
    eighth of the margin it writes: it stops cleanly, not at the disk's end."""
    from soft_arm_sim.io import bag_writer
    written = []
    monkeypatch.setattr(bag_writer, 'free_bytes', lambda _p: 4 * 2**20 - sum(written))
    w = bag_writer.SegmentedBagWriter(tmp_path / 'batch', topics=TYPES, min_free_bytes=2**20)
    raw = joint_state(0)
    k = 0
    while w.write(JOINT_STATES, 10**18 + k, raw):
        written.append(len(raw))
        k += 1
        assert k < 4 * 2**20 // len(raw), 'wrote past the disk'
    assert w.failed.startswith('disk full')        # margin + the open chunk (≤ 1 MiB) kept
    assert 2 * 2**20 - 2**17 <= sum(written) <= 3 * 2**20 + 2**17 + len(raw)
    w.close()
    assert len(list(bag_reader.iter_raw(tmp_path / 'batch'))) == w.message_count == k


def test_message_count_after_close_counts_each_message_once(tmp_path):
    written, w = write_bag(tmp_path / 'count', 'mcap')
    assert w.message_count == len(written)


def test_recorder_status_in_custom_data(tmp_path):
    w = bag_writer.SegmentedBagWriter(tmp_path / 'st', topics=TYPES)
    w.write(JOINT_STATES, 10**18, joint_state(0))
    w.set_custom(provenance.RECORDER_KEY, {'lost': {JOINT_STATES: 3}})
    w.close()
    assert provenance.read_recorder_status(tmp_path / 'st') == {'lost': {JOINT_STATES: 3}}


def test_gap_counter_counts_the_holes_of_the_grid():
    from soft_arm_sim.io.gaps import GapCounter, header_stamp_ns, sigma_stamp_ns, stamp_of
    from soft_arm_sim.io.topics import SIGMA_LEGACY_TYPE, sigma_label
    g = GapCounter()
    stamps = [k * 1_000_000 for k in range(1000) if not (100 <= k < 130 or k in (500, 501))]
    for s in stamps + [stamps[-1]]:                        # one repeated at the end
        g.add(s)
    f = g.figures()
    assert (f['lost'], f['gaps'], f['out_of_order']) == (32, 2, 1)
    assert f['longest_gap_s'] == pytest.approx(0.030)
    assert header_stamp_ns(joint_state(1234)) == 1_234_000_000
    ts = bagio.typestore().types
    dim = ts['std_msgs/msg/MultiArrayDimension'](label=sigma_label(987_654_321), size=2,
                                                  stride=2)
    old = bagio.serialize(ts[SIGMA_LEGACY_TYPE](layout=ts['std_msgs/msg/MultiArrayLayout'](
        dim=[dim], data_offset=0), data=np.zeros(2)), SIGMA_LEGACY_TYPE)    # an old bag's σ
    unlabelled = bagio.serialize(ts[SIGMA_LEGACY_TYPE](layout=ts['std_msgs/msg/MultiArrayLayout'](
        dim=[], data_offset=0), data=np.zeros(2)), SIGMA_LEGACY_TYPE)
    assert sigma_stamp_ns(old) == 987_654_321 and sigma_stamp_ns(unlabelled) is None
    assert stamp_of(SIGMA, SIGMA_LEGACY_TYPE)(old) == 987_654_321
    assert stamp_of(SIGMA, TYPES[SIGMA])(sigma(3, 987_654_321)) == 987_654_321   # its header
    assert stamp_of(ROBOT_DESCRIPTION, TYPES[ROBOT_DESCRIPTION]) is None
