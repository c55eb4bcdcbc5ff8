"""soft-arm-bag-info: the summary of real bags (an offline run written as the stack
records it, lossy, diverged, killed, sqlite3); the MCAP index path gives what reading
every message gives, and decodes nothing but /diagnostics."""
import json
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest

from soft_arm_control.analysis import analyze, bag_info
from soft_arm_sim.io import bag_reader, bag_scan, bag_writer, bagio, provenance
from soft_arm_control.analysis.runlog_bag import runlog_to_bag
from soft_arm_sim.io import topics as T

from soft_arm_sim.config.experiments import load_experiment
from bag_helpers import rewrite_bag

STATES = 2000            # 2 s at 1 kHz


def scan_by_message(path, all_stamps, keep):
    """What :func:`bag_scan.scan` finds, read message by message (its other path)."""
    topics, files, _ = bag_scan.scan(path)
    slow = {t: bag_scan.TopicScan(e.msgtype) for t, e in topics.items()}
    for seg in files:
        bag_scan._scan_messages(Path(seg), slow, set(all_stamps), set(keep))
    return slow


def test_summary_of_a_recorded_run(bag):
    s = bag_info.summary(bag)
    assert s['closed_cleanly'], s['close_problems']
    assert len(s['files']) == 4 and s['messages'] == sum(t['count'] for t in s['topics'].values())
    js = s['topics'][T.JOINT_STATES]
    assert js['type'] == T.TYPES[T.JOINT_STATES] and js['count'] == STATES
    assert js['first_stamp_s'] == 0.0 and js['last_stamp_s'] == pytest.approx(1.999, abs=1e-12)
    assert js['rate_sim_hz'] == pytest.approx(1000.0) and js['rate_hz'] == pytest.approx(1000.0)
    assert s['topics'][T.SIGMA]['last_stamp_s'] == pytest.approx(1.999, abs=1e-12)  # header
    assert s['topics'][T.TICK]['first_stamp_s'] is None                             # no stamp
    assert s['topics'][T.TICK]['count'] == STATES // 10                             # batches
    assert s['duration_s'] == pytest.approx(1.999, abs=1e-12)
    assert s['states'] == {'received': STATES, 'lost': 0, 'gaps': 0, 'longest_gap_s': 0.0,
                           'out_of_order': 0, 'period_s': pytest.approx(1e-3)}
    assert s['provenance']['experiment'] == 'planar_circle'
    assert s['provenance']['git_commit'] == provenance.read_metadata(bag)['git_commit']
    assert s['simulator']['stop_reason'] == f'{STATES} states published: done'
    assert not s['diverged'] and s['simulator']['failure'] is None
    assert s['log_duration_s'] == pytest.approx(1.999 + 0.5e-3 + 50e-6, abs=1e-9)


def test_lost_states_are_counted_by_the_recorders_rule(bag, tmp_path):
    """States 100…149 and 1500…1509 missing: 60 lost in 2 gaps, the longest 50 ms; the
    same count as the analysis finds."""
    lossy = rewrite_bag(bag, tmp_path / 'lossy', drop=lambda topic, i: topic == T.JOINT_STATES
                     and (100 <= i < 150 or 1500 <= i < 1510))
    st = bag_info.summary(lossy)['states']
    assert (st['received'], st['lost'], st['gaps']) == (STATES - 60, 60, 2)
    assert st['longest_gap_s'] == pytest.approx(0.05)
    _, met = analyze.analyze_bag(lossy)
    assert met['loop']['lost']['states'] == st['lost']


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_index_path_equals_reading_every_message(offline, tmp_path, storage):
    """Every figure of the MCAP index path is what reading every message gives; a sqlite3
    bag (read message by message) gives the same summary as the MCAP bag."""
    path = runlog_to_bag(offline, tmp_path / storage, storage=storage, segment_s=0.7)
    keep, every = (T.DIAGNOSTICS,), (T.JOINT_STATES, T.SIGMA)
    fast, files, _ = bag_scan.scan(path, every, keep)
    slow = scan_by_message(path, every, keep)
    assert len(files) == 3 and set(fast) == set(slow)
    for t in fast:
        a, b = fast[t], slow[t]
        assert (a.msgtype, a.count, a.first_log_ns, a.last_log_ns, a.first_stamp_ns,
                a.last_stamp_ns) == (b.msgtype, b.count, b.first_log_ns, b.last_log_ns,
                                     b.first_stamp_ns, b.last_stamp_ns), t
        np.testing.assert_array_equal(a.stamps(), b.stamps())
        assert a.raws == b.raws
    np.testing.assert_array_equal(fast[T.JOINT_STATES].stamps(), np.round(offline.t * 1e9))
    np.testing.assert_array_equal(fast[T.SIGMA].stamps(), np.round(offline.t * 1e9))
    if storage == 'sqlite3':
        mcap = bag_info.summary(runlog_to_bag(offline, tmp_path / 'm', segment_s=0.7))
        lite = bag_info.summary(path)
        for key in ('topics', 'states', 'duration_s', 'simulator', 'closed_cleanly', 'messages'):
            assert lite[key] == mcap[key], key


def test_nothing_is_decoded_but_the_diagnostics(bag, monkeypatch):
    """On indexed MCAP segments no message goes through the message-by-message reader,
    and only the /diagnostics are deserialised."""
    decoded, real = [], bagio.deserialize
    monkeypatch.setattr(bagio, 'deserialize',
                        lambda raw, ty: (decoded.append(ty), real(raw, ty))[1])
    monkeypatch.setattr(bag_reader, 'iter_raw',
                        lambda *a, **k: pytest.fail('read message by message'))
    s = bag_info.summary(bag)
    assert s['topics'][T.JOINT_STATES]['count'] == STATES
    assert decoded == [T.TYPES[T.DIAGNOSTICS]] * s['topics'][T.DIAGNOSTICS]['count']


def test_a_diverged_run(tmp_path):
    from soft_arm_control.studies import experiment
    log = experiment.run(load_experiment('planar_circle', {'sim.max_abs_q': 0.1}), 3.0)
    s = bag_info.summary(runlog_to_bag(log, tmp_path / 'div'))
    assert s['diverged'] and s['simulator']['diverged'] is True
    assert s['simulator']['stop_reason'] == log.message
    assert s['simulator']['failure'].startswith('plant diverged at t = 2.')
    assert bag_info.text(s).splitlines()[8].startswith('simulator:   DIVERGED: plant diverged')


def test_a_killed_recorder_left_its_open_segment(tmp_path):
    """The writer never closed (SIGKILL): the open segment's folder stays, unreadable;
    the closed segments are summarised and the bag says it was not closed cleanly."""
    from bag_helpers import joint_state
    now = [0.0]
    w = bag_writer.SegmentedBagWriter(tmp_path / 'killed', topics={T.JOINT_STATES: T.TYPES[
        T.JOINT_STATES]}, segment_s=1.0, clock=lambda: now[0])
    for k in range(250):
        now[0] = k / 100                                   # a segment per 100 states
        w.write(T.JOINT_STATES, 10**18 + k * 10**6, joint_state(k))
    w.set_custom(provenance.RECORDER_KEY, {'messages_written': 250, 'write_failed': None})
    assert len(w.closed) == 2                              # … and the third one open
    s = bag_info.summary(tmp_path / 'killed')
    assert s['topics'][T.JOINT_STATES]['count'] == 200 and s['duration_s'] == pytest.approx(0.199)
    assert not s['closed_cleanly']
    assert any('killed_2' in p and 'never closed' in p for p in s['close_problems'])
    w.close()                                              # what a clean stop does
    s = bag_info.summary(tmp_path / 'killed')
    assert s['topics'][T.JOINT_STATES]['count'] == 250 and s['closed_cleanly'], s['close_problems']


def test_a_failed_write_is_not_a_clean_close(bag, tmp_path):
    failed = tmp_path / 'failed'
    shutil.copytree(bag, failed)
    meta = failed / 'metadata.yaml'
    import yaml
    info = yaml.safe_load(meta.read_text())
    info['rosbag2_bagfile_information']['custom_data'][provenance.RECORDER_KEY] = json.dumps(
        {'messages_written': info['rosbag2_bagfile_information']['message_count'],
         'write_failed': 'disk full: 0.50 MiB free', 'messages_dropped_after_failure': 7})
    meta.write_text(yaml.safe_dump(info, sort_keys=False))
    s = bag_info.summary(failed)
    assert not s['closed_cleanly']
    assert s['close_problems'] == ['writing failed: disk full: 0.50 MiB free (7 messages dropped)']


def test_cli_text_json_and_a_missing_bag(bag, tmp_path, capsys):
    assert bag_info.main([str(bag), str(bag)]) == 0
    out = capsys.readouterr().out
    assert out.count('closed:      cleanly') == 2 and 'experiment:  planar_circle' in out
    row = next(line for line in out.splitlines() if line.startswith(T.JOINT_STATES + ' '))
    assert row.split()[1:3] == [T.TYPES[T.JOINT_STATES], str(STATES)]
    assert bag_info.main([str(bag), '--json']) == 0
    got = json.loads(capsys.readouterr().out)
    assert got[str(bag)]['topics'][T.JOINT_STATES]['count'] == STATES
    assert bag_info.main([str(tmp_path / 'nowhere'), str(bag)]) == 1
    captured = capsys.readouterr()
    assert 'no bag at' in captured.err and 'closed:      cleanly' in captured.out
    with warnings.catch_warnings():
        warnings.simplefilter('ignore')
        (tmp_path / 'empty').mkdir()
        assert bag_info.main([str(tmp_path / 'empty')]) == 1


def test_an_index_that_does_not_fit_falls_back_without_counting_twice(bag, monkeypatch):
    """The index path failing half-way through a segment (after two of its topics)
    leaves nothing behind: that segment is read message by message."""
    good = bag_info.summary(bag)
    real, calls = bag_scan._add_channel, [0]

    def third_fails(*args):
        calls[0] += 1
        if calls[0] == 3:
            raise ValueError('message past the end of its chunk')
        return real(*args)
    monkeypatch.setattr(bag_scan, '_add_channel', third_fails)
    s = bag_info.summary(bag)
    assert calls[0] > 3
    for key in ('topics', 'states', 'duration_s', 'messages', 'simulator'):
        assert s[key] == good[key], key
