"""Bags with odd traffic, lost messages and damaged segments stay analysable."""
import warnings

import numpy as np
import pytest

from soft_arm_control.analysis import analyze

from soft_arm_sim.io import bagio
from soft_arm_sim.io import topics as T


from test_analyze import _same_metrics, bag, offline  # noqa: F401  (fixtures)


def _rewrite(bag, path, extra=(), drop=lambda topic, i: False):
    """A copy of ``bag`` without the messages ``drop`` names and with ``extra``
    ``(topic, log_ns, raw)`` added (log-time order), as one segment."""
    msgs = []
    seen: dict = {}
    for topic, _, log_ns, raw in bagio.iter_raw(bag):
        i = seen[topic] = seen.get(topic, -1) + 1
        if not drop(topic, i):
            msgs.append((log_ns, topic, bytes(raw)))
    msgs += [(t, topic, raw) for topic, t, raw in extra]
    msgs.sort(key=lambda m: m[0])
    meta = bagio.read_metadata(bag)
    with bagio.SegmentedBagWriter(path, topics={t: T.TYPES[t] for t in {m[1] for m in msgs}},
                                  metadata=meta, segment_s=1e9) as w:
        for log_ns, topic, raw in msgs:
            w.write(topic, log_ns, raw)
    return path


def _odd_messages(log_ns: int) -> list:
    """Hostile but honest traffic: a target in frame 'world', a σ of 3 values, joint
    states of another arm (other names; the right names but 3 joints), bytes that do not
    parse, a /diagnostics that is not one."""
    ts = bagio.typestore().types
    hdr = lambda frame: ts['std_msgs/msg/Header'](   # noqa: E731
        stamp=ts['builtin_interfaces/msg/Time'](sec=0, nanosec=5_000_000), frame_id=frame)
    point = ts['geometry_msgs/msg/Point'](0.1, 0.2, 0.0)
    dim = ts['std_msgs/msg/MultiArrayDimension'](label=T.sigma_label(5_000_000), size=3,
                                                  stride=3)
    sigma3 = ts[T.TYPES[T.SIGMA]](layout=ts['std_msgs/msg/MultiArrayLayout'](
        dim=[dim], data_offset=0), data=np.array([1e12, 1.0, 2.0]))
    js = lambda names: ts[T.TYPES[T.JOINT_STATES]](   # noqa: E731
        header=hdr('base'), name=names, position=np.full(len(names), 1e6),
        velocity=np.zeros(len(names)), effort=np.zeros(len(names)))
    msgs = [(T.TARGET, ts[T.TYPES[T.TARGET]](header=hdr('world'), point=point)),
            (T.SIGMA, sigma3),
            (T.JOINT_STATES, js([f'other_{i}' for i in range(20)])),
            (T.JOINT_STATES, js(['joint_0', 'joint_1', 'joint_2']))]
    out = [(topic, log_ns + i, bagio.serialize(msg, T.TYPES[topic]))
           for i, (topic, msg) in enumerate(msgs)]
    out += [(T.TIP, log_ns + 10, b'\x00\x01\x00\x00\x07'),             # cut short
            (T.DIAGNOSTICS, log_ns + 11, b'\x00\x01\x00\x00' + bytes(3))]
    return out


def test_odd_traffic_is_skipped_and_counted(offline, bag, tmp_path):
    from soft_arm_control.analysis.runlog_bag import LOG_EPOCH_NS
    path = _rewrite(bag, tmp_path / 'odd', _odd_messages(LOG_EPOCH_NS + 5_000_000))
    log, met = analyze.analyze_bag(path)
    assert len(log) == 2000
    np.testing.assert_allclose(log.x, offline.x, atol=1e-12)
    _same_metrics(offline.metrics(), {k: met[k] for k in offline.metrics()})
    skipped = met['loop']['skipped']
    assert skipped[T.TARGET] == {'frame': 1} and skipped[T.SIGMA] == {'length': 1}
    assert skipped[T.JOINT_STATES] == {'joint_names': 2}       # other names; 3 of 20
    assert skipped[T.TIP] == {'unparseable': 1}
    assert skipped[T.DIAGNOSTICS] == {'unparseable': 1}
    assert met['loop']['skipped_total'] == 6


def test_lost_states_and_targets_are_counted(offline, bag, tmp_path):
    """States 100…149 and the 20 targets from 500 on missing from the bag: counted from
    the stamps (one gap each), the rest analysed."""
    path = _rewrite(bag, tmp_path / 'lossy', drop=lambda topic, i:
                    (topic == T.JOINT_STATES and 100 <= i < 150) or
                    (topic == T.TARGET and 500 <= i < 520))
    log, met = analyze.analyze_bag(path)
    lost = met['loop']['lost']
    assert len(log) == 1950 and lost['states'] == 50 and lost['state_gaps'] == 1
    assert lost['longest_state_gap_s'] == pytest.approx(0.05)
    assert lost['targets'] == 20
    assert lost['sigma_unanswered_states'] == 0      # the tick rows of lost states match none


@pytest.mark.parametrize('fraction', [0.1, 0.5, 0.9])
def test_truncated_first_segment_is_skipped(bag, tmp_path, fraction):
    import shutil
    cut = tmp_path / 'cut0'
    shutil.copytree(bag, cut)
    first = cut / 'planar2_0.mcap'
    first.write_bytes(first.read_bytes()[:int(first.stat().st_size * fraction)])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter('always')
        log, met = analyze.analyze_bag(cut)
    assert any(first.name in str(w.message) for w in caught)
    assert 1400 <= len(log) <= 1600 and log.t[0] >= 0.45
    assert np.isfinite(met['rms_error_m'])
